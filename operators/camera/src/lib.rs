//! Camera operators: sources of RGB-D frames.

pub mod graspnet;
