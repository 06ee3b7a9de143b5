//! `gasflow bench grasp`: the planner judged by the simulator, on synthetic scenes it generates
//! ([`evaluation`]) or on GraspNet-format scenes with their meshes and part labels
//! ([`scenes`]), with true or predicted masks, and timed on the real GraspNet frame. Both
//! print the same figures.

pub mod evaluation;
pub mod scenes;

use anyhow::Context;
use evaluation::{
    EvalOptions, EvalSummary, MaskChange, TaskResult, evaluate_synthetic, process_cpu_seconds,
};
use gasflow_grasp::{DepthImage, Intrinsics, Mask, PlannerConfig, plan_grasps};
use gasflow_sim::synthetic_scene::SceneParams;
use std::path::PathBuf;

/// What `--scenes` names: a number of synthetic scenes to generate, or a directory of
/// GraspNet-format scenes.
#[derive(Clone, Debug, PartialEq)]
pub enum ScenesArg {
    Generate(usize),
    Dir(PathBuf),
}

impl std::str::FromStr for ScenesArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.is_empty() {
            return Err("expected a number of scenes or a directory".into());
        }
        Ok(match s.parse::<usize>() {
            Ok(n) => ScenesArg::Generate(n),
            Err(_) => ScenesArg::Dir(PathBuf::from(s)),
        })
    }
}

/// Arguments of `gasflow bench grasp`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = "\
Examples:
  gasflow bench grasp --scenes 20                       # synthetic scenes it generates
  gasflow bench grasp --scenes data/custom --frames 4   # GraspNet-format scenes, true part masks
  gasflow bench grasp --scenes data/custom --masks out/predicted --json out/bench-grasp.json
  gasflow bench grasp --scenes data/custom-640 --compare data/custom --frames 2   # 640x360 | 1280x720

Every returned grasp is judged twice: by the simulator (the Panda hand on the true meshes) and by
GraspNet's evaluation rules (box fingers against the sampled scene, empty grasps, force closure
over the friction ladder); the report gives both judges' top-1 and AP, their agreement, and the
targets on which their top-1 verdicts differ.")]
pub struct BenchGraspArgs {
    /// A number: synthetic scenes to generate and evaluate (each has a mug handle and two
    /// other objects). A directory: GraspNet-format scenes (a dataset root with scenes/, the
    /// output of `gasflow dataset custom` with graspnet/, or one scene_NNNN), judged on their
    /// meshes and part labels (write `./20` for a directory named 20).
    #[arg(long, default_value = "20")]
    pub scenes: ScenesArg,
    /// Seed of the first scene; scene i uses seed + i (synthetic scenes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Friction coefficient at which a simulated grasp counts as a success (top-1 / top-10).
    #[arg(long, default_value_t = 0.6)]
    pub success_mu: f32,
    /// Grow (> 0) or shrink (< 0) the ground-truth masks by this many pixels before planning,
    /// to stand in for imperfect predicted masks.
    #[arg(long, allow_negative_numbers = true, conflicts_with = "mask_change_mm")]
    pub mask_change_px: Option<i32>,
    /// Grow (> 0) or shrink (< 0) the ground-truth masks by this many millimetres at each
    /// target's median depth (the same change at any resolution, where a pixel's size changes).
    #[arg(long, allow_negative_numbers = true)]
    pub mask_change_mm: Option<f32>,
    /// Predicted masks instead of the ground truth (`--scenes DIR` only): a directory with
    /// index.jsonl (see the crate README); success is still judged on the true part.
    #[arg(long)]
    pub masks: Option<PathBuf>,
    /// Frames per scene at most, spread evenly over the scene's frames (`--scenes DIR`).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Targets per frame at most, in annotation order (`--scenes DIR`).
    #[arg(long)]
    pub max_targets: Option<usize>,
    /// Only targets of these parts, e.g. `handle,grip`; `object` selects whole objects (kinds
    /// without a task part). Default: every object's task part, or the whole object.
    #[arg(long, value_delimiter = ',')]
    pub parts: Option<Vec<String>>,
    /// Targets with less visible area than this, square centimetres (each pixel's footprint
    /// at its depth), are skipped as not visible (`--scenes DIR`; metric, so that renderings of
    /// one scene set at two resolutions bench the same targets).
    #[arg(long, default_value_t = 1.5)]
    pub min_target_cm2: f32,
    /// The same scenes rendered at another resolution (`gasflow dataset custom --size WxH`
    /// with the same seed): benched as well, and the two printed side by side per object kind
    /// (`--scenes DIR`).
    #[arg(long, value_name = "DIR")]
    pub compare: Option<PathBuf>,
    /// Camera folder of the scenes (`--scenes DIR`).
    #[arg(long, default_value = "kinect")]
    pub camera: String,
    /// Planner configuration (JSON, PlannerConfig fields; missing fields take their defaults).
    #[arg(long)]
    pub planner_config: Option<PathBuf>,
    /// Scene generator configuration (JSON, SceneParams fields; synthetic scenes).
    #[arg(long)]
    pub scene_config: Option<PathBuf>,
    /// Also time the planner on a real frame: a directory with depth.png (16-bit mm) and
    /// workspace_mask.png, Kinect intrinsics (GraspNet's example frame).
    #[arg(long)]
    pub real_frame: Option<PathBuf>,
    /// Write the full report (every task) as JSON here; with `--compare`, both reports and
    /// the per-kind table as `{"reports": [first, second], "side_by_side": ...}`.
    #[arg(long, visible_alias = "out")]
    pub json: Option<PathBuf>,
}

