//! How an operator declares itself to the runtime and to `gasflow check`.

use std::future::Future;
use std::pin::Pin;

use gasflow_schemas::MessageKind;

use crate::{Node, ParamsError};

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

/// Everything the runtime and `gasflow check` know of an operator.
pub struct OperatorSpec {
    /// `family/name`, as written in a dataflow's `operator:` field.
    pub name: &'static str,
    pub summary: &'static str,
    pub inputs: Ports,
    pub outputs: &'static [PortSpec],
    /// The params, one line each: `name (type, default): meaning`.
    pub params_doc: &'static [&'static str],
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
