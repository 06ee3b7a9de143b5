//! `metatrain/coordinator`: holds the meta-weights of a Reptile run and spreads each
//! meta-batch's tasks over the live `metatrain/worker`s. Per iteration it plans the tasks (as
//! `gasflow train` does), serves the weight version once per worker at `rpc/weights`, sends
//! each task to an idle worker, re-assigns the tasks of workers that die or overrun
//! `task_timeout_s`, averages the adapted weights in task order and takes the outer step.
//! Validation, checkpoints, the log and `until` are `gasflow train`'s; a stop (Ctrl-C) keeps
//! the last finished iteration in the checkpoint, and `resume: true` continues from it. Each
//! iteration goes out on `progress` (`gasflow run` draws its progress bar from it).

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use gasflow_fewshot::adam::InnerAdam;
use gasflow_fewshot::checkpoint;
use gasflow_fewshot::device;
use gasflow_fewshot::reptile::{InnerAdamState, MetaLearner, TaskOutcome, TaskSource};
use gasflow_fewshot::run_log::{LogLine, RunLog, validation_miou};
use gasflow_fewshot::shard_tasks::ShardTasks;
use gasflow_fewshot::weight_blob::BlobDtype;
use gasflow_fewshot::weights::{Selection, Weights};
use gasflow_node::{
    Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec, Ports, now_ns,
    param_defaults, parse_params,
};
use gasflow_schemas::{MessageKind, MetaTask, MetaTaskResult, TrainProgress, keys};
use rand::Rng;
use serde::{Deserialize, Serialize};
use zenoh::sample::SampleKind;

use crate::dispatch::{Accepted, Dispatch};
use crate::exchange::{adam_blob, first_non_finite, outcome_of, weights_message};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "metatrain/coordinator",
    summary: "Reptile meta-training spread over metatrain/worker nodes: plans each iteration, serves the weights, assigns tasks to live workers (re-assigning those of dead or slow ones), averages, steps, validates and checkpoints like `gasflow train`.",
    inputs: Ports::Fixed {
        ports: &[],
        required: &[],
    },
    outputs: &[PortSpec {
        name: "progress",
        kind: MessageKind::TrainProgress,
        doc: "one message per iteration (loss, validation mIoU, live workers); its end tells the workers the run is over",
    }],
    params: &[
        ParamDoc::required(
            "shards",
            "path",
            "data/gas",
            "the GAS shard directory (`gasflow dataset gas`): `train` tasks are drawn from it, `val` tasks validate",
        ),
        ParamDoc::required(
            "out",
            "path",
            "runs/metatrain",
            "the run directory: checkpoint.safetensors, config.json and train-log.jsonl, as `gasflow train` writes them",
        ),
        ParamDoc::optional(
            "config",
            "path",
            "the training config JSON (`gasflow train --config`); without it, the paper's settings",
        ),
        ParamDoc::optional(
            "resume",
            "bool",
            "continue the run in `out` from its checkpoint (a new run refuses a directory that holds one)",
        ),
        ParamDoc::optional(
            "until",
            "integer",
            "stop (with a checkpoint) at this iteration instead of the config's last",
        ),
        ParamDoc::optional(
            "task_timeout_s",
            "number (s)",
            "a task not answered within this time goes to another worker",
        ),
        ParamDoc::optional(
            "worker_wait_s",
            "number (s)",
            "how long the run may have no live worker before it stops with an error",
        ),
        ParamDoc::optional(
            "min_workers",
            "integer",
            "workers that must be live before the first iteration starts (default 1); the start waits up to `worker_wait_s` for them, so that a fixed fleet shares the run from its first iteration",
        ),
        ParamDoc::optional(
            "wire",
            "f32 | f16 | bf16",
            "number format of weights between coordinator and workers (f32 is exact; the half formats halve the weights' bytes and send the workers' changes, not their weights)",
        ),
        ParamDoc::optional(
            "device",
            "flex | wgpu | cuda[:N]",
            "where the coordinator validates and steps",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: true,
    build,
};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub shards: PathBuf,
    pub out: PathBuf,
    #[serde(default)]
    pub config: Option<PathBuf>,
    #[serde(default)]
    pub resume: bool,
    #[serde(default)]
    pub until: Option<u64>,
    #[serde(default = "default_task_timeout")]
    pub task_timeout_s: f64,
    #[serde(default = "default_worker_wait")]
    pub worker_wait_s: f64,
    #[serde(default = "default_min_workers")]
    pub min_workers: usize,
    #[serde(default)]
    pub wire: BlobDtype,
    #[serde(default = "default_device")]
    pub device: String,
}

