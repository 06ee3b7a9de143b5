//! The operator's side of a node: receive inputs, send outputs.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use arrow_buffer::Buffer;
use gasflow_schemas::{
    Compression, DecodeError, Header, Message, MessageKind, encode_segments_compressed,
};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use zenoh::bytes::ZBytes;
use zenoh::pubsub::Publisher;

/// How long a vanished upstream's end-of-stream marker may still be in flight before its
/// disappearance counts as a failure: the default of [`crate::NodeWiring::upstream_grace`].
pub const VANISH_GRACE: Duration = Duration::from_secs(2);

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error("node `{node}` has no output `{output}`")]
    NoSuchOutput { node: String, output: String },
    #[error("output `{output}` carries {expected} messages, not {found}")]
    WrongKind {
        output: String,
        expected: MessageKind,
        found: MessageKind,
    },
    #[error(
        "upstream node `{upstream}` disappeared before ending its stream to {ports} (did its process die?)"
    )]
    UpstreamVanished { upstream: String, ports: String },
    #[error("publishing on `{key}` failed: {reason}")]
    Publish { key: String, reason: String },
    #[error("input `{port}`: {source}")]
    Decode {
        port: String,
        #[source]
        source: DecodeError,
    },
}

/// One message received on an input port.
#[derive(Clone, Debug)]
pub struct Input {
    pub port: String,
    pub header: Header,
    /// The Arrow IPC payload; [`Input::decode`] turns it into a message.
    pub payload: Buffer,
}

impl Input {
    pub fn decode<M: Message>(&self) -> Result<M, NodeError> {
        gasflow_schemas::decode(self.payload.clone()).map_err(|source| NodeError::Decode {
            port: self.port.clone(),
            source,
        })
    }
}

pub(crate) enum Event {
    Data(Input),
    End { port: String },
    UpstreamGone { upstream: String },
    UpstreamGoneConfirmed { upstream: String, change: u64 },
    UpstreamBack { upstream: String },
}

struct PortState {
    upstream: String,
    open: bool,
    /// Closes a cycle ([`crate::WiredInput::cyclic`]).
    cyclic: bool,
}

/// One output: a Zenoh publisher that stamps every message with a header.
pub struct Output {
    pub(crate) name: String,
    pub(crate) key: String,
    pub(crate) kind: MessageKind,
    pub(crate) producer: String,
    pub(crate) publisher: Publisher<'static>,
    pub(crate) sequence: AtomicU64,
    pub(crate) compression: Compression,
}

impl Output {
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn kind(&self) -> MessageKind {
        self.kind
    }

    /// Sends a message; returns its sequence number.
    pub async fn send<M: Message>(
        &self,
        message: &M,
        capture_time_ns: u64,
    ) -> Result<u64, NodeError> {
        if M::KIND != self.kind {
            return Err(NodeError::WrongKind {
                output: self.name.clone(),
                expected: self.kind,
                found: M::KIND,
            });
        }
        let mut payload = ZBytes::writer();
        for segment in encode_segments_compressed(message, self.compression) {
            payload.append(ZBytes::from(bytes::Bytes::from_owner(segment)));
        }
        self.put(Some(M::KIND), payload.finish(), capture_time_ns)
            .await
    }

    /// Tells every consumer that nothing more will come on this output.
    pub async fn close(&self) -> Result<(), NodeError> {
        self.put(None, ZBytes::new(), crate::now_ns())
            .await
            .map(|_| ())
    }

    async fn put(
        &self,
        kind: Option<MessageKind>,
        payload: ZBytes,
        capture_time_ns: u64,
    ) -> Result<u64, NodeError> {
        let sequence = self.sequence.fetch_add(1, Ordering::Relaxed);
        let header = Header {
            sequence,
            capture_time_ns,
            producer: self.producer.clone(),
            kind,
            end_of_stream: kind.is_none(),
        };
        self.publisher
            .put(payload)
            .attachment(header.to_bytes())
            .await
            .map_err(|e| NodeError::Publish {
                key: self.key.clone(),
                reason: e.to_string(),
            })?;
        Ok(sequence)
    }
}

