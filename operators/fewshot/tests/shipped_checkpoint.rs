//! The shipped meta-checkpoint (`models/gas-small`) loads with this code, is the run its README
//! describes, and adapts and predicts: a format change that would orphan it fails here.

use gasflow_fewshot::adapt::{AdaptConfig, adapt};
use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};
use gasflow_fewshot::{Device, checkpoint};

#[test]
fn the_shipped_checkpoint_loads_adapts_and_predicts() {
    let run = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/gas-small");
    let device = Device::flex();
    let loaded = checkpoint::load(&run, &device).expect("models/gas-small loads");
    assert_eq!(loaded.iteration, 150);
    assert_eq!(
        (loaded.config.model.base_width, loaded.config.model.depth),
        (8, 4)
    );
    assert_eq!(loaded.config.reptile.test_image_size, 96);
    let log = std::fs::read_to_string(run.join("train-log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 150, "one log line per iteration");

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
}
