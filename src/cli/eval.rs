//! `gasflow eval`: a meta-checkpoint adapted to k shots per task, the paper's tables, overlays
//! and the predicted masks `gasflow bench grasp --masks` reads.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use gasflow_fewshot::adapt::{AdaptConfig, TaskScore, evaluate_task_predictions};
use gasflow_fewshot::interval::{Interval, miou_interval};
use gasflow_fewshot::overlay::overlay;
use gasflow_fewshot::reptile::TaskSource;
use gasflow_fewshot::shard_tasks::ShardTasks;
use gasflow_fewshot::tuning::StepsChoice;
use gasflow_fewshot::{Device, checkpoint};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::parse_device;

/// `gasflow eval --run RUN [--run RUN2 ..] --shards DIR --shots 1,5,10 [--outlier-elim]`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// Run directory (or checkpoint file) of a meta-training run; repeat to compare runs (the
    /// loss / augmentation ablation of the paper's Table 1 is one run per variant).
    #[arg(long, required = true)]
    pub run: Vec<PathBuf>,
    /// Shard directory of the evaluation tasks.
    #[arg(long)]
    pub shards: PathBuf,
    /// Numbers of support images to adapt on.
    #[arg(long, value_delimiter = ',', default_value = "1,5,8,10")]
    pub shots: Vec<usize>,
    /// Report the figures after outlier elimination (both are always written to JSON).
    #[arg(long)]
    pub outlier_elim: bool,
    /// Split to evaluate (`test`, `val`, `custom`); default: all tasks of the shards.
    #[arg(long)]
    pub split: Option<String>,
    /// Adaptation steps (default: those `gasflow tune` chose for each shot count, the run's
    /// `adaptation.json`; without it the run's `inner_steps_test`, paper: 60).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Side of the square input the support and query images are resized to for adaptation
    /// and prediction (default: the run's `test_image_size`; the paper trains at 182 px and
    /// tests at 360 px, the U-Net being fully convolutional). A run with `input_width` adapts
    /// on crops of this side and predicts whole frames at its width.
    #[arg(long, value_name = "PIXELS", value_parser = clap::value_parser!(u32).range(1..))]
    pub image_size: Option<u32>,
    /// Support = images 0..N, query = the rest, for every task. Default: the custom set's
    /// tasks use 0-9 / 10 and up, GAS tasks the paper's 0,2,4,6,8 / 1,3,5,7 (so at most 5 shots;
    /// the paper's GAS 8-shot figure is `--support-first 8`).
    #[arg(long, value_name = "N")]
    pub support_first: Option<usize>,
    /// Also write the first run's predictions at the largest shot count as PNG masks, with an
    /// `index.jsonl` that `gasflow bench grasp --masks DIR` reads.
    #[arg(long, value_name = "DIR")]
    pub masks_out: Option<PathBuf>,
    /// Write the tables of every run as one JSON file (each run also gets
    /// `RUN/eval-<split>.json`).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Compute device: `flex` (CPU, default), `wgpu` (GPU through wgpu; build with
    /// `--features wgpu`) or `cuda` / `cuda:N` (NVIDIA; build with `--features cuda`).
    #[arg(long, default_value = "flex", value_parser = parse_device)]
    pub device: Device,
}

/// One shot count's mean over the tasks, with its 95 % bootstrap interval over query images.
#[derive(Serialize, Clone, Copy)]
struct ShotRow {
    shots: usize,
    miou: f64,
    miou_ci: Option<Interval>,
    miou_outlier_elim: f64,
    miou_outlier_elim_ci: Option<Interval>,
}

/// One run's evaluation (`RUN/eval-<split>.json`).
#[derive(Serialize)]
struct RunEval {
    run: String,
    iteration: u64,
    loss: String,
    augmentation: bool,
    shards: String,
    adaptation: AdaptConfig,
    /// The adaptation steps used per shot count.
    steps: std::collections::BTreeMap<usize, usize>,
    summary: Vec<ShotRow>,
    tasks: Vec<ScoredTask>,
}

#[derive(Serialize)]
struct ScoredTask {
    /// The shard's task name (`cup_handle`, `grasp_area`, ..).
    task_name: String,
    #[serde(flatten)]
    score: TaskScore,
    /// 95 % bootstrap intervals of `miou` and `miou_outlier_elim` over the query images.
    miou_ci: Option<Interval>,
    miou_outlier_elim_ci: Option<Interval>,
}

