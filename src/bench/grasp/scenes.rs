//! `gasflow bench grasp --scenes DIR`: the planner benched on GraspNet-format scenes (as
//! `gasflow dataset synth` or `gasflow dataset custom` write them), judged on their true
//! geometry.
//!
//! For each scene, frame and target (an object's task part, `handle`, `grip`, ..., or a whole
//! object for kinds without one) the planner gets the target's mask: the ground-truth part
//! mask (`label/NNNN.png` == object id + 1 and `gasflow_parts/NNNN.png` == part + 1), or a
//! predicted mask from a [`crate::mask_index`] directory. Every returned grasp is then
//! executed in simulation on the frame's meshes posed by its annotations, with the table
//! (`gasflow_execute::scene_geometry`), and succeeds only on the **true** target part. The figures are
//! those of [`super::evaluation`] (top-1 / top-10, in-area rate, AP, planning time), with
//! the same-run baseline of a random grasp of the returned set.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::BenchGraspArgs;
use super::evaluation::{
    EvalSummary, MaskChange, TaskResult, mask_iou, process_cpu_seconds, score_plan, summarise,
};
use crate::mask_index::{MaskEntry, MaskIndex, read_mask_index};
use anyhow::Context;
use gasflow_datasets::gas::spread;
use gasflow_datasets::graspnet::{GraspNetRoot, LabelImage, read_label_png};
use gasflow_datasets::synth::parts_path;
use gasflow_grasp::{DepthImage, Intrinsics, Mask, PlannerConfig, PreparedFrame};
use gasflow_sim::{GraspNetRules, TargetPart};
use serde::{Deserialize, Serialize};

use gasflow_execute::scene_geometry::{FrameGeometry, SceneGeometry};

/// Which targets, frames and masks the bench uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneBenchOptions {
    /// A simulated grasp succeeds at this friction coefficient (0.6).
    pub success_mu: f32,
    /// Frames per scene at most, spread evenly (all).
    pub frames: Option<usize>,
    /// Targets per frame at most, in annotation order (all).
    pub max_targets: Option<usize>,
    /// Only targets of these parts (`object` = a whole object); all when `None`.
    pub parts: Option<Vec<String>>,
    /// Targets whose visible true area (each pixel's footprint at its depth, summed) is under
    /// this are not visible and skipped, square centimetres (1.5: about 45 pixels at 640 x 360
    /// at 0.6 m, 180 at 1280 x 720; the same targets at any resolution).
    pub min_target_cm2: f32,
    /// Camera folder (`kinect`).
    pub camera: String,
    /// How the ground-truth masks are changed (none; not applied to predicted masks).
    pub mask_change: MaskChange,
}

impl Default for SceneBenchOptions {
    fn default() -> Self {
        SceneBenchOptions {
            success_mu: 0.6,
            frames: None,
            max_targets: None,
            parts: None,
            min_target_cm2: 1.5,
            camera: "kinect".into(),
            mask_change: MaskChange::None,
        }
    }
}

/// A frame that could not be benched, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameSkip {
    pub scene: u32,
    pub frame: u32,
    pub reason: String,
}

/// The bench's result: the summary over every target, each target, and what was skipped.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SceneBenchReport {
    /// The dataset root the scenes were read from.
    pub root: PathBuf,
    /// `ground truth` or the mask directory.
    pub masks: String,
    pub options: SceneBenchOptions,
    pub summary: EvalSummary,
    pub tasks: Vec<TaskResult>,
    /// Targets skipped because less than `min_target_cm2` of them is visible.
    pub not_visible: usize,
    /// Frames whose files could not be read.
    pub skipped_frames: Vec<FrameSkip>,
    /// Width and height of the first frame read.
    #[serde(default)]
    pub image_size: Option<[u32; 2]>,
}

/// Finds the dataset root and scene numbers of `dir`: a root with `scenes/`, the output of
/// `gasflow dataset custom` (`graspnet/scenes/`), or one `scenes/scene_NNNN`.
pub fn resolve_scenes(dir: &Path) -> anyhow::Result<(GraspNetRoot, Vec<u32>)> {
    let list = |root: &Path| -> anyhow::Result<(GraspNetRoot, Vec<u32>)> {
        let r = GraspNetRoot::new(root);
        let scenes = r.scenes()?;
        anyhow::ensure!(
            !scenes.is_empty(),
            "{}: no scene_NNNN directory",
            root.join("scenes").display()
        );
        Ok((r, scenes))
    };
    if dir.join("scenes").is_dir() {
        return list(dir);
    }
    if dir.join("graspnet").join("scenes").is_dir() {
        return list(&dir.join("graspnet"));
    }
    let number = dir
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix("scene_"))
        .and_then(|n| n.parse::<u32>().ok());
    if let (Some(n), Some(root)) = (number, dir.parent().and_then(Path::parent))
        && dir.is_dir()
    {
        return Ok((GraspNetRoot::new(root), vec![n]));
    }
    anyhow::bail!(
        "{}: not a GraspNet-format dataset (expected scenes/scene_NNNN, graspnet/scenes/ or a \
         scene_NNNN directory)",
        dir.display()
    )
}

