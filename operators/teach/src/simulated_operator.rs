//! `teach/simulated`: a simulated teacher. On the first frames that come with a ground-truth
//! mask it clicks as the standard click protocol does (first deep inside the object, then deep
//! inside the largest error, until 90 % IoU or 20 clicks), with gasflow's own click
//! segmentation, and publishes the result as a demonstration: the path `teach/web` takes with a
//! person, without one, for demos and evaluation of the whole pipeline.

use std::collections::HashMap;

use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports, now_ns,
    param_defaults, parse_params,
};
use gasflow_schemas::{Demonstration, Frame, Mask, MessageKind};
use serde::{Deserialize, Serialize};

use crate::segmenter::click_segmenter::{ImageIndex, SegmenterConfig};
use crate::segmenter::noc::{GroundTruth, THRESHOLD, iou, run_sample_from};
use crate::segmenter::raster::{ProbabilityMap, RgbImage};
use crate::web::task_name::TaskName;

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "teach/simulated",
    summary: "A simulated teacher: clicks on the first frames as the standard click protocol does (against their ground-truth masks) and publishes the segmentations as demonstrations.",
    inputs: Ports::Fixed {
        ports: &[
            PortSpec {
                name: "frame",
                kind: MessageKind::Frame,
                doc: "camera frames",
            },
            PortSpec {
                name: "truth",
                kind: MessageKind::Mask,
                doc: "the ground-truth grasp area of a frame (e.g. camera/part-mask), matched by scene and frame index",
            },
        ],
        required: &["frame", "truth"],
    },
    outputs: &[PortSpec {
        name: "demonstration",
        kind: MessageKind::Demonstration,
        doc: "one per taught frame: the click segmentation's mask and the clicks",
    }],
    params: &[
        ParamDoc::required(
            "task",
            "name",
            "mug_handle",
            "the task the demonstrations teach",
        ),
        ParamDoc::optional(
            "demonstrations",
            "integer",
            "how many frames to teach; later frames are ignored",
        ),
        ParamDoc::optional(
            "target_iou",
            "number",
            "stop clicking at this IoU with the ground truth",
        ),
        ParamDoc::optional(
            "max_clicks",
            "integer",
            "stop clicking after this many clicks",
        ),
        ParamDoc::optional(
            "segmenter",
            "mapping",
            "click segmentation constants (SegmenterConfig)",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub task: String,
    #[serde(default = "default_demonstrations")]
    pub demonstrations: usize,
    #[serde(default = "default_target_iou")]
    pub target_iou: f64,
    #[serde(default = "default_max_clicks")]
    pub max_clicks: usize,
    #[serde(default)]
    pub segmenter: SegmenterConfig,
}

fn default_demonstrations() -> usize {
    3
}

fn default_target_iou() -> f64 {
    0.9
}

fn default_max_clicks() -> usize {
    20
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    TaskName::parse(&p.task)
        .map_err(|e| ParamsError::at(params.span(), format!("params.task: {e}")))?;
    if p.demonstrations == 0 || p.max_clicks == 0 || !(0.0..=1.0).contains(&p.target_iou) {
        return Err(ParamsError::at(
            params.span(),
            "params: demonstrations and max_clicks must be at least 1, target_iou in 0..1",
        ));
    }
    Ok(Box::new(SimulatedTeacher { params: p }))
}

pub struct SimulatedTeacher {
    pub params: Params,
}

impl Operator for SimulatedTeacher {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(self.params, node))
    }
}

/// What one simulated teaching of a frame produced.
#[derive(Clone, Debug)]
pub struct Taught {
    /// 255 inside the segmentation, 0 outside, row-major.
    pub mask: Vec<u8>,
    pub clicks: Vec<gasflow_schemas::Click>,
    /// IoU with the ground truth after the last click (of the start, with no click).
    pub iou: f64,
    /// Seconds the segmenter took: indexing the image and answering every click.
    pub seconds: f64,
}

