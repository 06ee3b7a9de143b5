//! The dataset pipeline on one small scene: the generator writes a GraspNet-format scene (a mug,
//! a drill and a box, 6 frames at 320 x 180, with grasp labels) into a temporary directory, the
//! GraspNet reader opens it again as any GraspNet scene (objects, camera, grasps of a frame), and
//! the GAS builder turns it into Parquet shards of few-shot tasks, of which one is printed.
//!
//! `cargo run -p gasflow-datasets --example synth_to_gas [-- DIR]`
//!
//! With `DIR` the scene (`DIR/graspnet`) and the shards (`DIR/gas`) stay there, to be looked
//! at (`gasflow dataset inspect DIR/gas` draws a contact sheet).

use std::path::PathBuf;

use gasflow_datasets::Silent;
use gasflow_datasets::gas::shards::for_each_task;
use gasflow_datasets::gas::{GasConfig, build};
use gasflow_datasets::graspnet::GraspNetRoot;
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::{SynthConfig, generate};

fn main() -> anyhow::Result<()> {
    let temporary = tempfile::tempdir()?;
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| temporary.path().to_path_buf());
    let (graspnet, gas) = (dir.join("graspnet"), dir.join("gas"));

    // Few surface samples per model: labelling is the slow part (the default is 192).
    let mut synth = SynthConfig {
        width: 320,
        height: 180,
        frames: 6,
        models: 3,
        kinds: vec![
            ObjectKind::Mug,
            ObjectKind::Drill,
            ObjectKind::BoxDistractor,
        ],
        objects_min: 3,
        objects_max: 3,
        seed: 5,
        camera_distance: (0.4, 0.45),
        ..SynthConfig::default()
    };
    synth.labels.points = 40;
    synth.labels.collision_samples = 800;
    let generated = generate(&synth, &graspnet, &Silent)?;
    println!(
        "generated 1 scene of {} frames at {}x{}: model pool (meshes, grasp labels) {:.1} s, \
         scene (collision labels, rendering) {:.1} s",
        synth.frames, synth.width, synth.height, generated.model_seconds, generated.scene_seconds
    );

    // Read back with the reader that reads the real GraspNet-1Billion.
    let root = GraspNetRoot::new(&graspnet);
    let scene = root.open_scene(0, "kinect")?;
    let k = scene.camera.intrinsics;
    println!(
        "GraspNet reader: scene_0000 holds objects {:?}, {} kinect frames, fx {:.1} fy {:.1} cx {:.1} cy {:.1} px",
        scene.object_ids,
        scene.camera.frames.len(),
        k[0],
        k[4],
        k[2],
        k[5]
    );
    // The generator's side file names each model's kind (GraspNet's own models have none).
    let kind = |obj_id: u32| {
        gasflow_datasets::synth::read_parts(&root.model_path(obj_id).with_file_name("parts.json"))
            .map(|p| p.kind.name())
    };
    for a in scene.read_annotations(0)? {
        println!(
            "  frame 0: object {} ({}) at {:.3?} m in the camera frame",
            a.obj_id,
            kind(a.obj_id)?,
            a.position
        );
    }
    let (mut grasps, mut best) = (0, None::<[f32; 17]>);
    scene.for_each_grasp(0, 0.4, |g| {
        grasps += 1;
        if best.is_none_or(|b| g.score() > b[0]) {
            best = Some(g.0);
        }
    })?;
    if let Some(b) = best {
        println!(
            "  frame 0: {grasps} collision-free grasps with mu <= 0.4 (graspnetAPI's loadGrasp); \
             best score {:.1}, width {:.3} m, on object {}",
            b[0], b[1], b[16]
        );
    }

    // The GAS recipe with the scene's 6 frames instead of frames 0, 20, ..., 240.
    let cfg = GasConfig {
        frame_step: 1,
        last_frame: synth.frames - 1,
        images_per_task: 4,
        ..GasConfig::default()
    };
    let manifest = build(&graspnet, &gas, &cfg, &Silent)?;
    let tasks: u64 = manifest.shards.iter().map(|s| s.tasks).sum();
    println!(
        "\nGAS builder: {tasks} tasks (objects whose grasp area covers at least {} % of every frame)",
        100.0 * cfg.min_area_fraction
    );
    for s in &manifest.shards {
        println!(
            "  {}: split {}, {} tasks, {} rows (one per image), sha256 {}...",
            s.name,
            s.split,
            s.tasks,
            s.rows,
            &s.sha256[..12]
        );
    }
    let first = manifest
        .shards
        .iter()
        .find(|s| s.tasks > 0)
        .ok_or_else(|| anyhow::anyhow!("no object passed the area filter"))?;
    let mut shown = false;
    for_each_task(&gas.join(&first.name), |task| {
        if !shown {
            println!(
                "task {} (the {}'s {}, split {}), {} images:",
                task.task_id,
                kind(task.images[0].object)?,
                task.task_name,
                task.split,
                task.images.len()
            );
            for im in &task.images {
                println!(
                    "  frame {}: {}x{} RGB ({} bytes of PNG), grasp-area mask {} pixels ({:.2} % of the image)",
                    im.frame,
                    im.width,
                    im.height,
                    im.image_png.len(),
                    im.mask_area,
                    100.0 * im.mask_area as f64 / (im.width * im.height) as f64
                );
            }
            shown = true;
        }
        Ok(())
    })?;
    Ok(())
}