impl BenchGraspArgs {
    /// `--mask-change-px` or `--mask-change-mm`.
    pub fn mask_change(&self) -> MaskChange {
        MaskChange::from_args(self.mask_change_px, self.mask_change_mm)
    }
}

/// Reads a JSON configuration file, or the defaults when none is given.
pub fn read_json<T: serde::de::DeserializeOwned + Default>(
    path: &Option<PathBuf>,
) -> anyhow::Result<T> {
    match path {
        None => Ok(T::default()),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
        }
    }
}

/// Runs the bench (`gasflow bench grasp`) and prints its figures.
pub fn run(args: &BenchGraspArgs) -> anyhow::Result<()> {
    match &args.scenes {
        ScenesArg::Generate(n) => run_synthetic(args, *n),
        ScenesArg::Dir(dir) => scenes::run(args, dir),
    }
}

/// The bench on `scenes` generated synthetic scenes.
fn run_synthetic(args: &BenchGraspArgs, scenes: usize) -> anyhow::Result<()> {
    if args.masks.is_some() {
        anyhow::bail!("--masks needs --scenes DIR (GraspNet-format scenes)");
    }
    let planner: PlannerConfig = read_json(&args.planner_config)?;
    let scene: SceneParams = read_json(&args.scene_config)?;
    if let Some(dir) = &args.real_frame {
        time_real_frame(dir, &planner)?;
    }
    let bar = progress_bar(scenes as u64, "scenes");
    let opts = EvalOptions {
        success_mu: args.success_mu,
        mask_change: args.mask_change(),
    };
    let report = evaluate_synthetic(scenes, args.seed, &scene, &planner, &opts, |i| {
        bar.set_position(i as u64)
    })?;
    bar.finish_and_clear();
    println!(
        "synthetic scenes: {} ({} tasks, {}), success at mu <= {}",
        report.summary.scenes,
        report.summary.tasks,
        opts.mask_change.describe(),
        report.summary.success_mu
    );
    print_summary(&report.summary);
    print_by_kind(&report.tasks, |t| {
        let kind: String = t
            .task
            .trim_end_matches(" handle")
            .chars()
            .filter(|c| !c.is_ascii_digit())
            .collect();
        kind.trim().to_string()
            + if t.task.ends_with("handle") {
                " handle"
            } else {
                ""
            }
    });
    print_disagreements(&report.tasks);
    if let Some(out) = &args.json {
        write_report(out, &report)?;
    }
    Ok(())
}

/// A progress bar over `len` items named `what`.
pub fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{msg}} {{bar:40}} {{pos}}/{{len}} {what} [{{elapsed}} < {{eta}}]"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("bench grasp");
    bar
}

/// Writes the report as pretty JSON and says where.
pub fn write_report(out: &std::path::Path, report: &impl serde::Serialize) -> anyhow::Result<()> {
    std::fs::write(out, serde_json::to_string_pretty(report)?)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("report: {}", out.display());
    Ok(())
}

