//! Supervised pre-training of the U-Net on part tasks, before (or instead of) Reptile.
//!
//! Reptile's inner loops take a few steps on one task at a time, so the features it builds grow
//! slowly. Here the same U-Net body gets one output channel per task name of the training set
//! (`mug_handle`, `drill_grip`, ...: a part of a kind) and is trained as an ordinary segmenter:
//! each batch mixes crops of images of every task, and each crop's loss (the run's loss, BCE +
//! Dice by default) is taken on its own task's channel only; the other channels see nothing of
//! it, since an image's other parts are labelled in other tasks, if at all. The crops are those
//! of meta-training (`reptile.input_width`, `image_size`, half of them around the part,
//! the run's augmentation), so the body learns at the scale it will be adapted and predict at.
//!
//! The result is an ordinary meta-checkpoint ([`collapse`]): the body as trained, and as its
//! one output channel the mean of the task channels (a detector of "any of these parts" that
//! adaptation specialises), with a fresh inner Adam. `gasflow eval` reads it as it is, and
//! `gasflow train --init` meta-trains on top of it.

use std::collections::BTreeMap;
use std::path::Path;

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use image::{GrayImage, RgbImage, imageops};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::{AdamSettings, InnerAdam};
use crate::augment::augment_pair;
use crate::checkpoint;
use crate::error::FewshotError;
use crate::loss::segmentation_loss;
use crate::model::UNet;
use crate::reptile::{MetaLearner, TaskSource, TrainConfig};
use crate::task::{Task, images_tensor, masks_tensor, resize_image, resize_mask, scaled_crops};
use crate::weight_blob::{self, BlobDtype};
use crate::weights::{Selection, Weight, Weights};

/// Pre-training settings (saved with the run; `--resume` continues with them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PretrainSettings {
    /// Optimiser steps.
    pub steps: u64,
    /// Images a step; each gives two crops (one around its part, one anywhere).
    pub images_per_step: usize,
    /// Adam of the pre-training (an ordinary one: momentum 0.9).
    pub adam: AdamSettings,
    /// Seed of the image draws, crops and augmentation (step `s` draws from `seed` and `s`
    /// alone, so a resumed run draws what an uninterrupted one would).
    pub seed: u64,
}

impl Default for PretrainSettings {
    fn default() -> Self {
        Self {
            steps: 2_000,
            images_per_step: 4,
            adam: AdamSettings {
                lr: 1e-3,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                weight_decay: 1e-7,
            },
            seed: 0,
        }
    }
}

impl PretrainSettings {
    /// Rejects settings that cannot run.
    pub fn validate(&self) -> Result<(), FewshotError> {
        if self.images_per_step == 0 {
            return Err(FewshotError::InvalidConfig(
                "pretrain: images_per_step must be at least 1".into(),
            ));
        }
        if !self.adam.lr.is_finite() || self.adam.lr <= 0.0 {
            return Err(FewshotError::InvalidConfig(
                "pretrain: the learning rate must be a positive number".into(),
            ));
        }
        Ok(())
    }
}

/// The U-Net body with one output channel per task name.
#[derive(Module, Debug)]
pub struct PretrainNet {
    /// The U-Net (its own 1x1 output convolution is not used while pre-training).
    pub unet: UNet,
    /// One logit per task name and pixel, from the body's features.
    pub head: Conv2d,
}

impl PretrainNet {
    /// `unet` with a head of `channels` outputs, each a copy of the U-Net's own output
    /// convolution: pre-training from a meta-trained run starts from what it predicts.
    pub fn new(unet: UNet, channels: usize, device: &Device) -> Self {
        let weights = Weights::of(&unet, Selection::Parameters);
        let mut own = Weights::default();
        for name in ["weight", "bias"] {
            let outc = &weights.entries[&format!("outc.{name}")];
            let mut shape = outc.shape.clone();
            shape[0] = channels;
            let value = outc.value.clone().repeat_dim(0, channels);
            own.entries.insert(name.into(), Weight { shape, value });
        }
        let base = weights.entries["outc.weight"].shape[1];
        let head = own
            .apply_to(
                Conv2dConfig::new([base, channels], [1, 1]).init(device),
                Selection::Parameters,
            )
            .expect("the head's weights have its own shapes");
        Self { unet, head }
    }

