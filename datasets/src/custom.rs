//! The custom test set: the paper's five household tasks (cup handle, drill grip, fork grip,
//! screwdriver grip, tennis racket grip), ground truth from part labels, 12 images per task
//! (images 0-9 support, 10-11 query), in scenes unlike the training scenes: new model
//! instances, darker or brighter tables, other lighting, other distractors, higher and
//! closer, steeper camera positions. Written in the GAS shard format (split `custom`).

use std::path::Path;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::gas::shards::{
    MANIFEST_FORMAT, Manifest, ShardEntry, ShardWriter, Task, TaskImage, encode_gray_png,
    sha256_file, write_manifest,
};
use crate::graspnet::{GraspNetRoot, read_label_png};
use crate::synth::objects::ObjectKind;
use crate::synth::{
    CAMERA, Model, SynthConfig, build_model, parts_path, write_models, write_scene,
};
use crate::{DatasetError, Progress, Silent};

/// The five tasks: name and object kind.
pub const TASKS: [(&str, ObjectKind); 5] = [
    ("cup_handle", ObjectKind::Mug),
    ("drill_grip", ObjectKind::Drill),
    ("fork_grip", ObjectKind::Fork),
    ("screwdriver_grip", ObjectKind::Screwdriver),
    ("tennis_racket_grip", ObjectKind::TennisRacket),
];

/// Custom set settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CustomConfig {
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// Images per task (10 support + 2 query).
    pub images_per_task: usize,
    /// Scenes per task; the images are spread over them.
    pub scenes_per_task: usize,
    /// Frames rendered per scene; the ones that show the grasp part best are kept.
    pub frames_per_scene: u32,
    /// A kept image's part mask must cover at least this fraction of the image.
    pub min_area_fraction: f64,
}

impl Default for CustomConfig {
    fn default() -> Self {
        Self {
            width: 1280,
            height: 720,
            seed: 7,
            images_per_task: 12,
            scenes_per_task: 4,
            frames_per_scene: 8,
            min_area_fraction: 0.0005,
        }
    }
}

