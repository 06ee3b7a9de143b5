//! gasflow grasp planning inside a mask: the `grasp/planner` operator ([`planner_operator`])
//! around [`plan_grasps`]. The grasp and the hand model it plans for live in `gasflow-hand`;
//! the simulator that judges its grasps in `gasflow-sim`; `gasflow bench grasp` in the
//! `gasflow` binary.
//!
//! Everything here is plain functions on plain data: a depth image in millimetres, a mask,
//! pinhole intrinsics, 4x4 poses. Frames: the camera frame is OpenCV's (x right, y down,
//! z forward), metres; grasps follow GraspNet's gripper frame (x approach, y closing, z height).

pub mod candidate_search;
pub mod candidates;
pub mod free_space;
pub mod jaw_contacts;
pub mod nms;
pub mod normals;
pub mod planner;
pub mod planner_operator;
pub mod point_cloud;
pub mod support_plane;
pub mod voxel_grid;

pub use gasflow_hand::{DepthImage, Grasp, Intrinsics, Mask, PandaHand, PandaPose, Pose4};
pub use planner::{GraspSet, PlanError, PlannedGrasp, PlannerConfig, PreparedFrame, plan_grasps};