/// One target of a frame: the object (its index in the annotations, its GraspNet id) and the
/// part (`None`: the whole object).
#[derive(Clone, Debug, PartialEq)]
pub struct FrameTarget {
    pub annotation_index: usize,
    pub object_id: u32,
    pub part: Option<u32>,
    pub part_name: Option<String>,
    /// "mug 012 handle", "box 007".
    pub name: String,
    /// "mug handle", "box": the group the summary breaks results down by.
    pub group: String,
}

fn target_of(fg: &FrameGeometry, index: usize, part: Option<u32>) -> Option<FrameTarget> {
    let m = fg.models.get(index)?.as_ref()?;
    let part_name = part.map(|p| {
        m.parts
            .get(p as usize)
            .cloned()
            .unwrap_or_else(|| format!("part {p}"))
    });
    let suffix = part_name
        .as_ref()
        .map_or(String::new(), |p| format!(" {p}"));
    Some(FrameTarget {
        annotation_index: index,
        object_id: m.id,
        part,
        name: format!("{} {:03}{suffix}", m.kind.name(), m.id),
        group: format!("{}{suffix}", m.kind.name()),
        part_name,
    })
}

/// A frame's candidate targets: every object's task part (the kind's grasp part), or the whole
/// object for kinds without one, kept when `parts` (if given) names that part (`object` for
/// whole objects).
pub fn default_targets(fg: &FrameGeometry, parts: Option<&[String]>) -> Vec<FrameTarget> {
    (0..fg.models.len())
        .filter_map(|i| {
            let m = fg.models[i].as_ref()?;
            target_of(fg, i, m.kind.grasp_part().map(u32::from))
        })
        .filter(|t| {
            parts.is_none_or(|ps| {
                ps.iter()
                    .any(|p| t.part_name.as_deref().unwrap_or("object") == p.as_str())
            })
        })
        .collect()
}

/// The true mask of a target: its object's pixels (`label` == id + 1) and, for a part, that
/// part's (`parts` == part + 1).
pub fn truth_mask(label: &LabelImage, parts: &LabelImage, t: &FrameTarget) -> Mask {
    let id = t.object_id + 1;
    let data = label
        .data
        .iter()
        .zip(&parts.data)
        .map(|(&l, &p)| {
            let hit = l as u32 == id && t.part.is_none_or(|q| p as u32 == q + 1);
            if hit { 255 } else { 0 }
        })
        .collect();
    Mask {
        width: label.width,
        height: label.height,
        data,
    }
}

/// One frame's inputs as the planner takes them, and its ground truth.
pub struct FrameInputs {
    pub depth: DepthImage,
    pub intrinsics: Intrinsics,
    pub label: LabelImage,
    pub parts: LabelImage,
    pub geometry: FrameGeometry,
}

/// Reads frame `frame` of an opened scene: depth, intrinsics, labels, part labels, meshes.
pub fn read_frame(g: &mut SceneGeometry, frame: u32) -> anyhow::Result<FrameInputs> {
    let cam = &g.scene.camera;
    let d = cam.read_depth(frame)?;
    let label = g.scene.read_label(frame)?;
    let parts_file = parts_path(&cam.dir, frame);
    let parts = read_label_png(&parts_file)?;
    for (what, w, h) in [
        ("label", label.width, label.height),
        ("part labels", parts.width, parts.height),
    ] {
        anyhow::ensure!(
            (w, h) == (d.width, d.height),
            "frame {frame}: {what} are {w}x{h}, the depth image is {}x{}",
            d.width,
            d.height
        );
    }
    let k = cam.intrinsics;
    let intrinsics =
        Intrinsics::from_matrix([[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]]);
    let geometry = g.frame(frame)?;
    Ok(FrameInputs {
        depth: DepthImage {
            width: d.width,
            height: d.height,
            data: d.data,
        },
        intrinsics,
        label,
        parts,
        geometry,
    })
}

