//! The dataflow file: parsing with positions, and every check `gasflow check` makes.
//!
//! ```yaml
//! name: teach                                   # [A-Za-z0-9_-]
//! startup_timeout_s: 30                         # optional: how long `run` waits for all nodes
//! machines:                                     # optional; when present every node names one
//!   edge:    { zenoh: deploy/zenoh/edge.json5 } # a Zenoh JSON5 file ...
//!   compute: { zenoh: { mode: peer, listen: [tcp/127.0.0.1:7447] } }   # ... or inline
//! nodes:
//!   - id: camera
//!     operator: camera/graspnet
//!     machine: edge
//!     params: { scene: data/scenes/scene_0000 }
//!     outputs: [frame]                          # optional: defaults to all the operator's
//!   - id: record
//!     operator: record/files
//!     machine: compute
//!     inputs: { frames: camera/frame }          # port: node/output
//!     params: { dir: out/frames }
//! ```

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use gasflow_node::{OperatorSpec, Ports};
use gasflow_schemas::{MessageKind, keys};
use marked_yaml::{Node, Span};

/// A position in the dataflow file, 1-based.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Pos {
    pub line: usize,
    pub column: usize,
}

impl Pos {
    fn of(span: &Span) -> Self {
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

#[derive(Clone, Debug)]
pub struct Machine {
    pub name: String,
    pub zenoh: ZenohSource,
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
    pub operator: &'static OperatorSpec,
    pub machine: Option<String>,
    pub inputs: Vec<InputDecl>,
    pub outputs: Vec<(String, MessageKind)>,
    pub params: Node,
}

/// A dataflow that passed every check.
#[derive(Clone, Debug)]
pub struct Dataflow {
    pub file: PathBuf,
    pub name: String,
    pub startup_timeout: Option<Duration>,
    pub machines: BTreeMap<String, Machine>,
    pub nodes: Vec<NodeDecl>,
}

impl Dataflow {
    pub fn node(&self, id: &str) -> Option<&NodeDecl> {
        self.nodes.iter().find(|n| n.id == id)
    }
}

/// Reads and checks a dataflow file against the given operators.
pub fn load(file: &Path, registry: &[&'static OperatorSpec]) -> Result<Dataflow, Diagnostics> {
    let source = std::fs::read_to_string(file).map_err(|e| Diagnostics {
        file: file.to_path_buf(),
        items: vec![Diagnostic {
            pos: Pos { line: 1, column: 1 },
            message: format!("cannot read the file: {e}"),
        }],
    })?;
    parse(file, &source, registry)
}

/// Checks a dataflow given as text (`file` is only used in messages).
pub fn parse(
    file: &Path,
    source: &str,
    registry: &[&'static OperatorSpec],
) -> Result<Dataflow, Diagnostics> {
    let mut c = Checker { items: Vec::new() };
    let dataflow = match marked_yaml::parse_yaml(0, source) {
        Ok(root) => c.dataflow(file, &root, registry),
        Err(e) => {
            c.items.push(load_error(&e));
            None
        }
    };
    match dataflow {
        Some(d) if c.items.is_empty() => Ok(d),
        _ => {
            c.items.sort_by_key(|d| (d.pos.line, d.pos.column));
            Err(Diagnostics {
                file: file.to_path_buf(),
                items: c.items,
            })
        }
    }
}

fn load_error(e: &marked_yaml::LoadError) -> Diagnostic {
    use marked_yaml::LoadError as E;
    let (marker, message) = match e {
        E::TopLevelMustBeMapping(m) => (
            *m,
            "a dataflow is a YAML mapping (name, machines, nodes)".to_string(),
        ),
        E::TopLevelMustBeSequence(m) => (*m, "unexpected top-level sequence".to_string()),
        E::UnexpectedAnchor(m) => (
            *m,
            "YAML anchors and aliases are not supported in dataflows".to_string(),
        ),
        E::MappingKeyMustBeScalar(m) => (*m, "mapping keys must be plain strings".to_string()),
        E::UnexpectedTag(m) => (*m, "YAML tags are not supported in dataflows".to_string()),
        E::ScanError(m, err) => (*m, format!("YAML syntax error: {}", scan_message(err))),
        E::DuplicateKey(inner) => {
            let m = inner
                .key
                .span()
                .start()
                .copied()
                .unwrap_or_else(|| marked_yaml::Marker::new(0, 0, 1, 1));
            (m, format!("duplicate key `{}`", inner.key.as_str()))
        }
    };
    Diagnostic {
        pos: Pos {
            line: marker.line().max(1),
            column: marker.column().max(1),
        },
        message,
    }
}

/// The scanner's own message without its position (we print ours in front).
fn scan_message(err: &impl fmt::Display) -> String {
    let s = err.to_string();
    match s.rfind(" at ") {
        Some(i) if s[i..].contains("line") => s[..i].to_string(),
        _ => s,
    }
}

struct Checker {
    items: Vec<Diagnostic>,
}

const TOP_KEYS: &[&str] = &[
    "name",
    "description",
    "startup_timeout_s",
    "machines",
    "nodes",
];
const MACHINE_KEYS: &[&str] = &["zenoh", "description"];
const INLINE_ZENOH_KEYS: &[&str] = &["mode", "listen", "connect", "multicast"];
const NODE_KEYS: &[&str] = &[
    "id",
    "operator",
    "machine",
    "inputs",
    "outputs",
    "params",
    "description",
];

impl Checker {
    fn error(&mut self, span: &Span, message: impl Into<String>) {
        self.items.push(Diagnostic {
            pos: Pos::of(span),
            message: message.into(),
        });
    }

    fn mapping<'a>(
        &mut self,
        node: &'a Node,
        what: &str,
    ) -> Option<&'a marked_yaml::types::MarkedMappingNode> {
        let m = node.as_mapping();
        if m.is_none() {
            self.error(node.span(), format!("{what} must be a mapping"));
        }
        m
    }

    fn scalar<'a>(&mut self, node: &'a Node, what: &str) -> Option<&'a str> {
        let s = node.as_scalar().map(|s| s.as_str());
        if s.is_none() {
            self.error(node.span(), format!("{what} must be a plain value"));
        }
        s
    }

