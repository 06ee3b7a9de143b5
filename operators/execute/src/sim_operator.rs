//! `execute/sim`: executes each grasp set it receives in simulation, on the ground truth of a
//! generated scene (meshes, poses, part labels), and publishes one execution result per set.
//! A grasp succeeds when the Panda hand is collision-free with every mesh and the table, both
//! jaws close on the target part, and the contacts are in force closure at `friction`
//! (`gasflow_sim::trial`).

use std::collections::HashMap;

use crate::safety::SafetyConfig;
use anyhow::Context;
use gasflow_datasets::graspnet::{Camera, SceneDirs, scene_name};
use gasflow_datasets::synth::objects::{ObjectKind, PartError};
use gasflow_hand::PandaHand;
use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports, now_ns,
    param_defaults, parse_params,
};
use gasflow_schemas::{ExecutionResult, GraspSet, MessageKind};
use serde::{Deserialize, Serialize};

use crate::scene_geometry::SceneGeometry;
use crate::sim_executor::{SimExecutor, SimSettings};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "execute/sim",
    summary: "Executes the best safe grasp of each set in simulation on a generated scene's ground truth (collision, contacts on the target part, force closure).",
    inputs: Ports::Fixed {
        ports: &[PortSpec {
            name: "grasps",
            kind: MessageKind::GraspSet,
            doc: "grasp sets planned on frames of that scene (best first)",
        }],
        required: &["grasps"],
    },
    outputs: &[PortSpec {
        name: "result",
        kind: MessageKind::ExecutionResult,
        doc: "one per set: success | collision | no_contact | off_target | no_closure | refused | no_grasp | no_target | error",
    }],
    params: &[
        ParamDoc::required(
            "scene",
            "path or list of paths",
            "out/demo/graspnet/scenes/scene_0000",
            "the generated scene directory (dataset root = scene/../..), or a list of them (each set's scene is found by its directory's name)",
        ),
        ParamDoc::optional(
            "camera",
            "kinect | realsense",
            "the camera the grasps' frames come from",
        ),
        ParamDoc::required(
            "kind",
            "object kind",
            "drill",
            "the object to grasp, e.g. drill, mug, screwdriver",
        ),
        ParamDoc::optional(
            "part",
            "name",
            "the part both jaws must touch, e.g. grip, handle; without it, the kind's grasp part",
        ),
        ParamDoc::optional(
            "friction",
            "number",
            "friction coefficient mu at which the contacts must be in force closure",
        ),
        ParamDoc::optional(
            "attempts",
            "integer",
            "grasps simulated per set at most, in rank order, until one succeeds",
        ),
        ParamDoc::optional(
            "table",
            "bool",
            "the 1 x 1 x 0.05 m table is an obstacle (needs cam0_wrt_table.npy)",
        ),
        ParamDoc::optional(
            "safety",
            "mapping (s, m)",
            "refusals; the workspace box bounds the TCP in the robot base frame (tcp_in_base)",
        ),
        ParamDoc::optional("hand", "mapping (m)", "any PandaHand field"),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

/// The params of `execute/sim`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub scene: SceneDirs,
    #[serde(default)]
    pub camera: Camera,
    pub kind: ObjectKind,
    #[serde(default)]
    pub part: Option<String>,
    /// Friction coefficient for success. 0.6 is the middle of GraspNet's mu ladder
    /// (REFERENCE.md §4: 0.2 ... 1.2) and the success criterion of `gasflow bench grasp`.
    #[serde(default = "default_friction")]
    pub friction: f32,
    #[serde(default = "default_attempts")]
    pub attempts: usize,
    #[serde(default = "yes")]
    pub table: bool,
    #[serde(default)]
    pub safety: SafetyConfig,
    #[serde(default)]
    pub hand: PandaHand,
}

fn default_friction() -> f32 {
    0.6
}
fn default_attempts() -> usize {
    1
}
fn yes() -> bool {
    true
}

/// Safety limits that make no sense (`safety:` in the params of both executors).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SafetyLimitsError {
    #[error("safety.ttl_s must be a positive number of seconds, got {0}")]
    TimeToLive(f64),
    #[error("safety.max_width must be positive (metres), got {0}")]
    MaxWidth(f64),
    #[error("safety.workspace_min {min:?} must be <= workspace_max {max:?}")]
    Workspace { min: [f64; 3], max: [f64; 3] },
}

