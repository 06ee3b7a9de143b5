//! What `execute/ros2` publishes for a grasp set, as plain bytes: the best grasp that passes
//! the safety checks becomes a `geometry_msgs/msg/PoseStamped` (the Panda TCP in the robot
//! base frame, from `GraspSet.tcp_in_base`) and a gripper command (`franka_msgs/action/Grasp`
//! goal fields), both CDR, each on the Zenoh key that `zenoh-bridge-ros2dds` maps to its ROS 2
//! topic (REFERENCE.md §4).
//! The operator that publishes them is `ros2_operator.rs`.

use crate::ros2::{GripperCommand, PoseStamped, Time, zenoh_key_for_topic};
use crate::safety::SafetyConfig;
use crate::sim_operator::{SafetyLimitsError, check_safety};
use gasflow_hand::grasp::position_quaternion;
use gasflow_schemas::{ExecutionResult, GraspSet};
use serde::{Deserialize, Serialize};

use crate::selection::{NotExecutable, describe_skips, select};
use gasflow_hand::grasp::pose4;

/// The params of `execute/ros2`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// ROS 2 topic of the TCP pose goal (default `/gasflow/grasp_pose`).
    pub topic: String,
    /// `header.frame_id` of the pose: the robot base frame (default `panda_link0`).
    pub frame_id: String,
    /// ROS 2 topic of the gripper command (default `/gasflow/gripper`).
    pub gripper_topic: String,
    /// Gripper closing speed, m/s (default 0.1) and force, N (default 20).
    pub gripper_speed: f64,
    pub gripper_force: f64,
    /// Tolerated deviation from the commanded width, both ways, metres (default 0.005).
    pub gripper_epsilon: f64,
    pub safety: SafetyConfig,
}

impl Default for Ros2Config {
    fn default() -> Self {
        let g = GripperCommand::for_width(0.0);
        Ros2Config {
            topic: "/gasflow/grasp_pose".into(),
            frame_id: "panda_link0".into(),
            gripper_topic: "/gasflow/gripper".into(),
            gripper_speed: g.speed,
            gripper_force: g.force,
            gripper_epsilon: g.epsilon_inner,
            safety: SafetyConfig::default(),
        }
    }
}

/// A param that is not a ROS 2 topic name with a plain bridged Zenoh key.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{field} `{topic}` is not a ROS 2 topic name such as /gasflow/grasp_pose")]
pub struct TopicError {
    /// The param, e.g. `gripper_topic`.
    pub field: String,
    pub topic: String,
}

