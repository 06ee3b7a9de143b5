//! Distributed Reptile meta-training over Zenoh: `metatrain/coordinator` holds the
//! meta-weights and spreads each meta-batch's tasks over any number of `metatrain/worker`s,
//! found through their liveliness tokens, which may join, leave or die mid-run.
//!
//! The protocol, on the keys of `gasflow_schemas::keys`:
//! - a worker declares `gasflow/<dataflow>/<coordinator>/workers/<instance>` and answers task
//!   queries at that key + `/rpc/task` ([`gasflow_schemas::MetaTask`] in,
//!   [`gasflow_schemas::MetaTaskResult`] out);
//! - the coordinator serves the iteration's weights at `gasflow/<dataflow>/<coordinator>/rpc/weights`
//!   ([`gasflow_schemas::MetaWeights`]); a worker fetches each version once;
//! - the coordinator's `progress` output ends when the run does, and so do its workers.
//!
//! A task's result depends only on the weight version, the task and its seed, so where it is
//! computed does not matter; with the inner Adam's `per_iteration` state the meta-weights are
//! the same for any number of workers, and with the paper's `carried` state one task runs at a
//! time (each needs the state the previous one left) and equals `gasflow train`.
//!
//! Builds on the few-shot crate's learning library (model, Reptile, checkpoints, shard tasks);
//! the checkpoints are `gasflow train`'s.

pub mod coordinator_operator;
pub mod dispatch;
pub mod exchange;
pub mod worker_operator;

mod query;
pub use query::ask_message;

use gasflow_node::ParamsError;

/// The checks both operators make on their params before anything runs: the device names a
/// backend this build has, and every `..._s` param is a duration (`gasflow_node::seconds`).
pub(crate) fn check_params(
    params: &marked_yaml::Node,
    device: &str,
    seconds: &[(&str, f64)],
) -> Result<(), ParamsError> {
    if let Err(e) = gasflow_fewshot::device::parse(device) {
        return Err(ParamsError::at(
            params.span(),
            format!("params: device: {e}"),
        ));
    }
    for (name, s) in seconds {
        if let Err(e) = gasflow_node::seconds(*s, false) {
            return Err(ParamsError::at(
                params.span(),
                format!("params.{name}: {e}"),
            ));
        }
    }
    Ok(())
}
