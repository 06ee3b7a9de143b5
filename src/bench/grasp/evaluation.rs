//! Evaluation of the planner on scenes with ground truth: top-1 / top-10 success, in-area
//! rate, GraspNet-style AP and planning time.

use gasflow_grasp::planner::{median_depth, pixels_at};
use gasflow_grasp::{DepthImage, GraspSet, PlanError, PlannerConfig, plan_grasps};
use gasflow_hand::friction::MU_LADDER;
use gasflow_hand::{Grasp, Intrinsics, Mask};
use gasflow_sim::synthetic_scene::{SceneParams, SyntheticScene, generate_scene};
use gasflow_sim::{GraspNetRules, RulesOutcome, SimOutcome};
use serde::{Deserialize, Serialize};

/// GraspNet's AP: for each mu of {0.2, ..., 1.2}, precision@k for k = 1..=50 (a grasp counts
/// when it succeeds at that mu; missing grasps count as failures, so fewer than k grasps lower
/// precision@k), averaged over k; then averaged over mu. Returns (AP, AP per mu).
/// `success(i, mu)`: whether grasp `i` of `n` (best first) succeeds at `mu`.
pub fn average_precision(n: usize, success: impl Fn(usize, f32) -> bool) -> (f32, [f32; 6]) {
    const K: usize = 50;
    let mut per_mu = [0.0f32; 6];
    for (m, &mu) in MU_LADDER.iter().enumerate() {
        let mut hits = 0usize;
        let mut sum = 0.0f32;
        for k in 1..=K {
            if k <= n && success(k - 1, mu) {
                hits += 1;
            }
            sum += hits as f32 / k as f32;
        }
        per_mu[m] = sum / K as f32;
    }
    (per_mu.iter().sum::<f32>() / per_mu.len() as f32, per_mu)
}

/// The result of one task (one target part in one scene).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskResult {
    pub scene: u64,
    pub task: String,
    /// Frame of a GraspNet-format scene (`--scenes DIR`); `None` for generated scenes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<u32>,
    /// GraspNet object id of the target (`--scenes DIR`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<u32>,
    /// Target part name, `None` for a whole object (`--scenes DIR`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part: Option<String>,
    /// Pixels of the true target part and of the mask the planner was given.
    #[serde(default)]
    pub target_pixels: usize,
    #[serde(default)]
    pub mask_pixels: usize,
    /// IoU of the planner's mask with the true target part (1 for ground-truth masks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask_iou: Option<f32>,
    /// Why planning failed, if it did (then every success figure is 0).
    pub error: Option<String>,
    pub grasps: usize,
    /// Wall-clock planning time, seconds.
    pub planning_time_s: f64,
    /// CPU seconds the process spent planning, where the OS tells (the bench plans one task at
    /// a time, so this is the planner's own).
    pub planning_cpu_s: Option<f64>,
    pub top1_success: bool,
    /// At least one of the top 10 succeeds.
    pub top10_any_success: bool,
    /// Successes among the top 10, divided by 10.
    pub top10_precision: f32,
    /// Returned grasps whose two planned contacts project into the mask (summary: mean over the
    /// tasks that planned).
    pub in_area_rate: f32,
    /// Returned grasps whose true (simulated) contacts are both on the target part.
    pub true_contacts_on_target_rate: f32,
    pub ap: f32,
    pub ap_per_mu: [f32; 6],
    /// Why the top-1 grasp failed in simulation, if it did.
    pub top1_failure: Option<String>,
    /// Share of all returned grasps that succeed: the success of a random pick from the set,
    /// the baseline the ranking is measured against.
    pub returned_success_rate: f32,
    /// The second judge, GraspNet's rules ([`gasflow_sim::graspnet_rules`]): top-1 success,
    /// why the top-1 failed, AP.
    #[serde(default)]
    pub rules_top1_success: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rules_top1_failure: Option<String>,
    #[serde(default)]
    pub rules_ap: f32,
    #[serde(default)]
    pub rules_ap_per_mu: [f32; 6],
    /// Share of the returned grasps on which both judges give the same verdict at `success_mu`.
    #[serde(default)]
    pub judges_agreement: f32,
}

