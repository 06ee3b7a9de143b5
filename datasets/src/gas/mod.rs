//! The Grasp Area Segmentation dataset, built from GraspNet-format scenes exactly as the
//! paper's code does (`REFERENCE.md` §3), written as Parquet shards.

pub mod mask;
pub mod merge;
pub mod shards;

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::graspnet::{Grasp, GraspNetRoot, LabelImage, Scene, decode_object_grasps};
use crate::{DatasetError, Progress};
use mask::{BlurVariant, GrayImage, grasp_area, grasp_location_map, object_mask};
pub use merge::{PART_FORMAT, PartManifest, merge, part_manifest_name};
use shards::{
    MANIFEST_FORMAT, Manifest, ShardEntry, ShardWriter, Task, TaskImage, encode_gray_png,
    sha256_file, shard_counts, write_manifest,
};

/// How scenes are split into train / val / test.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SplitRule {
    /// GraspNet numbering when any scene is >= 100 (`graspnet`), else `fractions`.
    #[default]
    Auto,
    /// Scenes 0-89 train, 90-99 val, 100 and up test (GraspNet's test scenes).
    Graspnet,
    /// In scene order: the first 80 % train, the next 10 % val, the last 10 % test (at least
    /// one scene each when there are three or more).
    Fractions,
}

/// GAS builder settings; defaults are the paper's code.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GasConfig {
    /// GAS uses the Kinect only.
    pub camera: String,
    /// Frames 0, step, 2 step, ... up to `last_frame` (0, 20, ..., 240).
    pub frame_step: u32,
    pub last_frame: u32,
    /// Grasps with mu <= this only (0.1: score 1.0).
    pub fric_coef_thresh: f32,
    pub blur: BlurVariant,
    /// An object is dropped from a scene if any of its frames' masks covers less than this
    /// fraction of the image (0.2 %).
    pub min_area_fraction: f64,
    /// Images per task (the paper: 9; its code's task maker: 10).
    pub images_per_task: usize,
    pub split: SplitRule,
    /// Scenes per shard (each shard holds one split).
    pub scenes_per_shard: usize,
}

impl Default for GasConfig {
    fn default() -> Self {
        Self {
            camera: "kinect".into(),
            frame_step: 20,
            last_frame: 240,
            fric_coef_thresh: 0.1,
            blur: BlurVariant::Code,
            min_area_fraction: 0.002,
            images_per_task: 9,
            split: SplitRule::Auto,
            scenes_per_shard: 8,
        }
    }
}

/// The split of each scene.
pub fn assign_splits(scenes: &[u32], rule: SplitRule) -> Vec<&'static str> {
    let rule = match rule {
        SplitRule::Auto if scenes.iter().any(|&s| s >= 100) => SplitRule::Graspnet,
        SplitRule::Auto => SplitRule::Fractions,
        r => r,
    };
    let n = scenes.len();
    let (n_val, n_test) = if n >= 3 {
        (
            ((n as f64) * 0.1).round().max(1.0) as usize,
            ((n as f64) * 0.1).round().max(1.0) as usize,
        )
    } else {
        (0, 0)
    };
    scenes
        .iter()
        .enumerate()
        .map(|(i, &s)| match rule {
            SplitRule::Graspnet => {
                if s < 90 {
                    "train"
                } else if s < 100 {
                    "val"
                } else {
                    "test"
                }
            }
            _ => {
                if i >= n - n_test {
                    "test"
                } else if i >= n - n_test - n_val {
                    "val"
                } else {
                    "train"
                }
            }
        })
        .collect()
}

/// One frame's per-object masks.
pub struct FrameMasks {
    pub frame: u32,
    pub width: u32,
    pub height: u32,
    pub intrinsics: [f64; 9],
    pub camera_pose: [f64; 16],
    /// (object id, mask).
    pub masks: Vec<(u32, GrayImage)>,
}

