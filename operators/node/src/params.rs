//! Operator params: a YAML mapping deserialised into the operator's serde struct, with errors
//! that point at the offending line and column.

use marked_yaml::{Node, Span};
use serde::de::DeserializeOwned;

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