/// Means over tasks.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct EvalSummary {
    pub scenes: usize,
    pub tasks: usize,
    pub planning_failures: usize,
    pub success_mu: f32,
    pub top1_success: f32,
    pub top10_any_success: f32,
    pub top10_precision: f32,
    pub in_area_rate: f32,
    pub true_contacts_on_target_rate: f32,
    pub ap: f32,
    pub ap_per_mu: [f32; 6],
    /// Mean of [`TaskResult::returned_success_rate`] over all tasks (a task that planned
    /// nothing counts 0, as it does for top-1), so the two compare.
    pub returned_success_rate: f32,
    /// The GraspNet-rules judge's top-1 success and AP (means over all tasks).
    #[serde(default)]
    pub rules_top1_success: f32,
    #[serde(default)]
    pub rules_ap: f32,
    #[serde(default)]
    pub rules_ap_per_mu: [f32; 6],
    /// Tasks whose top-1 grasp both judges call the same (success or failure), of all tasks
    /// that planned.
    #[serde(default)]
    pub judges_top1_agreement: f32,
    /// Mean over the tasks that planned of [`TaskResult::judges_agreement`].
    #[serde(default)]
    pub judges_grasp_agreement: f32,
    pub planning_time_mean_s: f64,
    pub planning_time_median_s: f64,
    #[serde(default)]
    pub planning_time_p90_s: f64,
    pub planning_time_max_s: f64,
    /// Planning time per frame (all targets of one frame of a GraspNet-format scene), wall
    /// seconds: median and 90th percentile; `None` for generated scenes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_planning_time_median_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_planning_time_p90_s: Option<f64>,
    /// Frames planned on (`--scenes DIR`).
    #[serde(default)]
    pub frames: usize,
    /// Mean IoU of the planner's masks with the true parts, where known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask_iou: Option<f32>,
    /// Mean CPU seconds per plan divided by the worker threads: the wall time on idle cores.
    pub planning_time_idle_estimate_s: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalReport {
    pub summary: EvalSummary,
    pub tasks: Vec<TaskResult>,
}

/// How the evaluation runs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalOptions {
    /// A simulated grasp succeeds at this friction coefficient (0.6).
    pub success_mu: f32,
    /// How the ground-truth mask is changed before planning (none).
    pub mask_change: MaskChange,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            success_mu: 0.6,
            mask_change: MaskChange::None,
        }
    }
}

/// Grows (> 0) or shrinks (< 0) ground-truth masks before planning (square neighbourhood), a
/// stand-in for imperfect predicted masks: by pixels, or by millimetres at the target's median
/// depth (the same change at any resolution).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskChange {
    #[default]
    None,
    Pixels(i32),
    Millimetres(f32),
}

impl MaskChange {
    /// From the CLI's `--mask-change-px` and `--mask-change-mm` (clap keeps them exclusive).
    pub fn from_args(px: Option<i32>, mm: Option<f32>) -> Self {
        match (px, mm) {
            (Some(px), _) if px != 0 => MaskChange::Pixels(px),
            (_, Some(mm)) if mm != 0.0 => MaskChange::Millimetres(mm),
            _ => MaskChange::None,
        }
    }

    /// The pixels this change is for a target at `z` metres (`k`'s smaller focal length).
    pub fn pixels(&self, k: &Intrinsics, z: f32) -> i32 {
        match *self {
            MaskChange::None => 0,
            MaskChange::Pixels(px) => px,
            MaskChange::Millimetres(mm) => {
                (mm.signum() * pixels_at(mm.abs() * 0.001, k, z)).round() as i32
            }
        }
    }

    /// `mask` changed; millimetres are converted at its median depth in `depth`.
    pub fn apply(&self, mask: &Mask, depth: &DepthImage, k: &Intrinsics) -> Mask {
        let z = match self {
            MaskChange::Millimetres(_) => median_depth(depth, Some(mask), 0.05, 10.0, 1),
            _ => None,
        };
        mask.grown(self.pixels(k, z.unwrap_or(1.0)))
    }

    /// "ground-truth masks", "... grown by 2 px", "... shrunk by 3 mm".
    pub fn describe(&self) -> String {
        let (by, unit) = match *self {
            MaskChange::None => return "ground-truth masks".into(),
            MaskChange::Pixels(px) => (px as f32, "px"),
            MaskChange::Millimetres(mm) => (mm, "mm"),
        };
        let how = if by > 0.0 { "grown" } else { "shrunk" };
        format!("ground-truth masks {how} by {} {unit}", by.abs())
    }
}

