//! `gasflow run`: starts the nodes of one machine (or all of them) on one Zenoh session,
//! waits until every node of the dataflow is alive, runs the operators, and shuts down cleanly.

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use gasflow_node::{NodeWiring, Outputs, WiredInput, declare_node};
use gasflow_schemas::keys;
use tokio::task::{AbortHandle, JoinSet};
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::dataflow::{Dataflow, ZenohSource};

/// How `run` behaves; the defaults suit a laptop.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Run only the nodes placed on this machine; all nodes, in one process, when `None`.
    pub machine: Option<String>,
    /// How long to wait for every node of the dataflow to come up.
    pub startup_timeout: Duration,
    /// How long to wait, once local nodes are done, for consumers on other machines to finish.
    pub linger: Duration,
}

pub const DEFAULT_STARTUP_TIMEOUT: Duration = Duration::from_secs(30);

/// Why a run ended without an error.
#[derive(Debug, PartialEq, Eq)]
pub enum Ending {
    /// Every node finished (a finite source was drained).
    Finished,
    /// Ctrl-C or SIGTERM stopped it.
    Interrupted,
}

/// The Zenoh configuration a machine of `dataflow` runs with.
pub fn zenoh_config(dataflow: &Dataflow, machine: Option<&str>) -> anyhow::Result<zenoh::Config> {
    let Some(name) = machine else {
        return Ok(gasflow_node::loopback_config());
    };
    let m = dataflow.machines.get(name).with_context(|| {
        let declared = dataflow
            .machines
            .keys()
            .cloned()
            .collect::<Vec<_>>()
            .join(", ");
        let declared = if declared.is_empty() {
            "none".to_string()
        } else {
            declared
        };
        format!(
            "dataflow `{}` declares no machine `{name}` (machines: {declared})",
            dataflow.name
        )
    })?;
    match &m.zenoh {
        ZenohSource::File(path) => zenoh::Config::from_file(path).map_err(|e| {
            anyhow::anyhow!(
                "machine `{name}`: cannot load the Zenoh configuration {}: {e}",
                path.display()
            )
        }),
        ZenohSource::Inline {
            mode,
            listen,
            connect,
            multicast,
        } => gasflow_node::zenoh_config(mode, listen, connect, *multicast)
            .map_err(|e| anyhow::anyhow!("machine `{name}`: invalid zenoh settings: {e}")),
    }
}

/// Runs the dataflow until it finishes, fails, or is interrupted.
pub async fn run(dataflow: &Dataflow, options: &RunOptions) -> anyhow::Result<Ending> {
    let local: Vec<_> = dataflow
        .nodes
        .iter()
        .filter(|n| options.machine.is_none() || n.machine == options.machine)
        .collect();
    // Also checks that the machine is declared.
    let config = zenoh_config(dataflow, options.machine.as_deref())?;
    if let Some(m) = &options.machine {
        if local.is_empty() {
            bail!(
                "no node of dataflow `{}` is placed on machine `{m}`",
                dataflow.name
            );
        }
    }
    let session = open_session(dataflow, options.machine.as_deref(), config).await?;
    let result = run_on(&session, dataflow, &local, options).await;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the Zenoh session: {e}"))?;
    result
}

/// How often a machine that has no session yet says what it is waiting for.
const OPEN_NAG: Duration = Duration::from_secs(10);

/// Opens the machine's session. A client configured to wait for its router (`timeout_ms: -1`)
/// can wait forever: every [`OPEN_NAG`] the log says which endpoints it is trying, from which
/// file, and what usually keeps it out.
async fn open_session(
    dataflow: &Dataflow,
    machine: Option<&str>,
    config: zenoh::Config,
) -> anyhow::Result<Session> {
    let endpoints = config.get_json("connect/endpoints").unwrap_or_default();
    // A task of its own: zenoh's open can hold its thread while it connects.
    let mut opening = tokio::spawn(async move { zenoh::open(config).await });
    let started = Instant::now();
    loop {
        tokio::select! {
            opened = &mut opening => {
                return opened
                    .context("the task opening the Zenoh session failed")?
                    .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"));
            }
            _ = tokio::time::sleep(OPEN_NAG) => {
                let name = machine.unwrap_or("(all)");
                let file = dataflow
                    .machines
                    .get(name)
                    .map(|m| m.zenoh.describe())
                    .unwrap_or_default();
                tracing::warn!(
                    "machine `{name}`: no Zenoh session after {:.0} s, still connecting to {endpoints} ({file}): is the router running and reachable at that address, does its certificate name it, is this machine's certificate from the CA the router trusts and still valid? `gasflow check {} --machine {name}` checks the files",
                    started.elapsed().as_secs_f64(),
                    dataflow.file.display()
                );
            }
        }
    }
}

