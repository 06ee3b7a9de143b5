//! Reptile meta-training with the paper's settings (REFERENCE §1).
//!
//! Per meta-iteration: sample `meta_batch` tasks, each with a seed of its own; for each, clone
//! the meta-weights theta and take `inner_steps` Adam steps on batches of `inner_batch` support
//! pairs drawn with replacement, giving phi_i ([`adapt_task`]). Then one outer SGD step (weight
//! decay 1e-7) on the pseudo-gradient theta - mean(phi_i) with the scheduled meta learning rate
//! (lr 1 lands on mean(phi_i)).
//!
//! A task's randomness (zoom, augmentation, inner batches) comes from its seed only, and the
//! seeds are drawn from the run's stream when the iteration is planned
//! ([`MetaLearner::plan_iteration`]): so a task gives the same phi_i wherever it is computed,
//! which is what lets `metatrain` spread the tasks over workers. How the inner Adam's state
//! flows between tasks is [`InnerAdamState`].

use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::{AdamSettings, InnerAdam};
use crate::augment::{AugmentConfig, augment_pair, zoom_task};
use crate::error::FewshotError;
use crate::loss::{LossKind, segmentation_loss};
use crate::model::{UNet, UNetConfig};
use crate::task::{Task, TensorSet, resize_image, resize_mask, scaled_crops};
use crate::weights::{Selection, Weight, Weights};

/// Meta learning-rate schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MetaLrSchedule {
    /// The paper's code: `meta_lr` x 1 up to iteration 8,000, x 0.1 up to 15,000, x 0.01 up to
    /// 25,000, then x 0.001.
    #[default]
    Step,
    /// Linear from `meta_lr` to `meta_lr_final` over `iterations` (the original Reptile code;
    /// the paper only says "decreasing").
    Linear,
}

/// How the inner Adam's state flows between the tasks of a meta-iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InnerAdamState {
    /// The paper's code: one state carried from task to task and across iterations. Each task
    /// starts from the state the previous one left, so the tasks of an iteration run one after
    /// the other.
    #[default]
    Carried,
    /// Each task starts from the iteration's state; afterwards the state is the mean of the
    /// tasks' moments (in task order). The tasks are independent: they can run on any number
    /// of workers and give the same meta-weights.
    PerIteration,
}

/// All Reptile hyper-parameters; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReptileConfig {
    /// Meta-iterations (paper: 50,000).
    pub iterations: u64,
    /// Tasks per meta-iteration (paper: 5).
    pub meta_batch: usize,
    /// Support pairs per inner step, drawn with replacement (paper: 5).
    pub inner_batch: usize,
    /// Inner steps per task in training (paper: 5).
    pub inner_steps: usize,
    /// Inner steps per task in validation (paper: 12).
    pub inner_steps_val: usize,
    /// Inner steps when adapting at test time (paper: 60).
    pub inner_steps_test: usize,
    /// The inner Adam (paper: lr 3e-4, betas (0, 0.999), eps 1e-8, weight decay 1e-7).
    pub inner_adam: AdamSettings,
    /// How the inner Adam's state flows between tasks (paper: carried).
    pub inner_adam_state: InnerAdamState,
    /// Initial meta learning rate (paper: 1.0).
    pub meta_lr: f64,
    /// Final meta learning rate of the `linear` schedule (paper's last step: 0.001).
    pub meta_lr_final: f64,
    /// Meta learning-rate schedule (paper's code: `step`).
    pub meta_lr_schedule: MetaLrSchedule,
    /// Weight decay of the outer SGD (paper: 1e-7).
    pub outer_weight_decay: f64,
    /// Loss of the inner loop (paper's best: BCE + Dice).
    pub loss: LossKind,
    /// Augmentation of the training support images (paper's best: on).
    pub augment: AugmentConfig,
    /// Side of the square training input, pixels (paper: 182).
    pub image_size: u32,
    /// Side of the square test input, pixels (paper: 360).
    pub test_image_size: u32,
    /// Fixed-scale input instead of the paper's square resize (0: off, the paper). Frames are
    /// resized to this width with their aspect kept (256: 640x360 and 1280x720 frames alike
    /// become 256x144, the same field of view at the same scale); training and adaptation
    /// take square crops of side `image_size` / `test_image_size` from the resized frame (half
    /// of them around the part, see `task::scaled_crops`), and prediction runs on the whole
    /// resized frame. A part gets the pixels of the resized frame, not of a squash of the
    /// whole frame into `image_size`: 128 px crops of a 256 px wide frame see it at twice the
    /// linear resolution of a 128 px squash, for the same cost per training step.
    pub input_width: u32,
    /// Crops per support image when `input_width` is on.
    pub crops_per_image: usize,
    /// Validate every this many iterations (paper: 1,000; 0: never).
    pub validate_every: u64,
    /// Validation tasks (paper: 50).
    pub validation_tasks: usize,
    /// Checkpoint every this many iterations (0: only at the end).
    pub checkpoint_every: u64,
    /// Seed of the model initialisation and of the run's random stream.
    pub seed: u64,
}

