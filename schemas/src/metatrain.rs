//! The messages of distributed meta-training (`metatrain/coordinator` and `metatrain/worker`):
//! the weights of one iteration, a task given to a worker, the worker's result, and the
//! coordinator's progress. Tensors travel as one safetensors blob (names, shapes, dtype
//! f32 / f16 / bf16), which any safetensors reader opens.

use arrow_buffer::Buffer;

use crate::DecodeError;
use crate::columns::{MessageColumn, Row, column};
use crate::messages::{Message, MessageKind};

/// The meta-weights of one iteration (its "version"), as the coordinator serves them at
/// `gasflow/<dataflow>/<coordinator>/rpc/weights`.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaWeights {
    /// The run: a random id drawn when the coordinator starts, so that a restarted coordinator
    /// never takes a result computed for its predecessor.
    pub run: String,
    /// The iteration these weights start (0-based).
    pub version: u64,
    /// The run's training configuration (`gasflow train`'s config JSON).
    pub config: String,
    /// Digest of the training shards' manifest (`gasflow dataset gas`): workers must hold the
    /// same data.
    pub shards: String,
    /// Number format of weights on the wire: `f32` (exact), `f16` or `bf16`; workers answer
    /// in it too.
    pub wire: String,
    /// safetensors: `model/<path>` parameters, and in `per_iteration` mode the inner Adam's
    /// `adam.v/<path>` and, unless beta1 = 0, `adam.m/<path>` (steps in the metadata).
    pub tensors: Buffer,
}

/// One task of an iteration, sent to a worker as the payload of its `task` query.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaTask {
    pub run: String,
    /// The weight version (iteration) the task adapts.
    pub version: u64,
    /// Position of the task in the iteration's meta-batch (the order of averaging).
    pub slot: u32,
    /// Index of the task in the `train` split of the shards.
    pub task: u64,
    /// Seed of the task's randomness.
    pub seed: u64,
    /// In `carried` mode, the inner Adam's state the task starts from (safetensors); `None` in
    /// `per_iteration` mode, where it comes with the weights.
    pub adam: Option<Buffer>,
}

/// A worker's answer to a [`MetaTask`].
#[derive(Clone, Debug, PartialEq)]
pub struct MetaTaskResult {
    pub run: String,
    pub version: u64,
    pub slot: u32,
    pub task: u64,
    /// Loss of the last inner step.
    pub loss: f32,
    /// Seconds the worker computed (without transfers).
    pub compute_s: f64,
    /// The worker instance that computed it.
    pub worker: String,
    /// safetensors: the adapted parameters (`phi/<path>` in f32; in f16 / bf16 their change,
    /// `delta/<path>`, which keeps its precision where the weights would not) and the inner
    /// Adam's state after the task (`adam.v/<path>`, `adam.m/<path>` unless beta1 = 0, steps in the metadata).
    pub tensors: Buffer,
}

/// The coordinator's progress, once per iteration (its `progress` output).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainProgress {
    pub run: String,
    /// Iterations done.
    pub iteration: u64,
    /// Iterations of the run.
    pub iterations: u64,
    /// Mean loss of the iteration's tasks.
    pub loss: f32,
    pub meta_lr: f64,
    /// Validation mIoU, on iterations that validated.
    pub val_miou: Option<f64>,
    /// Workers alive at the end of the iteration.
    pub workers: u32,
    /// Seconds the iteration took.
    pub seconds: f64,
}

impl Message for MetaWeights {
    const KIND: MessageKind = MessageKind::MetaWeights;

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("run", |m| &m.run),
            column("version", |m| &m.version),
            column("config", |m| &m.config),
            column("shards", |m| &m.shards),
            column("wire", |m| &m.wire),
            column("tensors", |m| &m.tensors),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            run: row.get("run")?,
            version: row.get("version")?,
            config: row.get("config")?,
            shards: row.get("shards")?,
            wire: row.get("wire")?,
            tensors: row.get("tensors")?,
        })
    }
}

