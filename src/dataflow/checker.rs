//! The checks on a dataflow's nodes, against the operators they name: ids (valid, unique),
//! operators (known), outputs (the operator's), placement (a declared machine), params (the
//! operator's own parser), inputs (wired to an existing node's output of the kind the port
//! takes, never the node's own) and required inputs (wired).

use std::collections::{BTreeMap, HashMap, HashSet};

use gasflow_node::{OperatorSpec, PortSpec, Ports};
use gasflow_schemas::{Compression, MessageKind, keys};
use marked_yaml::Node;
use marked_yaml::types::{MarkedMappingNode, MarkedScalarNode};

use super::model::{Diagnostic, InputDecl, Machine, NodeDecl, Pos};
use super::parser::Reader;

const NODE_KEYS: &[&str] = &[
    "id",
    "operator",
    "machine",
    "inputs",
    "outputs",
    "compression",
    "params",
    "description",
];

type Outputs = Vec<(String, MessageKind)>;

/// A node whose id, operator and outputs are known: the first pass, since an input may refer
/// to any node, before or after its own.
struct Declared<'a> {
    id: String,
    spec: &'static OperatorSpec,
    map: &'a MarkedMappingNode,
    outputs: Outputs,
}

/// The first pass's findings over all nodes.
#[derive(Default)]
struct Declarations<'a> {
    nodes: Vec<Declared<'a>>,
    /// Where each node id was first defined.
    seen: HashMap<String, Pos>,
    /// Nodes whose outputs are unknown (their operator is): inputs wired to them are not
    /// checked further, to report each mistake once.
    unresolved: HashSet<String>,
}

/// A node named twice: the second is not checked further.
struct Duplicate;

/// What inputs are checked against: the outputs of every declared node.
struct Wiring<'a> {
    outputs_of: HashMap<&'a str, &'a Outputs>,
    unresolved: &'a HashSet<String>,
}

impl Reader {
    pub(super) fn nodes(
        &mut self,
        node: &Node,
        machines: &BTreeMap<String, Machine>,
        registry: &[&'static OperatorSpec],
    ) -> Vec<NodeDecl> {
        let Some(seq) = node.as_sequence() else {
            self.error(node.span(), "nodes must be a list of nodes");
            return Vec::new();
        };
        let mut decls = Declarations::default();
        for n in seq.iter() {
            if let Some(d) = self.declare(n, registry, &mut decls) {
                decls.nodes.push(d);
            }
        }
        let wiring = Wiring {
            outputs_of: decls
                .nodes
                .iter()
                .map(|d| (d.id.as_str(), &d.outputs))
                .collect(),
            unresolved: &decls.unresolved,
        };
        decls
            .nodes
            .iter()
            .map(|d| self.node(d, machines, &wiring))
            .collect()
    }

    fn declare<'a>(
        &mut self,
        n: &'a Node,
        registry: &[&'static OperatorSpec],
        decls: &mut Declarations<'_>,
    ) -> Option<Declared<'a>> {
        let map = self.mapping(n, "a node")?;
        self.known_keys(map, NODE_KEYS, "a node");
        let Ok(id) = self.node_id(n, map, &mut decls.seen) else {
            return None;
        };
        let Some(spec) = self.operator(n, map, registry) else {
            decls.unresolved.extend(id);
            return None;
        };
        let id = id?;
        let outputs = self.outputs(map, spec);
        Some(Declared {
            id,
            spec,
            map,
            outputs,
        })
    }

    /// The node's id; `Ok(None)` when it is missing or invalid (reported).
    fn node_id(
        &mut self,
        n: &Node,
        map: &MarkedMappingNode,
        seen: &mut HashMap<String, Pos>,
    ) -> Result<Option<String>, Duplicate> {
        let Some(idn) = map.get_node("id") else {
            self.error(n.span(), "a node needs an `id`");
            return Ok(None);
        };
        let Some(id) = self.name(idn, "a node id") else {
            return Ok(None);
        };
        if let Some(first) = seen.get(&id) {
            self.error(
                idn.span(),
                format!(
                    "duplicate node id `{id}` (first defined at line {})",
                    first.line
                ),
            );
            return Err(Duplicate);
        }
        seen.insert(id.clone(), Pos::of(idn.span()));
        Ok(Some(id))
    }

