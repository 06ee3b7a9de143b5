//! `gasflow bench fewshot`: the learning core's speed and memory (U-Net base 16, batch 5):
//! seconds per training step at several sizes with the step's peak memory, per meta-iteration,
//! per adaptation and per prediction of one camera frame, against the same benchmark in PyTorch
//! (and, on request, burn-flex's upstream paths) in the same run.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::time::Instant;

use gasflow_fewshot::adapt::{AdaptConfig, adapt, predict};
use gasflow_fewshot::reptile::inner_loop;
use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};
use gasflow_fewshot::task::TensorSet;
use gasflow_fewshot::{Device, InnerAdam, MetaLearner, TrainConfig, UNetConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The PyTorch side of the benchmark: the same U-Net, loss, inner Adam and Reptile loop, timed
/// the same way (embedded, so that the binary runs it from anywhere).
const PYTORCH_SCRIPT: &str = include_str!("../../operators/fewshot/bench/pytorch_baseline.py");

/// `gasflow bench fewshot`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
The PyTorch figures are measured in the same run when --pytorch names a Python that imports
torch (operators/fewshot/bench/install-pytorch.sh makes one: a venv with torch 2.15 from PyPI,
about 5.4 GB). Run it on an idle machine: a second busy process halves every figure.

Examples:
  gasflow bench fewshot
  operators/fewshot/bench/install-pytorch.sh .venv-pytorch
  gasflow bench fewshot --pytorch .venv-pytorch/bin/python --upstream-flex --json out/bench-fewshot.json")]
pub struct BenchFewshotArgs {
    /// `flex` (CPU), `wgpu` or `cuda[:N]` (builds with those features).
    #[arg(long, default_value = "flex", value_parser = crate::cli::parse_device)]
    pub device: Device,
    /// A Python interpreter with torch: also run the benchmark in PyTorch, in this run.
    #[arg(long, value_name = "PYTHON")]
    pub pytorch: Option<PathBuf>,
    /// Also time burn-flex's upstream paths for the operations gasflow's fork replaces
    /// (vendor/burn-flex/FORK.md), in this run.
    #[arg(long)]
    pub upstream_flex: bool,
    /// Square sizes of the training-step rows, pixels.
    #[arg(long, value_delimiter = ',', default_value = "64,128,182")]
    pub sizes: Vec<u32>,
    /// Timed training steps per size (after one warm-up step).
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    /// Write the report as JSON here too.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Internal: run one training step at this size and print how far the resident set grew
    /// (the benchmark measures each memory row in a fresh process of its own).
    #[arg(long, hide = true, value_name = "SIZE")]
    pub peak_step: Option<u32>,
}

/// What to time.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchConfig {
    /// U-Net base width.
    pub base_width: usize,
    /// Square sizes of the training-step rows.
    pub step_sizes: Vec<u32>,
    /// Timed training steps per size.
    pub steps: usize,
    /// Square size of the meta-iteration and the adaptation.
    pub image_size: u32,
    /// A frame of this size is predicted, resized to `predict_size` square as fewshot/segment
    /// does (the paper's test size).
    pub frame: (u32, u32),
    /// See `frame`.
    pub predict_size: u32,
}

impl BenchConfig {
    fn new(args: &BenchFewshotArgs) -> Self {
        Self {
            base_width: 16,
            step_sizes: args.sizes.clone(),
            steps: args.steps,
            image_size: 128,
            frame: (640, 360),
            predict_size: 360,
        }
    }
}

/// One training-step row.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StepRow {
    /// Square input side.
    pub size: u32,
    /// Seconds per inner step (forward, backward, Adam) on a batch of 5.
    pub step_s: f64,
    /// Growth of the resident set during the first step, MiB (Linux `VmHWM` after resetting
    /// it, less `VmRSS` before the step, in a fresh process); `None` where that cannot be read.
    pub peak_mib: Option<f64>,
}

