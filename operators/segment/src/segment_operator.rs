//! `fewshot/segment`: adapts a meta-trained U-Net to the demonstrations of a task (again each
//! time one arrives) and predicts the grasp area on every frame once the task is adapted,
//! with outlier elimination. The masks carry the per-pixel probability.

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::PathBuf;

use anyhow::Context;
use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports, Request,
    now_ns, param_defaults, parse_params,
};
use gasflow_schemas::{AdaptationStatus, Demonstration, Frame, Mask, MessageKind};
use image::{GrayImage, RgbImage};
use serde::{Deserialize, Serialize};

use gasflow_fewshot::Device;
use gasflow_fewshot::adapt::{AdaptedModel, MetaModel};
use gasflow_fewshot::checkpoint::checkpoint_path;

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "fewshot/segment",
    summary: "Adapts a meta-trained U-Net to a task's demonstrations (in the background) and predicts its grasp area on every frame; also on demand at gasflow/<dataflow>/<node>/rpc/predict (a frame in, a mask out).",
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
    outputs: &[
        PortSpec {
            name: "mask",
            kind: MessageKind::Mask,
            doc: "the predicted grasp area with its probability, per frame",
        },
        PortSpec {
            name: "status",
            kind: MessageKind::AdaptationStatus,
            doc: "per task: adapting, adapted (steps, loss, seconds) or failed (why); e.g. for teach/web's task picker",
        },
    ],
    params: &[
        ParamDoc::required(
            "checkpoint",
            "path",
            "models/parts-w256",
            "a meta-checkpoint file or a `gasflow train` run directory",
        ),
        ParamDoc::optional(
            "task",
            "name",
            "which task to predict; without it, the task of the latest demonstration",
        ),
        ParamDoc::optional(
            "shots",
            "integer",
            "adapt on at most the newest this many demonstrations",
        ),
        ParamDoc::optional(
            "min_shots",
            "integer",
            "wait for this many demonstrations of a task before its first adaptation (or for the inputs to end), so that no frame is predicted by a model of fewer shots",
        ),
        ParamDoc::optional(
            "wait_frames",
            "integer",
            "frames kept while the task has no model yet, oldest dropped first; all are predicted once it has one",
        ),
        ParamDoc::optional(
            "steps",
            "integer",
            "inner steps of the adaptation; without it, the steps `gasflow tune` chose for the number of demonstrations (the run's adaptation.json), else the run's test-time inner steps (60 in the paper)",
        ),
        ParamDoc::optional(
            "image_size",
            "pixels",
            "the side frames are resized to; without it, the run's test image size (360 in the paper)",
        ),
        ParamDoc::optional(
            "outlier_elimination",
            "bool",
            "drop components under 50 % of the largest",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub checkpoint: PathBuf,
    #[serde(default)]
    pub task: Option<String>,
    #[serde(default = "default_shots")]
    pub shots: usize,
    #[serde(default = "one")]
    pub min_shots: usize,
    #[serde(default = "one")]
    pub wait_frames: usize,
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

fn one() -> usize {
    1
}

fn yes() -> bool {
    true
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    if p.shots == 0
        || p.min_shots == 0
        || p.wait_frames == 0
        || p.steps == Some(0)
        || p.image_size == Some(0)
    {
        return Err(ParamsError::at(
            params.span(),
            "params: shots, min_shots, wait_frames, steps and image_size must be at least 1",
        ));
    }
    if p.min_shots > p.shots {
        return Err(ParamsError::at(
            params.span(),
            format!(
                "params.min_shots ({}) cannot exceed shots ({}): the adaptation would never start",
                p.min_shots, p.shots
            ),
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

/// An adaptation running on a blocking thread; the meta-model comes back with its result.
struct Adapting {
    task: String,
    shots: usize,
    started: std::time::Instant,
    handle: tokio::task::JoinHandle<(
        MetaModel,
        Result<AdaptedModel, gasflow_fewshot::FewshotError>,
    )>,
}

/// The operator's state between inputs: demonstrations per task, adapted models, the
/// adaptation in flight, and the newest frames waiting for a first model (frames and
/// demonstrations come on different keys, so their relative order is not guaranteed).
struct State {
    params: Params,
    /// `None` while an adaptation holds it.
    meta: Option<MetaModel>,
    demos: HashMap<String, Vec<(RgbImage, GrayImage)>>,
    adapted: HashMap<String, AdaptedModel>,
    active: Option<String>,
    adapting: Option<Adapting>,
    /// The task whose demonstration came last during the running adaptation: adapted next.
    stale: Option<String>,
    /// The newest frames (at most `wait_frames`, oldest first) that arrived while the active
    /// task had no model yet.
    waiting: VecDeque<(Frame, u64)>,
    /// The (task, id) of every demonstration taken: one sent again (teach/web replays its
    /// store when it restarts) is not counted twice.
    seen: HashSet<(String, String)>,
}

impl State {
    /// Starts adapting `task` on its newest demonstrations, unless an adaptation is running
    /// (then the task is adapted again as soon as that one ends). The status to publish when
    /// one started.
    fn adapt_soon(&mut self, task: String) -> Option<AdaptationStatus> {
        if self.adapting.is_some() {
            self.stale = Some(task);
            return None;
        }
        let list = self.demos.get(&task)?;
        let (images, masks): (Vec<RgbImage>, Vec<GrayImage>) = list.iter().cloned().unzip();
        let m = self
            .meta
            .take()
            .expect("no adaptation runs, so the meta-model is here");
        let shots = images.len();
        let handle = tokio::task::spawn_blocking(move || {
            let r = m.adapt(&images, &masks);
            (m, r)
        });
        let status = AdaptationStatus::adapting(task.clone(), shots as u32, now_ns());
        self.adapting = Some(Adapting {
            task,
            shots,
            started: std::time::Instant::now(),
            handle,
        });
        Some(status)
    }
}

/// Publishes an adaptation status on `status`.
async fn send_status(node: &Node, status: Option<AdaptationStatus>) -> anyhow::Result<()> {
    if let Some(status) = status {
        node.send("status", &status, now_ns()).await?;
    }
    Ok(())
}

async fn run(p: Params, mut node: Node) -> anyhow::Result<()> {
    let path = checkpoint_path(&p.checkpoint);
    let (load_path, steps, image_size) = (path.clone(), p.steps, p.image_size);
    let meta = tokio::task::spawn_blocking(move || {
        MetaModel::load(&load_path, steps, image_size, Device::flex())
    })
    .await?
    .with_context(|| {
        format!(
            "fewshot/segment: cannot load the meta-checkpoint {}",
            path.display()
        )
    })?;
    let mut state = State {
        active: p.task.clone(),
        params: p,
        meta: Some(meta),
        demos: HashMap::new(),
        adapted: HashMap::new(),
        adapting: None,
        stale: None,
        waiting: VecDeque::new(),
        seen: HashSet::new(),
    };
    let rpc = node.declare_rpc("predict").await?;
    let mut inputs_open = true;
    while inputs_open || state.adapting.is_some() {
        tokio::select! {
            done = async { (&mut state.adapting.as_mut().expect("guarded").handle).await },
                if state.adapting.is_some() => {
                let job = state.adapting.take().expect("guarded");
                let (m, result) = done?;
                state.meta = Some(m);
                finish_adaptation(&mut state, &node, job, result).await?;
                if let Some(next) = state.stale.take() {
                    let status = state.adapt_soon(next);
                    send_status(&node, status).await?;
                }
            }
            request = rpc.recv() => {
                if let Some(request) = request {
                    answer(&mut state, request).await;
                }
            }
            input = node.recv(), if inputs_open => {
                let Some(input) = input? else {
                    inputs_open = false;
                    // Fewer than `min_shots` demonstrations came: adapt on those there are.
                    if let Some(task) = state.active.clone()
                        && !state.adapted.contains_key(&task)
                        && state.adapting.is_none()
                        && state.demos.contains_key(&task)
                    {
                        let status = state.adapt_soon(task);
                        send_status(&node, status).await?;
                    }
                    continue;
                };
                if input.port == "demonstration" {
                    let d: Demonstration = input.decode()?;
                    if state.params.task.as_ref().is_some_and(|t| *t != d.task) {
                        continue;
                    }
                    if !state.seen.insert((d.task.clone(), d.id.clone())) {
                        tracing::debug!(node = %node.id(), task = %d.task, id = %d.id, "demonstration already taken: skipped");
                        continue;
                    }
                    let (Some(rgb), Some(mask)) = (
                        RgbImage::from_raw(d.width, d.height, d.rgb),
                        GrayImage::from_raw(d.width, d.height, d.mask),
                    ) else {
                        continue; // sizes are checked when decoding
                    };
                    // A demonstration that cannot be learned from (an empty mask) is refused
                    // on arrival, so it never spoils the task's later adaptations.
                    if let Err(e) = gasflow_fewshot::task::check_pair(&d.task, 0, &rgb, &mask) {
                        tracing::warn!(node = %node.id(), task = %d.task, id = %d.id, "demonstration refused: {e}");
                        let shots = state.demos.get(&d.task).map_or(0, Vec::len) as u32;
                        let why = format!("demonstration `{}` refused: {e}", d.id);
                        send_status(&node, Some(AdaptationStatus::failed(&d.task, shots, why, now_ns()))).await?;
                        continue;
                    }
                    let list = state.demos.entry(d.task.clone()).or_default();
                    list.push((rgb, mask));
                    if list.len() > state.params.shots {
                        list.remove(0);
                    }
                    state.active = Some(d.task.clone());
                    // The first adaptation waits for `min_shots` demonstrations.
                    let first = !state.adapted.contains_key(&d.task);
                    if first && list.len() < state.params.min_shots {
                        continue;
                    }
                    let status = state.adapt_soon(d.task);
                    send_status(&node, status).await?;
                    continue;
                }
                let frame: Frame = input.decode()?;
                let capture = input.header.capture_time_ns;
                // Without a model yet, the newest `wait_frames` frames wait for the first one.
                match state.active.as_ref() {
                    Some(task) if state.adapted.contains_key(task) => {
                        predict_and_send(&mut state, &node, frame, capture).await?;
                    }
                    _ => {
                        if state.waiting.len() == state.params.wait_frames {
                            state.waiting.pop_front();
                        }
                        state.waiting.push_back((frame, capture));
                    }
                }
            }
        }
    }
    while let Some((frame, capture)) = state.waiting.pop_front() {
        predict_and_send(&mut state, &node, frame, capture).await?;
    }
    Ok(())
}

/// Keeps a finished adaptation's model (or logs why it failed, keeping the previous one), and
/// predicts the frames that were waiting for it.
async fn finish_adaptation(
    state: &mut State,
    node: &Node,
    job: Adapting,
    result: Result<AdaptedModel, gasflow_fewshot::FewshotError>,
) -> anyhow::Result<()> {
    let seconds = job.started.elapsed().as_secs_f32();
    let shots = job.shots as u32;
    let status = match result {
        Ok(model) => {
            tracing::info!(node = %node.id(), task = %job.task, shots, seconds, "adapted");
            let loss = Some(model.last_loss).filter(|l| l.is_finite());
            let steps = model.steps as u32;
            state.adapted.insert(job.task.clone(), model);
            AdaptationStatus::adapted(&job.task, shots, steps, loss, Some(seconds), now_ns())
        }
        Err(e) => {
            tracing::error!(node = %node.id(), task = %job.task, shots,
                "adaptation failed, keeping the previous model: {e}");
            AdaptationStatus::failed(&job.task, shots, e.to_string(), now_ns())
        }
    };
    send_status(node, Some(status)).await?;
    let ready = state
        .active
        .as_ref()
        .is_some_and(|t| state.adapted.contains_key(t));
    while ready && let Some((frame, capture)) = state.waiting.pop_front() {
        predict_and_send(state, node, frame, capture).await?;
    }
    Ok(())
}

/// Predicts the active task's grasp area on `frame` and publishes it on `mask`.
async fn predict_and_send(
    state: &mut State,
    node: &Node,
    frame: Frame,
    capture_time_ns: u64,
) -> anyhow::Result<()> {
    let Some(task) = state.active.clone() else {
        return Ok(());
    };
    match predict_frame(state, &task, frame).await {
        Some(Ok(message)) => {
            node.send("mask", &message, capture_time_ns).await?;
        }
        Some(Err(e)) => tracing::warn!(node = %node.id(), task = %task, "frame skipped: {e:#}"),
        None => {}
    }
    Ok(())
}

/// The mask message for `frame` from `task`'s adapted model; `None` when it has none.
async fn predict_frame(
    state: &mut State,
    task: &str,
    frame: Frame,
) -> Option<anyhow::Result<Mask>> {
    let model = state.adapted.remove(task)?;
    let Some(rgb) = RgbImage::from_raw(frame.width, frame.height, frame.rgb.to_vec()) else {
        state.adapted.insert(task.to_string(), model);
        return Some(Err(anyhow::anyhow!(
            "frame {}: RGB does not fill {}x{}",
            frame.index,
            frame.width,
            frame.height
        )));
    };
    let elim = state.params.outlier_elimination;
    let joined = tokio::task::spawn_blocking(move || {
        let r = model.predict_one(rgb, elim);
        (model, r)
    })
    .await;
    let (model, prediction) = match joined {
        Ok(v) => v,
        Err(e) => return Some(Err(anyhow::anyhow!("prediction thread failed: {e}"))),
    };
    state.adapted.insert(task.to_string(), model);
    let prediction = match prediction {
        Ok(p) => p,
        Err(e) => return Some(Err(e.into())),
    };
    Some(Ok(Mask {
        scene: frame.scene.clone(),
        frame_index: frame.index,
        task: Some(task.to_string()),
        width: frame.width,
        height: frame.height,
        mask: prediction.mask.into_raw(),
        probability: Some(
            prediction
                .probability
                .iter()
                .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect(),
        ),
    }))
}

/// Answers `rpc/predict`: the payload is a frame message; the selector's `task` parameter
/// picks the task (default the active one). The reply is a mask message, or an error text.
async fn answer(state: &mut State, request: Request) {
    let result: anyhow::Result<Mask> = async {
        let frame: Frame = request
            .decode()
            .context("send a frame message as the query's payload")?;
        let task = request.param("task").or_else(|| state.active.clone());
        let task = task.ok_or_else(|| {
            anyhow::anyhow!("no task: pass `?task=NAME` or send a demonstration first")
        })?;
        match predict_frame(state, &task, frame).await {
            Some(r) => r,
            None => {
                let mut known: Vec<&String> = state.adapted.keys().collect();
                known.sort();
                Err(anyhow::anyhow!(
                    "task `{task}` is not adapted yet (adapted: {known:?}; adapting now: {:?})",
                    state.adapting.as_ref().map(|a| &a.task)
                ))
            }
        }
    }
    .await;
    let sent = match result {
        Ok(mask) => request.reply(&mask).await,
        Err(e) => request.reply_err(format!("{e:#}")).await,
    };
    if let Err(e) = sent {
        tracing::warn!("fewshot/segment: cannot answer a prediction query: {e}");
    }
}
