//! The custom test set: the paper's five household tasks (cup handle, drill grip, fork grip,
//! screwdriver grip, tennis racket grip), ground truth from part labels. Per task, images 0-9
//! are support (the best views of 4 scenes) and images 10.. query, one from each of 12 other
//! scenes that hold other instances of the object kind. The scenes are unlike the training
//! scenes: new model instances, darker or brighter tables, other lighting, other distractors,
//! higher and closer, steeper camera positions. Written in the GAS shard format (split
//! `custom`).

use std::path::Path;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::gas::shards::{
    MANIFEST_FORMAT, Manifest, ShardEntry, ShardWriter, Task, TaskImage, encode_gray_png,
    sha256_file, write_manifest,
};
use crate::graspnet::{GraspNetRoot, SceneCamera};
use crate::synth::objects::ObjectKind;
use crate::synth::{
    CAMERA, Model, SynthConfig, build_model, part_mask, read_frame_labels, write_models,
    write_scene,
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
    /// Scenes the support images (images `0..CUSTOM_SUPPORT` of each task) are spread over:
    /// the views that show the grasp part best.
    pub support_scenes: usize,
    /// Query scenes per task, one image each (the images after the support ones). They are
    /// other arrangements with other instances of the task's object kind than the support
    /// scenes, and their view is drawn among those that show the grasp part at least half as
    /// well as the scene's best.
    pub query_scenes: usize,
    /// Instances of each task's object kind in the model pool: the first half appear in the
    /// support scenes, the second half in the query scenes.
    pub instances_per_kind: u32,
    /// Frames rendered per scene.
    pub frames_per_scene: u32,
    /// A kept image's part mask must cover at least this fraction of the image.
    pub min_area_fraction: f64,
    /// The tasks built, by name (of [`TASKS`]); all five by default.
    pub tasks: Vec<String>,
}

impl Default for CustomConfig {
    fn default() -> Self {
        Self {
            width: 1280,
            height: 720,
            seed: 7,
            support_scenes: 4,
            query_scenes: 12,
            instances_per_kind: 4,
            frames_per_scene: 8,
            min_area_fraction: 0.0005,
            tasks: TASKS.iter().map(|t| t.0.to_string()).collect(),
        }
    }
}

/// The task of [`TASKS`] named `name`, or an error that lists them.
pub fn task_kind(name: &str) -> Result<ObjectKind, String> {
    TASKS
        .iter()
        .find(|t| t.0 == name)
        .map(|t| t.1)
        .ok_or_else(|| {
            let names: Vec<&str> = TASKS.iter().map(|t| t.0).collect();
            format!(
                "unknown task `{name}`; the custom set's tasks are {}",
                names.join(", ")
            )
        })
}

/// The support / query split of the custom set: images `0..CUSTOM_SUPPORT` are support.
pub const CUSTOM_SUPPORT: usize = 10;

/// One rendered view of the task's tool: its grasp-part mask and where it comes from.
struct View {
    area: usize,
    frame: u32,
    width: u32,
    height: u32,
    mask: Vec<u8>,
}

