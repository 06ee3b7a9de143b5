//! `grasp/planner`: plans grasps inside each mask it receives, on the frame the mask belongs
//! to, and publishes them as a grasp set (best first). A mask and its frame may arrive in
//! either order; a failure to plan is a grasp set with no grasps and the reason.

use std::collections::VecDeque;

use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports, now_ns,
    param_defaults, parse_params,
};
use gasflow_schemas::{Frame, GraspSet as GraspSetMessage, Mask as MaskMessage, MessageKind};
use serde::{Deserialize, Serialize};

use crate::{DepthImage, Intrinsics, Mask, PlannerConfig, plan_grasps};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "grasp/planner",
    summary: "Plans 6-DOF Panda grasps whose contacts lie inside the mask, collision-checked against the whole scene.",
    inputs: Ports::Fixed {
        ports: &[
            PortSpec {
                name: "frame",
                kind: MessageKind::Frame,
                doc: "RGB-D frames (depth and intrinsics are used)",
            },
            PortSpec {
                name: "mask",
                kind: MessageKind::Mask,
                doc: "the grasp area, for a frame received on `frame`",
            },
        ],
        required: &["frame", "mask"],
    },
    outputs: &[PortSpec {
        name: "grasps",
        kind: MessageKind::GraspSet,
        doc: "grasps best first, camera and robot base frames",
    }],
    params: &[
        ParamDoc::optional(
            "planner",
            "mapping",
            "any PlannerConfig field, e.g. { top_k: 10, mask_tolerance: 0.004 }",
        ),
        ParamDoc::optional(
            "base_from_frame_pose",
            "bool",
            "use each frame's camera pose (table frame) as the hand-eye transform instead of planner.base_from_camera",
        ),
        ParamDoc::optional(
            "keep_frames",
            "integer",
            "how many recent frames to keep for masks that arrive late, and how many masks wait for a frame not yet seen (beyond that the oldest is answered with an empty set and the reason)",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    #[serde(default)]
    pub planner: PlannerConfig,
    #[serde(default)]
    pub base_from_frame_pose: bool,
    #[serde(default = "default_keep")]
    pub keep_frames: usize,
}

fn default_keep() -> usize {
    8
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    if p.keep_frames == 0 {
        return Err(ParamsError::at(
            params.span(),
            "params.keep_frames must be at least 1",
        ));
    }
    if let Err(e) = p.planner.validate() {
        return Err(ParamsError::at(
            params.span(),
            format!("params.planner: {e}"),
        ));
    }
    Ok(Box::new(PlannerOperator { params: p }))
}

pub struct PlannerOperator {
    pub params: Params,
}

impl Operator for PlannerOperator {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(self.params, node))
    }
}

type FrameKey = (String, u32);

/// An empty set for `mask`, with why.
fn unanswered(
    scene: &str,
    frame_index: u32,
    task: Option<String>,
    reason: String,
) -> GraspSetMessage {
    GraspSetMessage {
        scene: scene.to_string(),
        frame_index,
        task,
        grasps: Vec::new(),
        tcp_in_base: Vec::new(),
        reason: Some(reason),
    }
}