impl Default for ReptileConfig {
    fn default() -> Self {
        Self {
            iterations: 50_000,
            meta_batch: 5,
            inner_batch: 5,
            inner_steps: 5,
            inner_steps_val: 12,
            inner_steps_test: 60,
            inner_adam: AdamSettings::default(),
            inner_adam_state: InnerAdamState::Carried,
            meta_lr: 1.0,
            meta_lr_final: 0.001,
            meta_lr_schedule: MetaLrSchedule::Step,
            outer_weight_decay: 1e-7,
            loss: LossKind::BceDice,
            augment: AugmentConfig::default(),
            image_size: 182,
            test_image_size: 360,
            input_width: 0,
            crops_per_image: 4,
            validate_every: 1_000,
            validation_tasks: 50,
            checkpoint_every: 1_000,
            seed: 0,
        }
    }
}

impl ReptileConfig {
    /// Meta learning rate of 0-based iteration `iteration`.
    pub fn meta_lr_at(&self, iteration: u64) -> f64 {
        match self.meta_lr_schedule {
            MetaLrSchedule::Step => {
                let n = iteration + 1;
                let factor = match n {
                    0..=8_000 => 1.0,
                    8_001..=15_000 => 0.1,
                    15_001..=25_000 => 0.01,
                    _ => 0.001,
                };
                self.meta_lr * factor
            }
            MetaLrSchedule::Linear => {
                let frac = (iteration as f64 / self.iterations.max(1) as f64).min(1.0);
                self.meta_lr * (1.0 - frac) + self.meta_lr_final * frac
            }
        }
    }

    /// Rejects settings that cannot run.
    pub fn validate(&self) -> Result<(), FewshotError> {
        let bad = |what: &str| Err(FewshotError::InvalidConfig(what.to_string()));
        if self.meta_batch == 0 {
            return bad("reptile.meta_batch must be at least 1");
        }
        if self.inner_batch == 0 {
            return bad("reptile.inner_batch must be at least 1");
        }
        if self.image_size < 2 || self.test_image_size < 2 {
            return bad("reptile.image_size and test_image_size must be at least 2 pixels");
        }
        if self.input_width > 8192 {
            return bad("reptile.input_width must be 0 (off) or a width up to 8192 pixels");
        }
        if self.input_width > 0 && self.crops_per_image == 0 {
            return bad("reptile.crops_per_image must be at least 1 when input_width is on");
        }
        if !(self.inner_adam.lr > 0.0 && self.inner_adam.eps > 0.0) {
            return bad("reptile.inner_adam.lr and eps must be positive");
        }
        if !(0.0..1.0).contains(&self.inner_adam.beta1)
            || !(0.0..1.0).contains(&self.inner_adam.beta2)
        {
            return bad("reptile.inner_adam betas must be in [0, 1)");
        }
        Ok(())
    }
}

/// Everything a run needs, saved as `config.json` next to its checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// The U-Net (paper: base width 64, depth 4). Missing keys take the paper's values;
    /// unknown ones are refused.
    #[serde(deserialize_with = "strict_model")]
    pub model: UNetConfig,
    /// Reptile.
    pub reptile: ReptileConfig,
}

