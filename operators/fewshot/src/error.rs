//! Errors of the few-shot crate: each names the task, image, file or tensor and what was expected.

use std::path::PathBuf;

/// Everything that can go wrong in training, adaptation, prediction and checkpoint I/O.
#[derive(Debug, thiserror::Error)]
pub enum FewshotError {
    /// Fewer images than the requested number of shots.
    #[error("task `{task}`: {shots} shots requested but only {available} support images")]
    NotEnoughImages {
        task: String,
        shots: usize,
        available: usize,
    },

    /// A task or support set without images.
    #[error("task `{task}`: no images")]
    NoImages { task: String },

    /// A mask with no foreground pixel (nothing to learn, IoU undefined).
    #[error("task `{task}`: mask {index} is empty (no foreground pixel)")]
    EmptyMask { task: String, index: usize },

    /// Numbers of images and masks differ.
    #[error("task `{task}`: {images} images but {masks} masks")]
    CountMismatch {
        task: String,
        images: usize,
        masks: usize,
    },

    /// An image and its mask (or a tensor and its expected shape) differ in size.
    #[error("task `{task}`: {what} is {got_w}x{got_h}, expected {expected_w}x{expected_h}")]
    SizeMismatch {
        task: String,
        what: String,
        expected_w: u32,
        expected_h: u32,
        got_w: u32,
        got_h: u32,
    },

    /// A configuration value that cannot work (zero steps, zero batch, ...).
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),

    /// A task source without tasks.
    #[error("task source `{0}` holds no tasks")]
    NoTasks(String),

    /// A checkpoint that cannot be read (truncated, not safetensors, missing metadata).
    #[error("checkpoint {path}: corrupt: {reason}")]
    CorruptCheckpoint { path: PathBuf, reason: String },

    /// A checkpoint written for another model (missing tensor, other shape, other format).
    #[error("checkpoint {path}: incompatible: {reason}")]
    IncompatibleCheckpoint { path: PathBuf, reason: String },

    /// A configuration file that does not parse.
    #[error("config {path}: {source}")]
    Config {
        path: PathBuf,
        source: serde_json::Error,
    },

    /// GAS shards that cannot be read (the error names the file and what is wrong).
    #[error(transparent)]
    Dataset(#[from] gasflow_datasets::DatasetError),

    /// File-system errors, with the file.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

impl FewshotError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }
}
