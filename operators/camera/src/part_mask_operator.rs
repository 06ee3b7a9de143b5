//! `camera/part-mask`: the ground-truth grasp area of each frame of a generated scene, from the
//! part labels the scene generator writes beside the GraspNet layout (`gasflow_parts/`,
//! `models/NNN/parts.json`). An oracle segmenter: it stands where `fewshot/segment` will, for
//! evaluating grasping with perfect masks and for demos without a trained model.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use gasflow_datasets::graspnet::SceneDirs;

use anyhow::Context;
use gasflow_datasets::graspnet::scene::read_label_png;
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::{parts_path, read_parts};
use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports,
    param_defaults, parse_params,
};
use gasflow_schemas::{Frame, Mask, MessageKind};
use serde::{Deserialize, Serialize};

use gasflow_datasets::graspnet::Camera;

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "camera/part-mask",
    summary: "Ground-truth grasp-area masks of a generated scene's frames, from its part labels (an oracle segmenter).",
    inputs: Ports::Fixed {
        ports: &[PortSpec {
            name: "frame",
            kind: MessageKind::Frame,
            doc: "frames of that scene (from camera/graspnet)",
        }],
        required: &["frame"],
    },
    outputs: &[PortSpec {
        name: "mask",
        kind: MessageKind::Mask,
        doc: "the part's pixels of every object of the kind (255), per frame",
    }],
    params: &[
        ParamDoc::required(
            "scene",
            "path or list of paths",
            "data/graspnet/scenes/scene_0000",
            "the generated scene directory, or a list of them (each frame's scene is found by its directory's name)",
        ),
        ParamDoc::optional("camera", "kinect | realsense", "which camera's frames"),
        ParamDoc::required(
            "kind",
            "object kind",
            "mug",
            "mug, screwdriver, fork, drill, tennis_racket, hammer, knife, spatula, ...",
        ),
        ParamDoc::optional(
            "part",
            "name",
            "e.g. handle for a mug, grip for a drill; without it, the kind's grasp part",
        ),
        ParamDoc::optional(
            "task",
            "name",
            "the task name put on the masks; without it, <kind>_<part>",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub scene: SceneDirs,
    #[serde(default)]
    pub camera: Camera,
    pub kind: ObjectKind,
    #[serde(default)]
    pub part: Option<String>,
    #[serde(default)]
    pub task: Option<String>,
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    p.scene
        .check()
        .map_err(|e| ParamsError::at(params.span(), format!("params.{e}")))?;
    let part = p
        .kind
        .part_index(p.part.as_deref())
        .map_err(|e| ParamsError::at(params.span(), format!("params: {e}")))?;
    Ok(Box::new(PartMask { params: p, part }))
}

pub struct PartMask {
    pub params: Params,
    pub part: u8,
}

impl Operator for PartMask {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(*self, node))
    }
}

async fn run(op: PartMask, mut node: Node) -> anyhow::Result<()> {
    let p = &op.params;
    let task = p
        .task
        .clone()
        .unwrap_or_else(|| format!("{}_{}", p.kind.name(), p.kind.parts()[op.part as usize]));
    // (dataset root, label) -> whether that model is of the kind, read once per model.
    let mut of_kind: HashMap<(PathBuf, u8), bool> = HashMap::new();
    while let Some(input) = node.recv().await? {
        let frame: Frame = input.decode()?;
        let Some(scene) = p.scene.find(&frame.scene) else {
            anyhow::bail!(
                "camera/part-mask `{}`: frame {} is of scene `{}`, which params.scene ({}) does not list",
                node.id(),
                frame.index,
                frame.scene,
                p.scene.describe()
            );
        };
        let root = scene
            .parent()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let camera_dir = scene.join(p.camera.dir_name());
        let labels = read_label_png(
            &camera_dir
                .join("label")
                .join(format!("{:04}.png", frame.index)),
        )?;
        let parts = read_label_png(&parts_path(&camera_dir, frame.index))?;
        if (labels.width, labels.height) != (frame.width, frame.height)
            || (parts.width, parts.height) != (frame.width, frame.height)
        {
            anyhow::bail!(
                "scene {}: the label images of frame {} are not {}x{} like the frame",
                scene.display(),
                frame.index,
                frame.width,
                frame.height
            );
        }
        // Whether each label of this frame is an object of the kind.
        let (mut is_kind, mut seen) = ([false; 256], [false; 256]);
        for &label in &labels.data {
            if label == 0 || seen[label as usize] {
                continue;
            }
            seen[label as usize] = true;
            let known = match of_kind.get(&(root.clone(), label)) {
                Some(&known) => known,
                None => {
                    let model = label - 1;
                    let path = root
                        .join("models")
                        .join(format!("{model:03}"))
                        .join("parts.json");
                    let parts_file = read_parts(&path)
                        .with_context(|| format!("object {model} of scene {}", scene.display()))?;
                    let known = parts_file.kind == p.kind;
                    of_kind.insert((root.clone(), label), known);
                    known
                }
            };
            is_kind[label as usize] = known;
        }
        let mask: Vec<u8> = labels
            .data
            .iter()
            .zip(&parts.data)
            .map(|(&l, &part)| {
                if is_kind[l as usize] && part == op.part + 1 {
                    255
                } else {
                    0
                }
            })
            .collect();
        let message = Mask {
            scene: frame.scene.clone(),
            frame_index: frame.index,
            task: Some(task.clone()),
            width: frame.width,
            height: frame.height,
            mask,
            probability: None,
        };
        node.send("mask", &message, input.header.capture_time_ns)
            .await?;
    }
    Ok(())
}
