//! `gasflow demo`: generates a small synthetic scene (once), runs `dataflows/demo.yaml` on it
//! in this process, and summarises what came out.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use arrow_buffer::Buffer;
use clap::Parser;
use gasflow_datasets::cli::DatasetCommand;
use gasflow_schemas::GraspSet;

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
    eprintln!("1/3 generating a synthetic GraspNet-format scene in {} (reused when there)", graspnet.display());
    let frames = args.frames.to_string();
    let synth = DatasetCli::try_parse_from([
        "dataset", "synth", "--out", graspnet.to_str().context("output path is not UTF-8")?, "--scenes", "1",
        "--size", &args.size, "--frames", &frames, "--seed", "0",
    ])?;
    gasflow_datasets::cli::run(synth.command).context("generating the demo scene")?;

    let recorded = Path::new(OUT).join("recorded");
    if recorded.exists() {
        std::fs::remove_dir_all(&recorded).with_context(|| format!("cannot clear {}", recorded.display()))?;
    }
    eprintln!("2/3 running the demo dataflow (camera -> drill-grip mask -> grasp planner -> recorder)");
    let d = dataflow::parse(Path::new("dataflows/demo.yaml"), DEMO_YAML, crate::registry::OPERATORS)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let options = RunOptions { machine: None, startup_timeout: Duration::from_secs(30), linger: Duration::from_secs(5) };
    tokio::runtime::Builder::new_multi_thread().enable_all().build()?.block_on(runtime::run(&d, &options))?;

    eprintln!("3/3 results in {}", recorded.display());
    summarise(&recorded)
}

fn summarise(recorded: &Path) -> anyhow::Result<()> {
    let mut sets: Vec<(PathBuf, GraspSet)> = Vec::new();
    let dir = recorded.join("grasps");
    for entry in std::fs::read_dir(&dir).with_context(|| format!("no grasp sets were recorded in {}", dir.display()))? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "arrows") {
            let bytes = std::fs::read(&path)?;
            let set: GraspSet = gasflow_schemas::decode(Buffer::from_vec(bytes)).with_context(|| path.display().to_string())?;
            sets.push((path, set));
        }
    }
    sets.sort_by_key(|(_, s)| s.frame_index);
    println!("{:<8} {:>8} {:>12}  {}", "frame", "grasps", "best score", "note");
    for (_, s) in &sets {
        let best = s.grasps.first().map(|g| format!("{:.2}", g[0])).unwrap_or_else(|| "-".into());
        println!("{:<8} {:>8} {:>12}  {}", s.frame_index, s.grasps.len(), best, s.reason.as_deref().unwrap_or(""));
    }
    println!(
        "frames: {}/frames/*_rgb.png, grip masks: {}/masks/*_mask.png, grasp sets (graspnetAPI arrays): {}/grasps/*.arrows",
        recorded.display(),
        recorded.display(),
        recorded.display()
    );
    Ok(())
}