async fn run_on(
    session: &Session,
    dataflow: &Dataflow,
    local: &[&crate::dataflow::NodeDecl],
    options: &RunOptions,
) -> anyhow::Result<Ending> {
    // Watch liveliness before declaring anything, so no appearance is missed.
    let watch = session
        .liveliness()
        .declare_subscriber(keys::liveliness_all(&dataflow.name))
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("cannot watch node liveliness: {e}"))?;

    let mut nodes = Vec::new();
    let mut tokens = Vec::new();
    for decl in local {
        let operator = (decl.operator.build)(&decl.params)
            .map_err(|e| anyhow::anyhow!("node `{}`: {}", decl.id, e.message))?;
        let wiring = NodeWiring {
            dataflow: dataflow.name.clone(),
            id: decl.id.clone(),
            inputs: decl
                .inputs
                .iter()
                .map(|i| WiredInput {
                    port: i.port.clone(),
                    upstream: i.upstream.clone(),
                    upstream_output: i.upstream_output.clone(),
                    cyclic: dataflow.feeds_back(&decl.id, i),
                })
                .collect(),
            outputs: decl.outputs.clone(),
            upstream_grace: dataflow
                .upstream_grace
                .unwrap_or(gasflow_node::node::VANISH_GRACE),
            compression: decl.compression.clone().into_iter().collect(),
        };
        let (node, token) = declare_node(session, &wiring)
            .await
            .map_err(|e| anyhow::anyhow!("node `{}`: cannot declare it on Zenoh: {e}", decl.id))?;
        nodes.push((decl.id.clone(), operator, node));
        tokens.push(token);
    }

    // Barrier: every node of the dataflow, on every machine, must be alive.
    let expected: BTreeSet<&str> = dataflow.nodes.iter().map(|n| n.id.as_str()).collect();
    let mut alive: BTreeSet<String> = BTreeSet::new();
    let deadline = Instant::now() + options.startup_timeout;
    while !expected.iter().all(|id| alive.contains(*id)) {
        let remaining = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(remaining, watch.recv_async()).await {
            Ok(Ok(sample)) => {
                if let Some(id) =
                    keys::node_of_liveliness(&dataflow.name, sample.key_expr().as_str())
                {
                    match sample.kind() {
                        SampleKind::Put => alive.insert(id.to_string()),
                        SampleKind::Delete => alive.remove(id),
                    };
                }
            }
            Ok(Err(e)) => bail!("liveliness watch ended: {e}"),
            Err(_) => {
                let missing: Vec<String> = expected
                    .iter()
                    .filter(|id| !alive.contains(**id))
                    .map(
                        |id| match dataflow.node(id).and_then(|n| n.machine.as_deref()) {
                            Some(m) => format!("`{id}` (machine `{m}`)"),
                            None => format!("`{id}`"),
                        },
                    )
                    .collect();
                let machines: BTreeSet<&str> = expected
                    .iter()
                    .filter(|id| !alive.contains(**id))
                    .filter_map(|id| dataflow.node(id)?.machine.as_deref())
                    .collect();
                let hint = if machines.is_empty() {
                    String::new()
                } else {
                    let cmds: Vec<String> = machines
                        .iter()
                        .map(|m| format!("`gasflow run {} --machine {m}`", dataflow.file.display()))
                        .collect();
                    format!(
                        "; start {} and check that the machines' Zenoh endpoints reach each other",
                        cmds.join(" and ")
                    )
                };
                bail!(
                    "dataflow `{}`: timed out after {:.1} s waiting for node(s) {} to come up{hint}",
                    dataflow.name,
                    options.startup_timeout.as_secs_f64(),
                    missing.join(", ")
                );
            }
        }
    }
    tracing::info!(dataflow = %dataflow.name, nodes = local.len(), "all nodes alive, starting");

    // Training runs on this machine show their progress.
    let mut bars = Vec::new();
    for decl in local {
        for (output, kind) in &decl.outputs {
            if *kind == gasflow_schemas::MessageKind::TrainProgress {
                let key = keys::output(&dataflow.name, &decl.id, output);
                bars.push(crate::cli::progress::train_progress_bar(session, key).await?);
            }
        }
    }

    // Run the operators; the first failure (or Ctrl-C) stops the others, sinks last (`stop`).
    let mut tasks = JoinSet::new();
    let mut running = HashMap::new();
    for (id, operator, node) in nodes {
        let closer = node.outputs_handle();
        let sink = local.iter().any(|d| d.id == id && d.outputs.is_empty());
        let task_closer = closer.clone();
        let task_id = id.clone();
        let handle = tasks.spawn(async move {
            let result = operator.run(node).await;
            // Consumers learn that nothing more comes, whether the operator ended or failed.
            let closed = task_closer.close_all().await;
            (task_id, result.and(closed.map_err(anyhow::Error::from)))
        });
        running.insert(
            handle.id(),
            Running {
                id,
                sink,
                closer,
                handle,
            },
        );
    }
    // One signal listener for the whole loop: one made afresh on each turn would miss a Ctrl-C
    // that arrives between two turns.
    let interrupted = shutdown_signal();
    tokio::pin!(interrupted);
    let ending = loop {
        tokio::select! {
            joined = tasks.join_next_with_id() => match joined {
                None => break Ending::Finished,
                Some(Ok((task, (_, Ok(()))))) => {
                    running.remove(&task);
                }
                Some(Ok((task, (id, Err(e))))) => {
                    running.remove(&task);
                    stop(&mut tasks, &mut running).await;
                    return Err(e.context(format!("node `{id}` failed")));
                }
                Some(Err(e)) => {
                    let id = running.remove(&e.id()).map(|r| r.id).unwrap_or_default();
                    stop(&mut tasks, &mut running).await;
                    bail!("node `{id}` panicked: {e}");
                }
            },
            _ = &mut interrupted => {
                tracing::info!("interrupted: stopping {} node(s)", tasks.len());
                stop(&mut tasks, &mut running).await;
                return Ok(Ending::Interrupted);
            }
        }
    };

    // Stay (and keep our tokens) until consumers on other machines are done with our data.
    let local_ids: BTreeSet<&str> = local.iter().map(|n| n.id.as_str()).collect();
    let mut waiting: BTreeSet<&str> = dataflow
        .nodes
        .iter()
        .filter(|n| !local_ids.contains(n.id.as_str()))
        .filter(|n| {
            n.inputs
                .iter()
                .any(|i| local_ids.contains(i.upstream.as_str()))
        })
        .map(|n| n.id.as_str())
        .filter(|id| alive.contains(*id))
        .collect();
    let deadline = Instant::now() + options.linger;
    while !waiting.is_empty() {
        let remaining = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(remaining, watch.recv_async()).await {
            Ok(Ok(sample)) if sample.kind() == SampleKind::Delete => {
                if let Some(id) =
                    keys::node_of_liveliness(&dataflow.name, sample.key_expr().as_str())
                {
                    waiting.remove(id);
                }
            }
            Ok(Ok(_)) => {}
            Ok(Err(_)) | Err(_) => {
                tracing::warn!(
                    "consumers {waiting:?} still running after {:.0} s; leaving",
                    options.linger.as_secs_f64()
                );
                break;
            }
        }
    }
    drop(tokens);
    for bar in bars {
        bar.abort();
    }
    Ok(ending)
}