/// Where a simulated teaching starts.
#[derive(Clone, Copy, Debug)]
pub enum Start<'a> {
    /// From nothing: the first click goes deep inside the object.
    Fresh,
    /// From nothing, with a prediction of the task's model as the segmenter's prior.
    Prior(&'a ProbabilityMap),
    /// Review mode (correct-and-teach, as `POST /api/review` does): the segmentation of the
    /// prediction alone is the start; it is accepted as it is when it reaches the target, else
    /// the teacher clicks only its errors (with the prediction as the prior).
    Review(&'a ProbabilityMap),
}

fn binary(probability: &[f32]) -> Vec<u8> {
    probability
        .iter()
        .map(|&p| if p > THRESHOLD { 255 } else { 0 })
        .collect()
}

/// Clicks on `image` against `truth` (non-zero = object) with the click protocol until
/// `target_iou` or `max_clicks`, starting as `start` says; `None` for an empty truth (nothing
/// to teach).
pub fn teach_frame(
    image: &RgbImage,
    truth: &[u8],
    params: &Params,
    start: Start<'_>,
) -> Result<Option<Taught>, crate::TeachError> {
    if !truth.iter().any(|&v| v != 0) {
        return Ok(None);
    }
    let clock = std::time::Instant::now();
    let index = ImageIndex::new(image, &params.segmenter)?;
    let truth = GroundTruth {
        width: image.width as usize,
        height: image.height as usize,
        data: truth
            .iter()
            .map(|&v| if v != 0 { 255 } else { 0 })
            .collect(),
    };
    let prior = match start {
        Start::Fresh => None,
        Start::Prior(p) | Start::Review(p) => Some(p),
    };
    let mut first = vec![false; truth.width * truth.height];
    if let Start::Review(p) = start {
        let seg = index.segment(&[], Some(p)).probability.data;
        first = seg.iter().map(|&v| v > THRESHOLD).collect();
        let start_iou = iou(&first, &truth);
        if start_iou >= params.target_iou {
            return Ok(Some(Taught {
                mask: binary(&seg),
                clicks: Vec::new(),
                iou: start_iou,
                seconds: clock.elapsed().as_secs_f64(),
            }));
        }
    }
    let mut last = Vec::new();
    let run = run_sample_from(
        "frame",
        &truth,
        first,
        params.max_clicks,
        params.target_iou,
        |clicks| {
            last = index.segment(clicks, prior).probability.data;
            last.clone()
        },
    );
    Ok(Some(Taught {
        mask: binary(&last),
        clicks: run.clicks.iter().map(|&c| c.into()).collect(),
        iou: run.ious.last().copied().unwrap_or(0.0),
        seconds: clock.elapsed().as_secs_f64(),
    }))
}

type FrameKey = (String, u32);

/// Frames and masks wait here for their partner (they travel on different keys); the oldest
/// is dropped beyond this many.
const PENDING: usize = 16;

/// Drops the oldest entries beyond [`PENDING`] (a partner that never comes).
fn trim<V>(map: &mut HashMap<FrameKey, V>) {
    while map.len() > PENDING {
        let Some(oldest) = map.keys().min().cloned() else {
            return;
        };
        map.remove(&oldest);
    }
}

async fn run(p: Params, mut node: Node) -> anyhow::Result<()> {
    let mut frames: HashMap<FrameKey, Frame> = HashMap::new();
    let mut truths: HashMap<FrameKey, Mask> = HashMap::new();
    let mut taught = 0usize;
    while let Some(input) = node.recv().await? {
        if taught >= p.demonstrations {
            continue; // drain until the inputs close
        }
        let key = if input.port == "frame" {
            let f: Frame = input.decode()?;
            let key = (f.scene.clone(), f.index);
            frames.insert(key.clone(), f);
            key
        } else {
            let m: Mask = input.decode()?;
            let key = (m.scene.clone(), m.frame_index);
            truths.insert(key.clone(), m);
            key
        };
        trim(&mut frames);
        trim(&mut truths);
        if !(frames.contains_key(&key) && truths.contains_key(&key)) {
            continue;
        }
        let frame = frames.remove(&key).expect("checked above");
        let truth = truths.remove(&key).expect("checked above");
        if (truth.width, truth.height) != (frame.width, frame.height) {
            tracing::warn!(node = %node.id(), frame = frame.index,
                "truth is {}x{}, frame {}x{}: skipped", truth.width, truth.height, frame.width, frame.height);
            continue;
        }
        let image = RgbImage::new(frame.width, frame.height, frame.rgb.to_vec())?;
        let params = p.clone();
        let (image, result) = tokio::task::spawn_blocking(move || {
            let r = teach_frame(&image, &truth.mask, &params, Start::Fresh);
            (image, r)
        })
        .await?;
        let result = result?;
        let Some(t) = result else {
            tracing::info!(node = %node.id(), frame = frame.index, "no grasp area in the truth: not taught");
            continue;
        };
        tracing::info!(node = %node.id(), frame = frame.index, clicks = t.clicks.len(), iou = t.iou, "taught");
        let demo = Demonstration {
            task: p.task.clone(),
            id: format!("simulated-{}-{}", frame.scene, frame.index),
            scene: frame.scene.clone(),
            frame_index: frame.index,
            width: frame.width,
            height: frame.height,
            rgb: image.data,
            mask: t.mask,
            clicks: t.clicks,
            accepted_ns: now_ns(),
        };
        node.send("demonstration", &demo, input.header.capture_time_ns)
            .await?;
        taught += 1;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> Params {
        serde_json::from_str(r#"{"task": "grip"}"#).unwrap()
    }

    /// A red bar on grey and its truth.
    fn bar() -> (RgbImage, Vec<u8>) {
        let (w, h) = (64u32, 48u32);
        let mut data = Vec::new();
        let mut truth = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let inside = (20..44).contains(&x) && (16..32).contains(&y);
                data.extend_from_slice(if inside {
                    &[200, 30, 30]
                } else {
                    &[90, 90, 90]
                });
                truth.push(if inside { 255 } else { 0 });
            }
        }
        (RgbImage::new(w, h, data).unwrap(), truth)
    }

    #[test]
    fn clicks_until_the_target_on_a_clear_object() {
        // The protocol reaches 90 % IoU in a few clicks.
        let (image, truth) = bar();
        let (w, h) = (image.width, image.height);
        let t = teach_frame(&image, &truth, &params(), Start::Fresh)
            .unwrap()
            .expect("taught");
        assert!(t.iou >= 0.9, "IoU {}", t.iou);
        assert!(!t.clicks.is_empty() && t.clicks.len() <= 20);
        assert!(t.clicks[0].positive, "the first click is on the object");
        assert_eq!(t.mask.len(), (w * h) as usize);
        assert!(t.mask.iter().all(|&v| v == 0 || v == 255));
        // An empty truth has nothing to teach.
        assert!(
            teach_frame(&image, &vec![0; truth.len()], &params(), Start::Fresh)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn review_accepts_a_good_prediction_without_a_click_and_corrects_a_bad_one() {
        let (image, truth) = bar();
        let map = |p: &dyn Fn(usize) -> f32| ProbabilityMap {
            width: image.width,
            height: image.height,
            data: (0..truth.len()).map(p).collect(),
        };
        let right = map(&|i| if truth[i] > 0 { 0.95 } else { 0.05 });
        let t = teach_frame(&image, &truth, &params(), Start::Review(&right))
            .unwrap()
            .unwrap();
        assert!(
            t.clicks.is_empty() && t.iou >= 0.9,
            "{} clicks, IoU {}",
            t.clicks.len(),
            t.iou
        );
        // As a prior only, the teacher still starts with a click.
        let t = teach_frame(&image, &truth, &params(), Start::Prior(&right))
            .unwrap()
            .unwrap();
        assert!(!t.clicks.is_empty() && t.iou >= 0.9);
        // A prediction of nothing is corrected by clicks, the first one on the object.
        let nothing = map(&|_| 0.0);
        let t = teach_frame(&image, &truth, &params(), Start::Review(&nothing))
            .unwrap()
            .unwrap();
        assert!(t.clicks[0].positive && t.iou >= 0.9, "IoU {}", t.iou);
    }
}
