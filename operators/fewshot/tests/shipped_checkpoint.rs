//! The shipped meta-checkpoints (`models/gas-small`, `models/parts-w256`) load with this code,
//! are the runs their READMEs describe, and adapt and predict: a format change that would
//! orphan them fails here.

use gasflow_fewshot::adapt::{AdaptConfig, adapt};
use gasflow_fewshot::checkpoint::Loaded;
use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};
use gasflow_fewshot::tuning::StepsChoice;
use gasflow_fewshot::{Device, checkpoint};

fn model_dir(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models")
        .join(name)
}

/// Loads `models/NAME`, checks its iteration, base width and log, adapts 2 steps on a small
/// generated task and predicts masks of the input's size.
fn loads_adapts_and_predicts(name: &str, iteration: u64, base_width: usize) -> Loaded {
    let run = model_dir(name);
    let device = Device::flex();
    let loaded = checkpoint::load(&run, &device).unwrap_or_else(|e| panic!("{name} loads: {e}"));
    assert_eq!(loaded.iteration, iteration);
    assert_eq!(
        (loaded.config.model.base_width, loaded.config.model.depth),
        (base_width, 4)
    );
    let log = std::fs::read_to_string(run.join("train-log.jsonl")).unwrap();
    assert_eq!(
        log.lines().count() as u64,
        iteration,
        "one log line per iteration"
    );

    let task = &generate_tasks(
        &SyntheticTasks {
            tasks: 1,
            images_per_task: 3,
            size: 40,
        },
        5,
    )[0];
    let mut config = AdaptConfig::test_of(&loaded.config.reptile);
    config.steps = 2;
    let adapted = adapt(
        &loaded.model,
        loaded.adam.clone(),
        &task.images[..2],
        &task.masks[..2],
        &config,
        &device,
    )
    .unwrap();
    let predictions = adapted.predict(&task.images[2..]).unwrap();
    assert_eq!(predictions[0].mask.dimensions(), (40, 40));
    assert!(
        predictions[0]
            .probability
            .iter()
            .all(|p| (0.0..=1.0).contains(p))
    );
    loaded
}

#[test]
fn the_shipped_checkpoint_loads_adapts_and_predicts() {
    let loaded = loads_adapts_and_predicts("gas-small", 150, 8);
    assert_eq!(loaded.config.reptile.test_image_size, 96);
}

#[test]
fn the_part_task_checkpoint_at_a_fixed_width_loads_adapts_and_predicts() {
    let loaded = loads_adapts_and_predicts("parts-w256", 200, 16);
    let r = &loaded.config.reptile;
    assert_eq!(
        (r.input_width, r.image_size, r.test_image_size),
        (256, 128, 128)
    );
    // The adaptation steps `gasflow tune` chose on validation tasks ship beside it.
    let choice = StepsChoice::load(&model_dir("parts-w256"))
        .unwrap()
        .expect("models/parts-w256/adaptation.json");
    assert_eq!(
        (
            choice.steps_for(1),
            choice.steps_for(5),
            choice.steps_for(10)
        ),
        (Some(12), Some(30), Some(60))
    );
}