    /// # Shapes
    /// - input `[batch, 3, h, w]` -> `[batch, channels, h, w]` logits
    pub fn forward(&self, input: Tensor<4>) -> Tensor<4> {
        self.head.forward(self.unet.features(input))
    }
}

/// The pre-trained body as a U-Net of one output: the mean of the head's channels.
pub fn collapse(net: &PretrainNet) -> UNet {
    let head = Weights::of(&net.head, Selection::Parameters);
    let mut weights = Weights::of(&net.unet, Selection::All);
    for (name, path) in [("weight", "outc.weight"), ("bias", "outc.bias")] {
        let h = &head.entries[name];
        let channels = h.shape[0];
        let per = h.value.dims()[0] / channels;
        let mean = h
            .value
            .clone()
            .reshape([channels, per])
            .mean_dim(0)
            .reshape([per]);
        weights.entries.get_mut(path).expect("U-Net output").value = mean;
    }
    weights
        .apply_to(net.unet.clone(), Selection::All)
        .expect("the mean head has the output's shape")
}

/// The training images of the pre-training, in memory at a width a little above the largest
/// the crops ask for, each with the index of its task name.
pub struct PretrainData {
    /// Task names, sorted; a pair's `kind` indexes this.
    pub names: Vec<String>,
    /// Images, masks and task-name index.
    pub pairs: Vec<(RgbImage, GrayImage, usize)>,
}

impl PretrainData {
    /// Every image of every task of `source` (support and query: these are training tasks),
    /// resized to `width` (aspect kept) when wider, under the task name `name_of` gives each
    /// task (its index, the task). `on_task` is told each task done.
    pub fn load(
        source: &(impl TaskSource + ?Sized),
        width: u32,
        name_of: impl Fn(usize, &Task) -> String,
        mut on_task: impl FnMut(usize),
    ) -> Result<Self, FewshotError> {
        let mut by_name: BTreeMap<String, Vec<(RgbImage, GrayImage)>> = BTreeMap::new();
        for index in 0..source.len() {
            let task = source.task(index)?;
            task.validate()?;
            let pairs = by_name.entry(name_of(index, &task)).or_default();
            for (image, mask) in task.images.iter().zip(&task.masks) {
                pairs.push(shrink(image, mask, width));
            }
            on_task(index + 1);
        }
        if by_name.is_empty() {
            return Err(FewshotError::NoTasks(source.name()));
        }
        let names: Vec<String> = by_name.keys().cloned().collect();
        let pairs = by_name
            .into_values()
            .enumerate()
            .flat_map(|(kind, pairs)| pairs.into_iter().map(move |(i, m)| (i, m, kind)))
            .collect();
        Ok(Self { names, pairs })
    }
}

fn shrink(image: &RgbImage, mask: &GrayImage, width: u32) -> (RgbImage, GrayImage) {
    if image.width() <= width {
        return (image.clone(), mask.clone());
    }
    let height =
        ((image.height() as f64 * width as f64 / image.width() as f64).round() as u32).max(1);
    (
        imageops::resize(image, width, height, imageops::FilterType::Triangle),
        imageops::resize(mask, width, height, imageops::FilterType::Nearest),
    )
}

/// A pre-training run: the net, its Adam, the steps taken.
pub struct Pretrainer {
    /// The run's model and input settings (the crops, augmentation, loss, validation).
    pub config: TrainConfig,
    /// Pre-training settings.
    pub settings: PretrainSettings,
    /// Body and head, on an autodiff device.
    pub net: PretrainNet,
    /// The pre-training's Adam.
    pub adam: InnerAdam,
    /// Steps taken.
    pub step: u64,
    device: Device,
}