    fn operator(
        &mut self,
        n: &Node,
        map: &MarkedMappingNode,
        registry: &[&'static OperatorSpec],
    ) -> Option<&'static OperatorSpec> {
        let Some(opn) = map.get_node("operator") else {
            self.error(n.span(), "a node needs an `operator`");
            return None;
        };
        let op = self.scalar(opn, "operator")?;
        let spec = registry.iter().copied().find(|s| s.name == op);
        if spec.is_none() {
            let known = registry
                .iter()
                .map(|s| s.name)
                .collect::<Vec<_>>()
                .join(", ");
            self.error(
                opn.span(),
                format!(
                    "unknown operator `{op}` (known operators: {known}; see `gasflow operators`)"
                ),
            );
        }
        spec
    }

    /// The outputs the node publishes: those it lists, or all of its operator's.
    fn outputs(&mut self, map: &MarkedMappingNode, spec: &OperatorSpec) -> Outputs {
        let Some(o) = map.get_node("outputs") else {
            return spec
                .outputs
                .iter()
                .map(|p| (p.name.to_string(), p.kind))
                .collect();
        };
        self.strings(o, "outputs")
            .into_iter()
            .filter_map(|(name, span)| match spec.output(&name) {
                Some(p) => Some((name, p.kind)),
                None => {
                    let have = list_or_none(spec.outputs.iter().map(|p| p.name));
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
            .collect()
    }

    /// The second pass: placement, params and inputs of a declared node.
    fn node(
        &mut self,
        d: &Declared<'_>,
        machines: &BTreeMap<String, Machine>,
        wiring: &Wiring<'_>,
    ) -> NodeDecl {
        let machine = self.placement(d, machines);
        let params = self.params(d);
        let inputs = self.inputs(d, wiring);
        let compression = self.compression(d);
        NodeDecl {
            id: d.id.clone(),
            pos: Pos::of(d.map.get_node("machine").map_or(d.map.span(), |m| m.span())),
            operator: d.spec,
            machine,
            inputs,
            outputs: d.outputs.clone(),
            compression,
            params,
        }
    }

    /// `compression: { OUTPUT: CODEC }`: how the node's outputs are compressed on the wire.
    fn compression(&mut self, d: &Declared<'_>) -> BTreeMap<String, Compression> {
        let mut out = BTreeMap::new();
        let Some(node) = d.map.get_node("compression") else {
            return out;
        };
        let Some(map) = self.mapping(node, "compression") else {
            return out;
        };
        for (output, codec) in map.iter() {
            if !d.outputs.iter().any(|(name, _)| name == output.as_str()) {
                let outputs = list_or_none(d.outputs.iter().map(|(n, _)| n.as_str()));
                self.error(
                    output.span(),
                    format!(
                        "compression: node `{}` has no output `{}` (outputs: {outputs})",
                        d.id,
                        output.as_str()
                    ),
                );
                continue;
            }
            let Some(name) = self.scalar(codec, "a compression") else {
                continue;
            };
            match Compression::from_name(name) {
                Some(c) => {
                    out.insert(output.as_str().to_string(), c);
                }
                None => self.error(
                    codec.span(),
                    format!(
                        "compression `{name}` of output `{}`: expected one of {}",
                        output.as_str(),
                        Compression::names()
                    ),
                ),
            }
        }
        out
    }

    /// The machine a node runs on: one the dataflow declares, named when any is.
    fn placement(
        &mut self,
        d: &Declared<'_>,
        machines: &BTreeMap<String, Machine>,
    ) -> Option<String> {
        let declared = list_or_none(machines.keys().map(String::as_str));
        let Some(m) = d.map.get_node("machine") else {
            if !machines.is_empty() {
                self.error(
                    d.map.span(),
                    format!(
                        "node `{}` names no `machine` (this dataflow declares: {declared})",
                        d.id
                    ),
                );
            }
            return None;
        };
        let name = self.scalar(m, "machine")?;
        if machines.contains_key(name) {
            return Some(name.to_string());
        }
        self.error(m.span(), format!("node `{}` is placed on undeclared machine `{name}` (declared machines: {declared})", d.id));
        None
    }

    /// The node's params, checked by its operator's own parser (an empty mapping when absent).
    fn params(&mut self, d: &Declared<'_>) -> Node {
        let params = match d.map.get_node("params") {
            Some(params) => params.clone(),
            None => Node::Mapping(MarkedMappingNode::new_empty(*d.map.span())),
        };
        if let Err(e) = (d.spec.build)(&params) {
            let pos = match (e.line, e.column) {
                (Some(line), Some(column)) => Pos { line, column },
                _ => Pos::of(params.span()),
            };
            self.items.push(Diagnostic {
                pos,
                message: format!("node `{}` ({}): {}", d.id, d.spec.name, e.message),
            });
        }
        params
    }

    fn inputs(&mut self, d: &Declared<'_>, wiring: &Wiring<'_>) -> Vec<InputDecl> {
        let mut out = Vec::new();
        if let Some(inputs) = d.map.get_node("inputs") {
            let Some(inputs) = self.mapping(inputs, "inputs") else {
                return out;
            };
            for (port_key, source) in inputs.iter() {
                out.extend(self.input(d, port_key, source, wiring));
            }
        }
        self.required_inputs(d, &out);
        out
    }

    /// One wire `port: node/output`.
    fn input(
        &mut self,
        d: &Declared<'_>,
        port_key: &MarkedScalarNode,
        source: &Node,
        wiring: &Wiring<'_>,
    ) -> Option<InputDecl> {
        let (id, port) = (d.id.as_str(), port_key.as_str());
        let accepts = self.input_port(d.spec, port_key)?;
        let wire = self.scalar(source, &format!("input `{port}`"))?;
        let Some((up, up_out)) = wire.split_once('/') else {
            self.error(
                source.span(),
                format!("input `{port}` must name `node/output`, got `{wire}`"),
            );
            return None;
        };
        if wiring.unresolved.contains(up) {
            return None;
        }
        let Some(up_outputs) = wiring.outputs_of.get(up) else {
            let nodes = wiring.outputs_of.keys().copied().collect::<Vec<_>>();
            self.error(
                source.span(),
                format!(
                    "input `{port}` is wired to `{wire}`, but there is no node `{up}` (nodes: {})",
                    sorted(nodes)
                ),
            );
            return None;
        };
        let Some((_, produced)) = up_outputs.iter().find(|(o, _)| o == up_out) else {
            let have = list_or_none(up_outputs.iter().map(|(o, _)| o.as_str()));
            self.error(source.span(), format!("input `{port}` is wired to `{wire}`, but node `{up}` has no output `{up_out}` (outputs: {have})"));
            return None;
        };
        if let Some(accepted) = accepts
            && accepted != *produced
        {
            self.error(
                source.span(),
                format!("input `{port}` of node `{id}` takes {accepted} messages, but `{wire}` carries {produced} messages"),
            );
            return None;
        }
        if up == id {
            self.error(
                source.span(),
                format!("node `{id}` cannot consume its own output `{wire}`"),
            );
            return None;
        }
        Some(InputDecl {
            port: port.to_string(),
            upstream: up.to_string(),
            upstream_output: up_out.to_string(),
            kind: *produced,
        })
    }

    /// The kind of message an input port takes (`Some(None)`: any), or `None` when the
    /// operator has no such port (reported).
    fn input_port(
        &mut self,
        spec: &OperatorSpec,
        port_key: &MarkedScalarNode,
    ) -> Option<Option<MessageKind>> {
        let port = port_key.as_str();
        if !keys::is_valid_name(port) {
            self.error(
                port_key.span(),
                format!("input port `{port}` may only use letters, digits, `_` and `-`"),
            );
            return None;
        }
        match spec.input_kind(port) {
            Ok(kind) => Some(kind),
            Err(()) => {
                let ports: &[PortSpec] = match spec.inputs {
                    Ports::Fixed { ports, .. } => ports,
                    Ports::Any => &[],
                };
                let names = list_or_none(ports.iter().map(|p| p.name));
                self.error(
                    port_key.span(),
                    format!(
                        "operator {} has no input `{port}` (inputs: {names})",
                        spec.name
                    ),
                );
                None
            }
        }
    }

    fn required_inputs(&mut self, d: &Declared<'_>, wired: &[InputDecl]) {
        let Ports::Fixed { required, .. } = d.spec.inputs else {
            return;
        };
        let written = d.map.get_node("inputs").and_then(|n| n.as_mapping());
        for r in required {
            // A port written but wired wrongly was reported already.
            let is_written = written.is_some_and(|m| m.get_node(r).is_some());
            if !wired.iter().any(|i| i.port == *r) && !is_written {
                self.error(
                    d.map.span(),
                    format!(
                        "node `{}` ({}) needs its input `{r}` wired",
                        d.id, d.spec.name
                    ),
                );
            }
        }
    }
}

/// Names joined by `, `, or `none`.
fn list_or_none<'a>(names: impl IntoIterator<Item = &'a str>) -> String {
    let names = names.into_iter().collect::<Vec<_>>();
    if names.is_empty() {
        "none".to_string()
    } else {
        names.join(", ")
    }
}

fn sorted(mut names: Vec<&str>) -> String {
    names.sort_unstable();
    names.join(", ")
}
