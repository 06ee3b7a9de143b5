//! How an operator declares itself to the runtime and to `gasflow check`.

use std::future::Future;
use std::pin::Pin;

use gasflow_schemas::MessageKind;

use crate::{DefaultsError, Node, ParamDefaults, ParamsError};

/// One input or output port.
#[derive(Clone, Copy, Debug)]
pub struct PortSpec {
    pub name: &'static str,
    pub kind: MessageKind,
    pub doc: &'static str,
}

/// The inputs an operator accepts.
#[derive(Clone, Copy, Debug)]
pub enum Ports {
    /// Exactly these ports (all optional to wire unless `required`).
    Fixed {
        ports: &'static [PortSpec],
        required: &'static [&'static str],
    },
    /// Any port name, carrying any kind of message (sinks such as recorders).
    Any,
}

pub type OperatorFuture = Pin<Box<dyn Future<Output = anyhow::Result<()>> + Send>>;

/// A built operator, ready to run against its node.
pub trait Operator: Send {
    /// Runs until the operator is done (a finite source is drained, or all inputs closed).
    fn run(self: Box<Self>, node: Node) -> OperatorFuture;
}

/// One param of an operator, as `gasflow operators` shows it. Its default value is not
/// written here: it is read off the params' serde struct ([`OperatorSpec::defaults`]), the
/// one place it lives.
#[derive(Clone, Copy, Debug)]
pub struct ParamDoc {
    /// The key in the dataflow's `params:` mapping.
    pub name: &'static str,
    /// What it holds, with its unit: `path`, `bool`, `number (m/s)`, `kinect | realsense`.
    pub kind: &'static str,
    /// For a required param (one with no default), a valid value as written in a dataflow
    /// (YAML), shown as an example and used to read the others' defaults; `None` for a param
    /// serde fills in when it is left out.
    pub example: Option<&'static str>,
    /// What it means; for an optional param without a value (`null` default), what its
    /// absence means.
    pub doc: &'static str,
}

impl ParamDoc {
    /// A param the dataflow must give; `example` is a valid value (YAML).
    pub const fn required(
        name: &'static str,
        kind: &'static str,
        example: &'static str,
        doc: &'static str,
    ) -> Self {
        Self {
            name,
            kind,
            example: Some(example),
            doc,
        }
    }

    /// A param with a default (the params struct's).
    pub const fn optional(name: &'static str, kind: &'static str, doc: &'static str) -> Self {
        Self {
            name,
            kind,
            example: None,
            doc,
        }
    }
}

/// Everything the runtime and `gasflow check` know of an operator.
pub struct OperatorSpec {
    /// `family/name`, as written in a dataflow's `operator:` field.
    pub name: &'static str,
    pub summary: &'static str,
    pub inputs: Ports,
    pub outputs: &'static [PortSpec],
    /// The params, in the order `gasflow operators` lists them: every field of the params
    /// struct, and nothing else.
    pub params: &'static [ParamDoc],
    /// Reads the defaults of the optional params off the params struct `P`:
    /// [`crate::param_defaults::<P>`](crate::param_defaults). Call it as
    /// [`OperatorSpec::defaults`].
    pub param_defaults: fn(&[ParamDoc]) -> Result<ParamDefaults, DefaultsError>,
    /// A source produces data without inputs; it starts only once the whole dataflow is alive.
    pub source: bool,
    /// Parses the params (a YAML mapping) into a runnable operator. Must not touch files or
    /// the network: `gasflow check` calls it too.
    pub build: fn(&marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError>,
}

impl std::fmt::Debug for OperatorSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name)
    }
}

impl OperatorSpec {
    /// The value of each optional param when a dataflow leaves it out (`null` for one that is
    /// then absent), by name, as the params struct's serde defaults give it. An error says how
    /// `params` and the struct disagree.
    pub fn defaults(&self) -> Result<ParamDefaults, DefaultsError> {
        (self.param_defaults)(self.params)
    }

    pub fn output(&self, name: &str) -> Option<&PortSpec> {
        self.outputs.iter().find(|p| p.name == name)
    }

    /// The kind an input port accepts: `Ok(None)` for any kind, `Err(())` for no such port.
    pub fn input_kind(&self, name: &str) -> Result<Option<MessageKind>, ()> {
        match self.inputs {
            Ports::Any => Ok(None),
            Ports::Fixed { ports, .. } => ports
                .iter()
                .find(|p| p.name == name)
                .map(|p| Some(p.kind))
                .ok_or(()),
        }
    }
}