/// Builds the custom set under `out`: the generated scenes in `out/graspnet/` and the shard
/// `out/custom-00000.parquet` with its manifest.
pub fn build(
    out: &Path,
    cfg: &CustomConfig,
    progress: &dyn Progress,
) -> Result<Manifest, DatasetError> {
    if cfg.support_scenes == 0 || cfg.query_scenes == 0 || cfg.instances_per_kind < 2 {
        return Err(DatasetError::invalid(
            out,
            "the custom set needs at least one support and one query scene per task and 2 instances per kind",
        ));
    }
    if cfg.tasks.is_empty() {
        return Err(DatasetError::invalid(out, "no task to build"));
    }
    for name in &cfg.tasks {
        task_kind(name).map_err(|e| DatasetError::invalid(out, e))?;
    }
    let tasks: Vec<(usize, &(&str, ObjectKind))> = TASKS
        .iter()
        .enumerate()
        .filter(|(_, t)| cfg.tasks.iter().any(|n| n == t.0))
        .collect();
    let src = out.join("graspnet");
    let root = GraspNetRoot::new(&src);
    let per_scene = CUSTOM_SUPPORT.div_ceil(cfg.support_scenes);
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
        models: kinds.len() as u32 * cfg.instances_per_kind,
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
    progress.start(
        "scenes",
        (tasks.len() * (cfg.support_scenes + cfg.query_scenes)) as u64,
    );
    std::fs::create_dir_all(out).map_err(|e| DatasetError::io(out, e))?;
    let shard_name = "custom-00000.parquet".to_string();
    let shard_path = out.join(&shard_name);
    let mut writer = ShardWriter::create(&shard_path)?;
    let fillers: Vec<&Model> = models
        .iter()
        .filter(|m| distractors.contains(&m.kind))
        .collect();
    let mut scenes = SceneMaker {
        cfg,
        synth: &synth,
        root: &root,
        fillers: &fillers,
        progress,
        next_scene: 0,
    };
    for (t, (task_name, kind)) in tasks {
        let tools: Vec<&Model> = models.iter().filter(|m| m.kind == *kind).collect();
        let (support_tools, query_tools) = tools.split_at(tools.len() / 2);
        let grasp_part = kind.grasp_part().expect("task kinds have a grasp part") + 1;
        let mut images: Vec<TaskImage> = Vec::new();
        let mut attempts = 0;
        while images.len() < CUSTOM_SUPPORT {
            attempts += 1;
            if attempts > cfg.support_scenes * 4 {
                return Err(too_few(
                    out,
                    task_name,
                    "support",
                    images.len(),
                    CUSTOM_SUPPORT,
                ));
            }
            let Some((scene, cam, tool, mut views)) = scenes.make(support_tools, grasp_part)?
            else {
                continue;
            };
            views.sort_by(|a, b| b.area.cmp(&a.area).then(a.frame.cmp(&b.frame)));
            for view in views.into_iter().take(per_scene) {
                if images.len() < CUSTOM_SUPPORT {
                    images.push(task_image(scene, &cam, tool, view)?);
                }
            }
        }
        let mut queries = 0;
        attempts = 0;
        while queries < cfg.query_scenes {
            attempts += 1;
            if attempts > cfg.query_scenes * 4 {
                return Err(too_few(out, task_name, "query", queries, cfg.query_scenes));
            }
            let Some((scene, cam, tool, views)) = scenes.make(query_tools, grasp_part)? else {
                continue;
            };
            let best = views.iter().map(|v| v.area).max().unwrap_or(0);
            let good: Vec<View> = views.into_iter().filter(|v| 2 * v.area >= best).collect();
            let mut rng = StdRng::seed_from_u64(cfg.seed.wrapping_mul(7919) + scene as u64);
            let pick = rng.random_range(0..good.len());
            let view = good
                .into_iter()
                .nth(pick)
                .expect("the best view is among them");
            images.push(task_image(scene, &cam, tool, view)?);
            queries += 1;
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

fn too_few(out: &Path, task: &str, what: &str, got: usize, want: usize) -> DatasetError {
    DatasetError::invalid(
        out,
        format!("task {task}: only {got} of {want} {what} images show the grasp part"),
    )
}

/// Renders the custom set's scenes, numbered in the order they are made.
struct SceneMaker<'a> {
    cfg: &'a CustomConfig,
    synth: &'a SynthConfig,
    root: &'a GraspNetRoot,
    fillers: &'a [&'a Model],
    progress: &'a dyn Progress,
    next_scene: u32,
}

impl SceneMaker<'_> {
    /// Renders the next scene: one of `tools` among 2-4 distractors. Returns the scene number, its
    /// camera, the tool's id and the views whose grasp part covers at least `min_area_fraction`, or
    /// `None` when the tool found no room on the table or no view shows its grasp part.
    fn make(
        &mut self,
        tools: &[&Model],
        grasp_part: u8,
    ) -> Result<Option<(u32, SceneCamera, u32, Vec<View>)>, DatasetError> {
        let scene_no = self.next_scene;
        self.next_scene += 1;
        let mut rng = StdRng::seed_from_u64(self.cfg.seed.wrapping_mul(1000) + scene_no as u64);
        let tool = tools[rng.random_range(0..tools.len())];
        let n_fill = rng.random_range(2..=4usize).min(self.fillers.len());
        let mut chosen = vec![tool.id];
        while chosen.len() < 1 + n_fill {
            let f = self.fillers[rng.random_range(0..self.fillers.len())].id;
            if !chosen.contains(&f) {
                chosen.push(f);
            }
        }
        let scene_models: Vec<Model> = chosen
            .iter()
            .map(|&id| build_model(self.synth, id))
            .collect();
        // write_scene draws its objects from the pool it is given: give it exactly these.
        let one = SynthConfig {
            objects_min: chosen.len() as u32,
            objects_max: chosen.len() as u32,
            ..self.synth.clone()
        };
        let summary = write_scene(&one, self.root, &scene_models, scene_no, &Silent)?;
        self.progress.advance(1);
        if !summary.placements.iter().any(|p| p.model == tool.id) {
            return Ok(None);
        }
        let cam = SceneCamera::open(&self.root.scene_dir(scene_no), CAMERA)?;
        let mut views = Vec::new();
        for &f in &cam.frames {
            let (label, parts) = read_frame_labels(&cam.dir, f)?;
            let mask = part_mask(&label, &parts, tool.id, grasp_part);
            let area = mask.iter().filter(|&&v| v != 0).count();
            if (area as f64) >= self.cfg.min_area_fraction * label.data.len() as f64 {
                views.push(View {
                    area,
                    frame: f,
                    width: label.width,
                    height: label.height,
                    mask,
                });
            }
        }
        Ok((!views.is_empty()).then_some((scene_no, cam, tool.id, views)))
    }
}

/// The shard row of one view of scene `scene`, seen by `cam`.
fn task_image(
    scene: u32,
    cam: &SceneCamera,
    tool: u32,
    view: View,
) -> Result<TaskImage, DatasetError> {
    part_task_image(
        scene,
        cam,
        CAMERA,
        tool,
        view.frame,
        (view.width, view.height),
        &view.mask,
    )
}

/// The shard row of frame `frame` of scene `scene` (seen by `cam`, folder `camera`) with the
/// part mask `mask` (`width x height`, 0 / 255) of object `object`.
pub(crate) fn part_task_image(
    scene: u32,
    cam: &SceneCamera,
    camera: &str,
    object: u32,
    frame: u32,
    (width, height): (u32, u32),
    mask: &[u8],
) -> Result<TaskImage, DatasetError> {
    let rgb_path = cam.rgb_path(frame);
    Ok(TaskImage {
        scene,
        frame,
        object,
        camera: camera.into(),
        width,
        height,
        intrinsics: cam.intrinsics,
        camera_pose: cam.pose(frame)?,
        image_png: std::fs::read(&rgb_path).map_err(|e| DatasetError::io(&rgb_path, e))?,
        mask_png: encode_gray_png(width, height, mask),
        mask_area: mask.iter().filter(|&&m| m != 0).count() as u32,
    })
}
