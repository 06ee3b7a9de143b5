//! The parallel-jaw gripper and the grasp, as the planner, the simulator and the executors all
//! see them: the GraspNet grasp and its 17-float codec ([`grasp`]), the Franka Panda hand model
//! ([`panda_hand`]), two-contact force closure and GraspNet's friction ladder ([`friction`]),
//! and the camera-side data a grasp is planned on: depth image, mask, pinhole intrinsics
//! ([`frame`]).
//!
//! Frames: the camera frame is OpenCV's (x right, y down, z forward), metres; grasps follow
//! GraspNet's gripper frame (x approach, y closing, z height).

pub mod frame;
pub mod friction;
pub mod grasp;
pub mod panda_hand;
pub mod vec3;

pub use frame::{DepthImage, Intrinsics, Mask};
pub use grasp::{Grasp, GraspArrayError, PandaPose, Pose4};
pub use panda_hand::PandaHand;