/// The `model` section read key by key: burn's `Config` derive accepts (and drops) keys it
/// does not know, so a typo would silently train the paper's model.
fn strict_model<'de, D: serde::Deserializer<'de>>(d: D) -> Result<UNetConfig, D::Error> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Keys {
        base_width: Option<usize>,
        depth: Option<usize>,
        in_channels: Option<usize>,
    }
    let keys = Keys::deserialize(d)?;
    let paper = UNetConfig::new();
    Ok(UNetConfig {
        base_width: keys.base_width.unwrap_or(paper.base_width),
        depth: keys.depth.unwrap_or(paper.depth),
        in_channels: keys.in_channels.unwrap_or(paper.in_channels),
    })
}

impl TrainConfig {
    /// Checks model and Reptile settings.
    pub fn validate(&self) -> Result<(), FewshotError> {
        if self.model.base_width == 0 || self.model.in_channels == 0 {
            return Err(FewshotError::InvalidConfig(
                "model.base_width and in_channels must be positive".into(),
            ));
        }
        if self
            .model
            .base_width
            .checked_shl(self.model.depth as u32)
            .is_none()
            || self.model.depth > 12
        {
            return Err(FewshotError::InvalidConfig(
                "model.depth is too large".into(),
            ));
        }
        if (self.reptile.image_size as usize) < (1 << self.model.depth) {
            return Err(FewshotError::InvalidConfig(format!(
                "reptile.image_size {} is smaller than 2^depth = {}",
                self.reptile.image_size,
                1 << self.model.depth
            )));
        }
        self.reptile.validate()
    }
}

/// Where training tasks come from: anything indexable.
pub trait TaskSource {
    /// A name for messages.
    fn name(&self) -> String;
    /// Number of tasks.
    fn len(&self) -> usize;
    /// True when there is no task.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Task `index` (`index < len()`).
    fn task(&self, index: usize) -> Result<Task, FewshotError>;
}

impl TaskSource for [Task] {
    fn name(&self) -> String {
        format!("{} in-memory tasks", self.len())
    }
    fn len(&self) -> usize {
        <[Task]>::len(self)
    }
    fn task(&self, index: usize) -> Result<Task, FewshotError> {
        Ok(self[index].clone())
    }
}

impl TaskSource for Vec<Task> {
    fn name(&self) -> String {
        self.as_slice().name()
    }
    fn len(&self) -> usize {
        self.as_slice().len()
    }
    fn task(&self, index: usize) -> Result<Task, FewshotError> {
        Ok(self[index].clone())
    }
}

/// The result of one inner loop.
pub struct InnerResult {
    /// The adapted model.
    pub model: UNet,
    /// Loss of the last inner step.
    pub last_loss: f32,
}

/// `steps` Adam steps on batches of `batch` pairs drawn with replacement from `set`.
pub fn inner_loop(
    mut model: UNet,
    adam: &mut InnerAdam,
    set: &TensorSet,
    steps: usize,
    batch: usize,
    loss: LossKind,
    rng: &mut impl Rng,
) -> InnerResult {
    let mut last_loss = f32::NAN;
    for step in 0..steps {
        let indices: Vec<usize> = (0..batch).map(|_| rng.random_range(0..set.len())).collect();
        let (x, y) = set.batch(&indices);
        let value = segmentation_loss(loss, model.forward(x), y);
        let grads = value.backward();
        if step + 1 == steps {
            last_loss = value.into_scalar::<f32>();
        }
        model = adam.step(model, &grads);
    }
    InnerResult { model, last_loss }
}

/// What one meta-iteration did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationStats {
    /// 0-based index of the iteration just taken.
    pub iteration: u64,
    /// Meta learning rate used.
    pub meta_lr: f64,
    /// Mean over the tasks of the last inner step's loss.
    pub loss: f32,
}