/// Plans on every task of one scene with its ground-truth mask (changed as `opts` says) and
/// scores the grasps. The in-area rate is measured against the mask the planner was given.
pub fn evaluate_scene(
    scene_id: u64,
    scene: &SyntheticScene,
    planner: &PlannerConfig,
    opts: &EvalOptions,
) -> Vec<TaskResult> {
    let success_mu = opts.success_mu;
    let mut out = Vec::new();
    for target in &scene.tasks {
        let truth = scene.mask(target);
        let mask = opts
            .mask_change
            .apply(&truth, &scene.depth, &scene.intrinsics);
        let mut r = TaskResult::new(scene_id, scene.task_name(target));
        let rules = GraspNetRules::new(&scene.sim, *target);
        r.target_pixels = truth.area();
        r.mask_pixels = mask.area();
        let cpu0 = process_cpu_seconds();
        let t0 = std::time::Instant::now();
        let planned = plan_grasps(&scene.depth, &mask, &scene.intrinsics, planner);
        r.planning_time_s = t0.elapsed().as_secs_f64();
        r.planning_cpu_s = cpu0.zip(process_cpu_seconds()).map(|(a, b)| b - a);
        score_plan(
            &mut r,
            &planned,
            &mask,
            &scene.intrinsics,
            success_mu,
            |g| scene.sim.simulate(g, target, &planner.hand),
            |g| rules.judge(g),
        );
        out.push(r);
    }
    out
}

impl TaskResult {
    /// A task that has not been planned yet: every figure 0.
    pub fn new(scene: u64, task: String) -> TaskResult {
        TaskResult {
            scene,
            task,
            frame: None,
            object: None,
            part: None,
            target_pixels: 0,
            mask_pixels: 0,
            mask_iou: None,
            error: None,
            grasps: 0,
            planning_time_s: 0.0,
            planning_cpu_s: None,
            top1_success: false,
            top10_any_success: false,
            top10_precision: 0.0,
            in_area_rate: 0.0,
            true_contacts_on_target_rate: 0.0,
            ap: 0.0,
            ap_per_mu: [0.0; 6],
            top1_failure: None,
            returned_success_rate: 0.0,
            rules_top1_success: false,
            rules_top1_failure: None,
            rules_ap: 0.0,
            rules_ap_per_mu: [0.0; 6],
            judges_agreement: 0.0,
        }
    }
}

/// Intersection over union of two masks of the same size (1 when both are empty).
pub fn mask_iou(a: &Mask, b: &Mask) -> f32 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.data.iter().zip(&b.data) {
        inter += (x != 0 && y != 0) as usize;
        union += (x != 0 || y != 0) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f32 / union as f32
    }
}

/// Fills a task's figures from one plan: every returned grasp is executed by `simulate`
/// (on the true geometry, against the true target part) and judged by `rules` (GraspNet's
/// rules, the second judge); the in-area rate is measured against `mask`, the mask the planner
/// was given. A failed plan records its reason.
pub fn score_plan(
    r: &mut TaskResult,
    planned: &Result<GraspSet, PlanError>,
    mask: &Mask,
    k: &Intrinsics,
    success_mu: f32,
    simulate: impl Fn(&Grasp) -> SimOutcome,
    rules: impl Fn(&Grasp) -> RulesOutcome,
) {
    let set = match planned {
        Err(e) => {
            r.error = Some(e.to_string());
            return;
        }
        Ok(set) => set,
    };
    let outcomes: Vec<SimOutcome> = set.grasps.iter().map(|g| simulate(&g.camera)).collect();
    let n = outcomes.len();
    r.grasps = n;
    r.top1_success = outcomes.first().is_some_and(|o| o.success_at(success_mu));
    if let Some(o) = outcomes.first().filter(|o| !o.success_at(success_mu)) {
        r.top1_failure = Some(describe_failure(o));
    }
    let top10 = outcomes
        .iter()
        .take(10)
        .filter(|o| o.success_at(success_mu))
        .count();
    r.top10_any_success = top10 > 0;
    r.top10_precision = top10 as f32 / 10.0;
    let in_area = set
        .grasps
        .iter()
        .filter(|g| g.camera.contacts.iter().all(|&c| k.projects_into(c, mask)))
        .count();
    r.in_area_rate = in_area as f32 / n.max(1) as f32;
    r.returned_success_rate =
        outcomes.iter().filter(|o| o.success_at(success_mu)).count() as f32 / n.max(1) as f32;
    r.true_contacts_on_target_rate =
        outcomes.iter().filter(|o| o.on_target).count() as f32 / n.max(1) as f32;
    (r.ap, r.ap_per_mu) = average_precision(n, |i, mu| outcomes[i].success_at(mu));
    let verdicts: Vec<RulesOutcome> = set.grasps.iter().map(|g| rules(&g.camera)).collect();
    r.rules_top1_success = verdicts.first().is_some_and(|o| o.success_at(success_mu));
    r.rules_top1_failure = verdicts
        .first()
        .filter(|o| !o.success_at(success_mu))
        .map(|o| match &o.failure {
            Some(f) => f.to_string(),
            None => format!("holds from mu {:.1}", o.score_mu.unwrap_or(f32::INFINITY)),
        });
    (r.rules_ap, r.rules_ap_per_mu) = average_precision(n, |i, mu| verdicts[i].success_at(mu));
    let agree = outcomes
        .iter()
        .zip(&verdicts)
        .filter(|(o, v)| o.success_at(success_mu) == v.success_at(success_mu))
        .count();
    r.judges_agreement = agree as f32 / n.max(1) as f32;
}

