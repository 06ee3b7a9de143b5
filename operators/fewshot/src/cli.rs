//! `gasflow train`, `gasflow eval` and `gasflow bench-fewshot`: the edges (files, shards,
//! progress, tables) around the library. Enabled by the `cli` feature.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use gasflow_datasets::gas::shards::{self, Manifest};
use image::{GrayImage, RgbImage};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::Device;
use crate::adapt::{AdaptConfig, TaskScore, evaluate_task, evaluate_task_predictions, mean_miou};
use crate::bench::{BenchConfig, run_bench};
use crate::checkpoint;
use crate::error::FewshotError;
use crate::overlay::overlay;
use crate::reptile::{MetaLearner, TaskSource, TrainConfig};
use crate::task::Task;

/// `gasflow train --shards DIR --out RUN [--config FILE] [--resume]`.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainArgs {
    /// GAS shard directory (with `manifest.json`).
    #[arg(long)]
    pub shards: PathBuf,
    /// Run directory: checkpoint, config.json, training log.
    #[arg(long)]
    pub out: PathBuf,
    /// JSON training config (`{"model": {..}, "reptile": {..}}`; missing keys take the paper's
    /// values).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the run in `--out` from its checkpoint.
    #[arg(long)]
    pub resume: bool,
}

/// `gasflow eval --run RUN --shards DIR --shots 1,5,8,10 [--outlier-elim]`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// Run directory (or checkpoint file) of a meta-training run.
    #[arg(long)]
    pub run: PathBuf,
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
    /// Adaptation steps (default: the run's `inner_steps_test`, paper: 60).
    #[arg(long)]
    pub steps: Option<usize>,
}

/// Tasks of a shard directory, kept as PNG bytes and decoded on demand.
pub struct ShardTasks {
    name: String,
    tasks: Vec<shards::Task>,
}

impl ShardTasks {
    /// Read every task of `split` (all splits when `None`) from the shards in `dir`.
    pub fn open(dir: &Path, split: Option<&str>) -> anyhow::Result<Self> {
        let manifest: Manifest = shards::read_manifest(dir)?;
        let mut tasks = Vec::new();
        for entry in &manifest.shards {
            if split.is_some_and(|s| s != entry.split) {
                continue;
            }
            shards::for_each_task(&dir.join(&entry.name), |task| {
                if split.is_none_or(|s| s == task.split) {
                    tasks.push(task);
                }
                Ok(())
            })?;
        }
        let name = format!("{} ({})", dir.display(), split.unwrap_or("all splits"));
        Ok(Self { name, tasks })
    }
}

fn decode(task: &shards::Task) -> Result<Task, FewshotError> {
    let bad =
        |what: String| FewshotError::InvalidConfig(format!("task `{}`: {what}", task.task_id));
    let mut images = Vec::with_capacity(task.images.len());
    let mut masks = Vec::with_capacity(task.images.len());
    for (i, im) in task.images.iter().enumerate() {
        let rgb: RgbImage = image::load_from_memory(&im.image_png)
            .map_err(|e| bad(format!("image {i}: {e}")))?
            .to_rgb8();
        let mask: GrayImage = image::load_from_memory(&im.mask_png)
            .map_err(|e| bad(format!("mask {i}: {e}")))?
            .to_luma8();
        images.push(rgb);
        masks.push(mask);
    }
    Ok(Task {
        name: task.task_id.clone(),
        images,
        masks,
    })
}

impl TaskSource for ShardTasks {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn len(&self) -> usize {
        self.tasks.len()
    }
    fn task(&self, index: usize) -> Result<Task, FewshotError> {
        decode(&self.tasks[index])
    }
}

#[derive(Serialize)]
struct LogLine {
    iteration: u64,
    meta_lr: f64,
    loss: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    val_miou: Option<f64>,
    seconds: f64,
}