fn default_task_timeout() -> f64 {
    600.0
}

fn default_worker_wait() -> f64 {
    60.0
}

fn default_min_workers() -> usize {
    1
}

fn default_device() -> String {
    "flex".into()
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    crate::check_params(
        params,
        &p.device,
        &[
            ("task_timeout_s", p.task_timeout_s),
            ("worker_wait_s", p.worker_wait_s),
        ],
    )?;
    if p.min_workers == 0 {
        return Err(ParamsError::at(
            params.span(),
            "params.min_workers: must be at least 1 (a run needs a worker)",
        ));
    }
    Ok(Box::new(Coordinator { params: p }))
}

pub struct Coordinator {
    pub params: Params,
}

impl Operator for Coordinator {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(self.params, node))
    }
}

/// The learner between iterations, and what a stop needs to checkpoint the last finished one.
struct Shared {
    learner: MetaLearner,
    /// The random stream at the start of the running (or next) iteration, before its plan.
    rng_before: rand_chacha::ChaCha8Rng,
    /// The checkpoint holds everything finished.
    saved: bool,
}

/// Saves the last finished iteration if the coordinator stops (Ctrl-C, an error) with
/// unsaved iterations: the running iteration's planning is undone first.
struct StopGuard {
    shared: Arc<Mutex<Shared>>,
    out: PathBuf,
}

impl Drop for StopGuard {
    fn drop(&mut self) {
        let Ok(mut s) = self.shared.lock() else {
            return;
        };
        if s.saved {
            return;
        }
        s.learner.rng = s.rng_before.clone();
        match checkpoint::save(&s.learner, &self.out) {
            Ok(_) => eprintln!(
                "stopped: checkpoint at iteration {} in {}; continue with `resume: true`",
                s.learner.iteration,
                self.out.display()
            ),
            Err(e) => eprintln!("stopped, and the checkpoint could not be saved: {e}"),
        }
    }
}

/// The weights being served: their version and the encoded `meta_weights` message.
type Served = Arc<RwLock<Option<(u64, bytes::Bytes)>>>;

/// The live workers, kept by a liveliness subscriber.
type Live = Arc<Mutex<BTreeSet<String>>>;