impl Pretrainer {
    /// A run from `unet` (a fresh initialisation or a run's meta-weights, on the autodiff
    /// device: its parameters must be trainable leaves) with `channels` task names.
    /// Pre-training needs the fixed-scale input (`reptile.input_width`).
    pub fn new(
        config: TrainConfig,
        settings: PretrainSettings,
        unet: UNet,
        channels: usize,
        device: &Device,
    ) -> Result<Self, FewshotError> {
        config.validate()?;
        settings.validate()?;
        if config.reptile.input_width == 0 {
            return Err(FewshotError::InvalidConfig(
                "pretrain needs reptile.input_width (the fixed-scale input), as parts-w256's config sets"
                    .into(),
            ));
        }
        let device = device.clone().autodiff();
        let net = PretrainNet::new(unet, channels, &device);
        let adam = InnerAdam::new(settings.adam);
        Ok(Self {
            config,
            settings,
            net,
            adam,
            step: 0,
            device,
        })
    }

    /// Re-assemble a run from its saved parts.
    pub fn from_parts(
        config: TrainConfig,
        settings: PretrainSettings,
        net: PretrainNet,
        adam: InnerAdam,
        step: u64,
        device: &Device,
    ) -> Self {
        Self {
            config,
            settings,
            net,
            adam,
            step,
            device: device.clone().autodiff(),
        }
    }

    /// One optimiser step on crops of `images_per_step` images drawn from `data`; the loss.
    pub fn step(&mut self, data: &PretrainData) -> Result<f32, FewshotError> {
        if data.pairs.is_empty() {
            return Err(FewshotError::InvalidConfig(
                "pretrain: no training images".into(),
            ));
        }
        let channels = data.names.len();
        let outputs = self.net.head.weight.dims()[0];
        if channels != outputs {
            return Err(FewshotError::InvalidConfig(format!(
                "pretrain: the images come under {channels} task names, the head has {outputs} outputs"
            )));
        }
        let r = &self.config.reptile;
        let mut rng = ChaCha8Rng::seed_from_u64(self.settings.seed);
        rng.set_stream(self.step);
        let multiple = 1u32 << self.net.unet.depth();
        let (mut images, mut masks, mut kinds) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..self.settings.images_per_step {
            let (image, mask, kind) = &data.pairs[rng.random_range(0..data.pairs.len())];
            let width = r.input_width as f64 * 2f64.powf(rng.random_range(-0.25..=0.25));
            let (crops, crop_masks) = scaled_crops(
                std::slice::from_ref(image),
                std::slice::from_ref(mask),
                width,
                r.image_size,
                2,
                multiple,
                &mut rng,
            );
            for (crop, crop_mask) in crops.iter().zip(&crop_masks) {
                let (crop, crop_mask) = (
                    resize_image(crop, r.image_size),
                    resize_mask(crop_mask, r.image_size),
                );
                let (crop, crop_mask) = augment_pair(&crop, &crop_mask, &r.augment, &mut rng);
                images.push(crop);
                masks.push(crop_mask);
                kinds.push(*kind);
            }
        }
        let x = images_tensor(&images, &self.device);
        let y = masks_tensor(&masks, &self.device);
        let mut onehot = vec![0.0f32; kinds.len() * channels];
        for (i, &k) in kinds.iter().enumerate() {
            onehot[i * channels + k] = 1.0;
        }
        let onehot = Tensor::<4>::from_data(
            TensorData::new(onehot, [kinds.len(), channels, 1, 1]),
            &self.device,
        );
        let logits = (self.net.forward(x) * onehot).sum_dim(1);
        let loss = segmentation_loss(r.loss, logits, y);
        let grads = loss.backward();
        let value = loss.into_scalar::<f32>();
        if !value.is_finite() {
            return Err(FewshotError::InvalidConfig(format!(
                "pretrain: the loss is {value} at step {}: lower the learning rate",
                self.step + 1
            )));
        }
        let net = self.net.clone();
        self.net = self.adam.step(net, &grads);
        self.step += 1;
        Ok(value)
    }

    /// The run as a meta-learner at iteration 0: the collapsed U-Net, a fresh inner Adam and
    /// the config's random stream, ready for `evaluate`, `checkpoint::save` and `--init`.
    pub fn to_learner(&self) -> MetaLearner {
        use rand::SeedableRng as _;
        MetaLearner::from_parts(
            self.config.clone(),
            collapse(&self.net),
            InnerAdam::new(self.config.reptile.inner_adam),
            0,
            ChaCha8Rng::seed_from_u64(self.config.reptile.seed),
            &self.device,
        )
    }
}