    fn strings(&mut self, node: &Node, what: &str) -> Vec<(String, Span)> {
        match node {
            Node::Sequence(seq) => seq
                .iter()
                .filter_map(|n| {
                    self.scalar(n, what)
                        .map(|s| (s.to_string(), n.span().clone()))
                })
                .collect(),
            Node::Scalar(s) => vec![(s.as_str().to_string(), s.span().clone())],
            Node::Mapping(m) => {
                self.error(m.span(), format!("{what} must be a list"));
                Vec::new()
            }
        }
    }

    fn known_keys(
        &mut self,
        map: &marked_yaml::types::MarkedMappingNode,
        allowed: &[&str],
        what: &str,
    ) {
        for key in map.keys() {
            if !allowed.contains(&key.as_str()) {
                self.error(
                    key.span(),
                    format!(
                        "unknown field `{}` in {what} (expected one of: {})",
                        key.as_str(),
                        allowed.join(", ")
                    ),
                );
            }
        }
    }

    fn name(&mut self, node: &Node, what: &str) -> Option<String> {
        let s = self.scalar(node, what)?;
        if !keys::is_valid_name(s) {
            self.error(
                node.span(),
                format!("{what} `{s}` may only use letters, digits, `_` and `-` (at most 64)"),
            );
            return None;
        }
        Some(s.to_string())
    }

