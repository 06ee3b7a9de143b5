//! `gasflow pretrain`: supervised pre-training of the U-Net on part tasks
//! (`gasflow_fewshot::pretrain`), with a progress bar, a JSON-lines log, validation on the
//! shards' `val` tasks as `gasflow train` validates, resumable state and a clean stop on Ctrl-C.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use gasflow_fewshot::pretrain::{self, PretrainData, PretrainSettings, Pretrainer};
use gasflow_fewshot::reptile::TaskSource;
use gasflow_fewshot::run_log::{RunLog, validation_miou};
use gasflow_fewshot::shard_tasks::ShardTasks;
use gasflow_fewshot::{Device, MetaLearner, checkpoint};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::parse_device;
use super::train::interrupt_flag;

/// `gasflow pretrain --shards DIR --out RUN --config FILE [--init RUN] [--resume]`.
#[derive(clap::Args, Debug, Clone)]
pub struct PretrainArgs {
    /// Shard directory of part tasks (`gasflow dataset parts`): trains on `train`, validates
    /// on `val`. Each task name (`mug_handle`, ...) gets its own output channel.
    #[arg(long)]
    pub shards: PathBuf,
    /// Run directory: `checkpoint.safetensors` (the meta-checkpoint to evaluate or `--init`
    /// from), the run's own state to resume, `pretrain-log.jsonl`.
    #[arg(long)]
    pub out: PathBuf,
    /// JSON training config of the model and its input (as `gasflow train`'s; it must set
    /// `reptile.input_width`): the crops, augmentation, loss and validation come from it.
    #[arg(long, required_unless_present = "resume", conflicts_with = "resume")]
    pub config: Option<PathBuf>,
    /// Start from the meta-weights of this run (or checkpoint file) instead of a random
    /// initialisation.
    #[arg(long, value_name = "RUN", conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Continue the run in `--out` with its own settings.
    #[arg(long)]
    pub resume: bool,
    /// Optimiser steps [default: 2000].
    #[arg(long, conflicts_with = "resume")]
    pub steps: Option<u64>,
    /// Images a step, two crops each (at parts-w256's input, 128 px: one around the part, one
    /// anywhere) [default: 4].
    #[arg(long, conflicts_with = "resume")]
    pub images: Option<usize>,
    /// Adam's learning rate [default: 0.001].
    #[arg(long, conflicts_with = "resume")]
    pub lr: Option<f64>,
    /// Validate (and checkpoint) every this many steps.
    #[arg(long, default_value_t = 250)]
    pub validate_every: u64,
    /// Stop (with a checkpoint) at this step; `--resume` continues from there.
    #[arg(long, value_name = "STEP")]
    pub until: Option<u64>,
    /// Compute device: `flex` (CPU, default), `wgpu` or `cuda[:N]` (build with the feature).
    #[arg(long, default_value = "flex", value_parser = parse_device)]
    pub device: Device,
}

/// File name of the pre-training's log in its run directory.
const LOG_FILE: &str = "pretrain-log.jsonl";

/// One line of `pretrain-log.jsonl`.
#[derive(Serialize)]
struct LogLine {
    step: u64,
    loss: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    val_miou: Option<f64>,
    seconds: f64,
}