async fn run(params: Params, node: Node) -> anyhow::Result<()> {
    let device = device::parse(&params.device).map_err(anyhow::Error::msg)?;
    let session = node
        .session()
        .context("the coordinator needs a Zenoh session")?
        .clone();
    let dataflow = node.dataflow().to_string();
    let me = node.id().to_string();

    // One coordinator per dataflow and node id.
    let lock_key = format!("{}/lock", keys::liveliness(&dataflow, &me));
    let others = session
        .liveliness()
        .get(&lock_key)
        .timeout(Duration::from_secs(1))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    if others.recv_async().await.is_ok() {
        bail!(
            "another coordinator `{me}` of dataflow `{dataflow}` is running: stop it first (two would train one run twice)"
        );
    }
    let _lock = session
        .liveliness()
        .declare_token(&lock_key)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let (learner, train, val, digest) = {
        let p = params.clone();
        let device = device.clone();
        tokio::task::spawn_blocking(move || -> anyhow::Result<_> {
            let learner = checkpoint::open_run(&p.out, p.config.as_deref(), p.resume, &device)
                .map_err(|e| match e {
                    checkpoint::OpenRunError::Exists(_) => {
                        anyhow::anyhow!("{e}: set `resume: true`, or another `out`")
                    }
                    other => anyhow::Error::from(other),
                })?;
            std::fs::create_dir_all(&p.out)
                .with_context(|| format!("creating {}", p.out.display()))?;
            let manifest = gasflow_datasets::gas::shards::read_manifest(&p.shards)
                .with_context(|| format!("shards {}", p.shards.display()))?;
            let train = ShardTasks::open(&p.shards, Some("train"))?;
            if train.is_empty() {
                bail!("{}: no `train` tasks", p.shards.display());
            }
            let val = ShardTasks::open(&p.shards, Some("val"))?;
            Ok((learner, train, val, manifest.split_digest("train")))
        })
        .await??
    };
    let config = learner.config.clone();
    let r = config.reptile.clone();
    let total = r.iterations;
    let stop_at = params.until.unwrap_or(total).min(total);
    let run_id = format!("{:016x}", rand::rng().random::<u64>());
    let mut log = RunLog::open(&params.out, learner.iteration)?;
    let shared = Arc::new(Mutex::new(Shared {
        rng_before: learner.rng.clone(),
        learner,
        saved: true,
    }));
    let _guard = StopGuard {
        shared: shared.clone(),
        out: params.out.clone(),
    };

    let served: Served = Arc::new(RwLock::new(None));
    let served_bytes = Arc::new(AtomicU64::new(0));
    let weights_rpc = node.declare_rpc("weights").await?;
    let serve = {
        let served = served.clone();
        let served_bytes = served_bytes.clone();
        tokio::spawn(async move {
            while let Some(request) = weights_rpc.recv().await {
                let wanted = request.param("version").and_then(|v| v.parse::<u64>().ok());
                let current = served.read().expect("lock").clone();
                match current {
                    Some((version, bytes)) if wanted.is_none_or(|w| w == version) => {
                        served_bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
                        let _ = request.reply_encoded(bytes).await;
                    }
                    Some((version, _)) => {
                        let _ = request
                            .reply_err(format!(
                                "weight version {} is gone: the run is at {version}",
                                wanted.unwrap_or_default()
                            ))
                            .await;
                    }
                    None => {
                        let _ = request.reply_err("no weights yet").await;
                    }
                }
            }
        })
    };
    let live: Live = Arc::new(Mutex::new(BTreeSet::new()));
    let watch = {
        let live = live.clone();
        let subscriber = session
            .liveliness()
            .declare_subscriber(keys::workers_all(&dataflow, &me))
            .history(true)
            .await
            .map_err(|e| anyhow::anyhow!("watching workers: {e}"))?;
        let (dataflow, me) = (dataflow.clone(), me.clone());
        tokio::spawn(async move {
            while let Ok(sample) = subscriber.recv_async().await {
                let key = sample.key_expr().as_str();
                if let Some(w) = keys::instance_of_worker(&dataflow, &me, key) {
                    let mut live = live.lock().expect("lock");
                    match sample.kind() {
                        SampleKind::Put => live.insert(w.to_string()),
                        SampleKind::Delete => live.remove(w),
                    };
                }
            }
        })
    };

    let ctx = Iteration {
        session: session.clone(),
        dataflow: dataflow.clone(),
        me: me.clone(),
        run: run_id.clone(),
        live: live.clone(),
        task_timeout: Duration::from_secs_f64(params.task_timeout_s),
        worker_wait: Duration::from_secs_f64(params.worker_wait_s),
        device: device.clone(),
    };
    wait_for_workers(&live, params.min_workers, ctx.worker_wait).await?;
    let started = Instant::now();
    let train = Arc::new(train);
    let val = Arc::new(val);
    let result = async {
        loop {
            let (plan, message) = {
                let mut s = shared.lock().expect("lock");
                if s.learner.iteration >= stop_at {
                    break;
                }
                s.rng_before = s.learner.rng.clone();
                let plan = s.learner.plan_iteration(train.len());
                let message = weights_message(&run_id, &s.learner, &digest, params.wire);
                (plan, message)
            };
            let iteration_started = Instant::now();
            *served.write().expect("lock") = Some((
                plan.iteration,
                bytes::Bytes::from(gasflow_schemas::encode(&message)),
            ));
            let (theta, adam, carried) = {
                let s = shared.lock().expect("lock");
                (
                    Weights::of(&s.learner.model, Selection::Parameters),
                    s.learner.adam.clone(),
                    s.learner.config.reptile.inner_adam_state == InnerAdamState::Carried,
                )
            };
            let served_before = served_bytes.load(Ordering::Relaxed);
            let (outcomes, adam, cost) = ctx.run(&plan, &theta, adam, carried).await?;
            let bytes = cost.bytes + served_bytes.load(Ordering::Relaxed) - served_before;
            let (done, stats) = {
                let mut s = shared.lock().expect("lock");
                s.saved = false;
                let stats = s.learner.finish_iteration(&outcomes, adam);
                // A stop from here on keeps this iteration: the stream is the next one's.
                s.rng_before = s.learner.rng.clone();
                (s.learner.iteration, stats)
            };
            let mut val_miou = None;
            if r.validate_every > 0 && done % r.validate_every == 0 && !val.is_empty() {
                let (shared, val) = (shared.clone(), val.clone());
                let miou = tokio::task::spawn_blocking(move || {
                    validation_miou(&shared.lock().expect("lock").learner, val.as_ref())
                })
                .await??;
                val_miou = Some(miou);
            }
            let workers = live.lock().expect("lock").len() as u32;
            log.append(&LogLine {
                iteration: done,
                meta_lr: stats.meta_lr,
                loss: stats.loss,
                val_miou,
                seconds: started.elapsed().as_secs_f64(),
                workers: Some(workers),
                compute_s: Some(cost.compute_s),
                bytes: Some(bytes),
            })?;
            if (r.checkpoint_every > 0 && done % r.checkpoint_every == 0) || done == total {
                let mut s = shared.lock().expect("lock");
                checkpoint::save(&s.learner, &params.out)?;
                s.saved = true;
            }
            node.send(
                "progress",
                &TrainProgress {
                    run: run_id.clone(),
                    iteration: done,
                    iterations: total,
                    loss: stats.loss,
                    meta_lr: stats.meta_lr,
                    val_miou,
                    workers,
                    seconds: iteration_started.elapsed().as_secs_f64(),
                },
                now_ns(),
            )
            .await?;
            tracing::info!(
                iteration = done,
                loss = stats.loss,
                val_miou = ?val_miou,
                workers,
                "iteration done"
            );
        }
        anyhow::Ok(())
    }
    .await;
    serve.abort();
    watch.abort();
    result?;
    let mut s = shared.lock().expect("lock");
    checkpoint::save(&s.learner, &params.out)?;
    s.saved = true;
    println!(
        "run {} at iteration {}",
        params.out.display(),
        s.learner.iteration
    );
    Ok(())
}

