//! `gasflow bench ...`: benchmarks that print their figures against a baseline measured in the
//! same run.
//!
//! - [`transport`]: frame latency between two processes, the runtime against raw Zenoh;
//! - [`clicks`]: click segmentation with the standard click protocol (NoC@85 / NoC@90);
//! - [`grasp`]: grasp success of the planner, judged by the simulator;
//! - [`fewshot`]: U-Net training and adaptation speed against PyTorch;
//! - [`metatrain`]: distributed Reptile's overhead and bytes against `gasflow train`.

pub mod clicks;
pub mod fewshot;
pub mod grasp;
pub mod metatrain;
pub mod transport;