/// What one frame is asked: the ground-truth targets, or the index's entries of the frame.
enum FrameWork<'a> {
    Truth,
    Predicted(Vec<&'a MaskEntry>),
}

/// Benches the planner on the scenes under `dir` (see [`resolve_scenes`]), with ground-truth
/// masks or, given `masks`, the index's predicted masks. `progress(done, total)` is called
/// after each frame.
pub fn bench_scenes(
    dir: &Path,
    masks: Option<&MaskIndex>,
    planner: &PlannerConfig,
    opts: &SceneBenchOptions,
    mut progress: impl FnMut(usize, usize),
) -> anyhow::Result<SceneBenchReport> {
    let (root, scene_numbers) = resolve_scenes(dir)?;
    // The work: (scene, frame, what) in order.
    let mut plan: Vec<(u32, Vec<(u32, FrameWork)>)> = Vec::new();
    let mut geometries: BTreeMap<u32, SceneGeometry> = BTreeMap::new();
    let mut skipped_frames = Vec::new();
    let by_scene: Option<BTreeMap<u32, BTreeMap<u32, Vec<&MaskEntry>>>> = masks.map(|index| {
        let mut m: BTreeMap<u32, BTreeMap<u32, Vec<&MaskEntry>>> = BTreeMap::new();
        for e in &index.entries {
            m.entry(e.scene)
                .or_default()
                .entry(e.frame)
                .or_default()
                .push(e);
        }
        m
    });
    if let Some(by_scene) = &by_scene {
        for s in by_scene.keys() {
            anyhow::ensure!(
                scene_numbers.contains(s),
                "{}: scene {s} is not under {}",
                masks.expect("by_scene comes from masks").dir.display(),
                root.root.display()
            );
        }
    }
    for &s in &scene_numbers {
        let scene_dir = root.scene_dir(s);
        let wanted: Vec<(u32, FrameWork)> = match &by_scene {
            Some(by_scene) => {
                let Some(frames) = by_scene.get(&s) else {
                    continue;
                };
                let list: Vec<(&u32, &Vec<&MaskEntry>)> = frames.iter().collect();
                let pick = spread(list.len(), opts.frames.unwrap_or(usize::MAX));
                pick.iter()
                    .map(|&i| (*list[i].0, FrameWork::Predicted(list[i].1.clone())))
                    .collect()
            }
            None => Vec::new(),
        };
        let g = SceneGeometry::open(&scene_dir, &opts.camera, true)
            .with_context(|| format!("opening {}", scene_dir.display()))?;
        let wanted = if by_scene.is_some() {
            wanted
        } else {
            let frames = &g.scene.camera.frames;
            spread(frames.len(), opts.frames.unwrap_or(usize::MAX))
                .into_iter()
                .map(|i| (frames[i], FrameWork::Truth))
                .collect()
        };
        geometries.insert(s, g);
        plan.push((s, wanted));
    }
    let total: usize = plan.iter().map(|(_, f)| f.len()).sum();
    let mut done = 0;
    let mut tasks = Vec::new();
    let mut not_visible = 0;
    let mut image_size = None;
    for (s, frames) in plan {
        let g = geometries.get_mut(&s).expect("opened above");
        for (frame, work) in frames {
            let inputs = match read_frame(g, frame) {
                Ok(i) => i,
                Err(e) => {
                    skipped_frames.push(FrameSkip {
                        scene: s,
                        frame,
                        reason: format!("{e:#}"),
                    });
                    done += 1;
                    progress(done, total);
                    continue;
                }
            };
            image_size.get_or_insert([inputs.depth.width, inputs.depth.height]);
            let (results, hidden) = bench_frame(s, frame, &inputs, &work, masks, planner, opts);
            tasks.extend(results);
            not_visible += hidden;
            done += 1;
            progress(done, total);
        }
    }
    let scenes = geometries.len();
    Ok(SceneBenchReport {
        root: root.root.clone(),
        masks: masks.map_or_else(
            || "ground truth".to_string(),
            |m| m.dir.display().to_string(),
        ),
        options: opts.clone(),
        summary: summarise(&tasks, scenes, opts.success_mu),
        tasks,
        not_visible,
        skipped_frames,
        image_size,
    })
}

