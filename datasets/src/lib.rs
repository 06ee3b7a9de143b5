//! Datasets for gasflow: the GraspNet-1Billion on-disk format (read, and generated), and the
//! Grasp Area Segmentation (GAS) dataset built from it.

pub mod error;
pub mod graspnet;

pub use error::DatasetError;
