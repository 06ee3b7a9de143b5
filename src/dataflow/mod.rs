//! The dataflow file: its model (`model`), read from YAML with positions (`parser`), and the
//! checks on its nodes against the operators (`checker`). Together they make every check
//! `gasflow check` makes; `load` and `parse` are the way in.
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

mod checker;
mod model;
mod parser;

pub use model::{
    Dataflow, Diagnostic, Diagnostics, InputDecl, Machine, NodeDecl, Pos, ZenohSource,
};
pub use parser::{load, parse};
