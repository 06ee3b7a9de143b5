//! Timing of the learning core: seconds per training step, per meta-iteration and per
//! adaptation, at the size (base width 16, 128 x 128 px, batch 5).

use std::time::Instant;

use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::InnerAdam;
use crate::adapt::{AdaptConfig, adapt};
use crate::model::UNetConfig;
use crate::reptile::{MetaLearner, TrainConfig, inner_loop};
use crate::synthetic::{SyntheticTasks, generate_tasks};
use crate::task::TensorSet;

/// PyTorch 2.15 on the CPU (2 threads) on the project's machine, seconds per training step at
/// the benchmark size (measured once, outside this program).
pub const PYTORCH_STEP_S: f64 = 0.22;
/// The same, seconds per meta-iteration (5 tasks x 5 steps x batch 5).
pub const PYTORCH_META_ITERATION_S: f64 = 5.0;

/// What to time.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchConfig {
    /// U-Net base width.
    pub base_width: usize,
    /// Square input side, pixels.
    pub image_size: u32,
    /// Timed training steps (after one warm-up step).
    pub steps: usize,
    /// Timed meta-iterations.
    pub meta_iterations: usize,
    /// Timed adaptations.
    pub adaptations: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            base_width: 16,
            image_size: 128,
            steps: 5,
            meta_iterations: 1,
            adaptations: 1,
        }
    }
}

/// Measured seconds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    /// The configuration timed.
    pub config: BenchConfig,
    /// Seconds per inner step (forward, backward, Adam) on a batch of 5.
    pub step_s: f64,
    /// Seconds per meta-iteration (5 tasks x 5 steps x batch 5, weight arithmetic, outer step).
    pub meta_iteration_s: f64,
    /// Seconds per adaptation (60 steps on 10 shots, batch 5) plus prediction of 2 images.
    pub adaptation_s: f64,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.config;
        writeln!(
            f,
            "U-Net base {}, depth 4, {}x{} px, batch 5, burn flex CPU",
            c.base_width, c.image_size, c.image_size
        )?;
        writeln!(
            f,
            "  training step     {:8.3} s   (PyTorch CPU reference {PYTORCH_STEP_S} s: x{:.2})",
            self.step_s,
            self.step_s / PYTORCH_STEP_S
        )?;
        writeln!(
            f,
            "  meta-iteration    {:8.3} s   (PyTorch CPU reference {PYTORCH_META_ITERATION_S} s: x{:.2})",
            self.meta_iteration_s,
            self.meta_iteration_s / PYTORCH_META_ITERATION_S
        )?;
        write!(
            f,
            "  adaptation        {:8.3} s   (60 steps, 10 shots, + predicting 2 images)",
            self.adaptation_s
        )
    }
}

/// Run the benchmark on `device`.
pub fn run_bench(config: &BenchConfig, device: &Device) -> BenchReport {
    let size = config.image_size;
    let tasks = generate_tasks(
        &SyntheticTasks {
            tasks: 5,
            images_per_task: 12,
            size,
        },
        0,
    );
    let mut train = TrainConfig::default();
    train.model = UNetConfig::new().with_base_width(config.base_width);
    train.reptile.image_size = size;
    train.reptile.test_image_size = size;
    let mut learner = MetaLearner::new(train.clone(), device).expect("benchmark config is valid");
    let ad = learner.device().clone();

    let task = &tasks[0];
    let set = TensorSet::new(&task.images[..10], &task.masks[..10], size, &ad);
    let mut adam = InnerAdam::new(train.reptile.inner_adam);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let warm = inner_loop(
        learner.model.clone(),
        &mut adam,
        &set,
        1,
        5,
        train.reptile.loss,
        &mut rng,
    );
    let t = Instant::now();
    let out = inner_loop(
        warm.model,
        &mut adam,
        &set,
        config.steps,
        5,
        train.reptile.loss,
        &mut rng,
    );
    assert!(out.last_loss.is_finite());
    let step_s = t.elapsed().as_secs_f64() / config.steps.max(1) as f64;

    let t = Instant::now();
    for _ in 0..config.meta_iterations {
        learner
            .meta_iteration_on(&tasks)
            .expect("generated tasks are valid");
    }
    let meta_iteration_s = t.elapsed().as_secs_f64() / config.meta_iterations.max(1) as f64;

    let adapt_config = AdaptConfig {
        steps: 60,
        image_size: size,
        ..AdaptConfig::default()
    };
    let t = Instant::now();
    for _ in 0..config.adaptations {
        let adapted = adapt(
            &learner.model,
            learner.adam.clone(),
            &task.images[..10],
            &task.masks[..10],
            &adapt_config,
            &ad,
        )
        .expect("generated support set is valid");
        adapted.predict(&task.images[10..12]).expect("prediction");
    }
    let adaptation_s = t.elapsed().as_secs_f64() / config.adaptations.max(1) as f64;
    BenchReport {
        config: config.clone(),
        step_s,
        meta_iteration_s,
        adaptation_s,
    }
}
