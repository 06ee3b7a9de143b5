//! `gasflow bench metatrain`: distributed Reptile (`dataflows/metatrain.yaml`, real processes
//! on loopback) against `gasflow train` in the same run, on generated tasks: seconds per
//! iteration with 1 and 2 worker processes, the busiest worker's compute, the overhead
//! (iteration time - compute time) / iteration time, the bytes per iteration and how far the
//! final weights are from `gasflow train`'s (0 in f32: the runs are exact); then the
//! projection of the bytes for the paper's 31 M-parameter U-Net on 1 and 10 Gbit/s links.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, bail};
use gasflow_fewshot::run_log::{LOG_FILE, LogLine};
use serde::Serialize;

use crate::cli::train::{TrainArgs, run_train};

/// The shipped dataflow; the benchmark runs exactly it, with its paths and port replaced.
const METATRAIN_YAML: &str = include_str!("../../dataflows/metatrain.yaml");

/// Parameters of the paper's U-Net (REFERENCE §1).
const PAPER_PARAMS: u64 = 31_037_633;

/// `gasflow bench metatrain`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Runs on an idle machine: a second busy process halves every figure. With two cores, two
worker processes share them, so the 2-worker row shows the protocol's cost, not a speed-up.

Examples:
  gasflow bench metatrain
  gasflow bench metatrain --base-width 16 --size 128 --iterations 6 --json out/bench-metatrain.json")]
pub struct BenchMetatrainArgs {
    /// U-Net base width.
    #[arg(long, default_value_t = 16)]
    pub base_width: usize,
    /// Square training size, pixels.
    #[arg(long, default_value_t = 128)]
    pub size: u32,
    /// Iterations per run; the first is not timed (warm-up).
    #[arg(long, default_value_t = 6)]
    pub iterations: u64,
    /// Worker-process counts to time.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub workers: Vec<usize>,
    /// Number format on the wire for the distributed runs.
    #[arg(long, default_value = "f32", value_parser = ["f32", "f16", "bf16"])]
    pub wire: String,
    /// Write the report as JSON here too.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// One timed configuration.
#[derive(Debug, Serialize)]
pub struct Row {
    /// `gasflow train` or `N workers`.
    pub name: String,
    /// Mean seconds per timed iteration.
    pub iteration_s: f64,
    /// Mean compute seconds of the busiest worker per iteration (distributed rows).
    pub compute_s: Option<f64>,
    /// (iteration - compute) / iteration.
    pub overhead: Option<f64>,
    /// Mean bytes per iteration between coordinator and workers.
    pub bytes: Option<f64>,
    /// Relative L2 distance of the run's final parameters from `gasflow train`'s: 0 when the
    /// run is exact (f32 on the wire), the wire format's effect otherwise.
    pub weight_distance: Option<f64>,
}

/// Bytes per iteration of the paper's model, projected from the protocol's message contents.
#[derive(Debug, Serialize)]
pub struct Projection {
    pub wire: &'static str,
    pub workers: usize,
    pub bytes: u64,
    pub seconds_1gbit: f64,
    pub seconds_10gbit: f64,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub base_width: usize,
    pub size: u32,
    pub iterations: u64,
    pub rows: Vec<Row>,
    pub projection: Vec<Projection>,
}

fn config_json(args: &BenchMetatrainArgs) -> String {
    format!(
        r#"{{"model": {{"base_width": {}, "depth": 4, "in_channels": 3}},
            "reptile": {{"iterations": {}, "image_size": {size}, "test_image_size": {size},
                         "inner_adam_state": "per_iteration", "validate_every": 0,
                         "checkpoint_every": 0}}}}"#,
        args.base_width,
        args.iterations,
        size = args.size
    )
}