/// Waits until `min` workers are live, at most `wait`; says every 10 s how many it has.
async fn wait_for_workers(live: &Live, min: usize, wait: Duration) -> anyhow::Result<()> {
    let since = Instant::now();
    let mut said = since;
    loop {
        let n = live.lock().expect("lock").len();
        if n >= min {
            return Ok(());
        }
        if since.elapsed() > wait {
            bail!(
                "{n} of the {min} workers that `min_workers` asks for are live after {:.0} s: start the missing ones with `gasflow run dataflows/metatrain.yaml --machine NAME`, or lower `min_workers`",
                wait.as_secs_f64()
            );
        }
        if said.elapsed() >= Duration::from_secs(10) {
            tracing::info!("waiting for workers: {n} of {min} live");
            said = Instant::now();
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// What one iteration's dispatch needs.
struct Iteration {
    session: zenoh::Session,
    dataflow: String,
    me: String,
    run: String,
    live: Live,
    task_timeout: Duration,
    worker_wait: Duration,
    device: gasflow_fewshot::Device,
}

/// A worker's answer to one task, with the bytes its query and reply carried.
struct Answer {
    worker: String,
    slot: usize,
    result: Result<(MetaTaskResult, u64), String>,
}

/// What an iteration's tasks cost.
struct Cost {
    /// Compute seconds of the busiest worker (the sum of its accepted tasks' compute).
    compute_s: f64,
    /// Bytes of task queries and replies.
    bytes: u64,
}

impl Iteration {
    /// Runs the plan's tasks on the live workers; the outcomes in slot order and the Adam
    /// state after the iteration.
    async fn run(
        &self,
        plan: &gasflow_fewshot::IterationPlan,
        theta: &Weights,
        adam: InnerAdam,
        carried: bool,
    ) -> anyhow::Result<(Vec<TaskOutcome>, InnerAdam, Cost)> {
        let n = plan.tasks.len();
        let settings = adam.settings;
        let mut dispatch = Dispatch::new(n, carried);
        let mut outcomes: Vec<Option<(TaskOutcome, InnerAdam)>> = vec![None; n];
        let mut carried_adam = adam;
        let mut busy: BTreeSet<String> = BTreeSet::new();
        let mut refused: BTreeSet<String> = BTreeSet::new();
        let (tx, mut rx) = tokio::sync::mpsc::channel::<Answer>(n.max(1) * 2);
        let mut alone_since: Option<Instant> = None;
        let mut bytes = 0u64;
        let mut compute: BTreeMap<String, f64> = BTreeMap::new();
        let mut tick = tokio::time::interval(Duration::from_millis(200));
        while !dispatch.is_done() {
            let live: Vec<String> = self.live.lock().expect("lock").iter().cloned().collect();
            let usable: Vec<&String> = live.iter().filter(|w| !refused.contains(*w)).collect();
            if usable.is_empty() {
                let since = *alone_since.get_or_insert_with(Instant::now);
                if since.elapsed() > self.worker_wait {
                    let why = if refused.is_empty() {
                        String::new()
                    } else {
                        format!(
                            " ({} refused: see their errors above)",
                            refused.iter().cloned().collect::<Vec<_>>().join(", ")
                        )
                    };
                    bail!(
                        "no usable worker for {:.0} s{why}: start one with `gasflow run dataflows/metatrain.yaml --machine NAME` on a machine that holds the shards",
                        self.worker_wait.as_secs_f64()
                    );
                }
            } else {
                alone_since = None;
            }
            for worker in usable {
                if busy.contains(worker) {
                    continue;
                }
                let Some(slot) = dispatch.assign(worker, Instant::now()) else {
                    break;
                };
                busy.insert(worker.clone());
                let draw = plan.tasks[slot];
                let task = MetaTask {
                    run: self.run.clone(),
                    version: plan.iteration,
                    slot: slot as u32,
                    task: draw.index as u64,
                    seed: draw.seed,
                    adam: carried.then(|| adam_blob(&carried_adam)),
                };
                let key = keys::worker_task(&self.dataflow, &self.me, worker);
                let (session, tx, worker, timeout) = (
                    self.session.clone(),
                    tx.clone(),
                    worker.clone(),
                    self.task_timeout,
                );
                tokio::spawn(async move {
                    let result = ask(&session, &key, &task, timeout).await;
                    let _ = tx
                        .send(Answer {
                            worker,
                            slot,
                            result,
                        })
                        .await;
                });
            }
            tokio::select! {
                answer = rx.recv() => {
                    let Some(answer) = answer else { bail!("answer channel closed") };
                    busy.remove(&answer.worker);
                    if let Ok((_, n)) = &answer.result {
                        bytes += n;
                    }
                    match answer.result.map(|(result, _)| result) {
                        Ok(result) if result.run != self.run || result.version != plan.iteration => {
                            tracing::debug!(worker = %answer.worker, version = result.version, "dropped a result for another weight version");
                            dispatch.failed(answer.slot, &answer.worker);
                        }
                        Ok(result) => {
                            let decoded = outcome_of(&result, theta, settings, &self.device);
                            match decoded {
                                Err(e) => {
                                    tracing::warn!(worker = %answer.worker, "unreadable result: {e}");
                                    dispatch.failed(answer.slot, &answer.worker);
                                }
                                Ok(outcome) => {
                                    if let Some(path) = first_non_finite(&outcome.0.phi) {
                                        // Deterministic: computed again, it would diverge again.
                                        bail!(
                                            "task {} of iteration {} diverged (`{path}` is not finite): lower the inner learning rate and resume from the last checkpoint",
                                            result.task, plan.iteration
                                        );
                                    }
                                    if dispatch.accept(answer.slot) == Accepted::Taken {
                                        *compute.entry(answer.worker.clone()).or_default() += result.compute_s;
                                        if carried {
                                            carried_adam = outcome.1.clone();
                                        }
                                        outcomes[answer.slot] = Some(outcome);
                                    }
                                }
                            }
                        }
                        Err(e) => {
                            dispatch.failed(answer.slot, &answer.worker);
                            if e.starts_with("refused: ") {
                                tracing::error!(worker = %answer.worker, "{e}");
                                refused.insert(answer.worker);
                            } else {
                                tracing::warn!(worker = %answer.worker, slot = answer.slot, "task failed, re-assigning: {e}");
                            }
                        }
                    }
                }
                _ = tick.tick() => {
                    let live = self.live.lock().expect("lock").clone();
                    for (slot, worker) in dispatch.reclaim(|w| live.contains(w), Instant::now(), self.task_timeout) {
                        tracing::warn!(worker = %worker, slot, "worker gone or past its timeout: re-assigning its task");
                        if !live.contains(&worker) {
                            busy.remove(&worker);
                        }
                    }
                }
            }
        }
        let mut tasks = Vec::with_capacity(n);
        let mut states = Vec::with_capacity(n);
        for outcome in outcomes {
            let (o, a) = outcome.expect("every slot is done");
            tasks.push(o);
            states.push(a);
        }
        let adam = if carried {
            carried_adam
        } else {
            InnerAdam::mean_of(&states).expect("a meta-batch has tasks")
        };
        let cost = Cost {
            compute_s: compute.values().copied().fold(0.0, f64::max),
            bytes,
        };
        Ok((tasks, adam, cost))
    }
}

/// Sends `task` to the worker at `key`; its result with the bytes the query and the reply
/// carried, or why there is none (`refused: ...` when the worker cannot take tasks of this run
/// at all).
pub async fn ask(
    session: &zenoh::Session,
    key: &str,
    task: &MetaTask,
    timeout: Duration,
) -> Result<(MetaTaskResult, u64), String> {
    let payload = gasflow_schemas::encode(task);
    crate::ask_message(session, key, Some(payload), timeout, "task result").await
}