/// File of a pre-training run's own state (body, head, Adam), beside its `checkpoint.safetensors`.
pub const STATE_FILE: &str = "pretrain-state.safetensors";
/// File of a pre-training run's settings, task names and step count.
pub const RECORD_FILE: &str = "pretrain.json";

/// What `pretrain.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    /// The settings of the run.
    pub settings: PretrainSettings,
    /// The run's model and input settings.
    pub config: TrainConfig,
    /// The task names, one head channel each, in channel order.
    pub names: Vec<String>,
    /// Steps taken.
    pub step: u64,
    /// sha256 of the state file written with this record.
    pub state_sha256: String,
}

/// Save the run into `dir`: its state and record (to resume it) and, as
/// `checkpoint.safetensors`, the collapsed meta-checkpoint (to evaluate it or `--init` from it).
pub fn save(run: &Pretrainer, names: &[String], dir: &Path) -> Result<(), FewshotError> {
    std::fs::create_dir_all(dir).map_err(FewshotError::io(dir))?;
    let weights = Weights::of(&run.net, Selection::All);
    let state = weight_blob::encode(&[("net", &weights, BlobDtype::F32)], Some(&run.adam));
    let record = Record {
        settings: run.settings.clone(),
        config: run.config.clone(),
        names: names.to_vec(),
        step: run.step,
        state_sha256: checkpoint::sha256_hex(&state),
    };
    checkpoint::write_durably(&dir.join(STATE_FILE), &state)?;
    let json = serde_json::to_string_pretty(&record).expect("record serialises") + "\n";
    checkpoint::write_durably(&dir.join(RECORD_FILE), json.as_bytes())?;
    checkpoint::save(&run.to_learner(), dir)?;
    Ok(())
}