/// The state of a meta-training run: meta-weights, inner Adam, iteration, random stream.
pub struct MetaLearner {
    /// The run's configuration.
    pub config: TrainConfig,
    /// The meta-model theta (on an autodiff device).
    pub model: UNet,
    /// The inner Adam, carried across tasks and iterations.
    pub adam: InnerAdam,
    /// Meta-iterations taken so far.
    pub iteration: u64,
    /// The run's random stream (task sampling, inner batches); checkpointed.
    pub rng: ChaCha8Rng,
    device: Device,
}

impl MetaLearner {
    /// A fresh run: the model is initialised from `config.reptile.seed` on `device` (autodiff
    /// is enabled on it if it is not).
    pub fn new(config: TrainConfig, device: &Device) -> Result<Self, FewshotError> {
        config.validate()?;
        let device = device.clone().autodiff();
        // The weights depend on the seed only, not on what else drew random numbers meanwhile.
        let model = config.model.init_seeded(&device, config.reptile.seed);
        let adam = InnerAdam::new(config.reptile.inner_adam);
        let rng = ChaCha8Rng::seed_from_u64(config.reptile.seed);
        Ok(Self {
            config,
            model,
            adam,
            iteration: 0,
            rng,
            device,
        })
    }

    /// Re-assemble a run from its parts (used by checkpoint loading).
    pub fn from_parts(
        config: TrainConfig,
        model: UNet,
        adam: InnerAdam,
        iteration: u64,
        rng: ChaCha8Rng,
        device: &Device,
    ) -> Self {
        Self {
            config,
            model,
            adam,
            iteration,
            rng,
            device: device.clone().autodiff(),
        }
    }

    /// The autodiff device the run computes on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Plan the next meta-iteration over a source of `n_tasks` tasks: its task indices
    /// (distinct when the source has enough tasks) and one seed per task, drawn from the run's
    /// stream.
    pub fn plan_iteration(&mut self, n_tasks: usize) -> IterationPlan {
        let k = self.config.reptile.meta_batch;
        let indices = if n_tasks >= k {
            rand::seq::index::sample(&mut self.rng, n_tasks, k).into_vec()
        } else {
            (0..k).map(|_| self.rng.random_range(0..n_tasks)).collect()
        };
        let tasks = indices
            .into_iter()
            .map(|index| TaskDraw {
                index,
                seed: self.rng.random(),
            })
            .collect();
        IterationPlan {
            iteration: self.iteration,
            tasks,
        }
    }

    /// One meta-iteration on tasks drawn from `source`.
    pub fn meta_iteration(
        &mut self,
        source: &(impl TaskSource + ?Sized),
    ) -> Result<IterationStats, FewshotError> {
        if source.is_empty() {
            return Err(FewshotError::NoTasks(source.name()));
        }
        let plan = self.plan_iteration(source.len());
        let tasks = plan
            .tasks
            .iter()
            .map(|d| source.task(d.index))
            .collect::<Result<Vec<_>, _>>()?;
        let seeds: Vec<u64> = plan.tasks.iter().map(|d| d.seed).collect();
        self.iterate(&tasks, &seeds)
    }

    /// One meta-iteration on the given tasks (their support images train; queries are unused),
    /// with task seeds drawn from the run's stream.
    pub fn meta_iteration_on(&mut self, tasks: &[Task]) -> Result<IterationStats, FewshotError> {
        let seeds: Vec<u64> = tasks.iter().map(|_| self.rng.random()).collect();
        self.iterate(tasks, &seeds)
    }

    fn iterate(&mut self, tasks: &[Task], seeds: &[u64]) -> Result<IterationStats, FewshotError> {
        let r = &self.config.reptile;
        let mut carried = self.adam.clone();
        let mut outcomes = Vec::with_capacity(tasks.len());
        let mut states = Vec::new();
        for (task, &seed) in tasks.iter().zip(seeds) {
            match r.inner_adam_state {
                InnerAdamState::Carried => {
                    outcomes.push(adapt_task(
                        &self.model,
                        &mut carried,
                        task,
                        seed,
                        r,
                        &self.device,
                    )?);
                }
                InnerAdamState::PerIteration => {
                    let mut adam = self.adam.clone();
                    outcomes.push(adapt_task(
                        &self.model,
                        &mut adam,
                        task,
                        seed,
                        r,
                        &self.device,
                    )?);
                    states.push(adam);
                }
            }
        }
        let adam = match r.inner_adam_state {
            InnerAdamState::Carried => carried,
            InnerAdamState::PerIteration => InnerAdam::mean_of(&states).unwrap_or(carried),
        };
        Ok(self.finish_iteration(&outcomes, adam))
    }

