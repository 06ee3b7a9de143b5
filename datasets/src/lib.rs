//! Datasets for gasflow: the GraspNet-1Billion on-disk format (read, and generated), and the
//! Grasp Area Segmentation (GAS) dataset built from it.
//!
//! - [`graspnet`]: readers (and writers) of every GraspNet file, grasp decoding.
//! - [`synth`]: the synthetic GraspNet-format scene generator.
//! - [`gas`]: the GAS recipe and its Parquet shards.
//! - [`custom`]: the paper's five-task custom test set.
//! - [`parts`]: part tasks across scenes and instances, a meta-training set like the custom set.
//! - [`inspect`]: statistics and a contact sheet of shards.

pub mod custom;
pub mod error;
pub mod gas;
pub mod graspnet;
pub mod inspect;
pub mod parts;
pub mod progress;
pub mod synth;

pub use error::DatasetError;
pub use progress::{Progress, Silent};