/// Measured seconds, the same fields for every side of the benchmark.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Timings {
    /// One row per step size.
    pub steps: Vec<StepRow>,
    /// Seconds per meta-iteration (5 tasks x 5 steps x batch 5, weight arithmetic, outer step).
    pub meta_iteration_s: f64,
    /// Seconds per adaptation (60 steps on 10 shots, batch 5) plus prediction of 2 images.
    pub adaptation_s: f64,
    /// Seconds to predict one frame.
    pub predict_s: f64,
}

/// What the PyTorch script measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PytorchReport {
    /// `torch.__version__`.
    pub torch: String,
    /// Threads PyTorch used.
    pub threads: usize,
    #[serde(flatten)]
    pub timings: Timings,
}

/// The whole benchmark.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    pub config: BenchConfig,
    /// gasflow as built (burn-flex with the fork's paths).
    pub gasflow: Timings,
    /// burn-flex's upstream paths, when asked for.
    pub upstream_flex: Option<Timings>,
    /// PyTorch, when a Python with torch was given.
    pub pytorch: Option<PytorchReport>,
}

/// Run the benchmark; PyTorch first, so that a Python without torch fails in seconds.
pub fn run(args: &BenchFewshotArgs) -> anyhow::Result<()> {
    let config = BenchConfig::new(args);
    if let Some(size) = args.peak_step {
        let mut step = stepper(&config, size, &args.device);
        let (_, growth) = peak_growth(|| step(1));
        println!("{}", serde_json::to_string(&growth)?);
        return Ok(());
    }
    let pytorch = args
        .pytorch
        .as_deref()
        .map(|python| run_pytorch(&config, python))
        .transpose()
        .map_err(|e| {
            anyhow::anyhow!(
                "{e}\n(--pytorch needs a Python that imports torch: \
                 operators/fewshot/bench/install-pytorch.sh makes one)"
            )
        })?;
    let upstream_flex = args.upstream_flex.then(|| {
        burn_flex::set_upstream_paths(true);
        let timings = time_gasflow(&config, &args.device, true);
        burn_flex::set_upstream_paths(false);
        timings
    });
    let report = BenchReport {
        gasflow: time_gasflow(&config, &args.device, false),
        upstream_flex,
        pytorch,
        config,
    };
    println!("{report}");
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    }
    Ok(())
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.config;
        writeln!(
            f,
            "U-Net base {}, depth 4, batch 5; ratio = gasflow / other (below 1: gasflow is faster)",
            c.base_width
        )?;
        let mut columns: Vec<(String, &Timings)> = vec![("gasflow".into(), &self.gasflow)];
        if let Some(u) = &self.upstream_flex {
            columns.push(("upstream flex".into(), u));
        }
        if let Some(p) = &self.pytorch {
            columns.push((
                format!("PyTorch {} ({} thr)", p.torch, p.threads),
                &p.timings,
            ));
        }
        write!(f, "{:<34}", "")?;
        for (name, _) in &columns {
            write!(f, "{name:>30}")?;
        }
        writeln!(f)?;
        type Get<'a> = &'a dyn Fn(&Timings) -> Option<f64>;
        let row = |f: &mut std::fmt::Formatter<'_>, name: &str, get: Get, unit: &str| {
            write!(f, "{name:<34}")?;
            let ours = get(&self.gasflow);
            for (i, (_, t)) in columns.iter().enumerate() {
                let cell = match (get(t), ours) {
                    (Some(v), Some(o)) if i > 0 => format!("{v:.3} {unit} x{:.2}", o / v),
                    (Some(v), _) => format!("{v:.3} {unit}"),
                    (None, _) => "-".to_string(),
                };
                write!(f, "{cell:>30}")?;
            }
            writeln!(f)
        };
        for (i, s) in c.step_sizes.iter().enumerate() {
            let step = |t: &Timings| t.steps.get(i).map(|r| r.step_s);
            row(f, &format!("training step {s}x{s}"), &step, "s")?;
            let peak = |t: &Timings| t.steps.get(i).and_then(|r| r.peak_mib);
            row(f, "  peak memory of that step", &peak, "MiB")?;
        }
        let s = c.image_size;
        row(
            f,
            &format!("meta-iteration {s}x{s} (5x5x5)"),
            &|t| Some(t.meta_iteration_s),
            "s",
        )?;
        row(
            f,
            &format!("adaptation {s}x{s} (60 steps, +2)"),
            &|t| Some(t.adaptation_s),
            "s",
        )?;
        let (w, h) = c.frame;
        row(
            f,
            &format!("prediction, {w}x{h} frame at {}", c.predict_size),
            &|t| Some(t.predict_s),
            "s",
        )?;
        write!(
            f,
            "(peak memory: growth of the resident set during the first step, in a fresh process)"
        )
    }
}