    /// Ends the planned iteration: the outer step towards the mean of the tasks' adapted
    /// weights (summed in the order given: keep the plan's order), the inner Adam's state
    /// after the iteration, and the iteration count.
    pub fn finish_iteration(
        &mut self,
        outcomes: &[TaskOutcome],
        adam: InnerAdam,
    ) -> IterationStats {
        let r = &self.config.reptile;
        let meta_lr = r.meta_lr_at(self.iteration);
        let mut sum: Option<Weights> = None;
        for outcome in outcomes {
            sum = Some(match sum {
                None => outcome.phi.clone(),
                Some(s) => s.add(&outcome.phi),
            });
        }
        if let Some(sum) = sum {
            let theta = Weights::of(&self.model, Selection::Parameters);
            let mean = sum.scale(1.0 / outcomes.len() as f64);
            let updated = outer_sgd(&theta, &mean, meta_lr, r.outer_weight_decay);
            let model = self.model.clone();
            self.model = updated
                .apply_to(model, Selection::Parameters)
                .expect("meta-weights have the model's own paths and shapes");
        }
        self.adam = adam;
        let loss = outcomes.iter().map(|o| o.loss).sum::<f32>() / outcomes.len().max(1) as f32;
        let stats = IterationStats {
            iteration: self.iteration,
            meta_lr,
            loss,
        };
        self.iteration += 1;
        stats
    }
}

/// A task of a planned meta-iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskDraw {
    /// Index of the task in the training source.
    pub index: usize,
    /// Seed of the task's randomness (zoom, augmentation, inner batches).
    pub seed: u64,
}

/// The tasks of one meta-iteration, in the order their weights are averaged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IterationPlan {
    /// 0-based index of the iteration.
    pub iteration: u64,
    /// Its tasks.
    pub tasks: Vec<TaskDraw>,
}

/// What one task's inner loop gives back.
#[derive(Debug, Clone)]
pub struct TaskOutcome {
    /// The adapted parameters phi_i.
    pub phi: Weights,
    /// Loss of the last inner step.
    pub loss: f32,
}

/// One task's inner loop during meta-training: `theta` adapted with `adam` on `task`'s
/// support images (zoomed, resized to the training size, augmented), every random choice
/// drawn from `seed`. `device` is `theta`'s (autodiff) device.
pub fn adapt_task(
    theta: &UNet,
    adam: &mut InnerAdam,
    task: &Task,
    seed: u64,
    r: &ReptileConfig,
    device: &Device,
) -> Result<TaskOutcome, FewshotError> {
    task.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let support = task.support_indices();
    let images: Vec<_> = support.iter().map(|&i| task.images[i].clone()).collect();
    let masks: Vec<_> = support.iter().map(|&i| task.masks[i].clone()).collect();
    let (images, masks): (Vec<_>, Vec<_>) = if r.input_width > 0 {
        // Fixed scale: no zoom (it would change the scale); a width jitter of +-19 % instead.
        let width = r.input_width as f64 * 2f64.powf(rng.random_range(-0.25..=0.25));
        let multiple = 1u32 << theta.depth();
        let (images, masks) = scaled_crops(
            &images,
            &masks,
            width,
            r.image_size,
            r.crops_per_image,
            multiple,
            &mut rng,
        );
        images
            .iter()
            .zip(&masks)
            .map(|(image, mask)| augment_pair(image, mask, &r.augment, &mut rng))
            .unzip()
    } else {
        let (images, masks) = zoom_task(&images, &masks, &r.augment, &mut rng);
        images
            .iter()
            .zip(&masks)
            .map(|(image, mask)| {
                let (image, mask) = (
                    resize_image(image, r.image_size),
                    resize_mask(mask, r.image_size),
                );
                augment_pair(&image, &mask, &r.augment, &mut rng)
            })
            .unzip()
    };
    let set = TensorSet::new(&images, &masks, r.image_size, device);
    let result = inner_loop(
        theta.clone(),
        adam,
        &set,
        r.inner_steps,
        r.inner_batch,
        r.loss,
        &mut rng,
    );
    Ok(TaskOutcome {
        phi: Weights::of(&result.model, Selection::Parameters),
        loss: result.last_loss,
    })
}

