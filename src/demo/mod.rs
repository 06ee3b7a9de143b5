//! `gasflow demo`: the paper's whole loop on generated scenes. It builds a small custom set
//! (once; reused while its settings stay the same), writes the dataflow that teaches, adapts,
//! predicts, plans and executes each task (`plan`), runs it in this process, and writes the
//! report from what was recorded (`report`, `picture`).

pub mod effort;
pub mod picture;
pub mod plan;
pub mod report;

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use gasflow_datasets::custom::{CustomConfig, task_kind};
use gasflow_datasets::gas::shards::read_manifest;
use gasflow_fewshot::{Device, MetaModel};

use crate::cli::dataset::Size;
use crate::cli::progress::Bars;
use crate::dataflow;
use crate::runtime::{self, Ending, RunOptions};

#[derive(Clone, Debug, clap::Args)]
pub struct DemoArgs {
    /// The tasks to teach (comma-separated): cup_handle, drill_grip, fork_grip,
    /// screwdriver_grip, tennis_racket_grip.
    #[arg(
        long,
        value_name = "TASK,...",
        value_delimiter = ',',
        default_value = "cup_handle,drill_grip,fork_grip,screwdriver_grip,tennis_racket_grip"
    )]
    pub tasks: Vec<String>,
    /// Demonstrations the simulated teacher gives per task (1 to 10).
    #[arg(long, value_name = "N", default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=10))]
    pub shots: u32,
    /// Held-out scenes per task the grasp area is predicted and grasped on.
    #[arg(long, value_name = "N", default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=12))]
    pub held_out: u32,
    /// The meta-checkpoint to adapt (a file or a `gasflow train` run directory).
    #[arg(long, value_name = "PATH", default_value = "models/parts-w256")]
    pub checkpoint: PathBuf,
    /// Image size of the generated scenes.
    #[arg(long, value_name = "WxH", default_value = "640x360")]
    pub size: Size,
    /// Seed of the generated scenes.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Where the scenes, the dataflow, the recordings and the report go.
    #[arg(long, value_name = "DIR", default_value = "out/demo")]
    pub out: PathBuf,
    /// Skip the teaching-effort curves (each task's frames taught again three ways, the
    /// checkpoint adapted after every demonstration).
    #[arg(long)]
    pub no_effort: bool,
    /// Instead of the simulated teacher, serve the teaching page for a person: the first task
    /// of --tasks, its frames on a loop, the model adapting on every accepted demonstration,
    /// the planner and the simulated robot acting on its predictions. Prints the page's address
    /// with a fresh access token; runs until Ctrl-C.
    #[arg(long)]
    pub serve: bool,
    /// Where --serve's page listens (plain HTTP: keep it on loopback, or use
    /// `gasflow run` on the written dataflow with teach/web's `tls`).
    #[arg(
        long,
        value_name = "ADDR",
        default_value = "127.0.0.1:8080",
        requires = "serve"
    )]
    pub listen: String,
}