/// Each object's grasps (mu <= threshold, free of scene collisions) in its model frame, in
/// `object_id_list.txt` order. A scene's objects do not move, so a frame's grasps are these
/// moved by the frame's object poses: the labels are streamed once per scene, not per frame.
pub fn scene_model_grasps(
    scene: &Scene,
    fric_coef_thresh: f32,
) -> Result<Vec<Vec<Grasp>>, DatasetError> {
    let coll = scene.root.collision_label_path(scene.scene);
    let coll = coll.is_file().then_some(coll);
    let identity = [
        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ];
    scene
        .object_ids
        .par_iter()
        .enumerate()
        .map(|(i, &obj)| {
            let mut v = Vec::new();
            decode_object_grasps(
                &scene.root.grasp_label_path(obj),
                coll.as_deref().map(|p| (p, i)),
                &identity,
                obj,
                fric_coef_thresh,
                |g| v.push(g),
            )?;
            Ok(v)
        })
        .collect()
}

/// Computes the recipe for one frame of a scene: grasps (mu <= threshold, collision-free),
/// fingertip midpoints, blur / erode / dilate / threshold, times each object's label.
pub fn frame_masks(scene: &Scene, frame: u32, cfg: &GasConfig) -> Result<FrameMasks, DatasetError> {
    let grasps = scene_model_grasps(scene, cfg.fric_coef_thresh)?;
    frame_masks_with(scene, frame, cfg, &grasps)
}

/// [`frame_masks`] with the scene's model-frame grasps already decoded.
pub fn frame_masks_with(
    scene: &Scene,
    frame: u32,
    cfg: &GasConfig,
    model_grasps: &[Vec<Grasp>],
) -> Result<FrameMasks, DatasetError> {
    let label: LabelImage = scene.read_label(frame)?;
    let (w, h) = image::image_dimensions(scene.camera.rgb_path(frame)).map_err(|e| {
        DatasetError::invalid(
            scene.camera.rgb_path(frame),
            format!("not a readable PNG: {e}"),
        )
    })?;
    if (label.width, label.height) != (w, h) {
        return Err(DatasetError::invalid(
            scene.label_path(frame),
            format!(
                "label is {}x{}, the RGB image is {w}x{h}",
                label.width, label.height
            ),
        ));
    }
    let k = scene.camera.intrinsics;
    let ann_path = scene.annotation_path(frame);
    let mut grasps = Vec::new();
    for a in scene.read_annotations(frame)? {
        let i = scene.object_index(a.obj_id, &ann_path)?;
        let pose = a.pose();
        grasps.extend(
            model_grasps
                .get(i)
                .into_iter()
                .flatten()
                .map(|g| g.transformed(&pose)),
        );
    }
    let map = grasp_location_map(&grasps, &k, w, h);
    drop(grasps);
    let area = grasp_area(&map, cfg.blur);
    let masks = scene
        .object_ids
        .iter()
        .map(|&o| (o, object_mask(&area, &label.data, o)))
        .collect();
    Ok(FrameMasks {
        frame,
        width: w,
        height: h,
        intrinsics: k,
        camera_pose: scene.camera.pose(frame)?,
        masks,
    })
}

/// The frames the recipe uses that the scene has.
pub fn gas_frames(scene: &Scene, cfg: &GasConfig) -> Vec<u32> {
    (0..=cfg.last_frame)
        .step_by(cfg.frame_step.max(1) as usize)
        .filter(|f| scene.camera.frames.contains(f))
        .collect()
}

/// Indices of `k` of `n` frames spread evenly (all when k >= n).
pub fn spread(n: usize, k: usize) -> Vec<usize> {
    if k >= n {
        return (0..n).collect();
    }
    if k == 1 {
        return vec![0];
    }
    (0..k)
        .map(|i| ((i * (n - 1)) as f64 / (k - 1) as f64).round() as usize)
        .collect()
}