/// The `q`-quantile (0..=1, nearest rank) of sorted values, 0 when empty.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

fn describe_failure(o: &SimOutcome) -> String {
    if let Some(c) = &o.collision {
        format!("collision: {c}")
    } else if o.contacts.is_none() {
        "the jaws close on nothing".into()
    } else if !o.on_target {
        "a contact is off the target part".into()
    } else {
        format!("needs friction {:.2}", o.required_friction)
    }
}

/// Means over task results.
pub fn summarise(tasks: &[TaskResult], scenes: usize, success_mu: f32) -> EvalSummary {
    let n = tasks.len().max(1) as f32;
    let mean = |f: &dyn Fn(&TaskResult) -> f32| tasks.iter().map(f).sum::<f32>() / n;
    let planned: Vec<&TaskResult> = tasks.iter().filter(|t| t.error.is_none()).collect();
    let planned_mean = |f: &dyn Fn(&TaskResult) -> f32| {
        planned.iter().map(|t| f(t)).sum::<f32>() / planned.len().max(1) as f32
    };
    let mut times: Vec<f64> = tasks.iter().map(|t| t.planning_time_s).collect();
    times.sort_by(f64::total_cmp);
    let mut per_frame: std::collections::BTreeMap<(u64, u32), f64> = Default::default();
    for t in tasks {
        if let Some(f) = t.frame {
            *per_frame.entry((t.scene, f)).or_default() += t.planning_time_s;
        }
    }
    let mut frame_times: Vec<f64> = per_frame.values().copied().collect();
    frame_times.sort_by(f64::total_cmp);
    let ious: Vec<f32> = tasks.iter().filter_map(|t| t.mask_iou).collect();
    let per_mu = |f: &dyn Fn(&TaskResult) -> [f32; 6]| {
        let mut v = [0.0; 6];
        for (m, x) in v.iter_mut().enumerate() {
            *x = mean(&|t| f(t)[m]);
        }
        v
    };
    EvalSummary {
        scenes,
        tasks: tasks.len(),
        planning_failures: tasks.iter().filter(|t| t.error.is_some()).count(),
        success_mu,
        top1_success: mean(&|t| t.top1_success as u8 as f32),
        top10_any_success: mean(&|t| t.top10_any_success as u8 as f32),
        top10_precision: mean(&|t| t.top10_precision),
        in_area_rate: planned_mean(&|t| t.in_area_rate),
        true_contacts_on_target_rate: planned_mean(&|t| t.true_contacts_on_target_rate),
        ap: mean(&|t| t.ap),
        ap_per_mu: per_mu(&|t| t.ap_per_mu),
        returned_success_rate: mean(&|t| t.returned_success_rate),
        rules_top1_success: mean(&|t| t.rules_top1_success as u8 as f32),
        rules_ap: mean(&|t| t.rules_ap),
        rules_ap_per_mu: per_mu(&|t| t.rules_ap_per_mu),
        judges_top1_agreement: planned_mean(&|t| {
            (t.top1_success == t.rules_top1_success) as u8 as f32
        }),
        judges_grasp_agreement: planned_mean(&|t| t.judges_agreement),
        planning_time_mean_s: times.iter().sum::<f64>() / times.len().max(1) as f64,
        planning_time_median_s: quantile(&times, 0.5),
        planning_time_p90_s: quantile(&times, 0.9),
        planning_time_max_s: times.last().copied().unwrap_or(0.0),
        frame_planning_time_median_s: (!frame_times.is_empty())
            .then(|| quantile(&frame_times, 0.5)),
        frame_planning_time_p90_s: (!frame_times.is_empty()).then(|| quantile(&frame_times, 0.9)),
        frames: per_frame.len(),
        mask_iou: (!ious.is_empty()).then(|| ious.iter().sum::<f32>() / ious.len() as f32),
        planning_time_idle_estimate_s: {
            let cpu: Vec<f64> = tasks.iter().filter_map(|t| t.planning_cpu_s).collect();
            (!cpu.is_empty() && cpu.len() == tasks.len()).then(|| {
                cpu.iter().sum::<f64>() / cpu.len() as f64 / rayon::current_num_threads() as f64
            })
        },
    }
}

