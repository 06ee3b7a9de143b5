//! `metatrain/worker`: computes the inner loops of the tasks a coordinator gives it. Any number
//! may run, on any machine: each process declares a worker token of its own under its
//! coordinator, answers task queries at that token's `rpc/task`, fetches each weight version
//! once from the coordinator's `rpc/weights`, and ends when the coordinator's `progress`
//! stream ends. A coordinator that vanishes is waited for (`coordinator_wait_s`): a restarted
//! one (`resume: true`) finds its workers still there.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use gasflow_fewshot::reptile::{TaskSource, adapt_task};
use gasflow_fewshot::shard_tasks::ShardTasks;
use gasflow_fewshot::{Device, device};
use gasflow_node::{
    Node, NodeError, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, PortSpec,
    Ports, param_defaults, parse_params,
};
use gasflow_schemas::{MessageKind, MetaTask, MetaWeights, keys};
use serde::{Deserialize, Serialize};

use crate::exchange::Version;

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "metatrain/worker",
    summary: "Computes Reptile inner loops for a metatrain/coordinator: fetches each weight version once, adapts the tasks it is given on its own device, answers with the adapted weights. Start any number, anywhere.",
    inputs: Ports::Fixed {
        ports: &[PortSpec {
            name: "progress",
            kind: MessageKind::TrainProgress,
            doc: "the coordinator's progress: names the coordinator; its end ends the worker",
        }],
        required: &["progress"],
    },
    outputs: &[],
    params: &[
        ParamDoc::required(
            "shards",
            "path",
            "data/gas",
            "the GAS shard directory (`gasflow dataset gas`): the same shards as the coordinator's, checked by the manifest's digest and the files' sha256",
        ),
        ParamDoc::optional(
            "device",
            "flex | wgpu | cuda[:N]",
            "where this worker computes (a GPU backend needs a build with its feature)",
        ),
        ParamDoc::optional(
            "coordinator_wait_s",
            "number (s)",
            "how long a worker whose coordinator vanished waits for it to come back (a restarted coordinator continues with it) before it stops",
        ),
        ParamDoc::optional(
            "weights_timeout_s",
            "number (s)",
            "how long fetching a weight version from the coordinator may take",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub shards: PathBuf,
    #[serde(default = "default_device")]
    pub device: String,
    #[serde(default = "default_coordinator_wait")]
    pub coordinator_wait_s: f64,
    #[serde(default = "default_weights_timeout")]
    pub weights_timeout_s: f64,
}

fn default_coordinator_wait() -> f64 {
    120.0
}

fn default_device() -> String {
    "flex".into()
}

fn default_weights_timeout() -> f64 {
    120.0
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    let p: Params = parse_params(params)?;
    crate::check_params(
        params,
        &p.device,
        &[
            ("weights_timeout_s", p.weights_timeout_s),
            ("coordinator_wait_s", p.coordinator_wait_s),
        ],
    )?;
    Ok(Box::new(Worker { params: p }))
}

pub struct Worker {
    pub params: Params,
}

impl Operator for Worker {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(run(self.params, node))
    }
}

/// A process-unique worker instance name: the node id, the process id and a random suffix
/// (process ids repeat across machines).
fn instance_name(node: &str) -> String {
    format!(
        "{node}-{}-{:04x}",
        std::process::id(),
        rand::random::<u16>()
    )
}

async fn run(params: Params, mut node: Node) -> anyhow::Result<()> {
    let device = device::parse(&params.device).map_err(anyhow::Error::msg)?;
    let coordinator = node
        .upstream("progress")
        .context("the `progress` input names the coordinator")?
        .to_string();
    let dataflow = node.dataflow().to_string();
    let session = node
        .session()
        .context("the worker needs a Zenoh session")?
        .clone();

    // The data, checked before the worker offers itself.
    let shards = params.shards.clone();
    let (tasks, digest) = tokio::task::spawn_blocking(move || -> anyhow::Result<_> {
        let manifest = gasflow_datasets::gas::shards::read_manifest(&shards)
            .with_context(|| format!("worker shards {}", shards.display()))?;
        manifest.verify_split(&shards, "train")?;
        let tasks = ShardTasks::open(&shards, Some("train"))?;
        Ok((tasks, manifest.split_digest("train")))
    })
    .await??;
    let instance = instance_name(node.id());
    let task_key = keys::worker_task(&dataflow, &coordinator, &instance);
    let queryable = session
        .declare_queryable(&task_key)
        .await
        .map_err(|e| anyhow::anyhow!("declaring {task_key}: {e}"))?;
    let _token = session
        .liveliness()
        .declare_token(keys::worker(&dataflow, &coordinator, &instance))
        .await
        .map_err(|e| anyhow::anyhow!("declaring the worker token: {e}"))?;
    tracing::info!(worker = %instance, tasks = tasks.len(), "worker ready");

    let weights_key = keys::rpc(&dataflow, &coordinator, "weights");
    let weights_timeout = Duration::from_secs_f64(params.weights_timeout_s);
    let mut current: Option<Version> = None;
    let tasks = std::sync::Arc::new(tasks);
    let coordinator_key = keys::liveliness(&dataflow, &coordinator);
    let coordinator_wait = Duration::from_secs_f64(params.coordinator_wait_s);
    let mut vanished: Option<Instant> = None;
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    loop {
        tokio::select! {
            input = node.recv() => match input {
                Ok(Some(_)) => vanished = None,
                Ok(None) => break,
                Err(NodeError::UpstreamVanished { .. }) => {
                    tracing::warn!(coordinator = %coordinator, "the coordinator vanished; waiting {:.0} s for it to come back", coordinator_wait.as_secs_f64());
                    vanished = Some(Instant::now());
                }
                Err(e) => return Err(e.into()),
            },
            _ = tick.tick(), if vanished.is_some() => {
                if coordinator_alive(&session, &coordinator_key).await {
                    tracing::info!(coordinator = %coordinator, "the coordinator is back");
                    vanished = None;
                } else if vanished.is_some_and(|t| t.elapsed() > coordinator_wait) {
                    // A finished run whose end this worker joined too late to see, or a
                    // coordinator that is not restarted.
                    tracing::warn!(coordinator = %coordinator, "the coordinator did not come back within {:.0} s: stopping", coordinator_wait.as_secs_f64());
                    break;
                }
            }
            query = queryable.recv_async() => {
                let Ok(query) = query else { break };
                vanished = None;
                let reply = answer(
                    &query, &session, &weights_key, weights_timeout, &mut current,
                    &tasks, &digest, &device, &instance,
                ).await;
                let sent = match reply {
                    Ok(bytes) => query.reply(query.key_expr().clone(), bytes).await,
                    Err(text) => {
                        tracing::warn!(worker = %instance, "task refused: {text}");
                        query.reply_err(text).await
                    }
                };
                if let Err(e) = sent {
                    tracing::warn!(worker = %instance, "replying to the coordinator failed: {e}");
                }
            }
        }
    }
    Ok(())
}

