//! `gasflow graph`: the dataflow as a Mermaid flowchart or a Graphviz DOT graph, one box per
//! node grouped by machine, one arrow per wired input labelled with its message kind.

use std::collections::BTreeMap;
use std::fmt::Write;

use crate::dataflow::Dataflow;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Mermaid,
    Dot,
}

pub fn render(d: &Dataflow, format: Format) -> String {
    let mut by_machine: BTreeMap<Option<&str>, Vec<&crate::dataflow::NodeDecl>> = BTreeMap::new();
    for n in &d.nodes {
        by_machine.entry(n.machine.as_deref()).or_default().push(n);
    }
    let mut out = String::new();
    match format {
        Format::Mermaid => {
            let _ = writeln!(out, "flowchart LR");
            for (machine, nodes) in &by_machine {
                if let Some(m) = machine {
                    let _ = writeln!(out, "  subgraph {m}[\"machine: {m}\"]");
                }
                for n in nodes {
                    let _ = writeln!(
                        out,
                        "    {}[\"<b>{}</b><br/>{}\"]",
                        n.id, n.id, n.operator.name
                    );
                }
                if machine.is_some() {
                    let _ = writeln!(out, "  end");
                }
            }
            for n in &d.nodes {
                for i in &n.inputs {
                    let _ = writeln!(
                        out,
                        "  {} -- \"{} → {} ({})\" --> {}",
                        i.upstream, i.upstream_output, i.port, i.kind, n.id
                    );
                }
            }
        }
        Format::Dot => {
            let _ = writeln!(
                out,
                "digraph \"{}\" {{\n  rankdir=LR;\n  node [shape=box];",
                d.name
            );
            for (machine, nodes) in &by_machine {
                if let Some(m) = machine {
                    let _ = writeln!(
                        out,
                        "  subgraph \"cluster_{m}\" {{\n    label=\"machine: {m}\";"
                    );
                }
                for n in nodes {
                    let _ = writeln!(
                        out,
                        "    \"{}\" [label=\"{}\\n{}\"];",
                        n.id, n.id, n.operator.name
                    );
                }
                if machine.is_some() {
                    let _ = writeln!(out, "  }}");
                }
            }
            for n in &d.nodes {
                for i in &n.inputs {
                    let _ = writeln!(
                        out,
                        "  \"{}\" -> \"{}\" [label=\"{} → {} ({})\"];",
                        i.upstream, n.id, i.upstream_output, i.port, i.kind
                    );
                }
            }
            let _ = writeln!(out, "}}");
        }
    }
    out
}