/// Builds the custom set under `out`: the generated scenes in `out/graspnet/` and the shard
/// `out/custom-00000.parquet` with its manifest.
pub fn build(
    out: &Path,
    cfg: &CustomConfig,
    progress: &dyn Progress,
) -> Result<Manifest, DatasetError> {
    let src = out.join("graspnet");
    let root = GraspNetRoot::new(&src);
    let per_scene = cfg.images_per_task.div_ceil(cfg.scenes_per_task.max(1));
    // Distractors unlike training: only boxes, balls, cans, hammers and knives besides the tool.
    let distractors = [
        ObjectKind::BoxDistractor,
        ObjectKind::Ball,
        ObjectKind::Can,
        ObjectKind::Hammer,
        ObjectKind::Knife,
    ];
    let mut kinds: Vec<ObjectKind> = TASKS.iter().map(|t| t.1).collect();
    kinds.extend(distractors);
    let synth = SynthConfig {
        width: cfg.width,
        height: cfg.height,
        frames: cfg.frames_per_scene,
        models: kinds.len() as u32 * 2,
        kinds: kinds.clone(),
        seed: cfg.seed ^ 0xC057_0000,
        camera_distance: (0.4, 0.55),
        camera_elevation: (50.0, 85.0),
        grasp_labels: false,
        ambient: (0.15, 0.3),
        table_brightness: (0.1, 0.95),
        ..SynthConfig::default()
    };
    std::fs::create_dir_all(&src).map_err(|e| DatasetError::io(&src, e))?;
    crate::synth::check_settings(&src, &synth)?;
    let models = write_models(&synth, &root, &Silent)?;
    progress.start("scenes", (TASKS.len() * cfg.scenes_per_task) as u64);
    std::fs::create_dir_all(out).map_err(|e| DatasetError::io(out, e))?;
    let shard_name = "custom-00000.parquet".to_string();
    let shard_path = out.join(&shard_name);
    let mut writer = ShardWriter::create(&shard_path)?;
    let mut scene_no = 0u32;
    for (t, (task_name, kind)) in TASKS.iter().enumerate() {
        let mut images: Vec<TaskImage> = Vec::new();
        let tools: Vec<&Model> = models.iter().filter(|m| m.kind == *kind).collect();
        let fillers: Vec<&Model> = models
            .iter()
            .filter(|m| distractors.contains(&m.kind))
            .collect();
        let mut attempts = 0;
        while images.len() < cfg.images_per_task {
            attempts += 1;
            if attempts > cfg.scenes_per_task * 4 {
                return Err(DatasetError::invalid(
                    out,
                    format!(
                        "task {task_name}: only {} of {} images show the grasp part",
                        images.len(),
                        cfg.images_per_task
                    ),
                ));
            }
            let mut rng = StdRng::seed_from_u64(cfg.seed.wrapping_mul(1000) + scene_no as u64);
            let tool = tools[rng.random_range(0..tools.len())];
            let n_fill = rng.random_range(2..=4usize).min(fillers.len());
            let mut chosen = vec![tool.id];
            while chosen.len() < 1 + n_fill {
                let f = fillers[rng.random_range(0..fillers.len())].id;
                if !chosen.contains(&f) {
                    chosen.push(f);
                }
            }
            let scene_models: Vec<Model> =
                chosen.iter().map(|&id| build_model(&synth, id)).collect();
            // write_scene draws its objects from the pool it is given: give it exactly these.
            let one = SynthConfig {
                objects_min: chosen.len() as u32,
                objects_max: chosen.len() as u32,
                ..synth.clone()
            };
            let summary = write_scene(&one, &root, &scene_models, scene_no, &Silent)?;
            progress.advance(1);
            if !summary.placements.iter().any(|p| p.model == tool.id) {
                scene_no += 1;
                continue;
            }
            let cam = crate::graspnet::SceneCamera::open(&root.scene_dir(scene_no), CAMERA)?;
            let grasp_part = kind.grasp_part().expect("task kinds have a grasp part") + 1;
            let mut candidates = Vec::new();
            for &f in &cam.frames {
                let label = read_label_png(&cam.dir.join("label").join(format!("{f:04}.png")))?;
                let parts = read_label_png(&parts_path(&cam.dir, f))?;
                if parts.data.len() != label.data.len() {
                    return Err(DatasetError::invalid(
                        parts_path(&cam.dir, f),
                        "part label size differs from the label image",
                    ));
                }
                let mask: Vec<u8> = label
                    .data
                    .iter()
                    .zip(&parts.data)
                    .map(|(&l, &p)| {
                        if l as u32 == tool.id + 1 && p == grasp_part {
                            255
                        } else {
                            0
                        }
                    })
                    .collect();
                let area = mask.iter().filter(|&&v| v != 0).count();
                if (area as f64) >= cfg.min_area_fraction * label.data.len() as f64 {
                    candidates.push((area, f, label.width, label.height, mask));
                }
            }
            candidates.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
            for (area, f, w, h, mask) in candidates.into_iter().take(per_scene) {
                if images.len() >= cfg.images_per_task {
                    break;
                }
                let rgb_path = cam.rgb_path(f);
                images.push(TaskImage {
                    scene: scene_no,
                    frame: f,
                    object: tool.id,
                    camera: CAMERA.into(),
                    width: w,
                    height: h,
                    intrinsics: cam.intrinsics,
                    camera_pose: cam.pose(f)?,
                    image_png: std::fs::read(&rgb_path)
                        .map_err(|e| DatasetError::io(&rgb_path, e))?,
                    mask_png: encode_gray_png(w, h, &mask),
                    mask_area: area as u32,
                });
            }
            scene_no += 1;
        }
        writer.write_task(&Task {
            task_id: format!("{task_name}/{t}"),
            split: "custom".into(),
            task_name: task_name.to_string(),
            images,
        })?;
    }
    progress.finish();
    let (rows, tasks) = (writer.rows, writer.tasks);
    writer.finish()?;
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        source: serde_json::json!({ "builder": "custom", "config": cfg }),
        shards: vec![ShardEntry {
            name: shard_name,
            split: "custom".into(),
            rows,
            tasks,
            sha256: sha256_file(&shard_path)?,
        }],
    };
    write_manifest(out, &manifest)?;
    Ok(manifest)
}