/// Plans and scores every target of one frame; returns the results and how many targets were
/// skipped as not visible.
fn bench_frame(
    scene: u32,
    frame: u32,
    inputs: &FrameInputs,
    work: &FrameWork,
    masks: Option<&MaskIndex>,
    planner: &PlannerConfig,
    opts: &SceneBenchOptions,
) -> (Vec<TaskResult>, usize) {
    let fg = &inputs.geometry;
    // (target, the mask to plan with or why there is none, whether it is predicted)
    let mut jobs: Vec<(FrameTarget, Result<Mask, String>)> = Vec::new();
    let mut bad: Vec<TaskResult> = Vec::new();
    match work {
        FrameWork::Truth => {
            for t in default_targets(fg, opts.parts.as_deref()) {
                let truth = truth_mask(&inputs.label, &inputs.parts, &t);
                let mask = opts
                    .mask_change
                    .apply(&truth, &inputs.depth, &inputs.intrinsics);
                jobs.push((t, Ok(mask)));
            }
        }
        FrameWork::Predicted(entries) => {
            let index = masks.expect("predicted work comes with an index");
            for e in entries {
                match predicted_target(fg, e) {
                    Ok(t) => {
                        if opts.parts.as_deref().is_some_and(|ps| {
                            !ps.iter()
                                .any(|p| t.part_name.as_deref().unwrap_or("object") == p)
                        }) {
                            continue;
                        }
                        let m = index
                            .load(e, inputs.depth.width, inputs.depth.height)
                            .map_err(|err| err.to_string());
                        jobs.push((t, m));
                    }
                    Err(reason) => {
                        let mut r = TaskResult::new(
                            scene as u64,
                            format!(
                                "object {:03} {}",
                                e.object,
                                e.part.as_deref().unwrap_or("object")
                            ),
                        );
                        r.frame = Some(frame);
                        r.object = Some(e.object);
                        r.part = e.part.clone();
                        r.error = Some(reason);
                        bad.push(r);
                    }
                }
            }
        }
    }
    let mut out = Vec::new();
    let mut hidden = 0;
    let mut visible = Vec::new();
    for (t, mask) in jobs {
        if opts.max_targets.is_some_and(|n| visible.len() >= n) {
            break;
        }
        let truth = truth_mask(&inputs.label, &inputs.parts, &t);
        if visible_area_cm2(&truth, &inputs.depth, &inputs.intrinsics) < opts.min_target_cm2 {
            hidden += 1;
            continue;
        }
        visible.push((t, mask, truth));
    }
    // The frame's own work (its unseen-space map) is done once and shared out evenly over its
    // targets' planning times.
    let cpu0 = process_cpu_seconds();
    let t0 = std::time::Instant::now();
    let prepared = PreparedFrame::new(&inputs.depth, &inputs.intrinsics, planner);
    let share = |total: f64| total / visible.len().max(1) as f64;
    let prepare_s = share(t0.elapsed().as_secs_f64());
    let prepare_cpu = cpu0.zip(process_cpu_seconds()).map(|(a, b)| share(b - a));
    for (t, mask, truth) in visible {
        let target_pixels = truth.area();
        let mut r = TaskResult::new(scene as u64, t.name.clone());
        r.frame = Some(frame);
        r.object = Some(t.object_id);
        r.part = t.part_name.clone();
        r.target_pixels = target_pixels;
        let mask = match mask {
            Ok(m) => m,
            Err(reason) => {
                r.error = Some(reason);
                out.push(r);
                continue;
            }
        };
        r.mask_pixels = mask.area();
        r.mask_iou = Some(mask_iou(&mask, &truth));
        let cpu0 = process_cpu_seconds();
        let t0 = std::time::Instant::now();
        let planned = match &prepared {
            Ok(f) => f.plan(&mask, planner),
            Err(e) => Err(e.clone()),
        };
        r.planning_time_s = t0.elapsed().as_secs_f64() + prepare_s;
        r.planning_cpu_s = cpu0
            .zip(process_cpu_seconds())
            .zip(prepare_cpu)
            .map(|((a, b), p)| b - a + p);
        let target = TargetPart {
            object: t.annotation_index,
            part: t.part,
        };
        let rules = GraspNetRules::new(&fg.scene, target);
        score_plan(
            &mut r,
            &planned,
            &mask,
            &inputs.intrinsics,
            opts.success_mu,
            |g| fg.scene.simulate(g, &target, &planner.hand),
            |g| rules.judge(g),
        );
        out.push(r);
    }
    out.extend(bad);
    (out, hidden)
}

