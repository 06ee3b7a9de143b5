//! Evaluation of the planner on scenes with ground truth: top-1 / top-10 success, in-area
//! rate, GraspNet-style AP and planning time.

use crate::frame::Mask;
use crate::friction::MU_LADDER;
use crate::planner::{PlannerConfig, plan_grasps};
use crate::sim::SimOutcome;
use crate::synthetic_scene::{SceneParams, SyntheticScene, generate_scene};
use serde::{Deserialize, Serialize};

/// GraspNet's AP: for each mu of {0.2, ..., 1.2}, precision@k for k = 1..=50 (a grasp counts
/// when it succeeds at that mu; missing grasps count as failures, so fewer than k grasps lower
/// precision@k), averaged over k; then averaged over mu. Returns (AP, AP per mu).
pub fn average_precision(ranked: &[SimOutcome]) -> (f32, [f32; 6]) {
    const K: usize = 50;
    let mut per_mu = [0.0f32; 6];
    for (m, &mu) in MU_LADDER.iter().enumerate() {
        let mut hits = 0usize;
        let mut sum = 0.0f32;
        for k in 1..=K {
            if ranked.get(k - 1).is_some_and(|o| o.success_at(mu)) {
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
    /// Mean of [`TaskResult::returned_success_rate`] (tasks that planned).
    pub returned_success_rate: f32,
    pub planning_time_mean_s: f64,
    pub planning_time_median_s: f64,
    pub planning_time_max_s: f64,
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
    /// Grow (> 0) or shrink (< 0) the ground-truth mask by this many pixels (square
    /// neighbourhood) before planning: a stand-in for an imperfect predicted mask (0).
    pub mask_change_px: i32,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            success_mu: 0.6,
            mask_change_px: 0,
        }
    }
}

/// Dilates (`px > 0`) or erodes (`px < 0`) a mask ([`Mask::grown`]).
pub fn change_mask(mask: &Mask, px: i32) -> Mask {
    mask.grown(px)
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
        let mask = change_mask(&scene.mask(target), opts.mask_change_px);
        let name = scene.task_name(target);
        let mut r = TaskResult {
            scene: scene_id,
            task: name,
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
        };
        let cpu0 = process_cpu_seconds();
        let t0 = std::time::Instant::now();
        let planned = plan_grasps(&scene.depth, &mask, &scene.intrinsics, planner);
        r.planning_time_s = t0.elapsed().as_secs_f64();
        r.planning_cpu_s = cpu0.zip(process_cpu_seconds()).map(|(a, b)| b - a);
        match planned {
            Err(e) => r.error = Some(e.to_string()),
            Ok(set) => {
                let outcomes: Vec<SimOutcome> = set
                    .grasps
                    .iter()
                    .map(|g| scene.sim.simulate(&g.camera, target, &planner.hand))
                    .collect();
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
                    .filter(|g| {
                        g.camera
                            .contacts
                            .iter()
                            .all(|&c| scene.intrinsics.projects_into(c, &mask))
                    })
                    .count();
                r.in_area_rate = in_area as f32 / n.max(1) as f32;
                r.returned_success_rate =
                    outcomes.iter().filter(|o| o.success_at(success_mu)).count() as f32
                        / n.max(1) as f32;
                r.true_contacts_on_target_rate =
                    outcomes.iter().filter(|o| o.on_target).count() as f32 / n.max(1) as f32;
                (r.ap, r.ap_per_mu) = average_precision(&outcomes);
            }
        }
        out.push(r);
    }
    out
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
    let mut ap_per_mu = [0.0; 6];
    for (m, v) in ap_per_mu.iter_mut().enumerate() {
        *v = mean(&|t| t.ap_per_mu[m]);
    }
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
        ap_per_mu,
        returned_success_rate: planned_mean(&|t| t.returned_success_rate),
        planning_time_mean_s: times.iter().sum::<f64>() / times.len().max(1) as f64,
        planning_time_median_s: times.get(times.len() / 2).copied().unwrap_or(0.0),
        planning_time_max_s: times.last().copied().unwrap_or(0.0),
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
        let (ap, per_mu) = average_precision(&vec![outcome(0.1); 50]);
        assert!((ap - 1.0).abs() < 1e-6 && per_mu.iter().all(|&p| (p - 1.0).abs() < 1e-6));
        // Nothing: 0.
        assert_eq!(average_precision(&[]).0, 0.0);
        // One grasp that holds from mu 0.6 on: precision@k = 1/k at mu >= 0.6, else 0.
        let h50: f32 = (1..=50).map(|k| 1.0 / k as f32).sum::<f32>() / 50.0;
        let (ap, per_mu) = average_precision(&[outcome(0.5)]);
        assert_eq!(&per_mu[..2], &[0.0, 0.0]);
        assert!((per_mu[2] - h50).abs() < 1e-6);
        assert!((ap - 4.0 * h50 / 6.0).abs() < 1e-6);
        // A colliding grasp never counts.
        let mut c = outcome(0.0);
        c.collision = Some("left finger / table".into());
        assert_eq!(average_precision(&[c]).0, 0.0);
    }
}

#[cfg(test)]
mod mask_tests {
    use super::*;

    #[test]
    fn masks_grow_and_shrink_by_whole_pixels() {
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
        assert_eq!(change_mask(&m, 1).area(), 25);
        assert_eq!(change_mask(&m, -1).area(), 1);
        assert_eq!(change_mask(&m, -2).area(), 0);
        assert_eq!(change_mask(&m, 0), m);
    }
}
