//! `fewshot/segment`: adapts a meta-trained U-Net to the demonstrations of a task (again each
//! time one arrives) and predicts the grasp area on every frame once the task is adapted,
//! with outlier elimination. The masks carry the per-pixel probability.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::Context;
use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamsError, PortSpec, Ports, parse_params,
};
use gasflow_schemas::{Demonstration, Frame, Mask, MessageKind};
use image::{GrayImage, RgbImage};
use serde::Deserialize;

use crate::adapt::{AdaptConfig, AdaptedModel, adapt};
use crate::checkpoint::{self, checkpoint_path};
use crate::outlier::eliminate_outliers;
use crate::{Device, InnerAdam, UNet};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "fewshot/segment",
    summary: "Adapts a meta-trained U-Net to a task's demonstrations and predicts its grasp area on every frame.",
    inputs: Ports::Fixed {
        ports: &[
            PortSpec {
                name: "frame",
                kind: MessageKind::Frame,
                doc: "frames to predict on (RGB is used)",
            },
            PortSpec {
                name: "demonstration",
                kind: MessageKind::Demonstration,
                doc: "accepted masks of a task (e.g. from teach/web)",
            },
        ],
        required: &["frame", "demonstration"],
    },
    outputs: &[PortSpec {
        name: "mask",
        kind: MessageKind::Mask,
        doc: "the predicted grasp area with its probability, per frame",
    }],
    params_doc: &[
        "checkpoint (path, required): a meta-checkpoint file or a `gasflow train` run directory",
        "task (name, default the task of the latest demonstration): which task to predict",
        "shots (integer, default 10): adapt on at most the newest this many demonstrations",
        "steps (integer, default the run's test-time inner steps, 60 in the paper)",
        "image_size (pixels, default the run's test image size, 360 in the paper)",
        "outlier_elimination (bool, default true): drop components under 50 % of the largest",
    ],
    source: false,
    build,
};

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub checkpoint: PathBuf,
    #[serde(default)]
    pub task: Option<String>,
    #[serde(default = "default_shots")]
    pub shots: usize,
    #[serde(default)]
    pub steps: Option<usize>,
    #[serde(default)]
    pub image_size: Option<u32>,
    #[serde(default = "yes")]
    pub outlier_elimination: bool,
}

fn default_shots() -> usize {
    10
}

fn yes() -> bool {
    true
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    if p.shots == 0 || p.steps == Some(0) || p.image_size == Some(0) {
        return Err(ParamsError::at(
            params.span(),
            "params: shots, steps and image_size must be at least 1",
        ));
    }
    Ok(Box::new(Segment { params: p }))
}

pub struct Segment {
    pub params: Params,
}

impl Operator for Segment {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(self.params, node))
    }
}

struct Meta {
    model: UNet,
    adam: InnerAdam,
    config: AdaptConfig,
    device: Device,
}

async fn run(p: Params, mut node: Node) -> anyhow::Result<()> {
    let path = checkpoint_path(&p.checkpoint);
    let (params, load_path) = (p.clone(), path.clone());
    let meta = tokio::task::spawn_blocking(move || -> anyhow::Result<Meta> {
        let device = Device::flex();
        let loaded = checkpoint::load(&load_path, &device)?;
        let mut config = AdaptConfig::test_of(&loaded.config.reptile);
        config.steps = params.steps.unwrap_or(config.steps);
        config.image_size = params.image_size.unwrap_or(config.image_size);
        Ok(Meta {
            model: loaded.model,
            adam: loaded.adam,
            config,
            device,
        })
    })
    .await?
    .with_context(|| {
        format!(
            "fewshot/segment: cannot load the meta-checkpoint {}",
            path.display()
        )
    })?;
    // Models move into the blocking tasks that use them and come back with the result.
    let mut meta = Some(meta);
    let mut demos: HashMap<String, Vec<(RgbImage, GrayImage)>> = HashMap::new();
    let mut adapted: HashMap<String, AdaptedModel> = HashMap::new();
    let mut active = p.task.clone();
    while let Some(input) = node.recv().await? {
        if input.port == "demonstration" {
            let d: Demonstration = input.decode()?;
            if p.task.as_ref().is_some_and(|t| *t != d.task) {
                continue;
            }
            let (Some(rgb), Some(mask)) = (
                RgbImage::from_raw(d.width, d.height, d.rgb.clone()),
                GrayImage::from_raw(d.width, d.height, d.mask.clone()),
            ) else {
                continue; // sizes are checked when decoding; unreachable in practice
            };
            let list = demos.entry(d.task.clone()).or_default();
            list.push((rgb, mask));
            if list.len() > p.shots {
                list.remove(0);
            }
            let (images, masks): (Vec<RgbImage>, Vec<GrayImage>) = list.iter().cloned().unzip();
            let m = meta.take().expect("the meta-model is back after every use");
            let (m, model) = tokio::task::spawn_blocking(move || {
                let r = adapt(
                    &m.model,
                    m.adam.clone(),
                    &images,
                    &masks,
                    &m.config,
                    &m.device,
                );
                (m, r)
            })
            .await?;
            meta = Some(m);
            let model =
                model.with_context(|| format!("fewshot/segment: adapting to task `{}`", d.task))?;
            tracing::info!(node = %node.id(), task = %d.task, shots = list.len(), "adapted");
            adapted.insert(d.task.clone(), model);
            active = Some(d.task);
            continue;
        }
        let Some(task) = active.clone() else { continue };
        let Some(model) = adapted.remove(&task) else {
            continue;
        };
        let frame: Frame = input.decode()?;
        let Some(rgb) = RgbImage::from_raw(frame.width, frame.height, frame.rgb.to_vec()) else {
            continue;
        };
        let elim = p.outlier_elimination;
        let (model, prediction) = tokio::task::spawn_blocking(move || {
            let r = model.predict(&[rgb]);
            (model, r)
        })
        .await?;
        adapted.insert(task.clone(), model);
        let prediction = prediction?.remove(0);
        let mask = if elim {
            eliminate_outliers(&prediction.mask, 0.5)
        } else {
            prediction.mask
        };
        let message = Mask {
            scene: frame.scene.clone(),
            frame_index: frame.index,
            task: Some(task),
            width: frame.width,
            height: frame.height,
            mask: mask.into_raw(),
            probability: Some(
                prediction
                    .probability
                    .iter()
                    .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                    .collect(),
            ),
        };
        node.send("mask", &message, input.header.capture_time_ns)
            .await?;
    }
    Ok(())
}
