//! `gasflow train`: Reptile meta-training on GAS shards, with a progress bar, a JSON-lines log,
//! resumable checkpoints and a clean stop on Ctrl-C.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use gasflow_fewshot::adapt::{AdaptConfig, evaluate_task, mean_miou};
use gasflow_fewshot::reptile::{MetaLearner, TaskSource, TrainConfig};
use gasflow_fewshot::shard_tasks::ShardTasks;
use gasflow_fewshot::{Device, checkpoint};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::parse_device;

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
    /// Stop (with a checkpoint) at this iteration instead of the config's last; `--resume`
    /// continues from there. Ctrl-C also stops after the current iteration, with a checkpoint.
    #[arg(long, value_name = "ITERATION")]
    pub until: Option<u64>,
    /// Compute device: `flex` (CPU, default), `wgpu` (GPU through wgpu; build with
    /// `--features wgpu`) or `cuda` / `cuda:N` (NVIDIA; build with `--features cuda`).
    #[arg(long, default_value = "flex", value_parser = parse_device)]
    pub device: Device,
}

/// Drops log lines past `iteration` (a run killed after its last checkpoint logged
/// iterations that a resume repeats), so the log matches the checkpoint.
fn truncate_log(path: &Path, iteration: u64) -> anyhow::Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .filter(|line| {
            serde_json::from_str::<serde_json::Value>(line)
                .ok()
                .and_then(|v| v["iteration"].as_u64())
                .is_some_and(|i| i <= iteration)
        })
        .collect();
    if kept.len() != text.lines().count() {
        let mut out = kept.join("\n");
        if !out.is_empty() {
            out.push('\n');
        }
        std::fs::write(path, out).with_context(|| format!("rewriting {}", path.display()))?;
    }
    Ok(())
}

/// Set once Ctrl-C is pressed (a signal thread with its own small runtime: training is
/// synchronous). The first Ctrl-C asks for a clean stop; the default handler is gone after it.
fn interrupt_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let set = flag.clone();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
            eprintln!("\nCtrl-C: stopping after this iteration (press again to abort)");
            set.store(true, std::sync::atomic::Ordering::Relaxed);
            // A second Ctrl-C aborts at once.
            if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
                std::process::exit(130);
            }
        }
    });
    flag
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
    let device = args.device.clone();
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
    let stop_at = args.until.unwrap_or(total).min(total);
    let bar = ProgressBar::new(total).with_position(learner.iteration);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} it  {per_sec}  eta {eta}  {msg}")
            .expect("template"),
    );
    let log_path = args.out.join("train-log.jsonl");
    truncate_log(&log_path, learner.iteration)?;
    let interrupted = interrupt_flag();
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let started = Instant::now();
    let mut last_val = None;
    while learner.iteration < stop_at {
        if interrupted.load(std::sync::atomic::Ordering::Relaxed) {
            bar.println(format!(
                "interrupted: checkpoint at iteration {}; continue with --resume",
                learner.iteration
            ));
            break;
        }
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