/// Whether the coordinator's node token is declared.
async fn coordinator_alive(session: &zenoh::Session, key: &str) -> bool {
    match session
        .liveliness()
        .get(key)
        .timeout(Duration::from_millis(300))
        .await
    {
        Ok(replies) => replies.recv_async().await.is_ok(),
        Err(_) => false,
    }
}

/// Computes the task of `query`; the reply's bytes, or an error text for the coordinator.
#[allow(clippy::too_many_arguments)]
async fn answer(
    query: &zenoh::query::Query,
    session: &zenoh::Session,
    weights_key: &str,
    weights_timeout: Duration,
    current: &mut Option<Version>,
    tasks: &std::sync::Arc<ShardTasks>,
    digest: &str,
    device: &Device,
    instance: &str,
) -> Result<Vec<u8>, String> {
    let payload = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let task: MetaTask = gasflow_schemas::decode(arrow_buffer::Buffer::from_vec(payload))
        .map_err(|e| format!("not a task: {e}"))?;
    let fresh = current
        .as_ref()
        .is_some_and(|v| v.run == task.run && v.version == task.version);
    if !fresh {
        let weights = fetch_weights(session, weights_key, task.version, weights_timeout).await?;
        if weights.run != task.run {
            return Err(format!(
                "the coordinator serves run {}, the task is of run {}",
                weights.run, task.run
            ));
        }
        if weights.shards != digest {
            return Err(format!(
                "refused: worker {instance} holds other training shards than the coordinator (manifest digest {digest} here, {} there): point `shards` at the same `gasflow dataset gas` output",
                weights.shards
            ));
        }
        let device = device.clone();
        let version = tokio::task::spawn_blocking(move || Version::from_message(&weights, &device))
            .await
            .map_err(|e| e.to_string())??;
        *current = Some(version);
    }
    let version = current.take().expect("just set");
    let index = task.task as usize;
    if index >= tasks.len() {
        *current = Some(version);
        return Err(format!(
            "task {index} is past the {} training tasks here",
            tasks.len()
        ));
    }
    let tasks = tasks.clone();
    let device = device.clone();
    let instance = instance.to_string();
    let (version, reply) = tokio::task::spawn_blocking(move || {
        let started = Instant::now();
        let reply = (|| {
            let data = tasks.task(index).map_err(|e| e.to_string())?;
            let mut adam = version.adam_for(&task, &device)?;
            let r = &version.config.reptile;
            let outcome = adapt_task(
                &version.theta,
                &mut adam,
                &data,
                task.seed,
                r,
                &device.clone().autodiff(),
            )
            .map_err(|e| e.to_string())?;
            let result = version.result(
                &task,
                &outcome,
                &adam,
                started.elapsed().as_secs_f64(),
                &instance,
            );
            Ok::<_, String>(gasflow_schemas::encode(&result))
        })();
        (version, reply)
    })
    .await
    .map_err(|e| format!("the task panicked: {e}"))?;
    *current = Some(version);
    reply
}

/// Gets weight version `version` from the coordinator at `key` (its `rpc/weights`).
pub async fn fetch_weights(
    session: &zenoh::Session,
    key: &str,
    version: u64,
    timeout: Duration,
) -> Result<MetaWeights, String> {
    let selector = format!("{key}?version={version}");
    crate::ask_message(session, &selector, None, timeout, "weights")
        .await
        .map(|(weights, _)| weights)
}