/// A node task still running.
struct Running {
    id: String,
    /// No outputs: a recorder or another sink, stopped last.
    sink: bool,
    closer: Arc<Outputs>,
    handle: AbortHandle,
}

/// How long sinks may take, once the rest has stopped, to write what already reached them.
pub const SINK_DRAIN: Duration = Duration::from_secs(10);

/// Stops every running node: the ones that feed others at once, their outputs closed so that
/// consumers see the end of their streams; then the sinks get up to [`SINK_DRAIN`] to take in
/// what already reached them (a recorder writes its index and summary), or until a second
/// Ctrl-C.
async fn stop(
    tasks: &mut JoinSet<(String, anyhow::Result<()>)>,
    running: &mut HashMap<tokio::task::Id, Running>,
) {
    for r in running.values().filter(|r| !r.sink) {
        r.handle.abort();
    }
    for r in running.values().filter(|r| !r.sink) {
        if let Err(e) = r.closer.close_all().await {
            tracing::debug!(node = %r.id, "closing the outputs of a stopped node: {e}");
        }
    }
    running.retain(|_, r| r.sink);
    let deadline = tokio::time::Instant::now() + SINK_DRAIN;
    // A Ctrl-C during the drain ends it (one listener for the whole loop, as in `run`).
    let again = shutdown_signal();
    tokio::pin!(again);
    while !running.is_empty() {
        tokio::select! {
            joined = tasks.join_next_with_id() => match joined {
                None => break,
                Some(Ok((task, (id, result)))) => {
                    if running.remove(&task).is_some() {
                        if let Err(e) = result {
                            tracing::warn!(node = %id, "while stopping: {e:#}");
                        }
                    }
                }
                Some(Err(e)) => {
                    running.remove(&e.id());
                }
            },
            _ = tokio::time::sleep_until(deadline) => {
                let left: Vec<&str> = running.values().map(|r| r.id.as_str()).collect();
                tracing::warn!("{left:?} still writing {SINK_DRAIN:?} after the others stopped: stopped");
                break;
            }
            _ = &mut again => break,
        }
    }
    tasks.shutdown().await;
}

pub(crate) async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("SIGTERM handler");
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = tokio::signal::ctrl_c().await;
}