/// Resets the resident-set high-water mark (Linux), runs `f`, and returns how far the resident
/// set grew above its size before `f`, MiB.
fn peak_growth<T>(f: impl FnOnce() -> T) -> (T, Option<f64>) {
    let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    let before = gasflow_fewshot::memory::status_kib("VmRSS:");
    let out = f();
    let peak = gasflow_fewshot::memory::status_kib("VmHWM:");
    let growth = match (reset, before, peak) {
        (true, Some(b), Some(p)) => Some((p - b).max(0.0) / 1024.0),
        _ => None,
    };
    (out, growth)
}

fn train_config(config: &BenchConfig, size: u32) -> TrainConfig {
    let mut train = TrainConfig {
        model: UNetConfig::new().with_base_width(config.base_width),
        ..TrainConfig::default()
    };
    train.reptile.image_size = size;
    train.reptile.test_image_size = size;
    train
}

fn tasks_of(size: u32) -> Vec<gasflow_fewshot::Task> {
    let spec = SyntheticTasks {
        tasks: 5,
        images_per_task: 12,
        size,
    };
    generate_tasks(&spec, 0)
}

/// A U-Net, its inner Adam and 10 generated images at `size`: each call takes `n` training
/// steps (batch 5) and returns the seconds per step.
fn stepper(config: &BenchConfig, size: u32, device: &Device) -> impl FnMut(usize) -> f64 {
    let train = train_config(config, size);
    let learner = MetaLearner::new(train.clone(), device).expect("benchmark config is valid");
    let task = &tasks_of(size)[0];
    let set = TensorSet::new(
        &task.images[..10],
        &task.masks[..10],
        size,
        learner.device(),
    );
    let mut adam = InnerAdam::new(train.reptile.inner_adam);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut model = Some(learner.model);
    move |n| {
        let t = Instant::now();
        let out = inner_loop(
            model.take().expect("model"),
            &mut adam,
            &set,
            n,
            5,
            train.reptile.loss,
            &mut rng,
        );
        assert!(out.last_loss.is_finite());
        model = Some(out.model);
        t.elapsed().as_secs_f64() / n.max(1) as f64
    }
}

/// The memory row of `size`: this binary again, in a fresh process (so that memory freed by
/// earlier rows and kept by the allocator does not hide the step's), on the CPU only.
fn peak_in_child(size: u32, device: &Device, upstream: bool) -> Option<f64> {
    if *device != Device::flex() {
        return None;
    }
    let output = Command::new(std::env::current_exe().ok()?)
        .args(["bench", "fewshot", "--peak-step", &size.to_string()])
        .env("BURN_FLEX_UPSTREAM", if upstream { "1" } else { "0" })
        .output()
        .ok()?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    serde_json::from_str(stdout.lines().last()?).ok()?
}

