//! From YAML text with positions to a [`Dataflow`]: the file's syntax and shape (known fields,
//! plain values where values are expected, valid names), its header and its machines. The
//! nodes are read and checked against the operators by [`super::checker`].

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use gasflow_node::OperatorSpec;
use gasflow_schemas::keys;
use marked_yaml::types::MarkedMappingNode;
use marked_yaml::{Node, Span};

use super::model::{Dataflow, Diagnostic, Diagnostics, Machine, Pos, ZenohSource};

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
    let mut r = Reader { items: Vec::new() };
    let dataflow = match marked_yaml::parse_yaml(0, source) {
        Ok(root) => r.dataflow(file, &root, registry),
        Err(e) => {
            r.items.push(load_error(&e));
            None
        }
    };

    match dataflow {
        Some(d) if r.items.is_empty() => Ok(d),
        _ => {
            r.items.sort_by_key(|d| (d.pos.line, d.pos.column));
            Err(Diagnostics {
                file: file.to_path_buf(),
                items: r.items,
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

/// Walks the YAML tree and collects every problem, so that all are reported at once.
pub(super) struct Reader {
    pub(super) items: Vec<Diagnostic>,
}

const TOP_KEYS: &[&str] = &[
    "name",
    "description",
    "startup_timeout_s",
    "upstream_grace_s",
    "router",
    "machines",
    "nodes",
];
const MACHINE_KEYS: &[&str] = &["zenoh", "description"];
const INLINE_ZENOH_KEYS: &[&str] = &["mode", "listen", "connect", "multicast"];

impl Reader {
    pub(super) fn error(&mut self, span: &Span, message: impl Into<String>) {
        self.items.push(Diagnostic {
            pos: Pos::of(span),
            message: message.into(),
        });
    }

    pub(super) fn mapping<'a>(
        &mut self,
        node: &'a Node,
        what: &str,
    ) -> Option<&'a MarkedMappingNode> {
        let m = node.as_mapping();
        if m.is_none() {
            self.error(node.span(), format!("{what} must be a mapping"));
        }
        m
    }

    pub(super) fn scalar<'a>(&mut self, node: &'a Node, what: &str) -> Option<&'a str> {
        let s = node.as_scalar().map(|s| s.as_str());
        if s.is_none() {
            self.error(node.span(), format!("{what} must be a plain value"));
        }
        s
    }

    /// A list of plain values; a single plain value is a list of one.
    pub(super) fn strings(&mut self, node: &Node, what: &str) -> Vec<(String, Span)> {
        match node {
            Node::Sequence(seq) => seq
                .iter()
                .filter_map(|n| self.scalar(n, what).map(|s| (s.to_string(), *n.span())))
                .collect(),
            Node::Scalar(s) => vec![(s.as_str().to_string(), *s.span())],
            Node::Mapping(m) => {
                self.error(m.span(), format!("{what} must be a list"));
                Vec::new()
            }
        }
    }

    pub(super) fn known_keys(&mut self, map: &MarkedMappingNode, allowed: &[&str], what: &str) {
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

    /// A name used in Zenoh keys: the dataflow's, a machine's, a node's.
    pub(super) fn name(&mut self, node: &Node, what: &str) -> Option<String> {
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
        let startup_timeout = top
            .get_node("startup_timeout_s")
            .and_then(|n| self.seconds(n, "startup_timeout_s"));
        let upstream_grace = top
            .get_node("upstream_grace_s")
            .and_then(|n| self.seconds(n, "upstream_grace_s"));
        let router = top
            .get_node("router")
            .and_then(|n| self.machine("router", n));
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
            upstream_grace,
            router,
            machines,
            nodes,
        })
    }

    fn seconds(&mut self, node: &Node, key: &str) -> Option<Duration> {
        let s = self.scalar(node, key)?;
        match s
            .parse::<f64>()
            .map_err(|_| format!("`{s}` is not a number"))
            .and_then(|v| gasflow_node::seconds(v, false))
        {
            Ok(d) => Some(d),
            Err(e) => {
                self.error(node.span(), format!("{key}: {e}"));
                None
            }
        }
    }

    fn machines(&mut self, node: &Node) -> BTreeMap<String, Machine> {
        let mut out = BTreeMap::new();
        let Some(map) = self.mapping(node, "machines") else {
            return out;
        };
        for (key, value) in map.iter() {
            let Some(name) = self.name(&Node::Scalar(key.clone()), "a machine name") else {
                continue;
            };
            if let Some(machine) = self.machine(&name, value) {
                out.insert(name, machine);
            }
        }
        out
    }

    /// One machine's declaration (or the router's): where its Zenoh configuration comes from.
    fn machine(&mut self, name: &str, value: &Node) -> Option<Machine> {
        let decl = self.mapping(value, &format!("machine `{name}`"))?;
        self.known_keys(decl, MACHINE_KEYS, &format!("machine `{name}`"));
        let machine = |zenoh, span: &Span| Machine {
            name: name.to_string(),
            zenoh,
            pos: Pos::of(span),
        };
        match decl.get_node("zenoh") {
            None => {
                self.error(value.span(), format!("machine `{name}` needs a `zenoh` configuration (a JSON5 file or inline settings)"));
                None
            }
            Some(Node::Scalar(path)) => Some(machine(
                ZenohSource::File(PathBuf::from(path.as_str())),
                path.span(),
            )),
            Some(inline @ Node::Mapping(z)) => {
                Some(machine(self.inline_zenoh(name, inline, z), z.span()))
            }
            Some(other) => {
                self.error(
                    other.span(),
                    "zenoh must be a file path or a mapping of settings",
                );
                None
            }
        }
    }

    fn inline_zenoh(&mut self, name: &str, inline: &Node, z: &MarkedMappingNode) -> ZenohSource {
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
        let mut endpoints = |key: &str, what: &str| -> Vec<String> {
            z.get_node(key)
                .map(|l| self.strings(l, what))
                .unwrap_or_default()
                .into_iter()
                .map(|e| e.0)
                .collect()
        };
        let listen = endpoints("listen", "listen endpoints");
        let connect = endpoints("connect", "connect endpoints");
        ZenohSource::Inline {
            mode,
            listen,
            connect,
            multicast: self.multicast(z),
        }
    }

    fn multicast(&mut self, z: &MarkedMappingNode) -> bool {
        let Some(s) = z.get_node("multicast").and_then(|m| m.as_scalar()) else {
            return false;
        };
        s.as_bool().unwrap_or_else(|| {
            self.error(s.span(), "multicast must be true or false");
            false
        })
    }
}
