//! gasflow's grasp executors.
//!
//! - [`sim_operator`]: `execute/sim`, simulated execution on a generated scene's ground truth.
//! - [`ros2_payloads`]: the bytes `execute/ros2` will publish (ROS 2 CDR through
//!   `zenoh-bridge-ros2dds`); the operator waits for a raw-publish API in `gasflow-node`.
//! - [`selection`]: the safety checks both executors apply to a grasp set.
//! - [`scene_geometry`], [`sim_executor`]: the plain logic behind `execute/sim`.
//! - [`scene_bench`]: `gasflow bench grasp --scenes DIR`, the planner judged on those scenes.
//!
//! Frames: grasps in the camera frame (graspnetAPI's 17 floats), TCP poses in the robot base
//! frame (`GraspSet.tcp_in_base`), metres.

pub mod ros2_operator;
pub mod ros2_payloads;
pub mod scene_bench;
pub mod scene_geometry;
pub mod selection;
pub mod sim_executor;
pub mod sim_operator;

pub use ros2_payloads::{Ros2Config, Ros2Send, ros2_payloads, ros2_result};
pub use selection::{NotExecutable, Selection, Skip, select};
pub use sim_executor::{SimExecutor, SimSettings};