/// The mean IoU of tasks (mean over tasks of each one's mean over its query images), plain or
/// after outlier elimination, with its 95 % bootstrap interval over query images.
pub(crate) fn summarise<'a>(
    scores: impl Iterator<Item = &'a TaskScore>,
    elim: bool,
) -> (f64, Option<Interval>) {
    let ious: Vec<&[f64]> = scores
        .map(|s| {
            if elim {
                &s.ious_outlier_elim[..]
            } else {
                &s.ious[..]
            }
        })
        .collect();
    let mean = ious
        .iter()
        .map(|t| t.iter().sum::<f64>() / t.len() as f64)
        .sum::<f64>()
        / ious.len() as f64;
    (mean, miou_interval(&ious))
}

/// The paper's custom-set figures (10-shot, with outlier elimination; REFERENCE §1).
const PAPER_CUSTOM_PER_TASK: [(&str, f64); 5] = [
    ("cup_handle", 0.820),
    ("drill_grip", 0.838),
    ("fork_grip", 0.844),
    ("screwdriver_grip", 0.884),
    ("tennis_racket_grip", 0.644),
];
const PAPER_CUSTOM_SHOTS: [(usize, f64); 3] = [(1, 0.230), (5, 0.698), (10, 0.806)];

/// Adapt on k support images per task, score the query images; print the paper's three
/// tables (runs, tasks, shots) and write JSON, overlays and optionally the predicted masks.
pub fn run_eval(args: &EvalArgs) -> anyhow::Result<()> {
    let device = args.device.clone();
    let mut tasks = ShardTasks::open(&args.shards, args.split.as_deref())?;
    tasks.set_support_first(args.support_first);
    if tasks.is_empty() {
        bail!("{}: no tasks", tasks.name());
    }
    if args.shots.is_empty() || args.shots.contains(&0) {
        bail!("--shots: give one or more counts of at least 1 (e.g. 1,5,10)");
    }
    let split = args.split.as_deref().unwrap_or("all");
    let max_shots = *args.shots.iter().max().expect("not empty");
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new((args.run.len() * args.shots.len() * tasks.len()) as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} adaptations  eta {eta}  {msg}")
            .expect("template"),
    );
    let mut masks_index = Vec::new();
    if let Some(dir) = &args.masks_out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut runs = Vec::new();
    for (r, run) in args.run.iter().enumerate() {
        let loaded =
            checkpoint::load(run, &device).with_context(|| format!("--run {}", run.display()))?;
        let mut config = AdaptConfig::test_of(&loaded.config.reptile);
        if let Some(size) = args.image_size {
            config.image_size = size;
        }
        let choice = match args.steps {
            Some(_) => None,
            None => StepsChoice::load(run)?,
        };
        let steps: std::collections::BTreeMap<usize, usize> = args
            .shots
            .iter()
            .map(|&k| {
                let chosen = choice.as_ref().and_then(|c| c.steps_for(k));
                (k, args.steps.or(chosen).unwrap_or(config.steps))
            })
            .collect();
        let dir = if run.is_dir() {
            run.clone()
        } else {
            run.parent().map(Path::to_path_buf).unwrap_or_default()
        };
        let overlays = dir.join(format!("eval-{split}-overlays"));
        std::fs::create_dir_all(&overlays)
            .with_context(|| format!("creating {}", overlays.display()))?;
        // Each task is read and decoded once per run, then adapted at every shot count.
        let mut per_shot: Vec<Vec<ScoredTask>> = args.shots.iter().map(|_| Vec::new()).collect();
        for i in 0..tasks.len() {
            let meta = tasks.read(i)?;
            let task = tasks.decode(&meta)?;
            for (&shots, scores) in args.shots.iter().zip(&mut per_shot) {
                bar.set_message(format!("{} {shots}-shot {}", dir.display(), meta.task_id));
                let shot_config = AdaptConfig {
                    steps: steps[&shots],
                    ..config.clone()
                };
                let (score, predictions) = evaluate_task_predictions(
                    &loaded.model,
                    &loaded.adam,
                    &task,
                    shots,
                    &shot_config,
                    &device,
                )?;
                for (q, (&qi, p)) in task.query_indices().iter().zip(&predictions).enumerate() {
                    let picture = overlay(&task.images[qi], &p.mask, Some(&task.masks[qi]));
                    let stem = format!("{}-{shots}shot-q{q}", task.name.replace(['/', '\\'], "_"));
                    let name = format!("{stem}.png");
                    picture
                        .save(overlays.join(&name))
                        .with_context(|| format!("writing {name}"))?;
                    if let (Some(out), 0, true) = (&args.masks_out, r, shots == max_shots) {
                        let image = &meta.images[qi];
                        let file = format!("{stem}-mask.png");
                        p.mask
                            .save(out.join(&file))
                            .with_context(|| format!("writing {}", out.join(&file).display()))?;
                        masks_index.push(serde_json::json!({
                            "scene": image.scene,
                            "frame": image.frame,
                            "object": image.object,
                            "part": part_of_task(&meta.task_name),
                            "mask": file,
                            "task": meta.task_id,
                            "iou": score.ious[q],
                        }));
                    }
                }
                scores.push(ScoredTask {
                    task_name: meta.task_name.clone(),
                    miou_ci: summarise(std::iter::once(&score), false).1,
                    miou_outlier_elim_ci: summarise(std::iter::once(&score), true).1,
                    score,
                });
                bar.inc(1);
            }
        }
        let mut scored = Vec::new();
        let mut summary = Vec::new();
        for (&shots, scores) in args.shots.iter().zip(per_shot) {
            let (miou, miou_ci) = summarise(scores.iter().map(|s| &s.score), false);
            let (miou_outlier_elim, miou_outlier_elim_ci) =
                summarise(scores.iter().map(|s| &s.score), true);
            summary.push(ShotRow {
                shots,
                miou,
                miou_ci,
                miou_outlier_elim,
                miou_outlier_elim_ci,
            });
            scored.extend(scores);
        }
        let eval = RunEval {
            run: run.display().to_string(),
            iteration: loaded.iteration,
            loss: format!("{:?}", loaded.config.reptile.loss),
            augmentation: loaded.config.reptile.augment.enabled,
            shards: args.shards.display().to_string(),
            adaptation: config,
            steps,
            summary,
            tasks: scored,
        };
        let out = dir.join(format!("eval-{split}.json"));
        std::fs::write(&out, serde_json::to_string_pretty(&eval)? + "\n")
            .with_context(|| format!("writing {}", out.display()))?;
        let wrote = format!(
            "wrote {} and overlays in {}",
            out.display(),
            overlays.display()
        );
        if args.quiet {
            println!("{wrote}");
        } else {
            bar.println(wrote);
        }
        runs.push(eval);
    }
    bar.finish_and_clear();
    if let Some(dir) = &args.masks_out {
        let lines: Vec<String> = masks_index.iter().map(|v| v.to_string()).collect();
        let index = dir.join("index.jsonl");
        std::fs::write(&index, lines.join("\n") + "\n")
            .with_context(|| format!("writing {}", index.display()))?;
        println!(
            "wrote {} predicted masks and {}",
            lines.len(),
            index.display()
        );
    }
    let custom = tasks.is_custom_set();
    print!("{}", tables(&runs, max_shots, args.outlier_elim, custom));
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&runs)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// The part a task's grasp area is on (`cup_handle` -> `handle`), for `gasflow bench grasp`;
/// `None` (the whole object) for GAS tasks.
fn part_of_task(task_name: &str) -> Option<&'static str> {
    gasflow_datasets::custom::TASKS
        .iter()
        .find(|(name, _)| *name == task_name)
        .and_then(|(_, kind)| {
            let part = kind.grasp_part()?;
            kind.parts().get(part as usize).copied()
        })
}

