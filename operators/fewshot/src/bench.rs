//! Timing of the learning core: seconds per training step, per meta-iteration and per
//! adaptation, at the issue's size (base width 16, 128 x 128 px, batch 5), and the same in
//! PyTorch in the same run when a Python with torch is given ([`run_pytorch`]).

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::time::Instant;

use burn::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::InnerAdam;
use crate::adapt::{AdaptConfig, adapt};
use crate::model::UNetConfig;
use crate::reptile::{MetaLearner, TrainConfig, inner_loop};
use crate::synthetic::{SyntheticTasks, generate_tasks};
use crate::task::TensorSet;

/// PyTorch 2.15 on the CPU (2 threads) on the project's machine, seconds per training step at
/// the benchmark size (measured once, outside this program): the reference when no Python with
/// torch is given.
pub const PYTORCH_STEP_S: f64 = 0.22;
/// The same, seconds per meta-iteration (5 tasks x 5 steps x batch 5).
pub const PYTORCH_META_ITERATION_S: f64 = 5.0;

/// The PyTorch side of the benchmark: the same U-Net, loss, inner Adam and Reptile loop, timed
/// the same way (`bench/pytorch_baseline.py`, embedded so the binary runs it from anywhere).
pub const PYTORCH_SCRIPT: &str = include_str!("../bench/pytorch_baseline.py");

/// What the PyTorch script measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PytorchReport {
    /// `torch.__version__`.
    pub torch: String,
    /// Threads PyTorch used.
    pub threads: usize,
    /// Seconds per training step.
    pub step_s: f64,
    /// Seconds per meta-iteration.
    pub meta_iteration_s: f64,
    /// Seconds per adaptation plus prediction of 2 images.
    pub adaptation_s: f64,
}

/// What to time.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchConfig {
    /// U-Net base width.
    pub base_width: usize,
    /// Square input side, pixels.
    pub image_size: u32,
    /// Timed training steps (after one warm-up step).
    pub steps: usize,
    /// Timed meta-iterations.
    pub meta_iterations: usize,
    /// Timed adaptations.
    pub adaptations: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            base_width: 16,
            image_size: 128,
            steps: 5,
            meta_iterations: 1,
            adaptations: 1,
        }
    }
}

/// Measured seconds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    /// The configuration timed.
    pub config: BenchConfig,
    /// Seconds per inner step (forward, backward, Adam) on a batch of 5.
    pub step_s: f64,
    /// Seconds per meta-iteration (5 tasks x 5 steps x batch 5, weight arithmetic, outer step).
    pub meta_iteration_s: f64,
    /// Seconds per adaptation (60 steps on 10 shots, batch 5) plus prediction of 2 images.
    pub adaptation_s: f64,
    /// The same benchmark in PyTorch, in the same run (`None`: the recorded reference is used).
    pub pytorch: Option<PytorchReport>,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.config;
        writeln!(
            f,
            "U-Net base {}, depth 4, {}x{} px, batch 5, burn flex CPU",
            c.base_width, c.image_size, c.image_size
        )?;
        let (label, step, meta, adapt) = match &self.pytorch {
            Some(p) => (
                format!("PyTorch {} CPU, {} threads, this run", p.torch, p.threads),
                p.step_s,
                p.meta_iteration_s,
                Some(p.adaptation_s),
            ),
            None => (
                "PyTorch CPU as recorded, not this run (--pytorch PYTHON measures it)".to_string(),
                PYTORCH_STEP_S,
                PYTORCH_META_ITERATION_S,
                None,
            ),
        };
        writeln!(f, "  against {label}")?;
        let row = |f: &mut std::fmt::Formatter<'_>, name: &str, ours: f64, theirs: Option<f64>| {
            write!(f, "  {name:<18}{ours:8.3} s")?;
            match theirs {
                Some(t) if ours >= t => write!(f, "   PyTorch {t:8.3} s: x{:.2} slower", ours / t),
                Some(t) => write!(f, "   PyTorch {t:8.3} s: x{:.2} faster", t / ours),
                None => Ok(()),
            }
        };
        row(f, "training step", self.step_s, Some(step))?;
        writeln!(f)?;
        row(f, "meta-iteration", self.meta_iteration_s, Some(meta))?;
        writeln!(f)?;
        row(f, "adaptation", self.adaptation_s, adapt)?;
        write!(f, "   (60 steps, 10 shots, + predicting 2 images)")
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