    fn dataflow(
        &mut self,
        file: &Path,
        root: &Node,
        registry: &[&'static OperatorSpec],
    ) -> Option<Dataflow> {
        let top = self.mapping(root, "a dataflow")?;
        self.known_keys(top, TOP_KEYS, "the dataflow");
        let name = match top.get_node("name") {
            Some(n) => self.name(n, "the dataflow name"),
            None => {
                self.error(
                    root.span(),
                    "missing field `name` (the dataflow's name, used in its Zenoh keys)",
                );
                None
            }
        };
        let startup_timeout = top.get_node("startup_timeout_s").and_then(|n| {
            let s = self.scalar(n, "startup_timeout_s")?;
            match s.parse::<f64>() {
                Ok(v) if v > 0.0 && v.is_finite() => Some(Duration::from_secs_f64(v)),
                _ => {
                    self.error(
                        n.span(),
                        format!(
                            "startup_timeout_s must be a positive number of seconds, got `{s}`"
                        ),
                    );
                    None
                }
            }
        });
        let machines = match top.get_node("machines") {
            Some(n) => self.machines(n),
            None => BTreeMap::new(),
        };
        let nodes = match top.get_node("nodes") {
            Some(n) => self.nodes(n, &machines, registry),
            None => {
                self.error(root.span(), "missing field `nodes` (the list of nodes)");
                Vec::new()
            }
        };
        Some(Dataflow {
            file: file.to_path_buf(),
            name: name?,
            startup_timeout,
            machines,
            nodes,
        })
    }

    fn machines(&mut self, node: &Node) -> BTreeMap<String, Machine> {
        let mut out = BTreeMap::new();
        let Some(map) = self.mapping(node, "machines") else {
            return out;
        };
        for (key, value) in map.iter() {
            let key_node = Node::Scalar(key.clone());
            let Some(name) = self.name(&key_node, "a machine name") else {
                continue;
            };
            let Some(decl) = self.mapping(value, &format!("machine `{name}`")) else {
                continue;
            };
            self.known_keys(decl, MACHINE_KEYS, &format!("machine `{name}`"));
            let zenoh = match decl.get_node("zenoh") {
                None => {
                    self.error(value.span(), format!("machine `{name}` needs a `zenoh` configuration (a JSON5 file or inline settings)"));
                    continue;
                }
                Some(Node::Scalar(path)) => ZenohSource::File(PathBuf::from(path.as_str())),
                Some(inline @ Node::Mapping(z)) => {
                    self.known_keys(
                        z,
                        INLINE_ZENOH_KEYS,
                        &format!("machine `{name}`'s zenoh settings"),
                    );
                    let mode = z
                        .get_node("mode")
                        .and_then(|m| self.scalar(m, "mode"))
                        .unwrap_or("peer")
                        .to_string();
                    if !["peer", "client", "router"].contains(&mode.as_str()) {
                        self.error(
                            z.get_node("mode").unwrap_or(inline).span(),
                            format!("zenoh mode must be peer, client or router, got `{mode}`"),
                        );
                    }
                    let listen = z
                        .get_node("listen")
                        .map(|l| self.strings(l, "listen endpoints"))
                        .unwrap_or_default();
                    let connect = z
                        .get_node("connect")
                        .map(|l| self.strings(l, "connect endpoints"))
                        .unwrap_or_default();
                    let multicast = match z.get_node("multicast").and_then(|m| m.as_scalar()) {
                        Some(s) => match s.as_bool() {
                            Some(b) => b,
                            None => {
                                self.error(s.span(), "multicast must be true or false");
                                false
                            }
                        },
                        None => false,
                    };
                    ZenohSource::Inline {
                        mode,
                        listen: listen.into_iter().map(|e| e.0).collect(),
                        connect: connect.into_iter().map(|e| e.0).collect(),
                        multicast,
                    }
                }
                Some(other) => {
                    self.error(
                        other.span(),
                        "zenoh must be a file path or a mapping of settings",
                    );
                    continue;
                }
            };
            out.insert(name.clone(), Machine { name, zenoh });
        }
        out
    }

    fn nodes(
        &mut self,
        node: &Node,
        machines: &BTreeMap<String, Machine>,
        registry: &[&'static OperatorSpec],
    ) -> Vec<NodeDecl> {
        let Some(seq) = node.as_sequence() else {
            self.error(node.span(), "nodes must be a list of nodes");
            return Vec::new();
        };
        // First pass: ids, operators, outputs (inputs refer to any node, before or after).
        struct Partial<'a> {
            id: String,
            spec: &'static OperatorSpec,
            map: &'a marked_yaml::types::MarkedMappingNode,
            outputs: Vec<(String, MessageKind)>,
        }
        let mut seen: HashMap<String, Pos> = HashMap::new();
        // Nodes whose outputs are unknown (their operator is): inputs wired to them are not
        // checked further, to report each mistake once.
        let mut unresolved: HashSet<String> = HashSet::new();
        let mut partial = Vec::new();
        for n in seq.iter() {
            let Some(map) = self.mapping(n, "a node") else {
                continue;
            };
            self.known_keys(map, NODE_KEYS, "a node");
            let id = match map.get_node("id") {
                Some(idn) => {
                    let id = self.name(idn, "a node id");
                    if let Some(id) = &id {
                        if let Some(first) = seen.get(id) {
                            self.error(
                                idn.span(),
                                format!(
                                    "duplicate node id `{id}` (first defined at line {})",
                                    first.line
                                ),
                            );
                            continue;
                        } else {
                            seen.insert(id.clone(), Pos::of(idn.span()));
                        }
                    }
                    id
                }
                None => {
                    self.error(n.span(), "a node needs an `id`");
                    None
                }
            };
            let spec = match map.get_node("operator") {
                Some(opn) => self.scalar(opn, "operator").and_then(|op| {
                    let spec = registry.iter().copied().find(|s| s.name == op);
                    if spec.is_none() {
                        let known = registry.iter().map(|s| s.name).collect::<Vec<_>>().join(", ");
                        self.error(opn.span(), format!("unknown operator `{op}` (known operators: {known}; see `gasflow operators`)"));
                    }
                    spec
                }),
                None => {
                    self.error(n.span(), "a node needs an `operator`");
                    None
                }
            };
            let Some(spec) = spec else {
                unresolved.extend(id);
                continue;
            };
            let Some(id) = id else { continue };
            let outputs = match map.get_node("outputs") {
                None => spec
                    .outputs
                    .iter()
                    .map(|p| (p.name.to_string(), p.kind))
                    .collect(),
                Some(o) => self
                    .strings(o, "outputs")
                    .into_iter()
                    .filter_map(|(name, span)| match spec.output(&name) {
                        Some(p) => Some((name, p.kind)),
                        None => {
                            let have = spec.outputs.iter().map(|p| p.name).collect::<Vec<_>>();
                            let have = if have.is_empty() {
                                "none".to_string()
                            } else {
                                have.join(", ")
                            };
                            self.error(
                                &span,
                                format!(
                                    "operator {} has no output `{name}` (outputs: {have})",
                                    spec.name
                                ),
                            );
                            None
                        }
                    })
                    .collect(),
            };
            partial.push(Partial {
                id,
                spec,
                map,
                outputs,
            });
        }
        let outputs_of: HashMap<&str, &Vec<(String, MessageKind)>> = partial
            .iter()
            .map(|p| (p.id.as_str(), &p.outputs))
            .collect();

        let mut out = Vec::new();
        for p in &partial {
            let machine = match (p.map.get_node("machine"), machines.is_empty()) {
                (Some(m), _) => self.scalar(m, "machine").and_then(|name| {
                    if machines.contains_key(name) {
                        Some(name.to_string())
                    } else {
                        let declared = if machines.is_empty() { "none".to_string() } else { machines.keys().cloned().collect::<Vec<_>>().join(", ") };
                        self.error(m.span(), format!("node `{}` is placed on undeclared machine `{name}` (declared machines: {declared})", p.id));
                        None
                    }
                }),
                (None, false) => {
                    let declared = machines.keys().cloned().collect::<Vec<_>>().join(", ");
                    self.error(p.map.span(), format!("node `{}` names no `machine` (this dataflow declares: {declared})", p.id));
                    None
                }
                (None, true) => None,
            };
            let params = match p.map.get_node("params") {
                Some(params) => params.clone(),
                None => Node::Mapping(marked_yaml::types::MarkedMappingNode::new_empty(
                    p.map.span().clone(),
                )),
            };
            if let Err(e) = (p.spec.build)(&params) {
                let pos = match (e.line, e.column) {
                    (Some(line), Some(column)) => Pos { line, column },
                    _ => Pos::of(params.span()),
                };
                self.items.push(Diagnostic {
                    pos,
                    message: format!("node `{}` ({}): {}", p.id, p.spec.name, e.message),
                });
            }
            let inputs = self.inputs(p.id.as_str(), p.spec, p.map, &outputs_of, &unresolved);
            out.push(NodeDecl {
                id: p.id.clone(),
                operator: p.spec,
                machine,
                inputs,
                outputs: p.outputs.clone(),
                params,
            });
        }
        out
    }

    fn inputs(
        &mut self,
        id: &str,
        spec: &OperatorSpec,
        map: &marked_yaml::types::MarkedMappingNode,
        outputs_of: &HashMap<&str, &Vec<(String, MessageKind)>>,
        unresolved: &HashSet<String>,
    ) -> Vec<InputDecl> {
        let mut out = Vec::new();
        if let Some(inputs) = map.get_node("inputs") {
            let Some(inputs) = self.mapping(inputs, "inputs") else {
                return out;
            };
            for (port_key, source) in inputs.iter() {
                let port = port_key.as_str();
                if !keys::is_valid_name(port) {
                    self.error(
                        port_key.span(),
                        format!("input port `{port}` may only use letters, digits, `_` and `-`"),
                    );
                    continue;
                }
                let accepts = match spec.input_kind(port) {
                    Ok(kind) => kind,
                    Err(()) => {
                        let names = match spec.inputs {
                            Ports::Fixed { ports, .. } if !ports.is_empty() => {
                                ports.iter().map(|p| p.name).collect::<Vec<_>>().join(", ")
                            }
                            _ => "none".to_string(),
                        };
                        self.error(
                            port_key.span(),
                            format!(
                                "operator {} has no input `{port}` (inputs: {names})",
                                spec.name
                            ),
                        );
                        continue;
                    }
                };
                let Some(wire) = self.scalar(source, &format!("input `{port}`")) else {
                    continue;
                };
                let Some((up, up_out)) = wire.split_once('/') else {
                    self.error(
                        source.span(),
                        format!("input `{port}` must name `node/output`, got `{wire}`"),
                    );
                    continue;
                };
                if unresolved.contains(up) {
                    continue;
                }
                let Some(up_outputs) = outputs_of.get(up) else {
                    let nodes = outputs_of.keys().copied().collect::<Vec<_>>();
                    self.error(source.span(), format!("input `{port}` is wired to `{wire}`, but there is no node `{up}` (nodes: {})", sorted(nodes)));
                    continue;
                };
                let Some((_, produced)) = up_outputs.iter().find(|(o, _)| o == up_out) else {
                    let have = up_outputs
                        .iter()
                        .map(|(o, _)| o.as_str())
                        .collect::<Vec<_>>();
                    let have = if have.is_empty() {
                        "none".to_string()
                    } else {
                        have.join(", ")
                    };
                    self.error(source.span(), format!("input `{port}` is wired to `{wire}`, but node `{up}` has no output `{up_out}` (outputs: {have})"));
                    continue;
                };
                if let Some(accepted) = accepts {
                    if accepted != *produced {
                        self.error(
                            source.span(),
                            format!("input `{port}` of node `{id}` takes {accepted} messages, but `{wire}` carries {produced} messages"),
                        );
                        continue;
                    }
                }
                if up == id {
                    self.error(
                        source.span(),
                        format!("node `{id}` cannot consume its own output `{wire}`"),
                    );
                    continue;
                }
                out.push(InputDecl {
                    port: port.to_string(),
                    upstream: up.to_string(),
                    upstream_output: up_out.to_string(),
                    kind: *produced,
                });
            }
        }
        if let Ports::Fixed { required, .. } = spec.inputs {
            for r in required {
                if !out.iter().any(|i| i.port == *r)
                    && !map
                        .get_node("inputs")
                        .and_then(|n| n.as_mapping())
                        .is_some_and(|m| m.get_node(r).is_some())
                {
                    self.error(
                        map.span(),
                        format!("node `{id}` ({}) needs its input `{r}` wired", spec.name),
                    );
                }
            }
        }
        out
    }
}

fn sorted(mut names: Vec<&str>) -> String {
    names.sort_unstable();
    names.join(", ")
}