/// ||a - b|| / ||b|| over the parameters of two runs' checkpoints.
fn weight_distance(a: &Path, b: &Path) -> anyhow::Result<f64> {
    use gasflow_fewshot::weights::{Selection, Weights};
    let device = gasflow_fewshot::Device::flex();
    let load = |run: &Path| -> anyhow::Result<Weights> {
        let loaded = gasflow_fewshot::checkpoint::load(run, &device)?;
        Ok(Weights::of(&loaded.model, Selection::Parameters))
    };
    let (wa, wb) = (load(a)?, load(b)?);
    let (mut diff, mut norm) = (0.0f64, 0.0f64);
    for (path, w) in &wb.entries {
        let x: Vec<f32> = w.value.to_data().try_to_vec().expect("f32 weights");
        let other = wa.entries.get(path).context("runs of different models")?;
        let y: Vec<f32> = other.value.to_data().try_to_vec().expect("f32 weights");
        for (x, y) in x.iter().zip(&y) {
            diff += f64::from(x - y).powi(2);
            norm += f64::from(*x).powi(2);
        }
    }
    Ok((diff / norm).sqrt())
}

/// The log's timed iterations (all but the first): mean seconds, compute and bytes.
fn timed(run: &Path) -> anyhow::Result<(f64, Option<f64>, Option<f64>)> {
    let path = run.join(LOG_FILE);
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    let lines: Vec<LogLine> = text
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()
        .with_context(|| format!("{}", path.display()))?;
    if lines.len() < 2 {
        bail!("{}: fewer than 2 iterations logged", path.display());
    }
    let n = (lines.len() - 1) as f64;
    let seconds = (lines[lines.len() - 1].seconds - lines[0].seconds) / n;
    let mean = |f: fn(&LogLine) -> Option<f64>| -> Option<f64> {
        let v: Vec<f64> = lines[1..].iter().filter_map(f).collect();
        (v.len() == lines.len() - 1).then(|| v.iter().sum::<f64>() / n)
    };
    Ok((
        seconds,
        mean(|l| l.compute_s),
        mean(|l| l.bytes.map(|b| b as f64)),
    ))
}