/// Runs the PyTorch side of the benchmark with `python` (an interpreter that can import torch)
/// at `config`'s size. The error says what failed: the interpreter, the script (its last lines
/// of stderr, e.g. `No module named 'torch'`), or its output.
pub fn run_pytorch(config: &BenchConfig, python: &Path) -> Result<PytorchReport, PytorchError> {
    let script = std::env::temp_dir().join(format!(
        "gasflow-pytorch-baseline-{}.py",
        std::process::id()
    ));
    if let Err(source) = std::fs::write(&script, PYTORCH_SCRIPT) {
        return Err(PytorchError::WriteScript { script, source });
    }
    let output = Command::new(python)
        .arg(&script)
        .args(["--base-width", &config.base_width.to_string()])
        .args(["--size", &config.image_size.to_string()])
        .args(["--steps", &config.steps.to_string()])
        .args(["--meta-iterations", &config.meta_iterations.to_string()])
        .args(["--adaptations", &config.adaptations.to_string()])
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

/// Run the benchmark on `device`.
pub fn run_bench(config: &BenchConfig, device: &Device) -> BenchReport {
    let size = config.image_size;
    let tasks = generate_tasks(
        &SyntheticTasks {
            tasks: 5,
            images_per_task: 12,
            size,
        },
        0,
    );
    let mut train = TrainConfig::default();
    train.model = UNetConfig::new().with_base_width(config.base_width);
    train.reptile.image_size = size;
    train.reptile.test_image_size = size;
    let mut learner = MetaLearner::new(train.clone(), device).expect("benchmark config is valid");
    let ad = learner.device().clone();

    let task = &tasks[0];
    let set = TensorSet::new(&task.images[..10], &task.masks[..10], size, &ad);
    let mut adam = InnerAdam::new(train.reptile.inner_adam);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let warm = inner_loop(
        learner.model.clone(),
        &mut adam,
        &set,
        1,
        5,
        train.reptile.loss,
        &mut rng,
    );
    let t = Instant::now();
    let out = inner_loop(
        warm.model,
        &mut adam,
        &set,
        config.steps,
        5,
        train.reptile.loss,
        &mut rng,
    );
    assert!(out.last_loss.is_finite());
    let step_s = t.elapsed().as_secs_f64() / config.steps.max(1) as f64;

    let t = Instant::now();
    for _ in 0..config.meta_iterations {
        learner
            .meta_iteration_on(&tasks)
            .expect("generated tasks are valid");
    }
    let meta_iteration_s = t.elapsed().as_secs_f64() / config.meta_iterations.max(1) as f64;

    let adapt_config = AdaptConfig {
        steps: 60,
        image_size: size,
        ..AdaptConfig::default()
    };
    let t = Instant::now();
    for _ in 0..config.adaptations {
        let adapted = adapt(
            &learner.model,
            learner.adam.clone(),
            &task.images[..10],
            &task.masks[..10],
            &adapt_config,
            &ad,
        )
        .expect("generated support set is valid");
        adapted.predict(&task.images[10..12]).expect("prediction");
    }
    let adaptation_s = t.elapsed().as_secs_f64() / config.adaptations.max(1) as f64;
    BenchReport {
        config: config.clone(),
        step_s,
        meta_iteration_s,
        adaptation_s,
        pytorch: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    /// An executable `python` that runs `body` as a shell script (it ignores its arguments).
    fn fake_python(dir: &Path, body: &str) -> std::path::PathBuf {
        let path = dir.join("python");
        std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
        path
    }

    #[test]
    fn pytorch_report_is_read_and_printed_as_a_same_run_ratio() {
        let dir = tempfile::tempdir().unwrap();
        let python = fake_python(
            dir.path(),
            r#"echo "loading"; echo '{"torch":"2.15.0","threads":2,"step_s":0.5,"meta_iteration_s":10.0,"adaptation_s":30.0}'"#,
        );
        let config = BenchConfig::default();
        let pytorch = run_pytorch(&config, &python).unwrap();
        assert_eq!((pytorch.threads, pytorch.step_s), (2, 0.5));
        let report = BenchReport {
            config,
            step_s: 2.0,
            meta_iteration_s: 15.0,
            adaptation_s: 20.0,
            pytorch: Some(pytorch),
        };
        let text = report.to_string();
        assert!(
            text.contains("PyTorch 2.15.0 CPU, 2 threads, this run"),
            "{text}"
        );
        assert!(
            text.contains("x4.00 slower") && text.contains("x1.50 slower"),
            "{text}"
        );
        assert!(text.contains("x1.50 faster"), "adaptation ratio: {text}");
    }

    #[test]
    fn pytorch_failures_say_what_failed() {
        let dir = tempfile::tempdir().unwrap();
        let config = BenchConfig::default();
        let missing = run_pytorch(&config, &dir.path().join("no-such-python"))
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
        let failed = run_pytorch(&config, &python).unwrap_err();
        assert!(
            matches!(&failed, PytorchError::Failed { stderr_tail, .. } if stderr_tail.contains("No module named 'torch'")),
            "{failed}"
        );
        let python = fake_python(dir.path(), "echo not json");
        let garbled = run_pytorch(&config, &python).unwrap_err();
        assert!(
            garbled.to_string().contains("printed no report"),
            "{garbled}"
        );
    }
}