/// The paper's three tables: Table 1 (one row per run: loss, augmentation), Table 2 (per
/// task name), Table 3 (per shot count); every mIoU with its 95 % bootstrap interval over
/// query images; the paper's custom-set figures beside ours.
fn tables(runs: &[RunEval], max_shots: usize, elim: bool, custom: bool) -> String {
    use std::fmt::Write;
    let label = if elim { "mIoU +elim" } else { "mIoU" };
    let short = |run: &RunEval| {
        Path::new(&run.run)
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_else(|| run.run.clone())
    };
    let mut t = String::new();
    let _ = writeln!(
        t,
        "\nmIoU [95 % bootstrap interval over query images, {} resamples]",
        gasflow_fewshot::interval::RESAMPLES
    );
    let _ = writeln!(t, "\nTable 1: runs ({max_shots} shots)");
    let _ = writeln!(
        t,
        "{:<28} {:>9} {:>8} {:>5} {:>W$} {:>W$}",
        "run",
        "iteration",
        "loss",
        "aug",
        "mIoU",
        "mIoU +elim",
        W = CELL
    );
    for run in runs {
        let row = run.summary.iter().find(|r| r.shots == max_shots);
        let _ = write!(
            t,
            "{:<28} {:>9} {:>8} {:>5}",
            short(run),
            run.iteration,
            run.loss,
            if run.augmentation { "yes" } else { "no" },
        );
        cell(&mut t, row.map(|r| (r.miou, r.miou_ci)));
        cell(
            &mut t,
            row.map(|r| (r.miou_outlier_elim, r.miou_outlier_elim_ci)),
        );
        let _ = writeln!(t);
    }
    let mut names: Vec<&str> = Vec::new();
    for s in runs.iter().flat_map(|r| &r.tasks) {
        if !names.contains(&s.task_name.as_str()) {
            names.push(&s.task_name);
        }
    }
    let header = |t: &mut String, first: &str| {
        let _ = write!(t, "{first:<20}");
        for run in runs {
            let _ = write!(t, " {:>CELL$}", short(run));
        }
        if custom {
            let _ = write!(t, " {:>8}", "paper");
        }
        let _ = writeln!(t);
    };
    let paper = |t: &mut String, value: Option<f64>| {
        let _ = match value {
            Some(v) => write!(t, " {v:>8.3}"),
            None => write!(t, " {:>8}", "-"),
        };
    };
    let _ = writeln!(t, "\nTable 2: per task ({max_shots} shots, {label})");
    header(&mut t, "task");
    for name in &names {
        let _ = write!(t, "{name:<20}");
        for run in runs {
            let mut of = run
                .tasks
                .iter()
                .filter(|s| s.task_name == *name && s.score.shots == max_shots)
                .map(|s| &s.score)
                .peekable();
            let value = of.peek().is_some().then(|| summarise(of, elim));
            cell(&mut t, value);
        }
        if custom {
            let p = PAPER_CUSTOM_PER_TASK.iter().find(|(n, _)| n == name);
            paper(&mut t, p.map(|p| p.1));
        }
        let _ = writeln!(t);
    }
    if custom {
        let _ = writeln!(
            t,
            "(paper: its 10-shot figures with outlier elimination, on its own data and full model)"
        );
    }
    let _ = writeln!(t, "\nTable 3: shots ({label})");
    header(&mut t, "shots");
    let mut shots: Vec<usize> = runs
        .iter()
        .flat_map(|r| r.summary.iter().map(|s| s.shots))
        .collect();
    shots.sort_unstable();
    shots.dedup();
    for k in shots {
        let _ = write!(t, "{k:<20}");
        for run in runs {
            let row = run.summary.iter().find(|s| s.shots == k);
            cell(
                &mut t,
                row.map(|s| {
                    if elim {
                        (s.miou_outlier_elim, s.miou_outlier_elim_ci)
                    } else {
                        (s.miou, s.miou_ci)
                    }
                }),
            );
        }
        if custom {
            let p = PAPER_CUSTOM_SHOTS.iter().find(|(n, _)| *n == k);
            paper(&mut t, p.map(|p| p.1));
        }
        let _ = writeln!(t);
    }
    if custom {
        let _ = writeln!(
            t,
            "(paper: its 1 / 5 / 10-shot averages with outlier elimination)"
        );
    }
    t
}

/// Width of a table cell: `0.311 [0.250, 0.372]`.
pub(crate) const CELL: usize = 20;

/// One right-aligned table cell: the mIoU to 3 decimals with its interval, or `-`.
pub(crate) fn cell(t: &mut String, value: Option<(f64, Option<Interval>)>) {
    use std::fmt::Write;
    let text = match value {
        Some((m, Some(ci))) => format!("{m:.3} [{:.3}, {:.3}]", ci.lo, ci.hi),
        Some((m, None)) => format!("{m:.3}"),
        None => "-".into(),
    };
    let _ = write!(t, " {text:>CELL$}");
}
