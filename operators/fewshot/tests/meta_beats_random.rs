//! Quality: a meta-initialisation trained by Reptile on generated tasks beats a random
//! initialisation when both adapt with the same steps, optimizer and seeds on the same held-out
//! tasks (tiny U-Net, 32 x 32 px, seconds on two cores).

use std::time::Instant;

use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};
use gasflow_fewshot::{
    AdaptConfig, Device, InnerAdam, MetaLearner, TrainConfig, UNetConfig, evaluate_task, mean_miou,
};

#[test]
fn meta_initialisation_beats_random_initialisation() {
    let started = Instant::now();
    let spec = SyntheticTasks {
        tasks: 24,
        images_per_task: 10,
        size: 32,
    };
    let train = generate_tasks(&spec, 1);
    let held_out = generate_tasks(&SyntheticTasks { tasks: 6, ..spec }, 2);

    let mut config = TrainConfig::default();
    config.model = UNetConfig::new().with_base_width(4).with_depth(2);
    config.reptile.image_size = 32;
    config.reptile.test_image_size = 32;
    // Paper settings except a larger inner learning rate, so that a few dozen iterations of a
    // tiny model show the effect.
    config.reptile.inner_adam.lr = 3e-3;
    config.reptile.seed = 5;
    let iterations = 40;

    let device = Device::flex();
    let mut learner = MetaLearner::new(config.clone(), &device).unwrap();
    // The same initial weights, never meta-trained.
    let random = MetaLearner::new(config.clone(), &device).unwrap();
    for _ in 0..iterations {
        learner.meta_iteration(&train).unwrap();
    }

    let adapt = AdaptConfig {
        steps: 12,
        image_size: 32,
        ..AdaptConfig::test_of(&config.reptile)
    };
    let fresh = InnerAdam::new(config.reptile.inner_adam);
    let score = |model: &gasflow_fewshot::UNet| {
        let scores: Vec<_> = held_out
            .iter()
            .map(|t| evaluate_task(model, &fresh, t, 5, &adapt, &device).unwrap())
            .collect();
        mean_miou(&scores, false)
    };
    let meta = score(&learner.model);
    let rand = score(&random.model);
    eprintln!(
        "held-out 5-shot mIoU after 12 steps: meta {meta:.3}, random {rand:.3} ({iterations} meta-iterations, {:.1} s)",
        started.elapsed().as_secs_f64()
    );
    assert!(meta > rand + 0.1, "meta {meta:.3} vs random {rand:.3}");
}