/// A node's outputs, shared between its operator and the runtime (which closes them when
/// the operator returns).
pub struct Outputs(HashMap<String, Output>);

impl Outputs {
    pub fn get(&self, name: &str) -> Option<&Output> {
        self.0.get(name)
    }

    /// Closes every output (end of stream).
    pub async fn close_all(&self) -> Result<(), NodeError> {
        for output in self.0.values() {
            output.close().await?;
        }
        Ok(())
    }
}

/// A running node, as its operator sees it.
pub struct Node {
    id: String,
    dataflow: String,
    events: mpsc::Receiver<Event>,
    events_tx: mpsc::Sender<Event>,
    ports: HashMap<String, PortState>,
    outputs: Arc<Outputs>,
    pub(crate) tasks: Vec<JoinHandle<()>>,
    pub(crate) session: Option<zenoh::Session>,
    /// How long an upstream may be gone (its process died, or the link to its machine is
    /// down) before the node fails; within it, a returning upstream is taken back.
    pub(crate) upstream_grace: Duration,
    /// Per upstream: how many times it went or came back (a confirmation of a loss is stale
    /// once this moved), and whether it is gone now.
    liveliness: HashMap<String, (u64, bool)>,
    returns: tokio::sync::watch::Sender<u64>,
}

impl Node {
    pub(crate) fn new(
        id: String,
        dataflow: String,
        inputs: impl IntoIterator<Item = (String, String, bool)>,
        outputs: HashMap<String, Output>,
        events: (mpsc::Sender<Event>, mpsc::Receiver<Event>),
    ) -> Self {
        let ports = inputs
            .into_iter()
            .map(|(port, upstream, cyclic)| {
                (
                    port,
                    PortState {
                        upstream,
                        open: true,
                        cyclic,
                    },
                )
            })
            .collect();
        let outputs = Arc::new(Outputs(outputs));
        Self {
            id,
            dataflow,
            events: events.1,
            events_tx: events.0,
            ports,
            outputs,
            tasks: Vec::new(),
            session: None,
            upstream_grace: VANISH_GRACE,
            liveliness: HashMap::new(),
            returns: tokio::sync::watch::channel(0).0,
        }
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn dataflow(&self) -> &str {
        &self.dataflow
    }

    /// The node wired to input `port`, if there is such an input.
    pub fn upstream(&self, port: &str) -> Option<&str> {
        self.ports.get(port).map(|p| p.upstream.as_str())
    }

    /// The node's Zenoh session, for operators with a protocol of their own beyond ports and
    /// RPCs (distributed meta-training's worker tokens and task queries); `None` in a node
    /// built without one.
    pub fn session(&self) -> Option<&zenoh::Session> {
        self.session.as_ref()
    }

    /// Counts the upstreams that came back after they were gone (a restarted process, a
    /// link that came back up): an operator that must re-send state its consumers may have
    /// missed waits on `changed()`. Counted while the operator calls [`Node::recv`].
    pub fn upstream_returns(&self) -> tokio::sync::watch::Receiver<u64> {
        self.returns.subscribe()
    }

    /// The outputs, for the runtime to close after the operator returns.
    pub fn outputs_handle(&self) -> Arc<Outputs> {
        self.outputs.clone()
    }

    pub fn output(&self, name: &str) -> Result<&Output, NodeError> {
        self.outputs
            .get(name)
            .ok_or_else(|| NodeError::NoSuchOutput {
                node: self.id.clone(),
                output: name.to_string(),
            })
    }

    /// Sends `message` on output `name`.
    pub async fn send<M: Message>(
        &self,
        name: &str,
        message: &M,
        capture_time_ns: u64,
    ) -> Result<u64, NodeError> {
        self.output(name)?.send(message, capture_time_ns).await
    }

    /// Publishes raw bytes on a key outside gasflow's layout, for bridges to other systems
    /// (e.g. the CDR of a ROS 2 message on the key `zenoh-bridge-ros2dds` maps to a topic).
    /// Never dropped: like outputs, it blocks rather than lose the message.
    pub async fn put_external(&self, key: &str, payload: Vec<u8>) -> Result<(), NodeError> {
        let session = self.session.as_ref().ok_or_else(|| NodeError::Publish {
            key: key.to_string(),
            reason: "the node has no session".into(),
        })?;
        session
            .put(key, payload)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(|e| NodeError::Publish {
                key: key.to_string(),
                reason: e.to_string(),
            })
    }

    /// Declares the request / response endpoint `gasflow/<dataflow>/<node>/rpc/<name>`.
    pub async fn declare_rpc(&self, name: &str) -> Result<crate::Rpc, NodeError> {
        let key = gasflow_schemas::keys::rpc(&self.dataflow, &self.id, name);
        let session = self.session.as_ref().ok_or_else(|| NodeError::Publish {
            key: key.clone(),
            reason: "the node has no session".into(),
        })?;
        let queryable = session
            .declare_queryable(&key)
            .await
            .map_err(|e| NodeError::Publish {
                key: key.clone(),
                reason: format!("cannot declare the endpoint: {e}"),
            })?;
        Ok(crate::Rpc::new(key, queryable))
    }

    /// The next input. `Ok(None)` once every input port is closed by its producer (at once
    /// for a node without inputs); an error when a producer vanished without closing.
    pub async fn recv(&mut self) -> Result<Option<Input>, NodeError> {
        loop {
            // Ended: every input closed, or every input from outside a cycle this node is in
            // (what comes back around the cycle cannot keep it alive: it would never end).
            let fed_from_outside = self.ports.values().any(|p| !p.cyclic);
            let ended = self
                .ports
                .values()
                .filter(|p| !(fed_from_outside && p.cyclic))
                .all(|p| !p.open);
            if ended {
                return Ok(None);
            }
            let Some(event) = self.events.recv().await else {
                return Ok(None);
            };
            match event {
                Event::Data(input) => {
                    if self.ports.get(&input.port).is_some_and(|p| p.open) {
                        return Ok(Some(input));
                    }
                }
                Event::End { port } => {
                    if let Some(p) = self.ports.get_mut(&port) {
                        p.open = false;
                    }
                }
                Event::UpstreamGone { upstream } => {
                    let state = self.liveliness.entry(upstream.clone()).or_default();
                    *state = (state.0 + 1, true);
                    let (tx, change, grace) =
                        (self.events_tx.clone(), state.0, self.upstream_grace);
                    tokio::spawn(async move {
                        tokio::time::sleep(grace).await;
                        let _ = tx
                            .send(Event::UpstreamGoneConfirmed { upstream, change })
                            .await;
                    });
                }
                Event::UpstreamBack { upstream } => {
                    let state = self.liveliness.entry(upstream.clone()).or_default();
                    if state.1 {
                        tracing::info!(node = %self.id, "upstream `{upstream}` is back");
                        self.returns.send_modify(|n| *n += 1);
                    }
                    *state = (state.0 + 1, false);
                }
                Event::UpstreamGoneConfirmed { upstream, change } => {
                    if self.liveliness.get(&upstream).map(|s| s.0) != Some(change) {
                        continue; // it came back (and maybe went again) since
                    }
                    let mut open: Vec<&str> = self
                        .ports
                        .iter()
                        .filter(|(_, p)| p.open && p.upstream == upstream)
                        .map(|(name, _)| name.as_str())
                        .collect();
                    if !open.is_empty() {
                        open.sort_unstable();
                        let ports = open
                            .iter()
                            .map(|p| format!("input `{p}`"))
                            .collect::<Vec<_>>()
                            .join(", ");
                        return Err(NodeError::UpstreamVanished { upstream, ports });
                    }
                }
            }
        }
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}
