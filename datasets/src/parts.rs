//! Part tasks across scenes: a meta-training set whose tasks look like the custom set's. A GAS
//! task is one object in one scene seen from 9 viewpoints, so a model meta-trained on GAS
//! learns to find *that object* again; the custom set asks for a *part of a kind* (the handle of
//! any cup) on other instances in other scenes. Here a task is one part of one object kind
//! (`mug_handle`, `hammer_head`, `ball_body`, ...), each image from another scene: the support
//! images (the paper's 0, 2, 4, 6, 8) show some instances of the kind, the query images (1, 3,
//! 5, 7) other instances in scenes of their own. Ground truth comes from the generator's part
//! labels (`kinect/gasflow_parts/`), so the root must come from `gasflow dataset synth`
//! (grasp labels are not needed: `--no-grasp-labels`). Written in the GAS shard format, split
//! by scene like GAS.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::custom::part_task_image;
use crate::gas::shards::{
    MANIFEST_FORMAT, Manifest, ShardEntry, ShardWriter, Task, TaskImage, sha256_file,
    write_manifest,
};
use crate::gas::{SplitRule, assign_splits};
use crate::graspnet::scene::read_object_id_list;
use crate::graspnet::{GraspNetRoot, SceneCamera};
use crate::synth::objects::ObjectKind;
use crate::synth::{PARTS_DIR, part_mask, read_frame_labels, read_parts};
use crate::{DatasetError, Progress};

/// Part-task settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PartsConfig {
    pub camera: String,
    /// Images per task: even positions are support, odd ones query (the paper's GAS split).
    pub images_per_task: usize,
    /// A view is kept when its part mask covers at least this fraction of the image.
    pub min_area_fraction: f64,
    /// On average each kept view appears in this many tasks (more tasks, each a new mix).
    pub uses_per_view: usize,
    pub split: SplitRule,
    pub tasks_per_shard: usize,
    /// Seed of the view and task draws.
    pub seed: u64,
}

impl Default for PartsConfig {
    fn default() -> Self {
        Self {
            camera: "kinect".into(),
            images_per_task: 9,
            min_area_fraction: 0.0005,
            uses_per_view: 2,
            split: SplitRule::Fractions,
            tasks_per_shard: 64,
            seed: 0,
        }
    }
}

/// One object's part in one scene, seen in one chosen frame.
#[derive(Clone, Copy, Debug)]
struct View {
    scene: u32,
    object: u32,
    /// Part label value in `gasflow_parts/` (part index + 1).
    part: u8,
    frame: u32,
}

/// The task name of a kind's part: `mug_handle`, `drill_grip`, `ball_body`, ...
pub fn task_name(kind: ObjectKind, part: &str) -> String {
    format!("{}_{part}", kind.name())
}

