//! `execute/ros2`: sends the best safe grasp of each set to a ROS 2 / MoveIt stack through
//! `zenoh-bridge-ros2dds`: the Panda TCP pose (`geometry_msgs/msg/PoseStamped`, CDR) and the
//! gripper command on the Zenoh keys the bridge maps to the configured topics, then reports
//! what it sent or why it refused.

use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports, now_ns,
    param_defaults, parse_params,
};
use gasflow_schemas::{GraspSet, MessageKind};

use crate::{Ros2Config, ros2_payloads, ros2_result};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "execute/ros2",
    summary: "Sends the best safe grasp of each set as a ROS 2 PoseStamped + gripper command through zenoh-bridge-ros2dds.",
    inputs: Ports::Fixed {
        ports: &[PortSpec {
            name: "grasps",
            kind: MessageKind::GraspSet,
            doc: "grasp sets (best first), tcp_in_base in the robot base frame",
        }],
        required: &["grasps"],
    },
    outputs: &[PortSpec {
        name: "result",
        kind: MessageKind::ExecutionResult,
        doc: "one per set: sent (success = the goal was sent, not that the robot grasped) | refused | no_grasp | error",
    }],
    params: &[
        ParamDoc::optional(
            "topic",
            "ROS 2 topic",
            "the TCP pose goal; published on the Zenoh key the bridge maps to it",
        ),
        ParamDoc::optional(
            "frame_id",
            "name",
            "header.frame_id of the pose (the robot base frame)",
        ),
        ParamDoc::optional(
            "gripper_topic",
            "ROS 2 topic",
            "the gripper command (width, epsilon inner/outer, speed, force)",
        ),
        ParamDoc::optional("gripper_speed", "number (m/s)", "gripper closing speed"),
        ParamDoc::optional("gripper_force", "number (N)", "gripper grasping force"),
        ParamDoc::optional(
            "gripper_epsilon",
            "number (m)",
            "tolerated deviation from the commanded width, both ways",
        ),
        ParamDoc::optional("safety", "mapping (s, m)", "refusals"),
    ],
    param_defaults: param_defaults::<Ros2Config>,
    source: false,
    build,
};

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let cfg: Ros2Config = parse_params(params)?;
    cfg.validate()
        .map_err(|e| ParamsError::at(params.span(), format!("params: {e}")))?;
    Ok(Box::new(Ros2Executor { cfg }))
}

pub struct Ros2Executor {
    pub cfg: Ros2Config,
}

impl Operator for Ros2Executor {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(self.cfg, node))
    }
}

async fn run(cfg: Ros2Config, mut node: Node) -> anyhow::Result<()> {
    while let Some(input) = node.recv().await? {
        let set: GraspSet = input.decode()?;
        let sent = ros2_payloads(&set, input.header.capture_time_ns, now_ns(), &cfg);
        if let Ok(s) = &sent {
            for (key, bytes) in &s.payloads {
                node.put_external(key, bytes.clone()).await?;
            }
        }
        node.send(
            "result",
            &ros2_result(&set, &sent, &cfg),
            input.header.capture_time_ns,
        )
        .await?;
    }
    Ok(())
}
