//! The GraspNet-1Billion on-disk layout (`REFERENCE.md` §2).

pub mod camera;
pub mod npy;

pub use camera::{DepthImage, RgbImage, SceneCamera, read_depth_png, read_rgb_png};
