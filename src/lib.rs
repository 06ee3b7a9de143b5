//! gasflow: teach a robot where to grasp with a few clicks. This crate is the `gasflow`
//! command: dataflow files (`dataflow`), their checks and pictures (`graph`), and the runtime
//! that runs their nodes over Zenoh (`runtime`).

pub mod bench_transport;
pub mod dataflow;
pub mod demo;
pub mod graph;
pub mod registry;
pub mod runtime;
