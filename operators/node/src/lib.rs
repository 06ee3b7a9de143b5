//! What a gasflow operator sees. An operator is registered by an [`OperatorSpec`] (its name,
//! its ports with their message kinds, its params), is built from its params, and runs against
//! a [`Node`]: it receives [`Input`]s and sends messages on its outputs. Where the node runs,
//! and which Zenoh session carries its messages, it never knows.

pub mod node;
pub mod params;
pub mod rpc;
pub mod spec;
pub mod transport;

pub use node::{Input, Node, NodeError, Output, Outputs};
pub use params::{
    DefaultsError, ParamDefaults, ParamsError, param_defaults, parse_params, seconds,
};
pub use rpc::{Request, Rpc};
pub use spec::{Operator, OperatorFuture, OperatorSpec, ParamDoc, PortSpec, Ports};
pub use transport::{NodeWiring, WiredInput, declare_node, loopback_config, zenoh_config};

/// Nanoseconds since the Unix epoch, now.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