/// What [`Ros2Config::validate`] refuses.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Ros2ConfigError {
    #[error(transparent)]
    Topic(#[from] TopicError),
    #[error("topic and gripper_topic must differ, both are `{0}`")]
    SameTopic(String),
    #[error("frame_id must not be empty")]
    EmptyFrameId,
    #[error("{field} must be positive, got {value}")]
    NotPositive { field: &'static str, value: f64 },
    #[error("gripper_epsilon must be >= 0, got {0}")]
    NegativeEpsilon(f64),
    #[error(transparent)]
    Safety(#[from] SafetyLimitsError),
}

/// Whether `topic` is a ROS 2 topic name whose bridged Zenoh key is a plain key (no
/// wildcards, no empty chunks); `field` names the param in the error.
pub fn check_topic(field: &str, topic: &str) -> Result<(), TopicError> {
    let key = zenoh_key_for_topic(topic);
    let ok = !key.is_empty()
        && key.split('/').all(|c| !c.is_empty())
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/' || c == '~');
    if ok {
        Ok(())
    } else {
        Err(TopicError {
            field: field.to_string(),
            topic: topic.to_string(),
        })
    }
}

impl Ros2Config {
    /// Checks topics, frame id, gripper settings and safety limits.
    pub fn validate(&self) -> Result<(), Ros2ConfigError> {
        check_topic("topic", &self.topic)?;
        check_topic("gripper_topic", &self.gripper_topic)?;
        if zenoh_key_for_topic(&self.topic) == zenoh_key_for_topic(&self.gripper_topic) {
            return Err(Ros2ConfigError::SameTopic(self.topic.clone()));
        }
        if self.frame_id.is_empty() {
            return Err(Ros2ConfigError::EmptyFrameId);
        }
        for (field, value) in [
            ("gripper_speed", self.gripper_speed),
            ("gripper_force", self.gripper_force),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(Ros2ConfigError::NotPositive { field, value });
            }
        }
        if !(self.gripper_epsilon.is_finite() && self.gripper_epsilon >= 0.0) {
            return Err(Ros2ConfigError::NegativeEpsilon(self.gripper_epsilon));
        }
        Ok(check_safety(&self.safety)?)
    }
}

/// The messages for one grasp.
#[derive(Clone, Debug, PartialEq)]
pub struct Ros2Send {
    /// Rank of the grasp sent.
    pub rank: u32,
    pub pose: PoseStamped,
    pub gripper: GripperCommand,
    /// (Zenoh key, CDR bytes): the pose first, then the gripper command.
    pub payloads: Vec<(String, Vec<u8>)>,
    /// Better-ranked grasps refused, with the reason (empty when rank 0 is sent).
    pub skipped: String,
}

/// The payloads for the best grasp of `set` that passes the safety checks, for a set planned
/// on a frame captured at `captured_ns`, at `now_ns` (ns since the Unix epoch). The pose is
/// stamped with the capture time.
pub fn ros2_payloads(
    set: &GraspSet,
    captured_ns: u64,
    now_ns: u64,
    cfg: &Ros2Config,
) -> Result<Ros2Send, NotExecutable> {
    let selection = select(set, captured_ns, now_ns, &cfg.safety)?;
    let rank = selection.executable[0];
    let width = set.grasps[rank as usize][1] as f64;
    let (position, orientation) = position_quaternion(&pose4(&set.tcp_in_base[rank as usize]));
    let pose = PoseStamped {
        stamp: Time::from_nanos(captured_ns),
        frame_id: cfg.frame_id.clone(),
        position,
        orientation,
    };
    let gripper = GripperCommand {
        width,
        epsilon_inner: cfg.gripper_epsilon,
        epsilon_outer: cfg.gripper_epsilon,
        speed: cfg.gripper_speed,
        force: cfg.gripper_force,
    };
    let payloads = vec![
        (zenoh_key_for_topic(&cfg.topic).to_string(), pose.to_cdr()),
        (
            zenoh_key_for_topic(&cfg.gripper_topic).to_string(),
            gripper.to_cdr(),
        ),
    ];
    let skipped = if selection.skipped.is_empty() {
        String::new()
    } else {
        describe_skips(&selection.skipped)
    };
    Ok(Ros2Send {
        rank,
        pose,
        gripper,
        payloads,
        skipped,
    })
}

/// The execution result `execute/ros2` publishes: outcome `sent` (`success` = true means the
/// goal was sent, not that the robot grasped), or `refused` / `no_grasp` / `error`.
pub fn ros2_result(
    set: &GraspSet,
    sent: &Result<Ros2Send, NotExecutable>,
    cfg: &Ros2Config,
) -> ExecutionResult {
    match sent {
        Err(e) => e.to_result(set),
        Ok(s) => {
            let p = s.pose.position;
            let mut detail = format!(
                "sent the TCP pose [{:.3}, {:.3}, {:.3}] m in `{}` on {} and a {:.4} m grasp on {}",
                p[0], p[1], p[2], cfg.frame_id, cfg.topic, s.gripper.width, cfg.gripper_topic
            );
            if !s.skipped.is_empty() {
                detail = format!("{}; {detail}", s.skipped);
            }
            ExecutionResult {
                scene: set.scene.clone(),
                frame_index: set.frame_index,
                grasp_rank: Some(s.rank),
                success: true,
                outcome: "sent".into(),
                detail,
            }
        }
    }
}
