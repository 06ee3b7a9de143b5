//! gasflow's grasp executors.
//!
//! - [`sim_operator`]: `execute/sim`, simulated execution on a generated scene's ground truth.
//! - [`ros2_operator`]: `execute/ros2`, the best safe grasp of each set sent to a ROS 2 / MoveIt
//!   stack through `zenoh-bridge-ros2dds`; [`ros2_payloads`] is its network-free core (what it
//!   sends, and the result it reports), [`ros2`] the ROS 2 messages as CDR bytes.
//! - [`safety`], [`selection`]: the safety checks both executors apply to a grasp set.
//! - [`scene_geometry`], [`sim_executor`]: the plain logic behind `execute/sim`: a generated
//!   scene's true meshes, and each grasp tried on them by `gasflow-sim`.
//!
//! Frames: grasps in the camera frame (graspnetAPI's 17 floats), TCP poses in the robot base
//! frame (`GraspSet.tcp_in_base`), metres.

pub mod ros2;
pub mod ros2_operator;
pub mod ros2_payloads;
pub mod safety;
pub mod scene_geometry;
pub mod selection;
pub mod sim_executor;
pub mod sim_operator;

pub use ros2_payloads::{Ros2Config, Ros2Send, ros2_payloads, ros2_result};
pub use selection::{NotExecutable, Selection, Skip, select};
pub use sim_executor::{SimExecutor, SimSettings};
