//! What a checked dataflow is: its machines and nodes, and the problems found in a file.

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use gasflow_node::OperatorSpec;
use gasflow_schemas::MessageKind;
use marked_yaml::{Node, Span};

/// A position in the dataflow file, 1-based.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Pos {
    pub line: usize,
    pub column: usize,
}

impl Pos {
    /// Where `span` starts; the file's start when the YAML reader gave no position.
    pub(super) fn of(span: &Span) -> Self {
        span.start()
            .map(|m| Pos {
                line: m.line(),
                column: m.column(),
            })
            .unwrap_or(Pos { line: 1, column: 1 })
    }
}

/// One problem found in a dataflow file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Diagnostic {
    pub pos: Pos,
    pub message: String,
}

/// All the problems of a file, printed one per line as `FILE:LINE:COL: message`.
#[derive(Debug)]
pub struct Diagnostics {
    pub file: PathBuf,
    pub items: Vec<Diagnostic>,
}

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, d) in self.items.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(
                f,
                "{}:{}:{}: {}",
                self.file.display(),
                d.pos.line,
                d.pos.column,
                d.message
            )?;
        }
        Ok(())
    }
}

impl std::error::Error for Diagnostics {}

/// Where a machine's Zenoh configuration comes from.
#[derive(Clone, Debug)]
pub enum ZenohSource {
    /// A Zenoh JSON5 configuration file.
    File(PathBuf),
    /// The common settings, written in the dataflow.
    Inline {
        mode: String,
        listen: Vec<String>,
        connect: Vec<String>,
        multicast: bool,
    },
}

impl ZenohSource {
    /// Where the configuration is, for messages: the file, or "its inline settings".
    pub fn describe(&self) -> String {
        match self {
            ZenohSource::File(p) => p.display().to_string(),
            ZenohSource::Inline { .. } => "its inline settings".into(),
        }
    }
}

#[derive(Clone, Debug)]
pub struct Machine {
    pub name: String,
    pub zenoh: ZenohSource,
    /// Where its `zenoh` setting is in the dataflow file.
    pub pos: Pos,
}

#[derive(Clone, Debug)]
pub struct InputDecl {
    pub port: String,
    pub upstream: String,
    pub upstream_output: String,
    pub kind: MessageKind,
}

#[derive(Clone, Debug)]
pub struct NodeDecl {
    pub id: String,
    /// Where the node is placed in the dataflow file (its `machine`, else the node).
    pub pos: Pos,
    pub operator: &'static OperatorSpec,
    pub machine: Option<String>,
    pub inputs: Vec<InputDecl>,
    pub outputs: Vec<(String, MessageKind)>,
    /// How outputs are compressed on the wire (absent: not compressed).
    pub compression: BTreeMap<String, gasflow_schemas::Compression>,
    pub params: Node,
}

/// A dataflow that passed every check.
#[derive(Clone, Debug)]
pub struct Dataflow {
    pub file: PathBuf,
    pub name: String,
    pub startup_timeout: Option<Duration>,
    /// How long a node waits for a vanished upstream to come back before it fails.
    pub upstream_grace: Option<Duration>,
    /// The router the machines connect through, when the dataflow names it: `gasflow check`
    /// checks its access control against the nodes' placement.
    pub router: Option<Machine>,
    pub machines: BTreeMap<String, Machine>,
    pub nodes: Vec<NodeDecl>,
}

impl Dataflow {
    pub fn node(&self, id: &str) -> Option<&NodeDecl> {
        self.nodes.iter().find(|n| n.id == id)
    }

    /// Whether `input` of node `id` closes a cycle: its upstream is fed, through some path,
    /// by `id` itself. Such an input does not keep its node running once its others ended.
    pub fn feeds_back(&self, id: &str, input: &InputDecl) -> bool {
        reaches(&self.nodes, id, &input.upstream)
    }
}

/// Whether messages from node `from` reach node `to` through some path of inputs (`to` ==
/// `from` only through a cycle).
fn reaches(nodes: &[NodeDecl], from: &str, to: &str) -> bool {
    let mut seen = std::collections::HashSet::new();
    let mut todo = vec![from];
    while let Some(n) = todo.pop() {
        for consumer in nodes
            .iter()
            .filter(|c| c.inputs.iter().any(|i| i.upstream == n))
        {
            if consumer.id == to {
                return true;
            }
            if seen.insert(consumer.id.as_str()) {
                todo.push(&consumer.id);
            }
        }
    }
    false
}