/// Params of `execute/sim` that make no sense.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimParamsError {
    /// `part` is not one of `kind`'s parts, or `kind` has no grasp part to default to.
    #[error(transparent)]
    Part(#[from] PartError),
    #[error("friction must be a positive number, got {0}")]
    Friction(f32),
    #[error("attempts must be at least 1")]
    NoAttempts,
    #[error(transparent)]
    Safety(#[from] SafetyLimitsError),
}

/// Checks that the safety limits make sense: a positive time-to-live and maximum width, a
/// non-empty workspace box.
pub fn check_safety(s: &SafetyConfig) -> Result<(), SafetyLimitsError> {
    if !(s.ttl_s.is_finite() && s.ttl_s > 0.0) {
        return Err(SafetyLimitsError::TimeToLive(s.ttl_s));
    }
    if !(s.max_width.is_finite() && s.max_width > 0.0) {
        return Err(SafetyLimitsError::MaxWidth(s.max_width));
    }
    if (0..3).any(|i| {
        s.workspace_min[i].is_nan()
            || s.workspace_max[i].is_nan()
            || s.workspace_min[i] > s.workspace_max[i]
    }) {
        return Err(SafetyLimitsError::Workspace {
            min: s.workspace_min,
            max: s.workspace_max,
        });
    }
    Ok(())
}

/// The checked settings of these params (no file is touched).
pub fn settings(p: &Params) -> Result<SimSettings, SimParamsError> {
    let part = u32::from(p.kind.part_index(p.part.as_deref())?);
    if !(p.friction.is_finite() && p.friction > 0.0) {
        return Err(SimParamsError::Friction(p.friction));
    }
    if p.attempts == 0 {
        return Err(SimParamsError::NoAttempts);
    }
    check_safety(&p.safety)?;
    Ok(SimSettings {
        kind: p.kind,
        part,
        friction: p.friction,
        attempts: p.attempts,
        safety: p.safety.clone(),
        hand: p.hand.clone(),
    })
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    p.scene
        .check()
        .map_err(|e| ParamsError::at(params.span(), format!("params.{e}")))?;
    let settings =
        settings(&p).map_err(|e| ParamsError::at(params.span(), format!("params: {e}")))?;
    Ok(Box::new(SimOperator {
        params: p,
        settings,
    }))
}

pub struct SimOperator {
    pub params: Params,
    pub settings: SimSettings,
}

impl Operator for SimOperator {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(*self, node))
    }
}

async fn run(op: SimOperator, mut node: Node) -> anyhow::Result<()> {
    let p = &op.params;
    let open = |dir: &std::path::Path| -> anyhow::Result<SimExecutor> {
        let geometry = SceneGeometry::open(dir, p.camera.dir_name(), p.table)
            .with_context(|| format!("execute/sim: opening scene {}", dir.display()))?;
        Ok(SimExecutor::new(geometry, op.settings.clone()))
    };
    // The first scene is opened before any set comes (a wrong path fails at once), the others
    // when their first set comes. A set of a scene not listed is answered by the first one's
    // executor, which refuses it with the reason.
    let first = &p.scene.dirs()[0];
    let mut executors: HashMap<String, SimExecutor> = HashMap::new();
    executors.insert(scene_name(first), open(first)?);
    while let Some(input) = node.recv().await? {
        // A set's age is judged when it is taken from the input queue, before simulating it.
        let now = now_ns();
        let set: GraspSet = input.decode()?;
        let captured = input.header.capture_time_ns;
        let key = match p.scene.find(&set.scene) {
            Some(dir) => {
                if !executors.contains_key(&set.scene) {
                    match open(dir) {
                        Ok(executor) => {
                            executors.insert(set.scene.clone(), executor);
                        }
                        // A scene that cannot be read fails its sets, not the node: the
                        // other scenes' sets are still executed (and it is tried again).
                        Err(e) => {
                            tracing::error!(node = node.id(), "{e:#}");
                            let result = ExecutionResult {
                                scene: set.scene.clone(),
                                frame_index: set.frame_index,
                                grasp_rank: None,
                                success: false,
                                outcome: "error".into(),
                                detail: format!("{e:#}"),
                            };
                            node.send("result", &result, captured).await?;
                            continue;
                        }
                    }
                }
                set.scene.clone()
            }
            None => scene_name(first),
        };
        let mut executor = executors.remove(&key).expect("opened above");
        let (back, result) = tokio::task::spawn_blocking(move || {
            let result = executor.execute(&set, captured, now);
            (executor, result)
        })
        .await?;
        executors.insert(key, back);
        tracing::info!(
            node = node.id(),
            frame = result.frame_index,
            rank = ?result.grasp_rank,
            outcome = %result.outcome,
            "{}",
            result.detail
        );
        node.send("result", &result, captured).await?;
    }
    Ok(())
}