/// The tasks of one scene, after the area filter.
pub fn scene_tasks(
    scene: &Scene,
    split: &str,
    cfg: &GasConfig,
    on_frame: &(dyn Fn() + Sync),
) -> Result<Vec<Task>, DatasetError> {
    let frames = gas_frames(scene, cfg);
    let model_grasps = scene_model_grasps(scene, cfg.fric_coef_thresh)?;
    let per_frame: Vec<FrameMasks> = frames
        .par_iter()
        .map(|&f| {
            let r = frame_masks_with(scene, f, cfg, &model_grasps);
            on_frame();
            r
        })
        .collect::<Result<_, _>>()?;
    if per_frame.len() < cfg.images_per_task || per_frame.is_empty() {
        return Ok(Vec::new());
    }
    let pick = spread(per_frame.len(), cfg.images_per_task);
    let mut tasks = Vec::new();
    for (oi, &obj) in scene.object_ids.iter().enumerate() {
        let min_area = |fm: &FrameMasks| {
            (fm.width as f64 * fm.height as f64 * cfg.min_area_fraction).ceil() as usize
        };
        if per_frame
            .iter()
            .any(|fm| fm.masks[oi].1.area() < min_area(fm))
        {
            continue;
        }
        let images = pick
            .par_iter()
            .map(|&i| {
                let fm = &per_frame[i];
                let m = &fm.masks[oi].1;
                let path = scene.camera.rgb_path(fm.frame);
                let image_png = std::fs::read(&path).map_err(|e| DatasetError::io(&path, e))?;
                Ok(TaskImage {
                    scene: scene.scene,
                    frame: fm.frame,
                    object: obj,
                    camera: scene.camera.camera.clone(),
                    width: fm.width,
                    height: fm.height,
                    intrinsics: fm.intrinsics,
                    camera_pose: fm.camera_pose,
                    image_png,
                    mask_png: encode_gray_png(m.width, m.height, &m.data),
                    mask_area: m.area() as u32,
                })
            })
            .collect::<Result<Vec<_>, DatasetError>>()?;
        tasks.push(Task {
            task_id: format!("scene_{:04}/obj_{obj:03}", scene.scene),
            split: split.to_string(),
            task_name: "grasp_area".into(),
            images,
        });
    }
    Ok(tasks)
}

/// Builds the GAS shards of every scene under `graspnet` into `out`. Shards that already
/// exist and read back are kept (resume); each new shard is written under a temporary name.
pub fn build(
    graspnet: &Path,
    out: &Path,
    cfg: &GasConfig,
    progress: &dyn Progress,
) -> Result<Manifest, DatasetError> {
    let (manifest, _) = build_shards(graspnet, out, cfg, None, progress)?;
    write_manifest(out, &manifest)?;
    Ok(manifest)
}

/// One part of a job array: `index` of `count`, counted from 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Part {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Part {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!("`{s}`: expected I/N with 0 <= I < N, e.g. 0/4 ... 3/4 (parts count from 0)")
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Part { index, count })
    }
}

impl Part {
    /// The contiguous share of `total` items (scenes) that this part takes: `start..end`.
    pub fn range(&self, total: u32) -> std::ops::Range<u32> {
        let at = |k: usize| (total as u64 * k as u64 / self.count as u64) as u32;
        at(self.index)..at(self.index + 1)
    }
}

/// Builds part `part` of the GAS shards: the shards of the deterministic plan whose index
/// modulo `part.count` is `part.index`, and `manifest.part-I-of-N.json` listing them with the
/// whole plan. Every part must see the same GraspNet root (shared storage); `merge` checks
/// and joins the parts' manifests into `manifest.json`.
pub fn build_part(
    graspnet: &Path,
    out: &Path,
    cfg: &GasConfig,
    part: Part,
    progress: &dyn Progress,
) -> Result<PartManifest, DatasetError> {
    let (manifest, plan) = build_shards(graspnet, out, cfg, Some(part), progress)?;
    let pm = PartManifest {
        format: PART_FORMAT.into(),
        part: part.index,
        parts: part.count,
        source: manifest.source,
        plan,
        shards: manifest.shards,
    };
    let path = out.join(part_manifest_name(part));
    let text = serde_json::to_string_pretty(&pm).expect("serialisable");
    crate::synth::write_atomic(&path, |p| {
        std::fs::write(p, &text).map_err(|e| DatasetError::io(p, e))
    })?;
    Ok(pm)
}