/// The run saved in `dir`, with its task names, ready to continue.
pub fn load(dir: &Path, device: &Device) -> Result<(Pretrainer, Vec<String>), FewshotError> {
    let record_path = dir.join(RECORD_FILE);
    let text = std::fs::read_to_string(&record_path).map_err(FewshotError::io(&record_path))?;
    let record: Record = serde_json::from_str(&text).map_err(|source| FewshotError::Config {
        path: record_path.clone(),
        source,
    })?;
    let state_path = dir.join(STATE_FILE);
    let corrupt = |reason: String| FewshotError::CorruptCheckpoint {
        path: state_path.clone(),
        reason,
    };
    let bytes = std::fs::read(&state_path).map_err(FewshotError::io(&state_path))?;
    if checkpoint::sha256_hex(&bytes) != record.state_sha256 {
        return Err(corrupt(format!(
            "its sha256 is not the one {} records (a save was interrupted, or the file changed)",
            record_path.display()
        )));
    }
    let blob = weight_blob::decode(&bytes, device).map_err(|e| corrupt(e.to_string()))?;
    let weights = blob
        .groups
        .get("net")
        .ok_or_else(|| corrupt("no `net` weights".into()))?;
    let device = device.clone().autodiff();
    let unet = record.config.model.init(&device);
    let net = PretrainNet::new(unet, record.names.len(), &device);
    let net = weights
        .apply_to(net, Selection::All)
        .map_err(|e| corrupt(e.to_string()))?;
    let mut adam = InnerAdam::new(record.settings.adam);
    adam.state = blob.adam.unwrap_or_default();
    let run = Pretrainer::from_parts(
        record.config,
        record.settings,
        net,
        adam,
        record.step,
        &device,
    );
    Ok((run, record.names))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::UNetConfig;
    use crate::synthetic::{SyntheticTasks, generate_tasks};

    fn tiny() -> (TrainConfig, Device) {
        let mut config = TrainConfig::default();
        config.model = UNetConfig::new().with_base_width(4).with_depth(2);
        config.reptile.image_size = 32;
        config.reptile.input_width = 48;
        (config, Device::flex().autodiff())
    }

    /// Two generated tasks of `images` 48 px images each, a task name each.
    fn two_tasks(images: usize, seed: u64) -> PretrainData {
        let spec = SyntheticTasks {
            tasks: 2,
            images_per_task: images,
            size: 48,
        };
        let tasks = generate_tasks(&spec, seed);
        PretrainData::load(tasks.as_slice(), 48, |_, t| t.name.clone(), |_| {}).unwrap()
    }

    #[test]
    fn the_head_starts_as_the_output_and_collapses_to_it() {
        let (config, device) = tiny();
        let unet = config.model.init_seeded(&device, 3);
        let x = Tensor::<4>::random([1, 3, 16, 16], burn::tensor::Distribution::Default, &device);
        let before = unet.forward(x.clone());
        let net = PretrainNet::new(unet, 3, &device);
        let out = net.forward(x.clone());
        for c in 0..3 {
            let channel = out.clone().narrow(1, c, 1);
            let diff = (channel - before.clone()).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-5, "channel {c} differs by {diff}");
        }
        let after = collapse(&net).forward(x);
        let diff = (after - before).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-5, "collapsed output differs by {diff}");
    }

    #[test]
    fn steps_lower_the_loss_and_replay_from_the_seed() {
        let (config, device) = tiny();
        let data = two_tasks(4, 5);
        assert_eq!(data.names.len(), 2);
        assert_eq!(data.pairs.len(), 8);
        let settings = PretrainSettings {
            images_per_step: 2,
            ..Default::default()
        };
        let unet = config.model.init_seeded(&device, 1);
        let channels = data.names.len();
        let mut a =
            Pretrainer::new(config.clone(), settings.clone(), unet, channels, &device).unwrap();
        let losses: Vec<f32> = (0..30).map(|_| a.step(&data).unwrap()).collect();
        let first: f32 = losses[..5].iter().sum();
        let last: f32 = losses[25..].iter().sum();
        assert!(last < first, "losses {losses:?}");
        // The same seed and step draw the same batch: a second run gives the same first loss.
        let unet = config.model.init_seeded(&device, 1);
        let mut b = Pretrainer::new(config, settings, unet, channels, &device).unwrap();
        assert_eq!(b.step(&data).unwrap(), losses[0]);
    }

    #[test]
    fn saved_runs_resume_exactly_and_refuse_a_changed_state() {
        let (config, device) = tiny();
        let data = two_tasks(3, 8);
        let settings = PretrainSettings {
            images_per_step: 1,
            ..Default::default()
        };
        let unet = config.model.init_seeded(&device, 2);
        let mut run = Pretrainer::new(config, settings, unet, 2, &device).unwrap();
        for _ in 0..3 {
            run.step(&data).unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        save(&run, &data.names, dir.path()).unwrap();
        // The meta-checkpoint beside the state is the collapsed model.
        let x = Tensor::<4>::random([2, 3, 16, 16], burn::tensor::Distribution::Default, &device);
        let loaded = checkpoint::load(dir.path(), &device).unwrap();
        let diff = (loaded.model.forward(x.clone()) - collapse(&run.net).forward(x))
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(
            diff < 1e-6,
            "checkpoint differs from the collapsed net by {diff}"
        );
        let (mut resumed, names) = load(dir.path(), &device).unwrap();
        assert_eq!((names, resumed.step), (data.names.clone(), 3));
        assert_eq!(resumed.step(&data).unwrap(), run.step(&data).unwrap());

        let state = dir.path().join(STATE_FILE);
        let mut bytes = std::fs::read(&state).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&state, bytes).unwrap();
        let err = load(dir.path(), &device).err().unwrap().to_string();
        assert!(err.contains("sha256") && err.contains(STATE_FILE), "{err}");
    }

    #[test]
    fn refuses_the_square_input() {
        let (mut config, device) = tiny();
        config.reptile.input_width = 0;
        let unet = config.model.init_seeded(&device, 1);
        let err = Pretrainer::new(config, PretrainSettings::default(), unet, 2, &device)
            .err()
            .unwrap();
        assert!(err.to_string().contains("input_width"), "{err}");
    }
}
