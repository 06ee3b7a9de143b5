//! gasflow: teach a robot where to grasp with a few clicks. This crate is the `gasflow`
//! command: dataflow files (`dataflow`), their checks and pictures (`graph`), the runtime
//! that runs their nodes over Zenoh (`runtime`), the operators it knows (`registry`), and
//! the logic behind the verbs that are not dataflows (`cli`: train, eval, dataset; `bench`),
//! the predicted-mask directories that `eval` writes and `bench grasp` reads (`mask_index`).

pub mod bench;
pub mod cli;
pub mod dataflow;
pub mod demo;
pub mod graph;
pub mod mask_index;
pub mod registry;
pub mod runtime;
