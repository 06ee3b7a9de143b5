//! Operator params: a YAML mapping deserialised into the operator's serde struct, with errors
//! that point at the offending line and column; and the defaults of the optional params, read
//! off that struct, so that the code that fills them in is the only place they are written.

use std::collections::BTreeSet;

use marked_yaml::{Node, Span};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Map, Value};

use crate::ParamDoc;

/// A params error with its position in the dataflow file (1-based), when known.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{message}")]
pub struct ParamsError {
    pub message: String,
    pub line: Option<usize>,
    pub column: Option<usize>,
}

impl ParamsError {
    pub fn at(span: &Span, message: impl Into<String>) -> Self {
        let start = span.start();
        Self {
            message: message.into(),
            line: start.map(|m| m.line()),
            column: start.map(|m| m.column()),
        }
    }
}

/// Deserialises `params` into `P` (which should be `#[serde(deny_unknown_fields)]`).
pub fn parse_params<P: DeserializeOwned>(params: &Node) -> Result<P, ParamsError> {
    marked_yaml::from_node::<P>(params).map_err(|e| {
        let path = e
            .path()
            .filter(|p| !p.is_empty() && *p != ".")
            .map(str::to_string);
        let inner = e.into_inner();
        let span = match inner.start_mark() {
            Some(m) => Span::new_start(m),
            None => params.span().clone(),
        };
        let message = match (&inner, path) {
            (marked_yaml::Error::UnknownFieldError(..), _) | (_, None) => {
                format!("params: {inner}")
            }
            (_, Some(path)) => format!("params.{path}: {inner}"),
        };
        ParamsError::at(&span, message)
    })
}

/// The value of each optional param when a dataflow leaves it out, by name.
pub type ParamDefaults = Map<String, Value>;

/// How an operator's [`ParamDoc`]s and its params struct disagree.
#[derive(Debug, thiserror::Error)]
pub enum DefaultsError {
    /// The required params' examples, alone, are not valid params (a required field is not
    /// documented as required, or an example has the wrong type).
    #[error("the required params' examples `{yaml}` are not valid params: {message}")]
    Examples { yaml: String, message: String },
    #[error("param `{name}` is documented as required, but the params are valid without it")]
    NotRequired { name: &'static str },
    #[error("param `{name}` is documented twice")]
    Duplicate { name: &'static str },
    #[error("param `{name}` is documented but is no field of the params (fields: {fields})")]
    NoSuchField { name: &'static str, fields: String },
    #[error("field `{name}` of the params is not documented (documented: {documented})")]
    Undocumented { name: String, documented: String },
    #[error("the params do not serialise to a JSON object: {0}")]
    Serialize(#[from] serde_json::Error),
    #[error("the params serialise to `{0}`, not to a JSON object")]
    NotAnObject(String),
}

/// The value of each optional param of `P` when a dataflow leaves it out, by name (`null` for
/// an `Option` that stays `None`): `P` is parsed, as the runtime parses it, from the required
/// params' examples alone, and serialised back, less those. Also checks that `docs` names every
/// field of `P` once and nothing else, and that the params documented as required are.
pub fn param_defaults<P: DeserializeOwned + Serialize>(
    docs: &[ParamDoc],
) -> Result<ParamDefaults, DefaultsError> {
    let required: Vec<(&'static str, &'static str)> = docs
        .iter()
        .filter_map(|d| d.example.map(|e| (d.name, e)))
        .collect();
    let params: P = parse_examples(&required)?;
    for (i, &(name, _)) in required.iter().enumerate() {
        let mut without = required.clone();
        without.remove(i);
        if parse_examples::<P>(&without).is_ok() {
            return Err(DefaultsError::NotRequired { name });
        }
    }
    // Through text, not `serde_json::to_value`, which widens an f32 0.6 to 0.6000000238418579.
    let text = serde_json::to_string(&params)?;
    let Value::Object(mut fields) = serde_json::from_str(&text)? else {
        return Err(DefaultsError::NotAnObject(text));
    };
    let mut documented = BTreeSet::new();
    for d in docs {
        if !documented.insert(d.name) {
            return Err(DefaultsError::Duplicate { name: d.name });
        }
        if !fields.contains_key(d.name) {
            let fields = fields.keys().cloned().collect::<Vec<_>>().join(", ");
            return Err(DefaultsError::NoSuchField {
                name: d.name,
                fields,
            });
        }
    }
    if let Some(name) = fields.keys().find(|k| !documented.contains(k.as_str())) {
        let documented = documented.into_iter().collect::<Vec<_>>().join(", ");
        return Err(DefaultsError::Undocumented {
            name: name.clone(),
            documented,
        });
    }
    for (name, _) in required {
        fields.remove(name);
    }
    Ok(fields)
}

/// Parses `P` from a mapping of these (name, YAML value) pairs.
fn parse_examples<P: DeserializeOwned>(pairs: &[(&str, &str)]) -> Result<P, DefaultsError> {
    let yaml = if pairs.is_empty() {
        "{}".to_string()
    } else {
        pairs.iter().map(|(n, v)| format!("{n}: {v}\n")).collect()
    };
    let error = |message: String| DefaultsError::Examples {
        yaml: yaml.trim_end().replace('\n', ", "),
        message,
    };
    let node = marked_yaml::parse_yaml(0, &yaml).map_err(|e| error(e.to_string()))?;
    parse_params(&node).map_err(|e| error(e.message))
}

/// The longest duration a config value may give, seconds (about 11.6 days): anything longer
/// is a typo, and `Duration` cannot hold some of the floats (1e30 panics it).
pub const MAX_SECONDS: f64 = 1e6;

/// A number of seconds from a config value or flag: finite, not negative (zero only when
/// `zero_ok`), at most [`MAX_SECONDS`]. The error says what was expected.
pub fn seconds(value: f64, zero_ok: bool) -> Result<std::time::Duration, String> {
    let low_ok = if zero_ok { value >= 0.0 } else { value > 0.0 };
    if value.is_finite() && low_ok && value <= MAX_SECONDS {
        Ok(std::time::Duration::from_secs_f64(value))
    } else {
        let low = if zero_ok { "0 or more" } else { "more than 0" };
        let shown = if value.abs() >= 1e6 {
            format!("{value:e}")
        } else {
            value.to_string()
        };
        Err(format!(
            "{shown} is not a duration: give {low} seconds, at most {MAX_SECONDS:e}"
        ))
    }
}

#[cfg(test)]
mod seconds_tests {
    use super::*;

    #[test]
    fn seconds_refuse_what_duration_cannot_hold() {
        assert_eq!(seconds(1.5, false).unwrap().as_millis(), 1500);
        assert!(seconds(0.0, true).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e30] {
            assert!(seconds(bad, false).is_err(), "{bad}");
        }
    }
}
