//! Camera operators: sources of RGB-D frames.

pub mod graspnet;
pub mod part_mask;