/// Generates scenes `seed .. seed + scenes`, evaluates every task, calls `progress` after each
/// scene.
pub fn evaluate_synthetic(
    scenes: usize,
    seed: u64,
    scene_params: &SceneParams,
    planner: &PlannerConfig,
    opts: &EvalOptions,
    mut progress: impl FnMut(usize),
) -> anyhow::Result<EvalReport> {
    let mut tasks = Vec::new();
    for i in 0..scenes {
        let id = seed + i as u64;
        let scene = generate_scene(id, scene_params)?;
        tasks.extend(evaluate_scene(id, &scene, planner, opts));
        progress(i + 1);
    }
    Ok(EvalReport {
        summary: summarise(&tasks, scenes, opts.success_mu),
        tasks,
    })
}

/// User + system CPU seconds of this process so far, where the OS tells (Linux
/// `/proc/self/stat`, 100 ticks a second); `None` elsewhere.
pub fn process_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(mu: f32) -> SimOutcome {
        SimOutcome {
            collision: None,
            contacts: None,
            required_friction: mu,
            on_target: true,
        }
    }

    #[test]
    fn ap_averages_precision_over_k_and_mu() {
        // 50 grasps that all hold at mu 0.2: every precision is 1.
        let ap_of = |o: &[SimOutcome]| average_precision(o.len(), |i, mu| o[i].success_at(mu));
        let (ap, per_mu) = ap_of(&vec![outcome(0.1); 50]);
        assert!((ap - 1.0).abs() < 1e-6 && per_mu.iter().all(|&p| (p - 1.0).abs() < 1e-6));
        // Nothing: 0.
        assert_eq!(ap_of(&[]).0, 0.0);
        // One grasp that holds from mu 0.6 on: precision@k = 1/k at mu >= 0.6, else 0.
        let h50: f32 = (1..=50).map(|k| 1.0 / k as f32).sum::<f32>() / 50.0;
        let (ap, per_mu) = ap_of(&[outcome(0.5)]);
        assert_eq!(&per_mu[..2], &[0.0, 0.0]);
        assert!((per_mu[2] - h50).abs() < 1e-6);
        assert!((ap - 4.0 * h50 / 6.0).abs() < 1e-6);
        // A colliding grasp never counts.
        let mut c = outcome(0.0);
        c.collision = Some("left finger / table".into());
        assert_eq!(ap_of(&[c]).0, 0.0);
    }
}

#[cfg(test)]
mod mask_tests {
    use super::*;

    #[test]
    fn masks_grow_and_shrink_by_pixels_or_millimetres() {
        let mut m = Mask {
            width: 9,
            height: 9,
            data: vec![0; 81],
        };
        for v in 3..6 {
            for u in 3..6 {
                m.data[v * 9 + u] = 255;
            }
        }
        // At 0.5 m a pixel of a 100 px focal length is 5 mm.
        let depth = DepthImage {
            width: 9,
            height: 9,
            data: vec![500; 81],
        };
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 4.5,
            cy: 4.5,
        };
        let area = |c: MaskChange| c.apply(&m, &depth, &k).area();
        assert_eq!(area(MaskChange::Pixels(1)), 25);
        assert_eq!(area(MaskChange::Pixels(-1)), 1);
        assert_eq!(area(MaskChange::Pixels(-2)), 0);
        assert_eq!(MaskChange::None.apply(&m, &depth, &k), m);
        assert_eq!(area(MaskChange::Millimetres(5.0)), 25);
        assert_eq!(area(MaskChange::Millimetres(-5.0)), 1);
        // Twice the focal length (the same scene at twice the resolution): 10 mm is 4 pixels.
        let fine = Intrinsics {
            fx: 200.0,
            fy: 200.0,
            ..k
        };
        assert_eq!(MaskChange::Millimetres(10.0).pixels(&fine, 0.5), 4);
        assert_eq!(MaskChange::Millimetres(-10.0).pixels(&k, 0.5), -2);
        assert_eq!(
            MaskChange::Millimetres(-3.0).describe(),
            "ground-truth masks shrunk by 3 mm"
        );
    }
}
