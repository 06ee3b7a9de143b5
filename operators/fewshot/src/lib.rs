//! Few-shot grasp-area segmentation, the learning core of the paper (REFERENCE §1): a U-Net
//! meta-trained with Reptile, adapted to a few masks at test time, with outlier elimination.
//!
//! Everything runs on burn 0.22's `flex` CPU backend with autodiff; the device is the only
//! runtime choice and is passed in. Plain data in, plain data out: tasks are `image` crate
//! RGB images and byte masks.

pub mod adam;
pub mod adapt;
pub mod augment;
pub mod checkpoint;
pub mod device;
pub mod error;
pub mod interval;
pub mod loss;
pub mod memory;
pub mod model;
pub mod outlier;
pub mod overlay;
pub mod pretrain;
pub mod reptile;
pub mod run_log;
pub mod shard_tasks;
pub mod synthetic;
pub mod task;
pub mod tuning;
pub mod weight_blob;
pub mod weights;

pub use adam::{AdamSettings, InnerAdam};
pub use adapt::{
    AdaptConfig, AdaptedModel, MetaModel, Prediction, TaskScore, adapt, evaluate_task, mean_miou,
    predict,
};
pub use error::FewshotError;
pub use loss::LossKind;
pub use model::{UNet, UNetConfig};
pub use reptile::{
    InnerAdamState, IterationPlan, IterationStats, MetaLearner, MetaLrSchedule, ReptileConfig,
    TaskDraw, TaskOutcome, TaskSource, TrainConfig, adapt_task,
};
pub use task::Task;

/// The burn device type, re-exported so users need no direct burn dependency.
pub use burn::prelude::Device;
