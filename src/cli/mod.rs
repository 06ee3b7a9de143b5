//! The verbs of `gasflow` that are not dataflows: their arguments (clap), progress bars and
//! printed tables, around the libraries that do the work.
//!
//! - [`train`], [`eval`], [`tune`]: meta-training, evaluation and the choice of adaptation
//!   steps of the few-shot U-Net;
//! - [`pretrain`]: supervised pre-training of the U-Net on part tasks before Reptile;
//! - [`dataset`]: generating and inspecting datasets;
//! - [`progress`]: the progress bars of long work;
//! - [`router`]: the Zenoh router of a cloud-edge deployment.

pub mod dataset;
pub mod eval;
pub mod pretrain;
pub mod progress;
pub mod router;
pub mod train;
pub mod tune;

/// `--device`: `flex`, `wgpu`, `cuda` or `cuda:N` (`gasflow_fewshot::device::parse`).
pub use gasflow_fewshot::device::parse as parse_device;
