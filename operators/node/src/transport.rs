//! Carries a node over Zenoh: a publisher per output, a subscriber per input, a liveliness
//! watch on its producers and the node's own liveliness token.

use std::collections::HashMap;
use std::ptr::NonNull;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::Duration;

use arrow_buffer::Buffer;
use gasflow_schemas::{Compression, Header, MessageKind, keys};
use tokio::sync::mpsc;
use zenoh::Session;
use zenoh::bytes::ZBytes;
use zenoh::handlers::FifoChannel;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use crate::node::{Event, Input, Node, Output};

/// Messages a subscriber buffers before it pushes back on the producer. Nothing is dropped:
/// publishers use [`CongestionControl::Block`].
const INPUT_QUEUE: usize = 16;

/// An input port wired to a producer's output.
#[derive(Clone, Debug)]
pub struct WiredInput {
    pub port: String,
    pub upstream: String,
    pub upstream_output: String,
    /// The upstream is fed, through a cycle, by this node: the node ends once its other
    /// inputs have ended, without waiting for this one.
    pub cyclic: bool,
}

/// Where a node sits in its dataflow.
#[derive(Clone, Debug)]
pub struct NodeWiring {
    pub dataflow: String,
    pub id: String,
    pub inputs: Vec<WiredInput>,
    pub outputs: Vec<(String, MessageKind)>,
    /// How long an upstream may be gone before the node fails ([`crate::node::VANISH_GRACE`]
    /// unless the dataflow says otherwise): across machines, a link that is down for less
    /// than this is survived.
    pub upstream_grace: Duration,
    /// Outputs whose messages are compressed (the others are not).
    pub compression: HashMap<String, Compression>,
}

impl NodeWiring {
    /// A wiring from plain strings: inputs as `(port, upstream node, upstream output)`.
    pub fn new(
        dataflow: &str,
        id: &str,
        inputs: &[(&str, &str, &str)],
        outputs: &[(&str, MessageKind)],
    ) -> Self {
        Self {
            dataflow: dataflow.to_string(),
            id: id.to_string(),
            inputs: inputs
                .iter()
                .map(|(port, upstream, output)| WiredInput {
                    port: port.to_string(),
                    upstream: upstream.to_string(),
                    upstream_output: output.to_string(),
                    cyclic: false,
                })
                .collect(),
            outputs: outputs
                .iter()
                .map(|(name, kind)| (name.to_string(), *kind))
                .collect(),
            upstream_grace: crate::node::VANISH_GRACE,
            compression: HashMap::new(),
        }
    }
}

/// A Zenoh configuration from the common settings: mode (`peer`, `client`, `router`),
/// endpoints to listen on and to connect to, and multicast scouting on or off.
pub fn zenoh_config(
    mode: &str,
    listen: &[String],
    connect: &[String],
    multicast: bool,
) -> zenoh::Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    let list = |l: &[String]| {
        format!(
            "[{}]",
            l.iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join(",")
        )
    };
    config.insert_json5("mode", &format!("{mode:?}"))?;
    config.insert_json5("listen/endpoints", &list(listen))?;
    config.insert_json5("connect/endpoints", &list(connect))?;
    config.insert_json5("scouting/multicast/enabled", &multicast.to_string())?;
    Ok(config)
}

/// The embedded default: peer mode, listening on loopback only, no multicast scouting.
pub fn loopback_config() -> zenoh::Config {
    zenoh_config("peer", &["tcp/127.0.0.1:0".to_string()], &[], false)
        .expect("the loopback settings are valid")
}