/// Whether every task of the shard at `path` is of `split` and from one of `scenes`: a shard
/// of an earlier run is kept only then (with scenes added to the root, a name may now stand
/// for other scenes).
fn holds_only(path: &Path, split: &str, scenes: &[u32]) -> bool {
    let scene_of =
        |id: &str| -> Option<u32> { id.strip_prefix("scene_")?.split('/').next()?.parse().ok() };
    shards::task_index(path).is_ok_and(|tasks| {
        tasks
            .iter()
            .all(|t| t.split == split && scene_of(&t.task_id).is_some_and(|s| scenes.contains(&s)))
    })
}

/// Builds the planned shards (all, or one part's) and returns their manifest (not written)
/// and the names of the whole plan.
fn build_shards(
    graspnet: &Path,
    out: &Path,
    cfg: &GasConfig,
    part: Option<Part>,
    progress: &dyn Progress,
) -> Result<(Manifest, Vec<String>), DatasetError> {
    let root = GraspNetRoot::new(graspnet);
    let scenes = root.scenes()?;
    if scenes.is_empty() {
        return Err(DatasetError::invalid(
            graspnet.join("scenes"),
            "no scene_XXXX folders (expected a GraspNet dataset root)",
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| DatasetError::io(out, e))?;
    let source = serde_json::json!({ "builder": "gas", "config": cfg });
    if out.join(shards::MANIFEST_NAME).is_file() {
        let old = shards::read_manifest(out)?;
        if old.source != source {
            return Err(DatasetError::invalid(
                out.join(shards::MANIFEST_NAME),
                "these shards were built with other settings; use another --out (finished shards are only reused for the same settings)",
            ));
        }
    }
    let splits = assign_splits(&scenes, cfg.split);
    // Deterministic shard plan: per split, consecutive groups of scenes.
    let mut plan: Vec<(String, &'static str, Vec<u32>)> = Vec::new();
    for split in ["train", "val", "test"] {
        let members: Vec<u32> = scenes
            .iter()
            .zip(&splits)
            .filter(|(_, s)| **s == split)
            .map(|(s, _)| *s)
            .collect();
        for (i, chunk) in members.chunks(cfg.scenes_per_shard.max(1)).enumerate() {
            plan.push((format!("gas-{split}-{i:05}.parquet"), split, chunk.to_vec()));
        }
    }
    let names: Vec<String> = plan.iter().map(|p| p.0.clone()).collect();
    let mine: Vec<(String, &'static str, Vec<u32>)> = plan
        .into_iter()
        .enumerate()
        .filter(|(i, _)| part.is_none_or(|p| i % p.count == p.index))
        .map(|(_, entry)| entry)
        .collect();
    let frames_per_scene = (cfg.last_frame / cfg.frame_step.max(1) + 1) as u64;
    let my_scenes: usize = mine.iter().map(|m| m.2.len()).sum();
    progress.start("gas frames", my_scenes as u64 * frames_per_scene);
    let mut entries = Vec::new();
    for (name, split, members) in mine {
        let path = out.join(&name);
        if path.is_file()
            && let Ok((rows, tasks)) = shard_counts(&path)
            && holds_only(&path, split, &members)
        {
            progress.advance(members.len() as u64 * frames_per_scene);
            progress.note(&format!("kept {name}"));
            entries.push(ShardEntry {
                name,
                split: split.into(),
                rows,
                tasks,
                sha256: sha256_file(&path)?,
            });
            continue;
        }
        progress.note(&name);
        let mut w = ShardWriter::create(&path)?;
        for s in members {
            let scene = root.open_scene(s, &cfg.camera)?;
            let tick = || progress.advance(1);
            for t in scene_tasks(&scene, split, cfg, &tick)? {
                w.write_task(&t)?;
            }
        }
        let (rows, tasks) = (w.rows, w.tasks);
        w.finish()?;
        entries.push(ShardEntry {
            name,
            split: split.into(),
            rows,
            tasks,
            sha256: sha256_file(&path)?,
        });
    }
    progress.finish();
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        source,
        shards: entries,
    };
    Ok((manifest, names))
}