/// The true area a mask covers, square centimetres: each masked pixel's footprint at its depth
/// (pixels without a reading at the mask's median depth).
pub fn visible_area_cm2(mask: &Mask, depth: &DepthImage, k: &Intrinsics) -> f32 {
    let mut zs: Vec<f32> = Vec::new();
    let mut holes = 0usize;
    for (&m, &d) in mask.data.iter().zip(&depth.data) {
        if m != 0 {
            if d > 0 {
                zs.push(d as f32 * 0.001);
            } else {
                holes += 1;
            }
        }
    }
    if zs.is_empty() {
        return 0.0;
    }
    let per_z2 = 1e4 / (k.fx * k.fy) as f32;
    let seen: f32 = zs.iter().map(|z| z * z).sum();
    let mid = zs.len() / 2;
    let median = *zs.select_nth_unstable_by(mid, f32::total_cmp).1;
    (seen + holes as f32 * median * median) * per_z2
}

/// The target an index entry names in this frame, or why it names none.
fn predicted_target(fg: &FrameGeometry, e: &MaskEntry) -> Result<FrameTarget, String> {
    let index = fg
        .models
        .iter()
        .position(|m| m.as_ref().is_some_and(|m| m.id == e.object))
        .ok_or_else(|| {
            format!(
                "scene {} frame {}: object {} is not in the frame's annotations",
                e.scene, e.frame, e.object
            )
        })?;
    let m = fg.models[index].as_ref().expect("found above");
    let part = match &e.part {
        None => None,
        Some(name) => Some(m.parts.iter().position(|p| p == name).ok_or_else(|| {
            format!(
                "object {} is a {} with parts {}, not `{name}`",
                e.object,
                m.kind.name(),
                m.parts.join(", ")
            )
        })? as u32),
    };
    Ok(target_of(fg, index, part).expect("a model"))
}

/// `gasflow bench grasp --scenes DIR`: the bench on the GraspNet-format scenes of `dir`.
pub fn run(args: &BenchGraspArgs, dir: &Path) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.scene_config.is_none(),
        "--scene-config configures generated scenes, not --scenes DIR"
    );
    let planner: PlannerConfig = super::read_json(&args.planner_config)?;
    let index = args.masks.as_deref().map(read_mask_index).transpose()?;
    anyhow::ensure!(
        index.is_none() || args.mask_change() == MaskChange::None,
        "--mask-change-px and --mask-change-mm change ground-truth masks; they do not apply with \
         --masks"
    );
    anyhow::ensure!(
        index.is_none() || args.compare.is_none(),
        "--masks holds masks of one rendering; --compare benches another (bench each with its \
         own masks instead)"
    );
    let opts = SceneBenchOptions {
        success_mu: args.success_mu,
        frames: args.frames,
        max_targets: args.max_targets,
        parts: args.parts.clone(),
        min_target_cm2: args.min_target_cm2,
        camera: args.camera.clone(),
        mask_change: args.mask_change(),
    };
    let mut reports = Vec::new();
    for dir in std::iter::once(dir).chain(args.compare.as_deref()) {
        let bar = super::progress_bar(0, "frames");
        let report = bench_scenes(dir, index.as_ref(), &planner, &opts, |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        })?;
        bar.finish_and_clear();
        print_scene_report(&report);
        reports.push(report);
    }
    let table = match &reports[..] {
        [a, b] => {
            let table = side_by_side(a, b);
            print_side_by_side(&table, a, b);
            Some(table)
        }
        _ => None,
    };
    if let Some(out) = &args.json {
        match table {
            None => super::write_report(out, &reports[0])?,
            Some(t) => super::write_report(
                out,
                &serde_json::json!({ "reports": reports, "side_by_side": t }),
            )?,
        }
    }
    Ok(())
}

/// A target's identity across renderings of one scene set: (scene, frame, task).
fn target_key(t: &TaskResult) -> (u64, Option<u32>, String) {
    (t.scene, t.frame, t.task.clone())
}

fn kind_of(t: &TaskResult) -> String {
    let kind: String = t.task.split_whitespace().next().unwrap_or("?").to_string();
    match &t.part {
        Some(p) => format!("{kind} {p}"),
        None => kind,
    }
}

/// One kind's figures in two renderings (index 0 and 1) over the targets both benched.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KindColumns {
    pub kind: String,
    pub targets: usize,
    /// Top-1 success by the simulator and by GraspNet's rules, fractions.
    pub top1: [f32; 2],
    pub rules_top1: [f32; 2],
    pub ap: [f32; 2],
    pub rules_ap: [f32; 2],
    /// CPU seconds per plan divided by the worker threads.
    pub cpu_per_plan_s: [f64; 2],
}