async fn run(p: Params, mut node: Node) -> anyhow::Result<()> {
    let mut frames: VecDeque<(FrameKey, Frame)> = VecDeque::new();
    // Masks whose frame has not come yet, oldest first; at most `keep_frames` of them.
    let mut waiting: VecDeque<(FrameKey, MaskMessage)> = VecDeque::new();
    while let Some(input) = node.recv().await? {
        let ready: Vec<(Frame, MaskMessage)> = match input.port.as_str() {
            "frame" => {
                let frame: Frame = match input.decode() {
                    Ok(frame) => frame,
                    Err(e) => {
                        // No request to answer: the masks for it wait, or time out below.
                        tracing::warn!("skipped a frame that does not decode: {e}");
                        continue;
                    }
                };
                let key = (frame.scene.clone(), frame.index);
                let (masks, rest): (Vec<_>, Vec<_>) =
                    waiting.drain(..).partition(|(k, _)| *k == key);
                waiting = rest.into();
                frames.push_back((key, frame.clone()));
                if frames.len() > p.keep_frames {
                    frames.pop_front();
                }
                masks.into_iter().map(|(_, m)| (frame.clone(), m)).collect()
            }
            _ => {
                let mask: MaskMessage = match input.decode() {
                    Ok(mask) => mask,
                    Err(e) => {
                        let set =
                            unanswered("", 0, None, format!("a mask that does not decode: {e}"));
                        node.send("grasps", &set, input.header.capture_time_ns)
                            .await?;
                        continue;
                    }
                };
                let key = (mask.scene.clone(), mask.frame_index);
                match frames.iter().rev().find(|(k, _)| *k == key) {
                    Some((_, frame)) => vec![(frame.clone(), mask)],
                    None => {
                        waiting.push_back((key, mask));
                        if waiting.len() > p.keep_frames {
                            let ((scene, index), old) = waiting.pop_front().expect("not empty");
                            let reason = format!(
                                "frame {index} of scene `{scene}` did not arrive before {} newer masks",
                                p.keep_frames
                            );
                            let set = unanswered(&scene, index, old.task, reason);
                            node.send("grasps", &set, now_ns()).await?;
                        }
                        Vec::new()
                    }
                }
            }
        };
        for (frame, mask) in ready {
            let cfg = p.planner.clone();
            let from_pose = p.base_from_frame_pose;
            let set =
                tokio::task::spawn_blocking(move || plan_message(&frame, &mask, cfg, from_pose))
                    .await?;
            node.send("grasps", &set, input.header.capture_time_ns)
                .await?;
        }
    }
    // Masks whose frame never came are answered too, so no request goes unanswered.
    for ((scene, index), mask) in waiting {
        let reason = format!("frame {index} of scene `{scene}` never arrived on input `frame`");
        let set = unanswered(&scene, index, mask.task, reason);
        node.send("grasps", &set, now_ns()).await?;
    }
    Ok(())
}

/// Plans on one frame and mask; any failure becomes the set's reason.
pub fn plan_message(
    frame: &Frame,
    mask: &MaskMessage,
    mut cfg: PlannerConfig,
    base_from_frame_pose: bool,
) -> GraspSetMessage {
    let mut out = GraspSetMessage {
        scene: frame.scene.clone(),
        frame_index: frame.index,
        task: mask.task.clone(),
        grasps: Vec::new(),
        tcp_in_base: Vec::new(),
        reason: None,
    };
    if (frame.depth_scale - 1000.0).abs() > f32::EPSILON {
        out.reason = Some(format!(
            "depth must be in millimetres (depth_scale 1000), got depth_scale {}",
            frame.depth_scale
        ));
        return out;
    }
    if base_from_frame_pose {
        cfg.base_from_camera =
            std::array::from_fn(|r| std::array::from_fn(|c| frame.extrinsics[r * 4 + c]));
    }
    let k = frame.intrinsics;
    let intrinsics =
        Intrinsics::from_matrix([[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]]);
    let depth = DepthImage {
        width: frame.width,
        height: frame.height,
        data: frame.depth.to_vec(),
    };
    let binary = Mask {
        width: mask.width,
        height: mask.height,
        data: mask.mask.clone(),
    };
    match plan_grasps(&depth, &binary, &intrinsics, &cfg) {
        Ok(set) => {
            out.grasps = set.graspnet_arrays();
            out.tcp_in_base = set
                .grasps
                .iter()
                .map(|g| std::array::from_fn(|i| g.panda_base.tcp[i / 4][i % 4]))
                .collect();
            if out.grasps.is_empty() {
                out.reason = Some("no grasp survived the checks".into());
            }
        }
        Err(e) => out.reason = Some(e.to_string()),
    }
    out
}