/// The report of the run; `None` with `--serve` (a person teaches, nothing is reported).
pub fn run(args: &DemoArgs) -> anyhow::Result<Option<report::Report>> {
    for t in &args.tasks {
        task_kind(t).map_err(|e| anyhow::anyhow!("--tasks: {e}"))?;
    }
    anyhow::ensure!(!args.tasks.is_empty(), "--tasks: name at least one task");
    let started = humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string();
    let set = args.out.join("custom");
    let steps = if args.serve { 2 } else { 4 };
    eprintln!(
        "1/{steps} generating the scenes of {} in {} (reused when there)",
        args.tasks.join(", "),
        set.display()
    );
    let cfg = CustomConfig {
        width: args.size.width,
        height: args.size.height,
        seed: args.seed,
        query_scenes: args.held_out as usize,
        frames_per_scene: 6,
        tasks: args.tasks.clone(),
        ..CustomConfig::default()
    };
    let manifest = ensure_custom_set(&set, &cfg)?;
    let plans = plan::plan_tasks(
        &set,
        &manifest,
        &args.tasks,
        args.shots as usize,
        args.held_out as usize,
    )?;

    if args.serve {
        return serve(args, &set, &plans[0]).map(|()| None);
    }
    let recorded = args.out.join("recorded");
    if recorded.exists() {
        std::fs::remove_dir_all(&recorded)
            .with_context(|| format!("cannot clear {}", recorded.display()))?;
    }
    let settings = plan::FlowSettings {
        graspnet: set.join("graspnet"),
        checkpoint: args.checkpoint.clone(),
        shots: args.shots as usize,
        recorded: recorded.clone(),
    };
    let yaml = plan::dataflow_yaml(&plans, &settings);
    let flow_path = args.out.join("dataflow.yaml");
    std::fs::write(&flow_path, &yaml)
        .with_context(|| format!("cannot write {}", flow_path.display()))?;
    eprintln!(
        "2/4 running {} ({} tasks x 7 nodes: camera, ground truth, simulated teacher, fewshot/segment, planner, simulated robot, recorder)",
        flow_path.display(),
        plans.len()
    );
    let clock = Instant::now();
    let ending = run_flow(&flow_path, &yaml)?;
    let run_seconds = clock.elapsed().as_secs_f64();
    anyhow::ensure!(
        ending == Ending::Finished,
        "the demo was interrupted; what was recorded is in {}",
        recorded.display()
    );

    let meta = if args.no_effort {
        eprintln!("3/4 writing the report");
        None
    } else {
        eprintln!(
            "3/4 writing the report, and measuring the teaching effort: {} tasks x 3 ways x {} demonstrations",
            plans.len(),
            args.shots
        );
        Some(
            MetaModel::load(&args.checkpoint, None, None, Device::flex()).with_context(|| {
                format!(
                    "cannot load the meta-checkpoint {}",
                    args.checkpoint.display()
                )
            })?,
        )
    };
    let bars = Bars::new(true);
    let measure = meta.as_ref().map(|meta| effort::Measure {
        meta,
        progress: &bars,
    });
    let info = report::RunInfo {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        version: env!("CARGO_PKG_VERSION").to_string(),
        checkpoint: args.checkpoint.display().to_string(),
        started,
        run_seconds,
    };
    let r = report::build(&plans, &recorded, &args.out, info, measure.as_ref())?;
    let html_path = args.out.join("report.html");
    std::fs::write(&html_path, report::html(&r))
        .with_context(|| format!("cannot write {}", html_path.display()))?;
    let json_path = args.out.join("report.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&r)?)
        .with_context(|| format!("cannot write {}", json_path.display()))?;

    eprintln!("4/4 done");
    summarise(&r, &html_path);
    Ok(Some(r))
}

/// `--serve`: writes the served dataflow and a fresh access token, prints where the page is,
/// and runs until Ctrl-C.
fn serve(args: &DemoArgs, set: &Path, plan: &plan::TaskPlan) -> anyhow::Result<()> {
    let dir = args.out.join("serve");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let token: String = rand::random::<[u8; 16]>()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let tokens_file = dir.join("tokens");
    write_secret(&tokens_file, &format!("{token}\n"))?;
    let served = plan::Serve {
        listen: args.listen.clone(),
        tokens_file,
        store: dir.join("tasks"),
    };
    // The task is in the page's picker from the start.
    let store = gasflow_teach::TaskStore::open(&served.store)?;
    let name = gasflow_teach::web::task_name::TaskName::parse(&plan.name)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    if !store.tasks()?.iter().any(|t| t.name == plan.name) {
        store.create_task(&name)?;
    }
    let settings = plan::FlowSettings {
        graspnet: set.join("graspnet"),
        checkpoint: args.checkpoint.clone(),
        shots: 10,
        recorded: dir.join("recorded"),
    };
    let yaml = plan::serve_yaml(plan, &settings, &served);
    let flow_path = dir.join("dataflow.yaml");
    std::fs::write(&flow_path, &yaml)
        .with_context(|| format!("cannot write {}", flow_path.display()))?;
    eprintln!("2/2 running {} until Ctrl-C", flow_path.display());
    // Written, not println!: a reader that went away (`| head -1`) must not stop the page.
    let _ = writeln!(
        std::io::stdout(),
        "teach {} on http://{}/#token={token}\n  click the grasp area, Enter accepts; after each demonstration the model adapts (seconds), then the page offers its prediction on the next frames for review\n  demonstrations: {}; recordings: {}",
        plan.name,
        args.listen,
        served.store.display(),
        settings.recorded.display()
    )
    .and_then(|()| std::io::stdout().flush());
    let ending = run_flow(&flow_path, &yaml)?;
    eprintln!("stopped ({ending:?})");
    Ok(())
}

/// Writes `text` to `path`, readable by its owner only.
fn write_secret(path: &Path, text: &str) -> anyhow::Result<()> {
    #[cfg(unix)]
    use std::os::unix::fs::OpenOptionsExt as _;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    options.mode(0o600);
    options
        .open(path)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Runs the dataflow in `yaml` (read from `path`) in this process, every node here.
fn run_flow(path: &Path, yaml: &str) -> anyhow::Result<Ending> {
    let d = dataflow::parse(path, yaml, crate::registry::OPERATORS)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let options = RunOptions {
        machine: None,
        startup_timeout: Duration::from_secs(120),
        linger: Duration::from_secs(1),
    };
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(runtime::run(&d, &options))
}

/// The custom set in `dir` built with `cfg`: the one there when its manifest records the same
/// settings, else a fresh one.
fn ensure_custom_set(
    dir: &Path,
    cfg: &CustomConfig,
) -> anyhow::Result<gasflow_datasets::gas::shards::Manifest> {
    if let Ok(m) = read_manifest(dir)
        && m.source.get("config") == Some(&serde_json::to_value(cfg)?)
    {
        return Ok(m);
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir)
            .with_context(|| format!("cannot clear {} for new settings", dir.display()))?;
    }
    gasflow_datasets::custom::build(dir, cfg, &Bars::new(true))
        .with_context(|| format!("generating the demo's scenes in {}", dir.display()))
}

/// The figures on stdout. Written, not `println!`: a reader that went away (`| head -3`) must
/// not panic the run at its very end.
fn summarise(r: &report::Report, html: &Path) {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<20} {:>6} {:>6} {:>9} {:>7} {:>8}",
        "task", "demos", "clicks", "held-out", "mIoU", "grasped"
    );
    for t in &r.tasks {
        let clicks: usize = t.taught.iter().map(|d| d.clicks).sum();
        let _ = writeln!(
            out,
            "{:<20} {:>6} {:>6} {:>9} {:>7} {:>5} of {}",
            t.name,
            t.taught.len(),
            clicks,
            t.held_out.len(),
            t.miou.map_or("-".into(), |m| format!("{m:.3}")),
            t.successes,
            t.held_out.len()
        );
        if let Some(e) = &t.adaptation_error {
            let _ = writeln!(out, "  adaptation failed: {e}");
        }
    }
    if r.tasks.iter().any(|t| !t.effort.is_empty()) {
        let _ = writeln!(
            out,
            "teaching effort, clicks until held-out mIoU {} (else at the best mIoU reached):",
            effort::TARGET_MIOU
        );
        for t in &r.tasks {
            let cells: Vec<String> = t
                .effort
                .iter()
                .filter_map(|c| {
                    c.at().map(|p| {
                        let mark = if c.reached { "" } else { " (best)" };
                        format!(
                            "{} {} clicks -> {:.3}{mark}",
                            c.mode.name(),
                            p.clicks,
                            p.miou
                        )
                    })
                })
                .collect();
            let _ = writeln!(out, "  {:<20} {}", t.name, cells.join("; "));
        }
    }
    let interval = r
        .miou_interval
        .map_or(String::new(), |i| format!(" [{:.3}, {:.3}]", i.lo, i.hi));
    let _ = writeln!(
        out,
        "held-out mIoU {}{interval}; {} of {} held-out scenes grasped in simulation; dataflow {:.0} s",
        r.miou.map_or("-".into(), |m| format!("{m:.3}")),
        r.grasped,
        r.held_out,
        r.run.run_seconds
    );
    let _ = writeln!(out, "report: {}", html.display());
    let _ = std::io::Write::write_all(&mut std::io::stdout(), out.as_bytes());
}