/// Two renderings of the same scenes side by side: per kind, then `all`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SideBySide {
    /// Targets both benched, and those only the first or only the second did.
    pub paired: usize,
    pub only_first: usize,
    pub only_second: usize,
    pub kinds: Vec<KindColumns>,
}

/// Pairs the targets of two reports of one scene set by (scene, frame, target) and sums each
/// kind's figures in both.
pub fn side_by_side(a: &SceneBenchReport, b: &SceneBenchReport) -> SideBySide {
    let keys_b: BTreeMap<_, &TaskResult> = b.tasks.iter().map(|t| (target_key(t), t)).collect();
    let pairs: Vec<[&TaskResult; 2]> = a
        .tasks
        .iter()
        .filter_map(|t| keys_b.get(&target_key(t)).map(|u| [t, *u]))
        .collect();
    let threads = rayon::current_num_threads() as f64;
    let mut by_kind: BTreeMap<String, KindColumns> = BTreeMap::new();
    for pair in &pairs {
        for key in [kind_of(pair[0]), "all".to_string()] {
            let c = by_kind.entry(key.clone()).or_default();
            c.kind = key;
            c.targets += 1;
            for (i, t) in pair.iter().enumerate() {
                c.top1[i] += t.top1_success as u8 as f32;
                c.rules_top1[i] += t.rules_top1_success as u8 as f32;
                c.ap[i] += t.ap;
                c.rules_ap[i] += t.rules_ap;
                c.cpu_per_plan_s[i] += t.planning_cpu_s.unwrap_or(t.planning_time_s) / threads;
            }
        }
    }
    let all = by_kind.remove("all");
    let kinds = by_kind
        .into_values()
        .chain(all)
        .map(|mut c| {
            let n = c.targets.max(1) as f32;
            for v in [&mut c.top1, &mut c.rules_top1, &mut c.ap, &mut c.rules_ap] {
                v.iter_mut().for_each(|x| *x /= n);
            }
            c.cpu_per_plan_s.iter_mut().for_each(|x| *x /= n as f64);
            c
        })
        .collect();
    SideBySide {
        paired: pairs.len(),
        only_first: a.tasks.len() - pairs.len(),
        only_second: b.tasks.len() - pairs.len(),
        kinds,
    }
}

/// Prints `t`, the [`side_by_side`] of the renderings `a` and `b`.
pub fn print_side_by_side(t: &SideBySide, a: &SceneBenchReport, b: &SceneBenchReport) {
    let size = |r: &SceneBenchReport| match r.image_size {
        Some([w, h]) => format!("{w}x{h}"),
        None => r.root.display().to_string(),
    };
    println!(
        "side by side: {} targets in both ({} only in {}, {} only in {})",
        t.paired,
        t.only_first,
        size(a),
        t.only_second,
        size(b)
    );
    println!("  each column: {} | {}", size(a), size(b));
    println!(
        "    {:<22} {:>5}  {:>15}  {:>15}  {:>13}  {:>13}  {:>13}",
        "kind", "n", "top-1 sim", "top-1 rules", "AP sim", "AP rules", "CPU/2 s"
    );
    for c in &t.kinds {
        println!(
            "    {:<22} {:>5}  {:>6.1} | {:>5.1}  {:>6.1} | {:>5.1}  {:>5.3} | {:>5.3}  {:>5.3} | {:>5.3}  {:>5.3} | {:>5.3}",
            c.kind,
            c.targets,
            100.0 * c.top1[0],
            100.0 * c.top1[1],
            100.0 * c.rules_top1[0],
            100.0 * c.rules_top1[1],
            c.ap[0],
            c.ap[1],
            c.rules_ap[0],
            c.rules_ap[1],
            c.cpu_per_plan_s[0],
            c.cpu_per_plan_s[1],
        );
    }
}

/// Prints a scene bench report.
pub fn print_scene_report(r: &SceneBenchReport) {
    let s = &r.summary;
    println!(
        "GraspNet-format scenes: {} ({} frames, {} targets; {} not visible, under {} cm2), {} masks, success at mu <= {}",
        s.scenes, s.frames, s.tasks, r.not_visible, r.options.min_target_cm2, r.masks, s.success_mu
    );
    super::print_summary(s);
    super::print_by_kind(&r.tasks, kind_of);
    super::print_disagreements(&r.tasks);
    for f in &r.skipped_frames {
        println!(
            "  skipped scene {} frame {}: {}",
            f.scene, f.frame, f.reason
        );
    }
}
