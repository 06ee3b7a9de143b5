//! `camera/graspnet`: replays the RGB-D frames of one camera of a scene directory in
//! GraspNet-1Billion layout (or of several, one after another), once (then the dataflow ends)
//! or in a loop, at a fixed rate.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_datasets::graspnet::{Camera, SceneCamera, SceneDirs, scene_name};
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
            "path or list of paths",
            "data/scenes/scene_0000",
            "the scene directory (relative to the working directory), or a list of them replayed in order",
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
            "list of frame numbers, or a mapping scene name -> list",
            "replay only these frames, in this order (a mapping: per scene, by directory name; scenes it leaves out are replayed whole); without it, all of them",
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
    pub scene: SceneDirs,
    #[serde(default)]
    pub camera: Camera,
    #[serde(default)]
    pub rate_hz: f64,
    #[serde(default, rename = "loop")]
    pub looping: bool,
    #[serde(default)]
    pub frames: Option<FrameSelection>,
}

/// `frames:`: the same frame numbers of every scene, or per scene by its directory's name.
#[derive(Clone, Debug, Serialize, PartialEq)]
#[serde(untagged)]
pub enum FrameSelection {
    Every(Vec<u32>),
    PerScene(BTreeMap<String, Vec<u32>>),
}

// By hand, not `untagged`: an untagged enum buffers YAML scalars as strings, and then `3` is
// not a u32. Here the list's or the mapping's own elements are read with their real types.
impl<'de> Deserialize<'de> for FrameSelection {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Selection;
        impl<'de> serde::de::Visitor<'de> for Selection {
            type Value = FrameSelection;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a list of frame numbers, or a mapping scene name -> list")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<FrameSelection, A::Error> {
                let mut list = Vec::new();
                while let Some(f) = seq.next_element::<u32>()? {
                    list.push(f);
                }
                Ok(FrameSelection::Every(list))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<FrameSelection, A::Error> {
                let mut out = BTreeMap::new();
                while let Some((scene, list)) = map.next_entry::<String, Vec<u32>>()? {
                    out.insert(scene, list);
                }
                Ok(FrameSelection::PerScene(out))
            }
        }
        d.deserialize_any(Selection)
    }
}

impl FrameSelection {
    /// The frames to replay of the scene named `scene`; `None` for all of them.
    fn of(&self, scene: &str) -> Option<&[u32]> {
        match self {
            FrameSelection::Every(list) => Some(list),
            FrameSelection::PerScene(map) => map.get(scene).map(Vec::as_slice),
        }
    }
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    p.scene
        .check()
        .map_err(|e| ParamsError::at(params.span(), format!("params.{e}")))?;
    if let Some(FrameSelection::PerScene(map)) = &p.frames
        && let Some(unknown) = map.keys().find(|name| p.scene.find(name).is_none())
    {
        return Err(ParamsError::at(
            params.span(),
            format!("params.frames names scene `{unknown}`, which `scene` does not list"),
        ));
    }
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
    let camera = p.camera.dir_name();
    // Every scene is opened (and its frame list checked) before the first frame goes out.
    let mut scenes = Vec::new();
    for dir in p.scene.dirs() {
        let scene_dir = dir.clone();
        let scene = tokio::task::spawn_blocking(move || SceneCamera::open(&scene_dir, camera))
            .await?
            .with_context(|| {
                format!(
                    "camera/graspnet `{}`: cannot open the scene {}",
                    node.id(),
                    dir.display()
                )
            })?;
        let name = scene_name(dir);
        let frames = match p.frames.as_ref().and_then(|f| f.of(&name)) {
            Some(list) => {
                if let Some(missing) = list.iter().find(|f| !scene.frames.contains(f)) {
                    anyhow::bail!(
                        "scene {} has no {camera} frame {missing} (it has {} frames)",
                        dir.display(),
                        scene.frames.len()
                    );
                }
                list.to_vec()
            }
            None => scene.frames.clone(),
        };
        // Shared with the blocking tasks that read each frame.
        scenes.push((Arc::new(scene), name, frames));
    }
    let mut ticker = (p.rate_hz > 0.0).then(|| {
        let mut t = tokio::time::interval(Duration::from_secs_f64(1.0 / p.rate_hz));
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        t
    });
    loop {
        for (scene, name, frames) in &scenes {
            for &index in frames {
                let (s, name) = (Arc::clone(scene), name.clone());
                let frame =
                    tokio::task::spawn_blocking(move || load_frame(&s, &name, index)).await??;
                if let Some(t) = ticker.as_mut() {
                    t.tick().await;
                }
                node.send("frame", &frame, now_ns()).await?;
            }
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