/// Pre-train on the `train` part tasks of `--shards`, validating on its `val` tasks.
pub fn run_pretrain(args: &PretrainArgs) -> anyhow::Result<()> {
    let device = args.device.clone();
    let train = ShardTasks::open(&args.shards, Some("train"))?;
    if train.is_empty() {
        bail!("{}: no `train` tasks", args.shards.display());
    }
    let val = ShardTasks::open(&args.shards, Some("val"))?;
    let record = args.out.join(pretrain::RECORD_FILE);
    let (mut run, names) = if args.resume {
        pretrain::load(&args.out, &device).context("--resume")?
    } else {
        if record.exists() {
            bail!(
                "{} holds a pre-training run: pass --resume, or another --out",
                args.out.display()
            );
        }
        let config = checkpoint::read_config(args.config.as_deref().expect("clap requires it"))?;
        // A fresh initialisation on the autodiff device, as `gasflow train` starts, or the
        // weights of `--init` (whose U-Net must be the config's).
        let mut learner = MetaLearner::new(config.clone(), &device)?;
        if let Some(init) = &args.init {
            learner = checkpoint::start_from(learner, init, &device)
                .with_context(|| format!("--init {}", init.display()))?;
        }
        let unet = learner.model;
        let default = PretrainSettings::default();
        let settings = PretrainSettings {
            steps: args.steps.unwrap_or(default.steps),
            images_per_step: args.images.unwrap_or(default.images_per_step),
            adam: gasflow_fewshot::AdamSettings {
                lr: args.lr.unwrap_or(default.adam.lr),
                ..default.adam
            },
            seed: config.reptile.seed,
        };
        let names = task_names(&train);
        let run = Pretrainer::new(config, settings, unet, names.len(), &device)?;
        (run, names)
    };
    // The crops' widest frame: the input width at the top of its jitter, and a little more.
    let width = (run.config.reptile.input_width as f64 * 1.25).ceil() as u32;
    let loading = ProgressBar::new(train.len() as u64);
    loading.set_style(
        ProgressStyle::with_template("loading {bar:30} {pos}/{len} tasks  eta {eta}")
            .expect("template"),
    );
    let data = PretrainData::load(
        &train,
        width,
        |i, _| train.entry(i).task_name.clone(),
        |done| loading.set_position(done as u64),
    )?;
    loading.finish_and_clear();
    if data.names != names {
        bail!(
            "{}: its task names ({}) are not the run's ({})",
            args.shards.display(),
            data.names.join(", "),
            names.join(", ")
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // Lines past the last save of an interrupted run are dropped: the resume repeats them.
    let mut log = RunLog::open_file(&args.out.join(LOG_FILE), "step", run.step)?;
    let total = run.settings.steps;
    let stop_at = args.until.unwrap_or(total).min(total);
    let bar = ProgressBar::new(total).with_position(run.step);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {per_sec}  eta {eta}  {msg}")
            .expect("template"),
    );
    let interrupted = interrupt_flag();
    let started = Instant::now();
    let mut last_val = None;
    let mut saved_at = None;
    while run.step < stop_at {
        if interrupted.load(std::sync::atomic::Ordering::Relaxed) {
            bar.println(format!(
                "interrupted: saved at step {}; continue with --resume",
                run.step
            ));
            break;
        }
        let loss = run.step(&data)?;
        let done = run.step;
        let mut val_miou = None;
        if args.validate_every > 0 && done % args.validate_every == 0 {
            if !val.is_empty() {
                val_miou = Some(validation_miou(&run.to_learner(), &val)?);
                last_val = val_miou;
            }
            pretrain::save(&run, &names, &args.out)?;
            saved_at = Some(done);
        }
        let line = LogLine {
            step: done,
            loss,
            val_miou,
            seconds: started.elapsed().as_secs_f64(),
        };
        log.append(&line)?;
        bar.set_position(done);
        bar.set_message(match last_val {
            Some(v) => format!("loss {loss:.4}  val mIoU {v:.3}"),
            None => format!("loss {loss:.4}"),
        });
    }
    if saved_at != Some(run.step) {
        pretrain::save(&run, &names, &args.out)?;
    }
    bar.finish();
    println!(
        "pre-training run {} at step {} of {total} ({} task names); evaluate or meta-train from it:\n  gasflow eval --run {} --shards <custom set> --shots 1,5,10\n  gasflow train --shards {} --out <run> --config <config> --init {}",
        args.out.display(),
        run.step,
        names.len(),
        args.out.display(),
        args.shards.display(),
        args.out.display()
    );
    Ok(())
}

/// The task names of `train`, sorted and distinct: one head channel each.
fn task_names(train: &ShardTasks) -> Vec<String> {
    let names: std::collections::BTreeSet<String> = (0..train.len())
        .map(|i| train.entry(i).task_name.clone())
        .collect();
    names.into_iter().collect()
}