fn spawn(file: &Path, machine: &str) -> anyhow::Result<Child> {
    Command::new(std::env::current_exe()?)
        .arg("run")
        .arg(file)
        .args(["--machine", machine])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting a gasflow process")
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn distributed(
    dir: &Path,
    shards: &Path,
    config: &Path,
    workers: usize,
    wire: &str,
) -> anyhow::Result<PathBuf> {
    let run = dir.join(format!("workers-{workers}"));
    let yaml = METATRAIN_YAML
        .replace("shards: data/gas", &format!("shards: {}", shards.display()))
        .replace("out: runs/metatrain", &format!("out: {}", run.display()))
        .replace(
            "config: models/train-configs/b16-128px-per-iteration.json",
            &format!("config: {}\n      wire: {wire}", config.display()),
        )
        .replace("7460", &free_port()?.to_string());
    let file = dir.join(format!("metatrain-{workers}.yaml"));
    std::fs::write(&file, yaml)?;
    let coordinator = spawn(&file, "coordinator")?;
    let children = (0..workers)
        .map(|_| spawn(&file, "worker"))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let out = coordinator.wait_with_output()?;
    for child in children {
        child.wait_with_output()?;
    }
    if !out.status.success() {
        bail!(
            "the coordinator with {workers} worker(s) failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(run)
}

/// The bytes of one iteration of the paper's model in `per_iteration` mode: each worker
/// fetches the weights and the Adam second moments (always f32; the paper's beta1 = 0 needs no
/// first moments) once; each of the 5 tasks answers with its parameters (or their change) and
/// its second moments.
fn projection(workers: usize, wire: &'static str) -> Projection {
    let per = if wire == "f32" { 4 } else { 2 };
    let moments = 4 * PAPER_PARAMS;
    let bytes =
        workers as u64 * (per * PAPER_PARAMS + moments) + 5 * (per * PAPER_PARAMS + moments);
    Projection {
        wire,
        workers,
        bytes,
        seconds_1gbit: bytes as f64 * 8.0 / 1e9,
        seconds_10gbit: bytes as f64 * 8.0 / 1e10,
    }
}

pub fn run(args: &BenchMetatrainArgs) -> anyhow::Result<Report> {
    if args.iterations < 2 {
        bail!("--iterations must be at least 2 (the first is a warm-up)");
    }
    let dir = tempfile::tempdir()?;
    let shards = dir.path().join("gas");
    gasflow_fewshot::synthetic::write_shards(&shards, args.size, [10, 0, 0])?;
    let config = dir.path().join("config.json");
    std::fs::write(&config, config_json(args))?;

    eprintln!("gasflow train ...");
    let local = dir.path().join("train");
    run_train(&TrainArgs {
        shards: shards.clone(),
        out: local.clone(),
        config: Some(config.clone()),
        resume: false,
        init: None,
        until: None,
        device: gasflow_fewshot::Device::flex(),
    })?;
    let (iteration_s, _, _) = timed(&local)?;
    let mut rows = vec![Row {
        name: "gasflow train".into(),
        iteration_s,
        compute_s: None,
        overhead: None,
        bytes: None,
        weight_distance: None,
    }];
    for &workers in &args.workers {
        eprintln!("{workers} worker process(es) ...");
        let run = distributed(dir.path(), &shards, &config, workers, &args.wire)?;
        let (iteration_s, compute_s, bytes) = timed(&run)?;
        rows.push(Row {
            name: format!("{workers} worker(s)"),
            iteration_s,
            compute_s,
            overhead: compute_s.map(|c| (iteration_s - c) / iteration_s),
            bytes,
            weight_distance: Some(weight_distance(&run, &local)?),
        });
    }
    let mut projection = Vec::new();
    for wire in ["f32", "f16"] {
        for workers in [1, 5] {
            projection.push(self::projection(workers, wire));
        }
    }
    // Give the worker processes' sessions time to close before the temporary directory goes.
    std::thread::sleep(Duration::from_millis(200));
    Ok(Report {
        base_width: args.base_width,
        size: args.size,
        iterations: args.iterations,
        rows,
        projection,
    })
}

pub fn print(report: &Report) {
    println!(
        "distributed Reptile, base {} at {} px, meta-batch 5, {} iterations (the first untimed)",
        report.base_width, report.size, report.iterations
    );
    let base = report.rows[0].iteration_s;
    println!(
        "{:<16} {:>10} {:>9} {:>10} {:>9} {:>10} {:>12}",
        "", "s/iter", "x train", "compute s", "overhead", "MB/iter", "weights vs"
    );
    for row in &report.rows {
        let opt = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map(f).unwrap_or("-".into());
        println!(
            "{:<16} {:>10.3} {:>9.2} {:>10} {:>9} {:>10} {:>12}",
            row.name,
            row.iteration_s,
            row.iteration_s / base,
            opt(row.compute_s, &|c| format!("{c:.3}")),
            opt(row.overhead, &|o| format!("{:.1} %", 100.0 * o)),
            opt(row.bytes, &|b| format!("{:.1}", b / 1e6)),
            opt(row.weight_distance, &|d| format!("{d:.1e}")),
        );
    }
    println!(
        "\nprojection, the paper's U-Net ({PAPER_PARAMS} parameters), per_iteration mode, 5 tasks an iteration:"
    );
    println!(
        "{:<6} {:>8} {:>12} {:>10} {:>10}",
        "wire", "workers", "MB/iter", "s @1Gb/s", "s @10Gb/s"
    );
    for p in &report.projection {
        println!(
            "{:<6} {:>8} {:>12.0} {:>10.2} {:>10.2}",
            p.wire,
            p.workers,
            p.bytes as f64 / 1e6,
            p.seconds_1gbit,
            p.seconds_10gbit
        );
    }
}
