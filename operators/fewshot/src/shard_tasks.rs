//! GAS tasks read from Parquet shards (`gasflow-datasets`' format) as a [`TaskSource`]: an
//! index first, each task's images decoded only when it is drawn.

use std::path::Path;

use gasflow_datasets::custom::CUSTOM_SUPPORT;
use gasflow_datasets::gas::shards::{self, Manifest};
use image::{GrayImage, RgbImage};

use crate::error::FewshotError;
use crate::reptile::TaskSource;
use crate::task::{Split, Task};

/// The tasks of a shard directory: an index (file, row group, names) read without images;
/// each task is read from its row group and decoded when it is drawn, so memory does not grow
/// with the dataset.
pub struct ShardTasks {
    name: String,
    entries: Vec<shards::TaskEntry>,
    split_override: Option<usize>,
}

impl ShardTasks {
    /// Index every task of `split` (all splits when `None`) in the shards of `dir`.
    pub fn open(dir: &Path, split: Option<&str>) -> Result<Self, FewshotError> {
        let manifest: Manifest = shards::read_manifest(dir)?;
        let mut entries = Vec::new();
        for entry in &manifest.shards {
            if split.is_some_and(|s| s != entry.split) {
                continue;
            }
            let path = dir.join(&entry.name);
            for task in shards::task_index(&path)? {
                if split.is_none_or(|s| s == task.split) {
                    entries.push(task);
                }
            }
        }
        let name = format!("{} ({})", dir.display(), split.unwrap_or("all splits"));
        Ok(Self {
            name,
            entries,
            split_override: None,
        })
    }

    /// The index entry of task `index` (its shard, row group, id, split and task name).
    pub fn entry(&self, index: usize) -> &shards::TaskEntry {
        &self.entries[index]
    }

    /// Read task `index` with its metadata (scene, frame, object per image).
    pub fn read(&self, index: usize) -> Result<shards::Task, FewshotError> {
        let e = &self.entries[index];
        shards::read_task(&e.path, e.group)
            .map_err(|err| FewshotError::InvalidConfig(format!("task `{}`: {err}", e.task_id)))
    }

    /// Support = images `0..n`, query = the rest, for every task (instead of the default split,
    /// see [`ShardTasks::split_of`]).
    pub fn set_support_first(&mut self, n: Option<usize>) {
        self.split_override = n;
    }

    /// Whether every task is one of the custom test set's (split `custom`).
    pub fn is_custom_set(&self) -> bool {
        self.entries.iter().all(|e| e.split == CUSTOM_SPLIT)
    }

    /// A task read with [`ShardTasks::read`], decoded with its support / query split.
    pub fn decode(&self, task: &shards::Task) -> Result<Task, FewshotError> {
        decode(task, self.split_of(task))
    }

    /// The support / query split of a shard task: the custom set's 10 + 2, the paper's split
    /// for GAS tasks, or `support_first` when set.
    pub fn split_of(&self, task: &shards::Task) -> Split {
        match self.split_override {
            Some(n) => Split::First(n),
            None if task.split == CUSTOM_SPLIT => Split::First(CUSTOM_SUPPORT),
            None => Split::Paper,
        }
    }
}

/// The custom set's split name; its support is images 0-9, its query the rest.
const CUSTOM_SPLIT: &str = "custom";

fn decode(task: &shards::Task, split: Split) -> Result<Task, FewshotError> {
    let bad =
        |what: String| FewshotError::InvalidConfig(format!("task `{}`: {what}", task.task_id));
    let mut images = Vec::with_capacity(task.images.len());
    let mut masks = Vec::with_capacity(task.images.len());
    for (i, im) in task.images.iter().enumerate() {
        let rgb: RgbImage = image::load_from_memory(&im.image_png)
            .map_err(|e| bad(format!("image {i}: {e}")))?
            .to_rgb8();
        let mask: GrayImage = image::load_from_memory(&im.mask_png)
            .map_err(|e| bad(format!("mask {i}: {e}")))?
            .to_luma8();
        images.push(rgb);
        masks.push(mask);
    }
    Ok(Task {
        name: task.task_id.clone(),
        images,
        masks,
        split,
    })
}

impl TaskSource for ShardTasks {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn len(&self) -> usize {
        self.entries.len()
    }
    fn task(&self, index: usize) -> Result<Task, FewshotError> {
        let task = self.read(index)?;
        self.decode(&task)
    }
}
