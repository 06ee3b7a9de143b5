//! `gasflow tune`: choose the adaptation steps per shot count on validation tasks and write
//! them next to the checkpoint (`RUN/adaptation.json`), where `gasflow eval` and
//! `fewshot/segment` find them.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, bail};
use gasflow_fewshot::adapt::{AdaptConfig, TaskScore, evaluate_task_predictions};
use gasflow_fewshot::interval::Interval;
use gasflow_fewshot::reptile::TaskSource;
use gasflow_fewshot::shard_tasks::ShardTasks;
use gasflow_fewshot::tuning::StepsChoice;
use gasflow_fewshot::{Device, checkpoint};
use indicatif::{ProgressBar, ProgressStyle};

use super::eval::{CELL, cell, summarise};
use super::parse_device;

/// `gasflow tune --run RUN --shards DIR [--split val] --shots 1,5,10 --steps 5,12,30,60`.
#[derive(clap::Args, Debug, Clone)]
pub struct TuneArgs {
    /// Run directory of a meta-training run; `adaptation.json` is written into it.
    #[arg(long)]
    pub run: PathBuf,
    /// Shard directory holding the validation tasks.
    #[arg(long)]
    pub shards: PathBuf,
    /// Split to choose on: validation tasks (`test` and `custom` are refused, so that the
    /// figures reported on them stay unbiased).
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Shot counts to choose steps for.
    #[arg(long, value_delimiter = ',', default_value = "1,5,10")]
    pub shots: Vec<usize>,
    /// Candidate adaptation steps.
    #[arg(long, value_delimiter = ',', default_value = "1,5,12,30,60")]
    pub steps: Vec<usize>,
    /// At most this many tasks of the split (the first ones).
    #[arg(long, value_name = "N")]
    pub tasks: Option<usize>,
    /// Side of the square model input (default: the run's `test_image_size`).
    #[arg(long, value_name = "PIXELS", value_parser = clap::value_parser!(u32).range(1..))]
    pub image_size: Option<u32>,
    /// Print the table without writing `adaptation.json`.
    #[arg(long)]
    pub dry_run: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Compute device (`flex`, `wgpu`, `cuda[:N]`), as for `gasflow eval`.
    #[arg(long, default_value = "flex", value_parser = parse_device)]
    pub device: Device,
}

/// Adapts every task at every (shots, steps), prints mIoU with intervals and writes, per shot
/// count, the steps with the best mean (the fewer steps on a tie).
pub fn run_tune(args: &TuneArgs) -> anyhow::Result<()> {
    if matches!(args.split.as_str(), "test" | "custom") {
        bail!(
            "--split {}: choose adaptation settings on validation tasks (--split val); figures on test and custom tasks must not have chosen them",
            args.split
        );
    }
    if args.shots.is_empty() || args.shots.contains(&0) || args.steps.contains(&0) {
        bail!(
            "--shots and --steps: give counts of at least 1 (e.g. --shots 1,5,10 --steps 5,12,30,60)"
        );
    }
    let mut steps = args.steps.clone();
    steps.sort_unstable();
    steps.dedup();
    let tasks = ShardTasks::open(&args.shards, Some(&args.split))?;
    let count = args.tasks.unwrap_or(tasks.len()).min(tasks.len());
    if count == 0 {
        bail!("{}: no `{}` tasks", tasks.name(), args.split);
    }
    let loaded = checkpoint::load(&args.run, &args.device)
        .with_context(|| format!("--run {}", args.run.display()))?;
    let mut config = AdaptConfig::test_of(&loaded.config.reptile);
    if let Some(size) = args.image_size {
        config.image_size = size;
    }
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new((count * args.shots.len() * steps.len()) as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} adaptations  eta {eta}  {msg}")
            .expect("template"),
    );
    let mut scores: BTreeMap<(usize, usize), Vec<TaskScore>> = BTreeMap::new();
    for i in 0..count {
        let meta = tasks.read(i)?;
        let task = tasks.decode(&meta)?;
        for &shots in &args.shots {
            for &s in &steps {
                bar.set_message(format!("{} {shots}-shot {s} steps", meta.task_id));
                let c = AdaptConfig {
                    steps: s,
                    ..config.clone()
                };
                let (score, _) = evaluate_task_predictions(
                    &loaded.model,
                    &loaded.adam,
                    &task,
                    shots,
                    &c,
                    &args.device,
                )?;
                scores.entry((shots, s)).or_default().push(score);
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    let summary: BTreeMap<(usize, usize), (f64, Option<Interval>)> = scores
        .iter()
        .map(|(&key, v)| (key, summarise(v.iter(), false)))
        .collect();
    let mut chosen = BTreeMap::new();
    for &shots in &args.shots {
        // Ascending steps, strictly better only: a tie keeps the fewer steps.
        let best = steps.iter().map(|&s| (s, summary[&(shots, s)].0)).fold(
            None,
            |acc: Option<(usize, f64)>, (s, m)| match acc {
                Some((_, b)) if b >= m => acc,
                _ => Some((s, m)),
            },
        );
        if let Some((s, _)) = best {
            chosen.insert(shots, s);
        }
    }
    print!("{}", table(&args.shots, &steps, &summary, &chosen, count));
    let shot_list = args
        .shots
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>();
    let choice = StepsChoice {
        chosen_on: format!(
            "{} split {} ({count} tasks) for {} shots",
            args.shards.display(),
            args.split,
            shot_list.join(", ")
        ),
        steps: chosen,
    };
    if args.dry_run {
        println!("(dry run: adaptation.json not written)");
        return Ok(());
    }
    // An earlier choice for other shot counts stays.
    let choice = match StepsChoice::load(&args.run)? {
        Some(earlier) => earlier.merged_with(choice),
        None => choice,
    };
    let path = choice.save(&args.run)?;
    println!("wrote {} (chosen on {})", path.display(), choice.chosen_on);
    Ok(())
}

/// Rows: steps; columns: shots; `*` marks the chosen steps of each shot count.
fn table(
    shots: &[usize],
    steps: &[usize],
    summary: &BTreeMap<(usize, usize), (f64, Option<Interval>)>,
    chosen: &BTreeMap<usize, usize>,
    tasks: usize,
) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "\nmIoU on {tasks} validation tasks [95 % bootstrap interval over query images]; * = chosen"
    );
    let _ = write!(t, "{:<8}", "steps");
    for k in shots {
        let _ = write!(t, " {:>W$}", format!("{k} shots"), W = CELL + 1);
    }
    let _ = writeln!(t);
    for &s in steps {
        let _ = write!(t, "{s:<8}");
        for &k in shots {
            cell(&mut t, summary.get(&(k, s)).copied());
            let _ = write!(t, "{}", if chosen.get(&k) == Some(&s) { "*" } else { " " });
        }
        let _ = writeln!(t);
    }
    t
}