/// Times gasflow's learning core on `device` (`upstream`: with the fork's paths switched off).
pub fn time_gasflow(config: &BenchConfig, device: &Device, upstream: bool) -> Timings {
    let steps = config
        .step_sizes
        .iter()
        .map(|&size| {
            let mut step = stepper(config, size, device);
            step(1); // warm-up
            StepRow {
                size,
                step_s: step(config.steps),
                peak_mib: peak_in_child(size, device, upstream),
            }
        })
        .collect();

    let size = config.image_size;
    let tasks = tasks_of(size);
    let mut learner =
        MetaLearner::new(train_config(config, size), device).expect("benchmark config is valid");
    learner
        .meta_iteration_on(&tasks)
        .expect("generated tasks are valid"); // warm-up
    let t = Instant::now();
    learner
        .meta_iteration_on(&tasks)
        .expect("generated tasks are valid");
    let meta_iteration_s = t.elapsed().as_secs_f64();

    let task = &tasks[0];
    let adapt_config = AdaptConfig {
        steps: 60,
        image_size: size,
        ..AdaptConfig::default()
    };
    let t = Instant::now();
    let adapted = adapt(
        &learner.model,
        learner.adam.clone(),
        &task.images[..10],
        &task.masks[..10],
        &adapt_config,
        learner.device(),
    )
    .expect("generated support set is valid");
    adapted.predict(&task.images[10..12]).expect("prediction");
    let adaptation_s = t.elapsed().as_secs_f64();

    let (w, h) = config.frame;
    let frame = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
    });
    let frame = std::slice::from_ref(&frame);
    predict(&adapted.model, frame, config.predict_size, 0.5).expect("prediction"); // warm-up
    let t = Instant::now();
    predict(&adapted.model, frame, config.predict_size, 0.5).expect("prediction");
    Timings {
        steps,
        meta_iteration_s,
        adaptation_s,
        predict_s: t.elapsed().as_secs_f64(),
    }
}

/// Why the PyTorch side of the benchmark gave no report: the script could not be written, the
/// interpreter not started, the script failed, or its output was not a report.
#[derive(Debug, thiserror::Error)]
pub enum PytorchError {
    #[error("writing {}: {source}", script.display())]
    WriteScript {
        script: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("could not run `{}`: {source}", python.display())]
    Start {
        python: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `stderr_tail`: its last lines of stderr, joined by ` | `.
    #[error("the PyTorch baseline failed under `{}` ({status}): {stderr_tail}", python.display())]
    Failed {
        python: PathBuf,
        status: ExitStatus,
        stderr_tail: String,
    },
    #[error(
        "the PyTorch baseline under `{}` printed no report ({source}): {last_line:?}",
        python.display()
    )]
    NoReport {
        python: PathBuf,
        last_line: String,
        #[source]
        source: serde_json::Error,
    },
}

