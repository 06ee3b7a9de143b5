//! The dataflow file: its model (`model`), read from YAML with positions (`parser`), and the
//! checks on its nodes against the operators (`checker`). Together they make every check
//! `gasflow check` makes; `load` and `parse` are the way in.
//!
//! ```yaml
//! name: teach                                   # [A-Za-z0-9_-]
//! startup_timeout_s: 30                         # optional: how long `run` waits for all nodes
//! upstream_grace_s: 30                          # optional (2): how long a node waits for a
//!                                               # vanished upstream (a link down) to come back
//! router: { zenoh: deploy/cloud-edge/router.json5 }   # optional: the router the machines use;
//!                                               # `check` checks its access control
//! machines:                                     # optional; when present every node names one
//!   edge:    { zenoh: deploy/zenoh/edge.json5 } # a Zenoh JSON5 file ...
//!   compute: { zenoh: { mode: peer, listen: [tcp/127.0.0.1:7447] } }   # ... or inline
//! nodes:
//!   - id: camera
//!     operator: camera/graspnet
//!     machine: edge
//!     params: { scene: data/scenes/scene_0000 }
//!     outputs: [frame]                          # optional: defaults to all the operator's
//!     compression: { frame: zstd }              # optional: none | lz4 | zstd per output
//!   - id: record
//!     operator: record/files
//!     machine: compute
//!     inputs: { frames: camera/frame }          # port: node/output
//!     params: { dir: out/frames }
//! ```

mod checker;
pub mod deployment;
mod model;
mod parser;

pub use model::{
    Dataflow, Diagnostic, Diagnostics, InputDecl, Machine, NodeDecl, Pos, ZenohSource,
};
pub use parser::{load, parse};

/// The checks of `d`'s deployment ([`deployment::check`]): of `machine`'s files only, or of
/// every machine's and the router's.
pub fn check_deployment(d: &Dataflow, machine: Option<&str>) -> Result<(), Diagnostics> {
    let mut items = deployment::check(d, machine);
    if items.is_empty() {
        return Ok(());
    }
    items.sort_by_key(|d| (d.pos.line, d.pos.column));
    Err(Diagnostics {
        file: d.file.clone(),
        items,
    })
}
