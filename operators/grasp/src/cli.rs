//! `gasflow bench grasp`: the planner evaluated on synthetic scenes with ground truth, and timed
//! on the real GraspNet frame.
//!
//! The GraspNet-format scene reader (meshes, poses, part labels) lives in `gasflow-datasets` and
//! is not wired in here yet: the bench generates its own scenes ([`crate::synthetic_scene`]).

use crate::evaluation::{EvalOptions, EvalReport, evaluate_synthetic, process_cpu_seconds};
use crate::frame::{DepthImage, Intrinsics, Mask};
use crate::planner::{PlannerConfig, plan_grasps};
use crate::synthetic_scene::SceneParams;
use anyhow::Context;
use std::path::PathBuf;

/// Arguments of `gasflow bench grasp`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchGraspArgs {
    /// Synthetic scenes to generate and evaluate (each has a mug handle and two other objects).
    #[arg(long, default_value_t = 20)]
    pub scenes: usize,
    /// Seed of the first scene; scene i uses seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Friction coefficient at which a simulated grasp counts as a success (top-1 / top-10).
    #[arg(long, default_value_t = 0.6)]
    pub success_mu: f32,
    /// Grow (> 0) or shrink (< 0) the ground-truth masks by this many pixels before planning,
    /// to stand in for imperfect predicted masks.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub mask_change_px: i32,
    /// Planner configuration (JSON, PlannerConfig fields; missing fields take their defaults).
    #[arg(long)]
    pub planner_config: Option<PathBuf>,
    /// Scene generator configuration (JSON, SceneParams fields).
    #[arg(long)]
    pub scene_config: Option<PathBuf>,
    /// Also time the planner on a real frame: a directory with depth.png (16-bit mm) and
    /// workspace_mask.png, Kinect intrinsics (GraspNet's example frame).
    #[arg(long)]
    pub real_frame: Option<PathBuf>,
    /// Write the full report (every task) as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn read_json<T: serde::de::DeserializeOwned + Default>(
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

/// Runs the bench and prints its figures.
pub fn run_bench_grasp(args: &BenchGraspArgs) -> anyhow::Result<()> {
    let planner: PlannerConfig = read_json(&args.planner_config)?;
    let scene: SceneParams = read_json(&args.scene_config)?;
    if let Some(dir) = &args.real_frame {
        time_real_frame(dir, &planner)?;
    }
    let bar = indicatif::ProgressBar::new(args.scenes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} scenes [{elapsed}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("bench grasp");
    let opts = EvalOptions {
        success_mu: args.success_mu,
        mask_change_px: args.mask_change_px,
    };
    let report = evaluate_synthetic(args.scenes, args.seed, &scene, &planner, &opts, |i| {
        bar.set_position(i as u64)
    })?;
    bar.finish_and_clear();
    print_report(&report, args.mask_change_px);
    if let Some(out) = &args.out {
        std::fs::write(out, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", out.display()))?;
        println!("report: {}", out.display());
    }
    Ok(())
}

fn print_report(r: &EvalReport, mask_change_px: i32) {
    let s = &r.summary;
    println!(
        "synthetic scenes: {} ({} tasks, {}), success at mu <= {}",
        s.scenes,
        s.tasks,
        match mask_change_px {
            0 => "ground-truth masks".to_string(),
            px if px > 0 => format!("ground-truth masks grown by {px} px"),
            px => format!("ground-truth masks shrunk by {} px", -px),
        },
        s.success_mu
    );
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
    println!(
        "  AP                      {:.3}  (mu 0.2..1.2: {})",
        s.ap,
        s.ap_per_mu
            .iter()
            .map(|v| format!("{v:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    print!(
        "  planning time           mean {:.3} s, median {:.3} s, max {:.3} s wall",
        s.planning_time_mean_s, s.planning_time_median_s, s.planning_time_max_s
    );
    match s.planning_time_idle_estimate_s {
        Some(t) => println!(
            "; CPU / {} threads: {t:.3} s (target 0.3 s)",
            rayon::current_num_threads()
        ),
        None => println!(),
    }
    let mut by_kind: std::collections::BTreeMap<String, (usize, usize)> = Default::default();
    for t in &r.tasks {
        let kind: String = t
            .task
            .trim_end_matches(" handle")
            .chars()
            .filter(|c| !c.is_ascii_digit())
            .collect();
        let kind = kind.trim().to_string()
            + if t.task.ends_with("handle") {
                " handle"
            } else {
                ""
            };
        let e = by_kind.entry(kind).or_default();
        e.0 += t.top1_success as usize;
        e.1 += 1;
    }
    for (k, (ok, n)) in by_kind {
        println!("    {k:<16} top-1 {ok}/{n}");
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