/// AP per rung of the friction ladder, as printed.
fn per_mu(ap: &[f32; 6]) -> String {
    ap.iter()
        .map(|v| format!("{v:.3}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Prints the summary's figures, the ranking against its same-run baseline (a random grasp of
/// the returned set).
pub fn print_summary(s: &EvalSummary) {
    println!("  planning failures       {}", s.planning_failures);
    println!(
        "  top-1 success           {:.1} %  (a random returned grasp: {:.1} %, ranking gain x{:.2})",
        100.0 * s.top1_success,
        100.0 * s.returned_success_rate,
        s.top1_success / s.returned_success_rate.max(1e-6)
    );
    println!(
        "  top-10: any success     {:.1} %",
        100.0 * s.top10_any_success
    );
    println!(
        "  top-10 precision        {:.1} %",
        100.0 * s.top10_precision
    );
    println!(
        "  in-area rate            {:.1} %  (planned contacts in the mask)",
        100.0 * s.in_area_rate
    );
    println!(
        "  true contacts on target {:.1} %",
        100.0 * s.true_contacts_on_target_rate
    );
    if let Some(iou) = s.mask_iou {
        println!("  mask IoU with the truth {iou:.3}");
    }
    println!(
        "  AP                      {:.3}  (mu 0.2..1.2: {})",
        s.ap,
        per_mu(&s.ap_per_mu)
    );
    println!(
        "  second judge (GraspNet rules): top-1 {:.1} %, AP {:.3} (mu 0.2..1.2: {}); the judges \
         agree on {:.1} % of top-1 grasps, {:.1} % of returned grasps",
        100.0 * s.rules_top1_success,
        s.rules_ap,
        per_mu(&s.rules_ap_per_mu),
        100.0 * s.judges_top1_agreement,
        100.0 * s.judges_grasp_agreement
    );
    print!(
        "  planning time per plan  mean {:.3} s, median {:.3} s, p90 {:.3} s, max {:.3} s wall",
        s.planning_time_mean_s,
        s.planning_time_median_s,
        s.planning_time_p90_s,
        s.planning_time_max_s
    );
    match s.planning_time_idle_estimate_s {
        Some(t) => println!(
            "; CPU / {} threads: {t:.3} s (target 0.3 s)",
            rayon::current_num_threads()
        ),
        None => println!(),
    }
    if let (Some(m), Some(p)) = (s.frame_planning_time_median_s, s.frame_planning_time_p90_s) {
        println!(
            "  planning time per frame median {m:.3} s, p90 {p:.3} s wall (all targets of a frame, {} frames)",
            s.frames
        );
    }
}

/// Prints top-1 successes per group of tasks (`key` names a task's group), by both judges.
pub fn print_by_kind(tasks: &[TaskResult], key: impl Fn(&TaskResult) -> String) {
    #[derive(Default)]
    struct Kind {
        sim: usize,
        rules: usize,
        n: usize,
        failed: usize,
    }
    let mut by_kind: std::collections::BTreeMap<String, Kind> = Default::default();
    for t in tasks {
        let e = by_kind.entry(key(t)).or_default();
        e.sim += t.top1_success as usize;
        e.rules += t.rules_top1_success as usize;
        e.n += 1;
        e.failed += t.error.is_some() as usize;
    }
    for (k, e) in by_kind {
        println!(
            "    {k:<22} top-1 {}/{n}, GraspNet rules {}/{n}  (no grasp: {})",
            e.sim,
            e.rules,
            e.failed,
            n = e.n
        );
    }
}

/// Lists the tasks whose top-1 grasp the two judges see differently, with each one's reason.
pub fn print_disagreements(tasks: &[TaskResult]) {
    let differ: Vec<&TaskResult> = tasks
        .iter()
        .filter(|t| t.error.is_none() && t.top1_success != t.rules_top1_success)
        .collect();
    if differ.is_empty() {
        return;
    }
    println!("  top-1 verdicts that differ ({}):", differ.len());
    for t in differ {
        let frame = t.frame.map_or(String::new(), |f| format!(" frame {f}"));
        let verdict = |ok: bool, why: &Option<String>| {
            if ok {
                "holds".to_string()
            } else {
                why.clone().unwrap_or_else(|| "fails".into())
            }
        };
        println!(
            "    scene {}{frame} {}: simulator {}; GraspNet rules {}",
            t.scene,
            t.task,
            verdict(t.top1_success, &t.top1_failure),
            verdict(t.rules_top1_success, &t.rules_top1_failure)
        );
    }
}

fn time_real_frame(dir: &std::path::Path, planner: &PlannerConfig) -> anyhow::Result<()> {
    let depth = DepthImage::read_png(&dir.join("depth.png"))?;
    let mask = Mask::read_png(&dir.join("workspace_mask.png"))?;
    let k = Intrinsics::graspnet_kinect();
    let mut wall = Vec::new();
    let mut cpu = Vec::new();
    let mut grasps = 0;
    for _ in 0..5 {
        let c0 = process_cpu_seconds();
        let set = plan_grasps(&depth, &mask, &k, planner)
            .map_err(|e| anyhow::anyhow!("real frame: {e}"))?;
        if let (Some(a), Some(b)) = (c0, process_cpu_seconds()) {
            cpu.push(b - a);
        }
        wall.push(set.timings.total);
        grasps = set.grasps.len();
    }
    wall.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    let threads = rayon::current_num_threads();
    print!(
        "real frame {}x{} (workspace mask): {grasps} grasps, median {:.3} s wall on {threads} threads",
        depth.width,
        depth.height,
        wall[wall.len() / 2]
    );
    if let Some(c) = cpu.get(cpu.len() / 2) {
        print!(
            ", CPU {c:.3} s = {:.3} s on {threads} idle cores",
            c / threads as f64
        );
    }
    println!(" (target 0.3 s on 2 cores; Contact-GraspNet 0.28 s on a GPU)");
    Ok(())
}
