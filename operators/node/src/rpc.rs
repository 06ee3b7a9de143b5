//! Request / response endpoints of a node (`gasflow/<dataflow>/<node>/rpc/<name>`): a client
//! sends a message as a query's payload and gets a message (or an error text) back. Zenoh
//! queryables underneath; the operator sees only requests and replies.

use arrow_buffer::Buffer;
use gasflow_schemas::{DecodeError, Message};
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};

use crate::NodeError;

/// A declared endpoint; dropping it undeclares it.
pub struct Rpc {
    key: String,
    queryable: Queryable<FifoChannelHandler<Query>>,
}

impl Rpc {
    pub(crate) fn new(key: String, queryable: Queryable<FifoChannelHandler<Query>>) -> Self {
        Self { key, queryable }
    }

    /// The key expression clients query.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The next request; `None` once the endpoint is closed.
    pub async fn recv(&self) -> Option<Request> {
        self.queryable
            .recv_async()
            .await
            .ok()
            .map(|query| Request { query })
    }
}

/// One request. Answer it with [`Request::reply`] or [`Request::reply_err`]; a request dropped
/// unanswered ends the client's query with no reply.
pub struct Request {
    query: Query,
}

impl Request {
    /// A selector parameter (`...?task=cup_handle`).
    pub fn param(&self, name: &str) -> Option<String> {
        self.query.parameters().get(name).map(str::to_string)
    }

    /// The payload as a message of kind `M`.
    pub fn decode<M: Message>(&self) -> Result<M, DecodeError> {
        let bytes = self
            .query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        gasflow_schemas::decode(Buffer::from_vec(bytes))
    }

    /// Replies with `message` (Arrow IPC, like outputs).
    pub async fn reply<M: Message>(self, message: &M) -> Result<(), NodeError> {
        let key = self.query.key_expr().clone();
        self.query
            .reply(key.clone(), gasflow_schemas::encode(message))
            .await
            .map_err(|e| NodeError::Publish {
                key: key.to_string(),
                reason: e.to_string(),
            })
    }

    /// Replies with a message already encoded ([`gasflow_schemas::encode`]): for one large
    /// message served to many clients, encoded once and shared, not copied, per reply.
    pub async fn reply_encoded(self, bytes: bytes::Bytes) -> Result<(), NodeError> {
        let key = self.query.key_expr().clone();
        self.query
            .reply(key.clone(), zenoh::bytes::ZBytes::from(bytes))
            .await
            .map_err(|e| NodeError::Publish {
                key: key.to_string(),
                reason: e.to_string(),
            })
    }

    /// Replies with an error text the client shows.
    pub async fn reply_err(self, text: impl Into<String>) -> Result<(), NodeError> {
        let key = self.query.key_expr().to_string();
        self.query
            .reply_err(text.into())
            .await
            .map_err(|e| NodeError::Publish {
                key,
                reason: e.to_string(),
            })
    }
}
