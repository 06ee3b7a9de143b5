//! Camera operators: sources of RGB-D frames, and the ground-truth grasp area beside them.
//!
//! - [`graspnet_operator`]: `camera/graspnet`, replay of a GraspNet-format scene's frames;
//! - [`part_mask_operator`]: `camera/part-mask`, the true mask of a part in each frame of a
//!   generated scene (an oracle segmenter).

pub mod graspnet_operator;
pub mod part_mask_operator;