impl Message for MetaTask {
    const KIND: MessageKind = MessageKind::MetaTask;

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("run", |m| &m.run),
            column("version", |m| &m.version),
            column("slot", |m| &m.slot),
            column("task", |m| &m.task),
            column("seed", |m| &m.seed),
            column("adam", |m| &m.adam),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            run: row.get("run")?,
            version: row.get("version")?,
            slot: row.get("slot")?,
            task: row.get("task")?,
            seed: row.get("seed")?,
            adam: row.get("adam")?,
        })
    }
}

impl Message for MetaTaskResult {
    const KIND: MessageKind = MessageKind::MetaTaskResult;

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("run", |m| &m.run),
            column("version", |m| &m.version),
            column("slot", |m| &m.slot),
            column("task", |m| &m.task),
            column("loss", |m| &m.loss),
            column("compute_s", |m| &m.compute_s),
            column("worker", |m| &m.worker),
            column("tensors", |m| &m.tensors),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            run: row.get("run")?,
            version: row.get("version")?,
            slot: row.get("slot")?,
            task: row.get("task")?,
            loss: row.get("loss")?,
            compute_s: row.get("compute_s")?,
            worker: row.get("worker")?,
            tensors: row.get("tensors")?,
        })
    }
}

impl Message for TrainProgress {
    const KIND: MessageKind = MessageKind::TrainProgress;

    fn columns() -> Vec<MessageColumn<Self>> {
        vec![
            column("run", |m| &m.run),
            column("iteration", |m| &m.iteration),
            column("iterations", |m| &m.iterations),
            column("loss", |m| &m.loss),
            column("meta_lr", |m| &m.meta_lr),
            column("val_miou", |m| &m.val_miou),
            column("workers", |m| &m.workers),
            column("seconds", |m| &m.seconds),
        ]
    }

    fn from_row(row: &Row<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            run: row.get("run")?,
            iteration: row.get("iteration")?,
            iterations: row.get("iterations")?,
            loss: row.get("loss")?,
            meta_lr: row.get("meta_lr")?,
            val_miou: row.get("val_miou")?,
            workers: row.get("workers")?,
            seconds: row.get("seconds")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn round_trips_and_refuses_another_kind() {
        let weights = MetaWeights {
            run: "r1".into(),
            version: 7,
            config: "{}".into(),
            shards: "abc".into(),
            wire: "f32".into(),
            tensors: Buffer::from_vec(vec![1u8, 2, 3]),
        };
        assert_eq!(
            decode::<MetaWeights>(Buffer::from_vec(encode(&weights))).unwrap(),
            weights
        );
        let task = MetaTask {
            run: "r1".into(),
            version: 7,
            slot: 2,
            task: 40,
            seed: u64::MAX,
            adam: None,
        };
        assert_eq!(
            decode::<MetaTask>(Buffer::from_vec(encode(&task))).unwrap(),
            task
        );
        let result = MetaTaskResult {
            run: "r1".into(),
            version: 7,
            slot: 2,
            task: 40,
            loss: 0.5,
            compute_s: 1.5,
            worker: "w-1".into(),
            tensors: Buffer::from_vec(vec![9u8; 10]),
        };
        assert_eq!(
            decode::<MetaTaskResult>(Buffer::from_vec(encode(&result))).unwrap(),
            result
        );
        let progress = TrainProgress {
            run: "r1".into(),
            iteration: 3,
            iterations: 10,
            loss: 0.25,
            meta_lr: 1.0,
            val_miou: Some(0.5),
            workers: 2,
            seconds: 0.1,
        };
        assert_eq!(
            decode::<TrainProgress>(Buffer::from_vec(encode(&progress))).unwrap(),
            progress
        );
        assert!(decode::<MetaTask>(Buffer::from_vec(encode(&result))).is_err());
    }
}
