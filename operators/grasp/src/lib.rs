//! gasflow grasp planning inside a mask, and the executors' logic (simulated scoring, ROS 2
//! encoding, safety checks).
//!
//! Everything here is plain functions on plain data: a depth image in millimetres, a mask,
//! pinhole intrinsics, 4x4 poses. Frames: the camera frame is OpenCV's (x right, y down,
//! z forward), metres; grasps follow GraspNet's gripper frame (x approach, y closing, z height).

pub mod candidates;
pub mod cli;
pub mod evaluation;
pub mod frame;
pub mod free_space;
pub mod friction;
pub mod grasp;
pub mod jaw_contacts;
pub mod mask_index;
pub mod mesh;
pub mod nms;
pub mod normals;
pub mod panda_hand;
pub mod planner;
pub mod planner_operator;
pub mod point_cloud;
pub mod ros2;
pub mod safety;
pub mod sim;
pub mod support_plane;
pub mod synthetic_scene;
pub mod voxel_grid;

pub use frame::{DepthImage, Intrinsics, Mask};
pub use grasp::{Grasp, PandaPose, Pose4};
pub use panda_hand::PandaHand;
pub use planner::{GraspSet, PlanError, PlannedGrasp, PlannerConfig, plan_grasps};
