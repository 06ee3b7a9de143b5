//! `gasflow demo`: generates a small synthetic scene (once), runs `dataflows/demo.yaml` on it
//! in this process, and summarises what came out.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::cli::dataset::DatasetCommand;
use anyhow::Context;
use arrow_buffer::Buffer;
use clap::Parser;
use gasflow_schemas::{ExecutionResult, GraspSet};

use crate::dataflow;
use crate::runtime::{self, RunOptions};

/// The demo dataflow, embedded so that `gasflow demo` runs from anywhere.
pub const DEMO_YAML: &str = include_str!("../dataflows/demo.yaml");
const OUT: &str = "out/demo";

#[derive(Clone, Debug, clap::Args)]
pub struct DemoArgs {
    /// Frames of the generated scene (the first run generates it; later runs reuse it).
    #[arg(long, default_value_t = 6)]
    pub frames: u32,
    /// Image size of the generated scene.
    #[arg(long, default_value = "640x360")]
    pub size: String,
}

#[derive(Parser)]
struct DatasetCli {
    #[command(subcommand)]
    command: DatasetCommand,
}

pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    let graspnet = Path::new(OUT).join("graspnet");
    eprintln!(
        "1/3 generating a synthetic GraspNet-format scene in {} (reused when there)",
        graspnet.display()
    );
    let frames = args.frames.to_string();
    let synth = DatasetCli::try_parse_from([
        "dataset",
        "synth",
        "--out",
        graspnet.to_str().context("output path is not UTF-8")?,
        "--scenes",
        "1",
        "--size",
        &args.size,
        "--frames",
        &frames,
        "--seed",
        "0",
    ])?;
    crate::cli::dataset::run(synth.command).context("generating the demo scene")?;

    let recorded = Path::new(OUT).join("recorded");
    if recorded.exists() {
        std::fs::remove_dir_all(&recorded)
            .with_context(|| format!("cannot clear {}", recorded.display()))?;
    }
    eprintln!(
        "2/3 running the demo dataflow (camera -> drill-grip mask -> grasp planner -> simulated robot -> recorder)"
    );
    let d = dataflow::parse(
        Path::new("dataflows/demo.yaml"),
        DEMO_YAML,
        crate::registry::OPERATORS,
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let options = RunOptions {
        machine: None,
        startup_timeout: Duration::from_secs(30),
        linger: Duration::from_secs(5),
    };
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(runtime::run(&d, &options))?;

    eprintln!("3/3 results in {}", recorded.display());
    summarise(&recorded)
}

/// Every message of type `M` recorded on `port`.
fn recorded_messages<M: gasflow_schemas::Message>(
    recorded: &Path,
    port: &str,
) -> anyhow::Result<Vec<M>> {
    let dir = recorded.join(port);
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("nothing was recorded in {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "arrows"))
        .collect();
    paths.sort();
    paths
        .iter()
        .map(|p| {
            gasflow_schemas::decode(Buffer::from_vec(std::fs::read(p)?))
                .with_context(|| p.display().to_string())
        })
        .collect()
}

fn summarise(recorded: &Path) -> anyhow::Result<()> {
    let sets: Vec<GraspSet> = recorded_messages(recorded, "grasps")?;
    let results: Vec<ExecutionResult> = recorded_messages(recorded, "results")?;
    println!(
        "{:<6} {:>7} {:>11}  {:<11} {}",
        "frame", "grasps", "best score", "executed", "detail"
    );
    for s in &sets {
        let best = s
            .grasps
            .first()
            .map(|g| format!("{:.2}", g[0]))
            .unwrap_or_else(|| "-".into());
        let r = results.iter().find(|r| r.frame_index == s.frame_index);
        let outcome = r.map(|r| r.outcome.as_str()).unwrap_or("-");
        let detail = r
            .map(|r| r.detail.as_str())
            .or(s.reason.as_deref())
            .unwrap_or("");
        println!(
            "{:<6} {:>7} {:>11}  {:<11} {}",
            s.frame_index,
            s.grasps.len(),
            best,
            outcome,
            detail
        );
    }
    let successes = results.iter().filter(|r| r.success).count();
    println!(
        "{successes} of {} frames grasped the drill by its grip in simulation",
        results.len()
    );
    println!(
        "look at: {0}/frames/*_rgb.png (frames), {0}/masks/*_mask.png (grasp areas), {0}/grasps/*.arrows (graspnetAPI arrays), {0}/index.jsonl",
        recorded.display()
    );
    Ok(())
}
