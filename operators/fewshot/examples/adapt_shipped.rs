//! Few-shot segmentation with the shipped meta-checkpoint `models/gas-small`: the model is
//! loaded, adapted to 5 support images of each of 3 generated tasks (a "tool" whose grip is the
//! grasp area; colours and grip side differ per task), and asked for the grip in a query image
//! it has not seen. For each task it prints the query's IoU before adaptation (the
//! meta-initialisation as it is) and after, with the adaptation's steps, loss and time.
//!
//! `cargo run -p gasflow-fewshot --example adapt_shipped [-- STEPS]` (default 30; the paper's
//! test time is 60).

use std::path::Path;
use std::time::Instant;

use gasflow_fewshot::adapt::{AdaptConfig, adapt};
use gasflow_fewshot::outlier::{MIN_FRACTION_OF_LARGEST, eliminate_outliers, iou};
use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};
use gasflow_fewshot::{Device, checkpoint};

const SUPPORT: usize = 5;

fn main() -> anyhow::Result<()> {
    let steps: usize = match std::env::args().nth(1) {
        Some(s) => s.parse()?,
        None => 30,
    };
    let run = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/gas-small");
    let device = Device::flex();
    let loaded = checkpoint::load(&run, &device)?;
    let model = &loaded.config.model;
    println!(
        "models/gas-small: a U-Net of base width {} and depth {}, meta-trained for {} Reptile iterations",
        model.base_width, model.depth, loaded.iteration
    );

    // Test-time settings of the run (its 96 px input, its loss), with fewer steps.
    let config = AdaptConfig {
        steps,
        ..AdaptConfig::test_of(&loaded.config.reptile)
    };
    let spec = SyntheticTasks {
        tasks: 3,
        images_per_task: SUPPORT + 1,
        size: config.image_size,
    };
    println!(
        "{} generated tasks of {}x{} px images: adapt on {SUPPORT}, predict 1; {} Adam steps of {} images\n",
        spec.tasks, spec.size, spec.size, config.steps, config.inner_batch
    );
    let (mut before_sum, mut after_sum) = (0.0, 0.0);
    for task in generate_tasks(&spec, 7) {
        let (support_images, query_image) = task.images.split_at(SUPPORT);
        let (support_masks, query_mask) = task.masks.split_at(SUPPORT);
        let truth = &query_mask[0];
        let grip = truth.pixels().filter(|p| p.0[0] > 0).count();

        let adapt_with = |c: &AdaptConfig| {
            adapt(
                &loaded.model,
                loaded.adam.clone(),
                support_images,
                support_masks,
                c,
                &device,
            )
        };
        // 0 steps: the meta-initialisation as it is.
        let start = adapt_with(&AdaptConfig {
            steps: 0,
            ..config.clone()
        })?;
        let before = iou(&start.predict(query_image)?[0].mask, truth);

        let t0 = Instant::now();
        let adapted = adapt_with(&config)?;
        let seconds = t0.elapsed().as_secs_f64();
        let predicted = &adapted.predict(query_image)?[0];
        let after = iou(&predicted.mask, truth);
        let cleaned = iou(
            &eliminate_outliers(&predicted.mask, MIN_FRACTION_OF_LARGEST),
            truth,
        );
        let area = predicted.mask.pixels().filter(|p| p.0[0] > 0).count();
        println!(
            "{}: query grip {grip} px, predicted {area} px; IoU {before:.3} before, {after:.3} after \
             adapting ({cleaned:.3} with outlier elimination); {} steps, final loss {:.3}, {seconds:.1} s",
            task.name, adapted.steps, adapted.last_loss
        );
        before_sum += before;
        after_sum += after;
    }
    let n = spec.tasks as f64;
    println!(
        "\nmean query IoU: {:.3} before adaptation, {:.3} after",
        before_sum / n,
        after_sum / n
    );
    Ok(())
}