/// Declares the node's publishers and subscribers on `session`, then its liveliness token
/// (so that once the token is visible, the node is ready to receive). The caller keeps the
/// token for as long as the node counts as alive.
pub async fn declare_node(
    session: &Session,
    wiring: &NodeWiring,
) -> zenoh::Result<(Node, LivelinessToken)> {
    let mut outputs = HashMap::new();
    for (name, kind) in &wiring.outputs {
        let key = keys::output(&wiring.dataflow, &wiring.id, name);
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .priority(Priority::Data)
            .express(true)
            .await?;
        outputs.insert(
            name.clone(),
            Output {
                name: name.clone(),
                key,
                kind: *kind,
                producer: wiring.id.clone(),
                publisher,
                sequence: AtomicU64::new(0),
                compression: wiring.compression.get(name).copied().unwrap_or_default(),
            },
        );
    }
    let (tx, rx) = mpsc::channel(INPUT_QUEUE);
    let ports = wiring
        .inputs
        .iter()
        .map(|i| (i.port.clone(), i.upstream.clone(), i.cyclic));
    let mut node = Node::new(
        wiring.id.clone(),
        wiring.dataflow.clone(),
        ports,
        outputs,
        (tx.clone(), rx),
    );
    node.session = Some(session.clone());
    node.upstream_grace = wiring.upstream_grace;

    for input in &wiring.inputs {
        let key = keys::output(&wiring.dataflow, &input.upstream, &input.upstream_output);
        let subscriber = session
            .declare_subscriber(key.clone())
            .with(FifoChannel::new(INPUT_QUEUE))
            .await?;
        let (tx, port, upstream) = (tx.clone(), input.port.clone(), input.upstream.clone());
        node.tasks.push(tokio::spawn(async move {
            while let Ok(sample) = subscriber.recv_async().await {
                let header = match sample.attachment().map(|a| Header::from_bytes(&a.to_bytes())) {
                    Some(Ok(h)) => h,
                    Some(Err(e)) => {
                        tracing::warn!(key = %key, "ignoring a sample with a malformed header: {e}");
                        continue;
                    }
                    None => {
                        tracing::warn!(key = %key, "ignoring a sample without a gasflow header");
                        continue;
                    }
                };
                // Only the node the dataflow names may feed this port (a peer that reaches the
                // key could otherwise inject data or forge an end of stream).
                if header.producer != upstream {
                    tracing::warn!(key = %key, producer = %header.producer, "ignoring a message from `{}` on input `{port}`: its upstream is `{upstream}`", header.producer);
                    continue;
                }
                let event = if header.end_of_stream {
                    Event::End { port: port.clone() }
                } else {
                    let payload = payload_buffer(sample.payload().clone());
                    Event::Data(Input { port: port.clone(), header, payload })
                };
                if tx.send(event).await.is_err() {
                    break;
                }
            }
        }));
    }

    if !wiring.inputs.is_empty() {
        let upstreams: Vec<String> = wiring.inputs.iter().map(|i| i.upstream.clone()).collect();
        let watch = session
            .liveliness()
            .declare_subscriber(keys::liveliness_all(&wiring.dataflow))
            .await?;
        let dataflow = wiring.dataflow.clone();
        node.tasks.push(tokio::spawn(async move {
            while let Ok(sample) = watch.recv_async().await {
                let Some(id) = keys::node_of_liveliness(&dataflow, sample.key_expr().as_str())
                else {
                    continue;
                };
                if !upstreams.iter().any(|u| u == id) {
                    continue;
                }
                let upstream = id.to_string();
                let event = match sample.kind() {
                    SampleKind::Delete => Event::UpstreamGone { upstream },
                    SampleKind::Put => Event::UpstreamBack { upstream },
                };
                if tx.send(event).await.is_err() {
                    break;
                }
            }
        }));
    }

    let token = session
        .liveliness()
        .declare_token(keys::liveliness(&wiring.dataflow, &wiring.id))
        .await?;
    Ok((node, token))
}

/// Keeps a received payload alive for the Arrow buffers that point into it.
struct PayloadOwner(#[allow(dead_code)] ZBytes);

impl std::panic::RefUnwindSafe for PayloadOwner {}

/// The payload as an Arrow buffer: shared, not copied, when Zenoh delivered it contiguous.
fn payload_buffer(payload: ZBytes) -> Buffer {
    let contiguous = {
        let mut slices = payload.slices();
        match (slices.next(), slices.next()) {
            (Some(only), None) => NonNull::new(only.as_ptr() as *mut u8).map(|p| (p, only.len())),
            _ => None,
        }
    };
    match contiguous {
        // SAFETY: the pointer and length describe the single slice of `payload`, which is
        // immutable and is kept alive by the buffer's owner for as long as the buffer exists.
        Some((ptr, len)) => unsafe {
            Buffer::from_custom_allocation(ptr, len, Arc::new(PayloadOwner(payload)))
        },
        None => {
            tracing::debug!(
                slices = payload.slices().count(),
                bytes = payload.len(),
                "payload arrived in pieces: copied"
            );
            Buffer::from_vec(payload.to_bytes().into_owned())
        }
    }
}