/// Builds part tasks from the generated scenes under `graspnet` into `out` (shards and
/// `manifest.json`). The result depends only on the scenes and `cfg`.
pub fn build(
    graspnet: &Path,
    out: &Path,
    cfg: &PartsConfig,
    progress: &dyn Progress,
) -> Result<Manifest, DatasetError> {
    if cfg.images_per_task < 2 || cfg.tasks_per_shard == 0 || cfg.uses_per_view == 0 {
        return Err(DatasetError::invalid(
            out,
            "part tasks need at least 2 images a task (a support and a query), one task a shard and one use a view",
        ));
    }
    let root = GraspNetRoot::new(graspnet);
    let scenes = root.scenes()?;
    if scenes.is_empty() {
        return Err(DatasetError::invalid(
            root.root.join("scenes"),
            "no scene_XXXX directories: make some with `gasflow dataset synth --no-grasp-labels`",
        ));
    }
    let kinds = model_kinds(&root, &scenes, &cfg.camera)?;
    progress.start("scenes", scenes.len() as u64);
    let per_scene: Vec<Vec<View>> = scenes
        .par_iter()
        .map(|&s| {
            let views = scene_views(&root, s, &kinds, cfg);
            progress.advance(1);
            views
        })
        .collect::<Result<_, _>>()?;
    progress.finish();
    let splits = assign_splits(&scenes, cfg.split);
    // (split, kind, part) -> views, in scene order.
    let mut groups: BTreeMap<(&str, String, u8), Vec<View>> = BTreeMap::new();
    for (views, split) in per_scene.into_iter().zip(&splits) {
        for v in views {
            let kind = kinds[&v.object];
            let part_name = kind.parts()[(v.part - 1) as usize];
            groups
                .entry((*split, task_name(kind, part_name), v.part))
                .or_default()
                .push(v);
        }
    }
    // Each group's tasks, then interleaved: task 0 of every part task, task 1 of every part
    // task, ..., so that the first tasks of a split (validation reads the first N) cover every
    // part task.
    let mut drawn: Vec<(&str, String, Vec<Vec<View>>)> = Vec::new();
    for ((split, name, _), views) in &groups {
        let mut rng =
            StdRng::seed_from_u64(cfg.seed ^ fnv(name.as_bytes()) ^ fnv(split.as_bytes()));
        let n = (views.len() * cfg.uses_per_view) / cfg.images_per_task;
        let group: Vec<Vec<View>> = (0..n)
            .filter_map(|_| draw_task(views, cfg.images_per_task, &mut rng))
            .collect();
        drawn.push((split, name.clone(), group));
    }
    let rounds = drawn.iter().map(|d| d.2.len()).max().unwrap_or(0);
    let mut tasks: Vec<(&str, String, Vec<View>)> = Vec::new();
    for r in 0..rounds {
        for (split, name, group) in &drawn {
            if let Some(t) = group.get(r) {
                tasks.push((split, name.clone(), t.clone()));
            }
        }
    }
    if tasks.is_empty() {
        return Err(DatasetError::invalid(
            graspnet,
            format!(
                "no part task of {} images could be drawn: each needs views of its kind's part in that many scenes (more scenes, or fewer --images-per-task)",
                cfg.images_per_task
            ),
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| DatasetError::io(out, e))?;
    // Shards hold one split each, in task order.
    let mut plan: Vec<(String, &str, Vec<usize>)> = Vec::new();
    for split in ["train", "val", "test"] {
        let ids: Vec<usize> = (0..tasks.len()).filter(|&i| tasks[i].0 == split).collect();
        for (k, chunk) in ids.chunks(cfg.tasks_per_shard).enumerate() {
            plan.push((
                format!("parts-{split}-{k:05}.parquet"),
                split,
                chunk.to_vec(),
            ));
        }
    }
    progress.start("tasks", tasks.len() as u64);
    let shards: Vec<ShardEntry> = plan
        .par_iter()
        .map(|(name, split, ids)| {
            let path = out.join(name);
            let mut writer = ShardWriter::create(&path)?;
            for &i in ids {
                let (_, task_name, views) = &tasks[i];
                let mut images = Vec::with_capacity(views.len());
                for v in views {
                    images.push(task_image(&root, &cfg.camera, v)?);
                }
                writer.write_task(&Task {
                    task_id: format!("{task_name}/{i:05}"),
                    split: split.to_string(),
                    task_name: task_name.clone(),
                    images,
                })?;
                progress.advance(1);
            }
            let (rows, n) = (writer.rows, writer.tasks);
            writer.finish()?;
            Ok(ShardEntry {
                name: name.clone(),
                split: split.to_string(),
                rows,
                tasks: n,
                sha256: sha256_file(&path)?,
            })
        })
        .collect::<Result<_, DatasetError>>()?;
    progress.finish();
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        source: serde_json::json!({
            "builder": "parts",
            "graspnet_scenes": scenes.len(),
            "config": cfg,
        }),
        shards,
    };
    write_manifest(out, &manifest)?;
    Ok(manifest)
}

/// The kind of every object the scenes hold, from the models' `parts.json`.
fn model_kinds(
    root: &GraspNetRoot,
    scenes: &[u32],
    camera: &str,
) -> Result<BTreeMap<u32, ObjectKind>, DatasetError> {
    let mut ids = BTreeSet::new();
    for &s in scenes {
        let dir = root.scene_dir(s);
        // The camera folder is checked here so that a real GraspNet root fails early.
        let cam = dir.join(camera);
        if !cam.join(PARTS_DIR).is_dir() {
            return Err(DatasetError::invalid(
                &cam,
                "no part labels (gasflow_parts/): part tasks need scenes made by `gasflow dataset synth`",
            ));
        }
        ids.extend(read_object_id_list(&dir.join("object_id_list.txt"))?);
    }
    let mut kinds = BTreeMap::new();
    for id in ids {
        let path = root
            .root
            .join("models")
            .join(format!("{id:03}"))
            .join("parts.json");
        kinds.insert(id, read_parts(&path)?.kind);
    }
    Ok(kinds)
}

/// Every (object, part) of scene `scene` that some frame shows with at least the minimum area,
/// each with one frame drawn among those that show it at least half as well as its best.
fn scene_views(
    root: &GraspNetRoot,
    scene: u32,
    kinds: &BTreeMap<u32, ObjectKind>,
    cfg: &PartsConfig,
) -> Result<Vec<View>, DatasetError> {
    let cam = SceneCamera::open(&root.scene_dir(scene), &cfg.camera)?;
    // (object, part) -> (frame, area) of every frame that shows it.
    let mut areas: BTreeMap<(u32, u8), Vec<(u32, usize)>> = BTreeMap::new();
    for &f in &cam.frames {
        let (label, parts) = read_frame_labels(&cam.dir, f)?;
        let min = cfg.min_area_fraction * label.data.len() as f64;
        let mut counts: BTreeMap<(u32, u8), usize> = BTreeMap::new();
        for (&l, &p) in label.data.iter().zip(&parts.data) {
            if l > 0 && p > 0 {
                *counts.entry((l as u32 - 1, p)).or_default() += 1;
            }
        }
        for ((object, part), n) in counts {
            let Some(kind) = kinds.get(&object) else {
                continue;
            };
            if (part as usize) <= kind.parts().len() && n as f64 >= min {
                areas.entry((object, part)).or_default().push((f, n));
            }
        }
    }
    let mut rng = StdRng::seed_from_u64(cfg.seed.wrapping_mul(0x9E37_79B9) ^ scene as u64);
    Ok(areas
        .into_iter()
        .map(|((object, part), frames)| {
            let best = frames.iter().map(|f| f.1).max().unwrap_or(0);
            let good: Vec<u32> = frames
                .iter()
                .filter(|f| 2 * f.1 >= best)
                .map(|f| f.0)
                .collect();
            View {
                scene,
                object,
                part,
                frame: good[rng.random_range(0..good.len())],
            }
        })
        .collect())
}

/// One task of `n` views from distinct scenes: the support positions (even) show one half of
/// the instances, the query positions (odd) the other half (all instances, when the group has
/// only one). `None` when the group has too few scenes.
fn draw_task(views: &[View], n: usize, rng: &mut StdRng) -> Option<Vec<View>> {
    let mut instances: Vec<u32> = views
        .iter()
        .map(|v| v.object)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    instances.shuffle(rng);
    let (support_set, query_set) = if instances.len() >= 2 {
        let (a, b) = instances.split_at(instances.len() / 2);
        (a.to_vec(), b.to_vec())
    } else {
        (instances.clone(), instances)
    };
    let n_support = n.div_ceil(2);
    let mut order: Vec<&View> = views.iter().collect();
    order.shuffle(rng);
    let mut used = BTreeSet::new();
    let mut pick = |of: &[u32], k: usize| -> Option<Vec<View>> {
        let mut got = Vec::with_capacity(k);
        for v in &order {
            if got.len() == k {
                break;
            }
            if of.contains(&v.object) && used.insert(v.scene) {
                got.push(**v);
            }
        }
        (got.len() == k).then_some(got)
    };
    let support = pick(&support_set, n_support)?;
    let query = pick(&query_set, n - n_support)?;
    let mut s = support.into_iter();
    let mut q = query.into_iter();
    Some(
        (0..n)
            .map(|i| if i % 2 == 0 { s.next() } else { q.next() })
            .map(|v| v.expect("counted"))
            .collect(),
    )
}

/// The shard row of one view: the frame's RGB and the object's part mask.
fn task_image(root: &GraspNetRoot, camera: &str, v: &View) -> Result<TaskImage, DatasetError> {
    let cam = SceneCamera::open(&root.scene_dir(v.scene), camera)?;
    let (label, parts) = read_frame_labels(&cam.dir, v.frame)?;
    let mask = part_mask(&label, &parts, v.object, v.part);
    part_task_image(
        v.scene,
        &cam,
        camera,
        v.object,
        v.frame,
        (label.width, label.height),
        &mask,
    )
}

/// FNV-1a, a stable seed from a name.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}