/// Meta-train on the `train` split of `--shards`, validating on its `val` split.
pub fn run_train(args: &TrainArgs) -> anyhow::Result<()> {
    let device = Device::flex();
    let mut learner = if args.resume {
        let loaded = checkpoint::load(&args.out, &device).context("--resume")?;
        if let Some(path) = &args.config {
            let wanted = checkpoint::read_config(path)?;
            if wanted != loaded.config {
                bail!(
                    "--config {} differs from the config of the run in {}",
                    path.display(),
                    args.out.display()
                );
            }
        }
        loaded.into_learner()
    } else {
        let config = match &args.config {
            Some(path) => checkpoint::read_config(path)?,
            None => TrainConfig::default(),
        };
        if args.out.join(checkpoint::CHECKPOINT_FILE).exists() {
            bail!(
                "{} already holds a run: pass --resume or another --out",
                args.out.display()
            );
        }
        MetaLearner::new(config, &device)?
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let train = ShardTasks::open(&args.shards, Some("train"))?;
    if train.is_empty() {
        bail!("{}: no `train` tasks", args.shards.display());
    }
    let val = ShardTasks::open(&args.shards, Some("val"))?;
    let r = learner.config.reptile.clone();
    let total = r.iterations;
    let bar = ProgressBar::new(total).with_position(learner.iteration);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} it  {per_sec}  eta {eta}  {msg}")
            .expect("template"),
    );
    let log_path = args.out.join("train-log.jsonl");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let started = Instant::now();
    let mut last_val = None;
    while learner.iteration < total {
        let stats = learner.meta_iteration(&train)?;
        let done = learner.iteration;
        let mut val_miou = None;
        if r.validate_every > 0 && done % r.validate_every == 0 && !val.is_empty() {
            let n = r.validation_tasks.min(val.len());
            let config = AdaptConfig::validation_of(&r);
            let mut scores = Vec::new();
            for i in 0..n {
                let task = val.task(i)?;
                let shots = task.support_indices().len();
                scores.push(evaluate_task(
                    &learner.model,
                    &learner.adam,
                    &task,
                    shots,
                    &config,
                    &device,
                )?);
            }
            val_miou = Some(mean_miou(&scores, false));
            last_val = val_miou;
        }
        let line = LogLine {
            iteration: done,
            meta_lr: stats.meta_lr,
            loss: stats.loss,
            val_miou,
            seconds: started.elapsed().as_secs_f64(),
        };
        use std::io::Write;
        writeln!(log, "{}", serde_json::to_string(&line)?)?;
        if (r.checkpoint_every > 0 && done % r.checkpoint_every == 0) || done == total {
            checkpoint::save(&learner, &args.out)?;
        }
        bar.set_position(done);
        bar.set_message(match last_val {
            Some(v) => format!("loss {:.4}  val mIoU {v:.3}", stats.loss),
            None => format!("loss {:.4}", stats.loss),
        });
    }
    checkpoint::save(&learner, &args.out)?;
    bar.finish();
    println!(
        "run {} at iteration {}",
        args.out.display(),
        learner.iteration
    );
    Ok(())
}

#[derive(Serialize)]
struct EvalReport {
    run: String,
    shards: String,
    adaptation: AdaptConfig,
    /// shots -> (mean mIoU, mean mIoU with outlier elimination)
    summary: Vec<(usize, f64, f64)>,
    tasks: Vec<TaskScore>,
}

/// Adapt on k support images per task, score the query images; print tables, write JSON.
pub fn run_eval(args: &EvalArgs) -> anyhow::Result<()> {
    let device = Device::flex();
    let loaded = checkpoint::load(&args.run, &device)?;
    let tasks = ShardTasks::open(&args.shards, args.split.as_deref())?;
    if tasks.is_empty() {
        bail!("{}: no tasks", tasks.name());
    }
    let mut config = AdaptConfig::test_of(&loaded.config.reptile);
    if let Some(steps) = args.steps {
        config.steps = steps;
    }
    let dir = if args.run.is_dir() {
        args.run.clone()
    } else {
        args.run.parent().map(Path::to_path_buf).unwrap_or_default()
    };
    let split = args.split.as_deref().unwrap_or("all");
    let overlays = dir.join(format!("eval-{split}-overlays"));
    std::fs::create_dir_all(&overlays)
        .with_context(|| format!("creating {}", overlays.display()))?;
    let mut all = Vec::new();
    let mut summary = Vec::new();
    for &shots in &args.shots {
        let mut scores = Vec::new();
        for i in 0..tasks.len() {
            let task = tasks.task(i)?;
            let (score, predictions) = evaluate_task_predictions(
                &loaded.model,
                &loaded.adam,
                &task,
                shots,
                &config,
                &device,
            )?;
            for (q, (&qi, p)) in task.query_indices().iter().zip(&predictions).enumerate() {
                let picture = overlay(&task.images[qi], &p.mask, Some(&task.masks[qi]));
                let name = format!(
                    "{}-{shots}shot-q{q}.png",
                    task.name.replace(['/', '\\'], "_")
                );
                picture
                    .save(overlays.join(&name))
                    .with_context(|| format!("writing {name}"))?;
            }
            scores.push(score);
        }
        summary.push((shots, mean_miou(&scores, false), mean_miou(&scores, true)));
        all.extend(scores);
    }
    let which = if args.outlier_elim {
        "mIoU (outlier elim.)"
    } else {
        "mIoU"
    };
    println!("{:>6}  {:>22}", "shots", which);
    for (shots, plain, elim) in &summary {
        println!(
            "{shots:>6}  {:>22.3}",
            if args.outlier_elim { *elim } else { *plain }
        );
    }
    println!(
        "\n{:<32} {:>6} {:>8} {:>12}",
        "task", "shots", "mIoU", "+ elim."
    );
    for s in &all {
        println!(
            "{:<32} {:>6} {:>8.3} {:>12.3}",
            s.task, s.shots, s.miou, s.miou_outlier_elim
        );
    }
    let report = EvalReport {
        run: args.run.display().to_string(),
        shards: args.shards.display().to_string(),
        adaptation: config,
        summary,
        tasks: all,
    };
    let out = dir.join(format!("eval-{split}.json"));
    std::fs::write(&out, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "\nwrote {} and overlays in {}",
        out.display(),
        overlays.display()
    );
    Ok(())
}

/// Print seconds per training step, meta-iteration and adaptation (base 16, 128 px, batch 5).
pub fn run_bench_cli() -> anyhow::Result<()> {
    let report = run_bench(&BenchConfig::default(), &Device::flex());
    println!("{report}");
    Ok(())
}
