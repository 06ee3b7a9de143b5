//! `camera/graspnet`: replays the RGB-D frames of one camera of a scene directory in
//! GraspNet-1Billion layout, once (then the dataflow ends) or in a loop, at a fixed rate.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_datasets::graspnet::{Camera, SceneCamera};
use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports, now_ns,
    param_defaults, parse_params,
};
use gasflow_schemas::{Frame, MessageKind};
use serde::{Deserialize, Serialize};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "camera/graspnet",
    summary: "Replays the RGB-D frames of a GraspNet-1Billion scene (real or generated).",
    inputs: Ports::Fixed {
        ports: &[],
        required: &[],
    },
    outputs: &[PortSpec {
        name: "frame",
        kind: MessageKind::Frame,
        doc: "RGB + depth (mm) + intrinsics + camera pose",
    }],
    params: &[
        ParamDoc::required(
            "scene",
            "path",
            "data/scenes/scene_0000",
            "the scene directory (relative to the working directory)",
        ),
        ParamDoc::optional(
            "camera",
            "kinect | realsense",
            "which camera's frames to replay",
        ),
        ParamDoc::optional(
            "rate_hz",
            "number",
            "frames per second; 0 sends each frame as soon as the last one is sent",
        ),
        ParamDoc::optional(
            "loop",
            "bool",
            "replay forever instead of ending the dataflow after the last frame",
        ),
        ParamDoc::optional(
            "frames",
            "list of frame numbers",
            "replay only these frames, in this order; without it, all of them",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: true,
    build,
};

/// Params of `camera/graspnet`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub scene: PathBuf,
    #[serde(default)]
    pub camera: Camera,
    #[serde(default)]
    pub rate_hz: f64,
    #[serde(default, rename = "loop")]
    pub looping: bool,
    #[serde(default)]
    pub frames: Option<Vec<u32>>,
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    // 0 is as fast as possible; otherwise the period must be a duration.
    if p.rate_hz != 0.0 && gasflow_node::seconds(1.0 / p.rate_hz, false).is_err() || p.rate_hz > 1e4
    {
        return Err(ParamsError::at(
            params.span(),
            format!(
                "params.rate_hz must be 0 (as fast as possible) or between {:e} and 10000, got {}",
                1.0 / gasflow_node::params::MAX_SECONDS,
                p.rate_hz
            ),
        ));
    }
    Ok(Box::new(GraspnetCamera { params: p }))
}

pub struct GraspnetCamera {
    pub params: Params,
}

impl Operator for GraspnetCamera {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(replay(self.params, node))
    }
}

async fn replay(p: Params, node: Node) -> anyhow::Result<()> {
    let scene_dir = p.scene.clone();
    let camera = p.camera.dir_name();
    let scene = tokio::task::spawn_blocking(move || SceneCamera::open(&scene_dir, camera))
        .await?
        .with_context(|| format!("camera/graspnet `{}`: cannot open the scene", node.id()))?;
    // Shared with the blocking tasks that read each frame.
    let scene = Arc::new(scene);
    let frames = match &p.frames {
        Some(list) => {
            if let Some(missing) = list.iter().find(|f| !scene.frames.contains(f)) {
                anyhow::bail!(
                    "scene {} has no {camera} frame {missing} (it has {} frames)",
                    p.scene.display(),
                    scene.frames.len()
                );
            }
            list.clone()
        }
        None => scene.frames.clone(),
    };
    let scene_name = p
        .scene
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut ticker = (p.rate_hz > 0.0).then(|| {
        let mut t = tokio::time::interval(Duration::from_secs_f64(1.0 / p.rate_hz));
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        t
    });
    loop {
        for &index in &frames {
            let (s, name) = (Arc::clone(&scene), scene_name.clone());
            let frame = tokio::task::spawn_blocking(move || load_frame(&s, &name, index)).await??;
            if let Some(t) = ticker.as_mut() {
                t.tick().await;
            }
            node.send("frame", &frame, now_ns()).await?;
        }
        if !p.looping {
            return Ok(());
        }
    }
}

/// Reads one frame of `scene` into a message.
pub fn load_frame(scene: &SceneCamera, scene_name: &str, index: u32) -> anyhow::Result<Frame> {
    let rgb = scene.read_rgb(index)?;
    let depth = scene.read_depth(index)?;
    if (rgb.width, rgb.height) != (depth.width, depth.height) {
        anyhow::bail!(
            "{}: depth is {}x{} but {} is {}x{}",
            scene.depth_path(index).display(),
            depth.width,
            depth.height,
            scene.rgb_path(index).display(),
            rgb.width,
            rgb.height
        );
    }
    Ok(Frame {
        scene: scene_name.to_string(),
        camera: scene.camera.clone(),
        index,
        width: rgb.width,
        height: rgb.height,
        rgb: Buffer::from_vec(rgb.data),
        depth: ScalarBuffer::from(depth.data),
        depth_scale: 1000.0,
        intrinsics: scene.intrinsics,
        extrinsics: scene.pose(index)?,
    })
}