/// Runs the PyTorch side of the benchmark with `python` (an interpreter that can import torch).
/// The error says what failed: the interpreter, the script (its last lines of stderr, e.g.
/// `No module named 'torch'`), or its output.
pub fn run_pytorch(config: &BenchConfig, python: &Path) -> Result<PytorchReport, PytorchError> {
    let script = std::env::temp_dir().join(format!(
        "gasflow-pytorch-baseline-{}.py",
        std::process::id()
    ));
    if let Err(source) = std::fs::write(&script, PYTORCH_SCRIPT) {
        return Err(PytorchError::WriteScript { script, source });
    }
    let sizes: Vec<String> = config.step_sizes.iter().map(u32::to_string).collect();
    let output = Command::new(python)
        .arg(&script)
        .args(["--base-width", &config.base_width.to_string()])
        .args(["--sizes", &sizes.join(",")])
        .args(["--steps", &config.steps.to_string()])
        .args(["--size", &config.image_size.to_string()])
        .args(["--predict-size", &config.predict_size.to_string()])
        .output();
    let _ = std::fs::remove_file(&script);
    let output = output.map_err(|source| PytorchError::Start {
        python: python.to_path_buf(),
        source,
    })?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let lines: Vec<&str> = stderr.lines().collect();
        return Err(PytorchError::Failed {
            python: python.to_path_buf(),
            status: output.status,
            stderr_tail: lines[lines.len().saturating_sub(3)..].join(" | "),
        });
    }
    let stdout = String::from_utf8_lossy(&output.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(last).map_err(|source| PytorchError::NoReport {
        python: python.to_path_buf(),
        last_line: last.to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    /// An executable `python` that runs `body` as a shell script (it ignores its arguments).
    fn fake_python(dir: &Path, body: &str) -> PathBuf {
        let path = dir.join("python");
        std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
        path
    }

    fn config() -> BenchConfig {
        BenchConfig {
            base_width: 16,
            step_sizes: vec![64, 128],
            steps: 5,
            image_size: 128,
            frame: (640, 360),
            predict_size: 360,
        }
    }

    #[test]
    fn pytorch_report_is_read_and_printed_as_a_same_run_ratio() {
        let dir = tempfile::tempdir().unwrap();
        let python = fake_python(
            dir.path(),
            r#"echo "loading"; echo '{"torch":"2.15.0","threads":2,"steps":[{"size":64,"step_s":0.1,"peak_mib":50.0},{"size":128,"step_s":0.5,"peak_mib":200.0}],"meta_iteration_s":10.0,"adaptation_s":30.0,"predict_s":0.25}'"#,
        );
        let pytorch = run_pytorch(&config(), &python).unwrap();
        assert_eq!((pytorch.threads, pytorch.timings.steps[1].step_s), (2, 0.5));
        let report = BenchReport {
            config: config(),
            gasflow: Timings {
                steps: vec![
                    StepRow {
                        size: 64,
                        step_s: 0.05,
                        peak_mib: Some(100.0),
                    },
                    StepRow {
                        size: 128,
                        step_s: 2.0,
                        peak_mib: None,
                    },
                ],
                meta_iteration_s: 15.0,
                adaptation_s: 20.0,
                predict_s: 0.5,
            },
            upstream_flex: None,
            pytorch: Some(pytorch),
        };
        let text = report.to_string();
        assert!(text.contains("PyTorch 2.15.0 (2 thr)"), "{text}");
        for ratio in ["x0.50", "x4.00", "x1.50", "x0.67", "x2.00"] {
            assert!(text.contains(ratio), "{ratio}: {text}");
        }
        // Peak memory that could not be read is a dash, not a zero.
        let peaks: Vec<&str> = text.lines().filter(|l| l.contains("peak memory")).collect();
        assert!(
            peaks[0].contains("x2.00") && peaks[1].contains(" - "),
            "{text}"
        );
    }

    #[test]
    fn pytorch_failures_say_what_failed() {
        let dir = tempfile::tempdir().unwrap();
        let missing = run_pytorch(&config(), &dir.path().join("no-such-python"))
            .unwrap_err()
            .to_string();
        assert!(
            missing.contains("could not run") && missing.contains("no-such-python"),
            "{missing}"
        );
        let python = fake_python(
            dir.path(),
            "echo \"ModuleNotFoundError: No module named 'torch'\" >&2; exit 1",
        );
        let failed = run_pytorch(&config(), &python).unwrap_err();
        assert!(
            matches!(&failed, PytorchError::Failed { stderr_tail, .. } if stderr_tail.contains("No module named 'torch'")),
            "{failed}"
        );
        let python = fake_python(dir.path(), "echo not json");
        let garbled = run_pytorch(&config(), &python).unwrap_err();
        assert!(
            garbled.to_string().contains("printed no report"),
            "{garbled}"
        );
    }

    #[test]
    fn peak_growth_sees_an_allocation() {
        let (_, growth) = peak_growth(|| {
            let v = vec![1u8; 64 << 20];
            std::hint::black_box(&v);
        });
        if let Some(mib) = growth {
            assert!(
                mib >= 60.0,
                "a 64 MiB buffer grew the resident set by {mib} MiB"
            );
        }
    }
}