/// SGD with L2 weight decay on the pseudo-gradient `g = theta - mean_phi`:
/// `theta - lr (g + wd theta)`.
pub fn outer_sgd(theta: &Weights, mean_phi: &Weights, lr: f64, weight_decay: f64) -> Weights {
    let entries = theta
        .entries
        .iter()
        .map(|(path, t)| {
            let phi = &mean_phi.entries[path];
            let mut g = t.value.clone() - phi.value.clone();
            if weight_decay != 0.0 {
                g = g + t.value.clone().mul_scalar(weight_decay);
            }
            let value = t.value.clone() - g.mul_scalar(lr);
            (
                path.clone(),
                Weight {
                    shape: t.shape.clone(),
                    value,
                },
            )
        })
        .collect();
    Weights { entries }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{SyntheticTasks, generate_tasks};

    #[test]
    fn step_schedule_is_the_codes() {
        let c = ReptileConfig::default();
        assert_eq!(c.meta_lr_at(0), 1.0);
        assert_eq!(c.meta_lr_at(7_999), 1.0);
        assert_eq!(c.meta_lr_at(8_000), 0.1);
        assert_eq!(c.meta_lr_at(14_999), 0.1);
        assert_eq!(c.meta_lr_at(15_000), 0.01);
        assert_eq!(c.meta_lr_at(24_999), 0.01);
        assert_eq!(c.meta_lr_at(25_000), 0.001);
        let l = ReptileConfig {
            meta_lr_schedule: MetaLrSchedule::Linear,
            iterations: 100,
            ..c
        };
        assert_eq!(l.meta_lr_at(0), 1.0);
        assert!((l.meta_lr_at(50) - 0.5005).abs() < 1e-12);
    }

    #[test]
    fn defaults_are_the_papers_and_partial_json_fills_them() {
        let c: TrainConfig = serde_json::from_str(r#"{"reptile": {"iterations": 10}}"#).unwrap();
        assert_eq!(c.reptile.iterations, 10);
        assert_eq!(c.reptile.meta_batch, 5);
        assert_eq!(c.reptile.inner_adam.eps, 1e-8);
        assert_eq!(c.reptile.inner_adam.beta1, 0.0);
        assert_eq!(c.model, UNetConfig::new());
        let err =
            serde_json::from_str::<TrainConfig>(r#"{"reptile": {"inner_stepz": 3}}"#).unwrap_err();
        assert!(err.to_string().contains("inner_stepz"), "{err}");
        let err =
            serde_json::from_str::<TrainConfig>(r#"{"model": {"base_widht": 16}}"#).unwrap_err();
        assert!(err.to_string().contains("base_widht"), "{err}");
        let partial: TrainConfig =
            serde_json::from_str(r#"{"model": {"base_width": 16}}"#).unwrap();
        assert_eq!(partial.model, UNetConfig::new().with_base_width(16));
        let round: TrainConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(round, c);
    }

    #[test]
    fn outer_step_with_lr_one_lands_on_the_mean() {
        let device = Device::flex();
        let w = |v: [f32; 2]| Weight {
            shape: vec![2],
            value: Tensor::from_floats(v, &device),
        };
        let mut theta = Weights::default();
        theta.entries.insert("a".into(), w([1.0, 2.0]));
        let mut mean = Weights::default();
        mean.entries.insert("a".into(), w([3.0, -2.0]));
        let out = outer_sgd(&theta, &mean, 1.0, 0.0);
        out.entries["a"]
            .value
            .clone()
            .into_data()
            .assert_eq(&TensorData::from([3.0f32, -2.0]), true);
        let half = outer_sgd(&theta, &mean, 0.5, 0.0);
        half.entries["a"]
            .value
            .clone()
            .into_data()
            .assert_eq(&TensorData::from([2.0f32, 0.0]), true);
    }

    /// A base-2, depth-2 U-Net at 32 px, 2 inner steps, `meta_batch` tasks an iteration.
    fn tiny_config(meta_batch: usize) -> TrainConfig {
        let mut config = TrainConfig::default();
        config.model = UNetConfig::new().with_base_width(2).with_depth(2);
        config.reptile.image_size = 32;
        config.reptile.inner_steps = 2;
        config.reptile.meta_batch = meta_batch;
        config
    }

    #[test]
    fn a_meta_iteration_moves_the_weights_and_carries_adam_state() {
        let tasks = generate_tasks(
            &SyntheticTasks {
                tasks: 3,
                size: 32,
                ..Default::default()
            },
            1,
        );
        let mut learner = MetaLearner::new(tiny_config(2), &Device::flex()).unwrap();
        let before = Weights::of(&learner.model, Selection::Parameters);
        let stats = learner.meta_iteration(&tasks).unwrap();
        assert!(stats.loss.is_finite());
        assert_eq!(learner.iteration, 1);
        let after = Weights::of(&learner.model, Selection::Parameters);
        let diff = (before.entries["outc.weight"].value.clone()
            - after.entries["outc.weight"].value.clone())
        .abs()
        .sum()
        .into_scalar::<f32>();
        assert!(diff > 0.0);
        // 2 tasks x 2 steps on one carried optimizer.
        assert_eq!(learner.adam.state["outc.weight"].step, 4);
    }

    #[test]
    fn per_iteration_tasks_are_independent_of_order_and_place() {
        let tasks = generate_tasks(
            &SyntheticTasks {
                tasks: 4,
                size: 32,
                ..Default::default()
            },
            2,
        );
        let mut config = tiny_config(3);
        config.reptile.inner_adam_state = InnerAdamState::PerIteration;
        let device = Device::flex();
        let mut straight = MetaLearner::new(config.clone(), &device).unwrap();
        let mut by_hand = MetaLearner::new(config, &device).unwrap();
        for _ in 0..2 {
            straight.meta_iteration(&tasks).unwrap();
            let plan = by_hand.plan_iteration(tasks.len());
            // Adapt the tasks last to first, each from the iteration's state, as workers might.
            let mut done: Vec<(usize, TaskOutcome, InnerAdam)> = plan
                .tasks
                .iter()
                .enumerate()
                .rev()
                .map(|(slot, draw)| {
                    let mut adam = by_hand.adam.clone();
                    let r = &by_hand.config.reptile;
                    let outcome = adapt_task(
                        &by_hand.model,
                        &mut adam,
                        &tasks[draw.index],
                        draw.seed,
                        r,
                        by_hand.device(),
                    )
                    .unwrap();
                    (slot, outcome, adam)
                })
                .collect();
            done.sort_by_key(|(slot, ..)| *slot);
            let states: Vec<InnerAdam> = done.iter().map(|(_, _, a)| a.clone()).collect();
            let outcomes: Vec<TaskOutcome> = done.into_iter().map(|(_, o, _)| o).collect();
            by_hand.finish_iteration(&outcomes, InnerAdam::mean_of(&states).unwrap());
        }
        let a = Weights::of(&straight.model, Selection::Parameters);
        let b = Weights::of(&by_hand.model, Selection::Parameters);
        for (path, w) in &a.entries {
            w.value
                .clone()
                .into_data()
                .assert_eq(&b.entries[path].value.clone().into_data(), true);
        }
        // Each task took 2 steps from the iteration's state: 2 iterations, 4 steps.
        assert_eq!(straight.adam.state["outc.weight"].step, 4);
        assert_eq!(by_hand.adam.state["outc.weight"].step, 4);
    }
}
