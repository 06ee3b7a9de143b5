//! `gasflow train`: Reptile meta-training on GAS shards, with a progress bar, a JSON-lines log,
//! resumable checkpoints and a clean stop on Ctrl-C.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use gasflow_fewshot::reptile::TaskSource;
use gasflow_fewshot::run_log::{LogLine, RunLog, validation_miou};
use gasflow_fewshot::shard_tasks::ShardTasks;
use gasflow_fewshot::{Device, checkpoint};
use indicatif::{ProgressBar, ProgressStyle};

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
    /// Start a new run from the meta-weights and inner Adam state of this run (or checkpoint
    /// file) instead of a random initialisation: another task set, input scale or schedule on
    /// top of what it has learnt. Iterations count from 0; `--resume` continues the new run.
    #[arg(long, value_name = "RUN", conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Stop (with a checkpoint) at this iteration instead of the config's last; `--resume`
    /// continues from there. Ctrl-C also stops after the current iteration, with a checkpoint.
    #[arg(long, value_name = "ITERATION")]
    pub until: Option<u64>,
    /// Compute device: `flex` (CPU, default), `wgpu` (GPU through wgpu; build with
    /// `--features wgpu`) or `cuda` / `cuda:N` (NVIDIA; build with `--features cuda`).
    #[arg(long, default_value = "flex", value_parser = parse_device)]
    pub device: Device,
}

/// Set once Ctrl-C is pressed (a signal thread with its own small runtime: training is
/// synchronous). The first Ctrl-C asks for a clean stop; the default handler is gone after it.
pub(super) fn interrupt_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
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

/// Meta-train on the `train` split of `--shards`, validating on its `val` split.
pub fn run_train(args: &TrainArgs) -> anyhow::Result<()> {
    let device = args.device.clone();
    let mut learner = checkpoint::open_run(&args.out, args.config.as_deref(), args.resume, &device)
        .map_err(|e| match e {
            checkpoint::OpenRunError::Exists(_) => {
                anyhow::anyhow!("{e}: pass --resume, or another --out")
            }
            checkpoint::OpenRunError::Fewshot(e) if args.resume => {
                anyhow::Error::from(e).context("--resume")
            }
            other => anyhow::Error::from(other),
        })?;
    if let Some(init) = &args.init {
        learner = checkpoint::start_from(learner, init, &device)
            .with_context(|| format!("--init {}", init.display()))?;
    }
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
    let mut log = RunLog::open(&args.out, learner.iteration)?;
    let interrupted = interrupt_flag();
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
            val_miou = Some(validation_miou(&learner, &val)?);
            last_val = val_miou;
        }
        log.append(&LogLine {
            iteration: done,
            meta_lr: stats.meta_lr,
            loss: stats.loss,
            val_miou,
            seconds: started.elapsed().as_secs_f64(),
            workers: None,
            compute_s: None,
            bytes: None,
        })?;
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
