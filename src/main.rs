use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use gasflow::bench::{self, transport as bench_transport};
use gasflow::dataflow::{self, Dataflow};
use gasflow::runtime::{self, Ending, RunOptions};
use gasflow::{graph, registry};

/// Teach a robot where to grasp with a few clicks: few-shot grasp-area segmentation and
/// grasp planning, as YAML dataflows of operators over Zenoh.
#[derive(Parser)]
#[command(
    name = "gasflow",
    version,
    propagate_version = true,
    after_help = "\
Examples:
  gasflow check dataflows/replay.yaml          validate a dataflow, errors as FILE:LINE:COL
  gasflow run dataflows/replay.yaml            run every node in this process
  gasflow run teach.yaml --machine edge        run only the nodes placed on machine `edge`
  gasflow graph dataflows/replay.yaml          print the dataflow as a Mermaid flowchart
  gasflow operators                            list the operators, their ports and params

The dataflow format is described in docs/dataflow.md."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: the paper's whole loop on generated scenes. A simulated non-expert clicks
    /// on a few images of each task; the meta-trained U-Net adapts to those masks, predicts the
    /// grasp area on scenes it was not taught on, the planner plans inside it and a simulated
    /// robot executes; an HTML report shows it all.
    #[command(after_help = "\
Writes, under --out (default out/demo):
  custom/         the generated scenes (the custom set's recipe; reused while the settings stay)
  dataflow.yaml   the dataflow it runs: 7 nodes a task (rerun it with `gasflow run`)
  recorded/TASK/  everything the nodes sent (Arrow IPC, PNG), one recorder a task (replaced each run)
  report.html     the report (pictures in report/, figures also in report.json)

On a 2-core machine all five tasks at the defaults take about 5 minutes (the scenes and the
dataflow under one, the teaching-effort curves the rest; --no-effort skips those), one task
about 1.5.

Examples:
  gasflow demo
  gasflow demo --tasks drill_grip,cup_handle --shots 10
  gasflow demo --checkpoint models/gas-b16")]
    Demo(gasflow::demo::DemoArgs),
    /// Validate dataflow files: exit 0 when valid, else print `FILE:LINE:COL: message` lines.
    #[command(after_help = "\
Checks: YAML syntax, unknown fields, unknown operators, unknown / missing / mistyped params,
inputs wired to a missing node or output, connected ports whose message kinds differ,
duplicate node ids, and nodes placed on undeclared machines. The deployment too: each
machine's Zenoh file loads, the TLS files it names can be read (and those its tls/ endpoints
need are named), and, with `router:`, the router's access control lets every node publish its
outputs and subscribe to its inputs as the identity its client certificate gives it.

Example:
  gasflow check dataflows/replay.yaml dataflows/replay-two-machines.yaml")]
    Check {
        /// The dataflow files (YAML).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Check the deployment files of this machine only (its host holds no other
        /// machine's keys); without it, every machine's and the router's.
        #[arg(long)]
        machine: Option<String>,
    },
    /// Run a dataflow: the nodes of one machine, or all nodes in this process.
    #[command(after_help = "\
Without --machine every node runs in this process on the embedded default Zenoh session
(peer mode, listening on 127.0.0.1 only, no multicast scouting). With --machine NAME only the
nodes placed on NAME run, with that machine's Zenoh configuration; start one `gasflow run`
per machine. Sources start once every node of the dataflow is alive; a finite source ends
the dataflow when drained. Ctrl-C (or SIGTERM) stops every node cleanly.
Relative paths in the dataflow (params, Zenoh files) are relative to the working directory.

Examples:
  gasflow run dataflows/replay.yaml
  gasflow run dataflows/replay-two-machines.yaml --machine compute &
  gasflow run dataflows/replay-two-machines.yaml --machine edge")]
    Run {
        /// The dataflow file (YAML).
        file: PathBuf,
        /// Run only the nodes placed on this machine.
        #[arg(long)]
        machine: Option<String>,
        /// Seconds to wait for every node of the dataflow to come up (default: the
        /// dataflow's `startup_timeout_s`, else 30).
        #[arg(long)]
        startup_timeout: Option<f64>,
        /// Seconds to wait, once this machine's nodes are done, for consumers on other
        /// machines to finish with their data.
        #[arg(long, default_value_t = 30.0)]
        linger: f64,
    },
    /// Run the Zenoh router of a cloud-edge deployment (mutual TLS, access control).
    #[command(after_help = "\
The machines of a deployment (the robot at the edge, compute nodes in a cloud, the teaching
page) run their sessions in client mode and connect to this router, which routes between them
and enforces its configuration's access control: which certificate common name may publish
or subscribe to which keys. It is the Zenoh of the nodes, built in, so versions always match.
The configuration is checked first (its TLS files readable, those its endpoints need named).
Ctrl-C or SIGTERM stops it. The deployment is described in docs/deploy.md.

Example (test certificates, then the router on every interface, port 7447):
  sh deploy/make-certs.sh secrets/pki router.example.org
  gasflow router --config deploy/cloud-edge/router.json5")]
    Router(gasflow::cli::router::RouterArgs),
    /// Print a dataflow as a Mermaid flowchart (paste it into any Mermaid viewer) or DOT.
    #[command(after_help = "\
Examples:
  gasflow graph dataflows/replay.yaml > replay.mmd
  gasflow graph dataflows/replay.yaml --format dot | dot -Tpng > replay.png")]
    Graph {
        file: PathBuf,
        #[arg(long, value_enum, default_value_t = graph::Format::Mermaid)]
        format: graph::Format,
    },
    /// List the operators a dataflow can use, with their ports, params and defaults.
    Operators {
        /// Show only this operator (e.g. camera/graspnet), with every field of its large
        /// mapping defaults.
        name: Option<String>,
    },
    /// Meta-train the U-Net with Reptile on GAS shards (resumable checkpoints).
    #[command(after_help = "\
The paper's settings are the defaults (U-Net base 64 at 182 px, 50,000 iterations: days on a CPU).
A config JSON overrides any subset; models/gas-small/train-config.json is the shipped small run.

Example (the shipped checkpoint, about an hour on 2 cores):
  gasflow dataset synth --out data/graspnet-train --scenes 12 --size 640x360 --frames 13 --seed 11
  gasflow dataset gas --graspnet data/graspnet-train --out data/gas-train --frame-step 1 --last-frame 12
  gasflow train --shards data/gas-train --out runs/gas-small --config models/gas-small/train-config.json

Ctrl-C stops after the current iteration with a checkpoint; continue with:
  gasflow train --shards data/gas-train --out runs/gas-small --resume")]
    Train(gasflow::cli::train::TrainArgs),
    /// Pre-train the U-Net as an ordinary segmenter on part tasks (one output per task name),
    /// giving a meta-checkpoint to evaluate or to meta-train from (`train --init`).
    #[command(after_help = "\
Each batch mixes crops of every task's images at the config's input (it must set
reptile.input_width); each crop's loss is taken on its own task's output channel. The run's
checkpoint.safetensors is the trained body with the mean of those channels as its one output:
gasflow eval reads it as it is, gasflow train --init meta-trains on top of it.

Example (the part tasks of models/parts-w256/README.md, from parts-w256's meta-weights):
  gasflow pretrain --shards data/parts --out runs/pre \\
    --config models/train-configs/parts-w256-width256.json --init models/parts-w256 --steps 2000
  gasflow eval --run runs/pre --run models/parts-w256 --shards data/custom --shots 1,5,10

Ctrl-C stops after the current step with a checkpoint; continue with:
  gasflow pretrain --shards data/parts --out runs/pre --resume")]
    Pretrain(gasflow::cli::pretrain::PretrainArgs),
    /// Adapt a meta-checkpoint to k shots per task and report mIoU per task (and overlays).
    #[command(after_help = "\
Prints the paper's tables: 1 (one row per --run: loss, augmentation), 2 (per task), 3 (per shot
count), with the paper's custom-set figures beside ours. Every mIoU is followed by its 95 %
bootstrap interval over query images, [lo, hi]: when two runs' intervals overlap, the query
images cannot tell them apart. JSON and overlay PNGs land in each run.

Example (the custom set's five tasks, 1 / 5 / 10 shots, against the same U-Net not meta-trained):
  gasflow dataset custom --out data/custom --size 640x360
  gasflow train --shards data/parts --out runs/w256-init \\
    --config models/train-configs/parts-w256-width256.json --until 0
  gasflow eval --run models/parts-w256 --run runs/w256-init --shards data/custom --shots 1,5,10

Example (predicted masks for the grasp bench):
  gasflow eval --run models/parts-w256 --shards data/custom --shots 10 --masks-out out/pred
  gasflow bench grasp --scenes data/custom/graspnet --masks out/pred")]
    Eval(gasflow::cli::eval::EvalArgs),
    /// Choose the adaptation steps per shot count on validation tasks (writes RUN/adaptation.json).
    #[command(after_help = "\
Adapts every validation task at each shot count with each candidate number of steps, prints
mIoU with 95 % bootstrap intervals, and writes the best steps per shot count (fewer on a tie) to
RUN/adaptation.json, which `gasflow eval` and `fewshot/segment` then use unless --steps / the
`steps` param is given; a shot count without a choice takes that of the largest tuned one
below it. A choice already there for other shot counts is kept. Test and custom tasks are
refused: the figures reported on them must not have chosen the settings.

Example (how models/parts-w256/adaptation.json was chosen: part tasks have 5 support images, so
10 shots are tuned on tasks of 19 images built from the same scenes):
  gasflow tune --run models/parts-w256 --shards data/parts --shots 1,5 --steps 5,12,30,60 --tasks 20
  gasflow dataset parts --graspnet data/parts-graspnet --out data/parts19 --images-per-task 19 --uses-per-view 6
  gasflow tune --run models/parts-w256 --shards data/parts19 --shots 10 --steps 12,30,60 --tasks 20
  gasflow eval --run models/parts-w256 --shards data/custom --shots 1,5,10")]
    Tune(gasflow::cli::tune::TuneArgs),
    /// Datasets: synthetic GraspNet-format scenes, the GAS dataset as Parquet shards, the
    /// custom test set, and a look inside shards.
    #[command(subcommand)]
    Dataset(gasflow::cli::dataset::DatasetCommand),
    /// Benchmarks that print ratios against a baseline measured in the same run.
    #[command(subcommand)]
    Bench(Bench),
}

#[derive(Subcommand)]
enum Bench {
    /// Frame latency between two processes: the gasflow runtime against raw Zenoh.
    #[command(after_help = "\
Example:
  gasflow bench transport --rounds 200 --json out/bench-transport.json")]
    Transport(bench_transport::TransportArgs),
    /// Click segmentation accuracy with the standard protocol (NoC@85 / NoC@90).
    Clicks(bench::clicks::BenchClicksArgs),
    /// Grasp planning inside a mask: success rates, in-area rate, AP and time per scene.
    Grasp(bench::grasp::BenchGraspArgs),
    /// U-Net training speed and memory (steps at 64, 128, 182 px, a meta-iteration, an
    /// adaptation, a frame's prediction) against PyTorch in the same run.
    Fewshot(bench::fewshot::BenchFewshotArgs),
    /// Distributed Reptile (dataflows/metatrain.yaml) with 1 and 2 worker processes against
    /// `gasflow train` in the same run: seconds and bytes per iteration, overhead.
    Metatrain(bench::metatrain::BenchMetatrainArgs),
}

/// glibc hands large freed blocks back to the kernel at once, and a U-Net training step
/// allocates and frees activations of several MB each, so every step would fault its memory in
/// again (a quarter of a forward pass at 128 px). Freed memory is kept for reuse instead: the
/// process holds on to its peak heap.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    // SAFETY: mallopt only changes allocator thresholds; called before any other thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

fn main() -> ExitCode {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    keep_freed_memory();
    let cli = Cli::parse();
    // The demo speaks in its own step lines; its nodes' logs are there with RUST_LOG=info.
    let default_filter = match cli.command {
        Command::Demo(_) => "warn",
        _ => "info,zenoh=warn",
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| default_filter.into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn load(file: &PathBuf) -> anyhow::Result<Dataflow> {
    dataflow::load(file, registry::OPERATORS).map_err(|d| anyhow::anyhow!("{d}"))
}

fn tokio_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

fn dispatch(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Demo(args) => {
            gasflow::demo::run(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Check { files, machine } => {
            let mut ok = true;
            for file in &files {
                let checked = dataflow::load(file, registry::OPERATORS).and_then(|d| {
                    dataflow::check_deployment(&d, machine.as_deref())?;
                    Ok(d)
                });
                match checked {
                    Ok(d) => println!(
                        "{}: ok (dataflow `{}`, {} nodes)",
                        file.display(),
                        d.name,
                        d.nodes.len()
                    ),
                    Err(diagnostics) => {
                        ok = false;
                        eprintln!("{diagnostics}");
                    }
                }
            }
            Ok(if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Command::Run {
            file,
            machine,
            startup_timeout,
            linger,
        } => {
            let d = load(&file)?;
            if let Some(m) = &machine {
                dataflow::check_deployment(&d, Some(m)).map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            let startup_timeout = match startup_timeout {
                Some(s) => gasflow_node::seconds(s, false)
                    .map_err(|e| anyhow::anyhow!("--startup-timeout: {e}"))?,
                None => d
                    .startup_timeout
                    .unwrap_or(runtime::DEFAULT_STARTUP_TIMEOUT),
            };
            let options = RunOptions {
                machine,
                startup_timeout,
                linger: gasflow_node::seconds(linger, true)
                    .map_err(|e| anyhow::anyhow!("--linger: {e}"))?,
            };
            match tokio_runtime()?.block_on(runtime::run(&d, &options))? {
                Ending::Finished => Ok(ExitCode::SUCCESS),
                Ending::Interrupted => Ok(ExitCode::from(130)),
            }
        }
        Command::Router(args) => {
            tokio_runtime()?.block_on(gasflow::cli::router::run_router(&args))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Graph { file, format } => {
            print!("{}", graph::render(&load(&file)?, format));
            Ok(ExitCode::SUCCESS)
        }
        Command::Operators { name } => {
            let specs: Vec<_> = registry::OPERATORS
                .iter()
                .filter(|s| name.as_deref().is_none_or(|n| s.name == n))
                .collect();
            if specs.is_empty() {
                anyhow::bail!(
                    "no operator `{}` (known: {})",
                    name.unwrap_or_default(),
                    registry::names()
                );
            }
            let every_field = name.is_some();
            for s in specs {
                print_operator(s, every_field)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Train(args) => {
            gasflow::cli::train::run_train(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Pretrain(args) => {
            gasflow::cli::pretrain::run_pretrain(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Tune(args) => {
            gasflow::cli::tune::run_tune(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval(args) => {
            gasflow::cli::eval::run_eval(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(Bench::Fewshot(args)) => {
            bench::fewshot::run(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Dataset(cmd) => {
            gasflow::cli::dataset::run(cmd)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(Bench::Metatrain(args)) => {
            let report = bench::metatrain::run(&args)?;
            bench::metatrain::print(&report);
            if let Some(path) = &args.json {
                std::fs::write(path, serde_json::to_string_pretty(&report)?)
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(Bench::Clicks(args)) => {
            bench::clicks::run_bench_clicks(args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(Bench::Grasp(args)) => {
            bench::grasp::run(&args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(Bench::Transport(args)) => {
            let report = tokio_runtime()?.block_on(bench_transport::run(&args))?;
            bench_transport::print(&report);
            if let Some(path) = &args.json {
                std::fs::write(path, serde_json::to_string_pretty(&report)?)
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Prints an operator's ports and params. A mapping default of more than
/// [`SUMMARY_FIELDS`] fields is listed field by field only with `every_field`.
fn print_operator(s: &gasflow_node::OperatorSpec, every_field: bool) -> anyhow::Result<()> {
    println!("{}{}", s.name, if s.source { "  (source)" } else { "" });
    println!("  {}", s.summary);
    match s.inputs {
        gasflow_node::Ports::Any => println!("  inputs: any port name, any message kind"),
        gasflow_node::Ports::Fixed { ports, required } => {
            if ports.is_empty() {
                println!("  inputs: none");
            }
            for p in ports {
                let req = if required.contains(&p.name) {
                    ", required"
                } else {
                    ""
                };
                println!("  input  {} ({}{req}): {}", p.name, p.kind, p.doc);
            }
        }
    }
    for p in s.outputs {
        println!("  output {} ({}): {}", p.name, p.kind, p.doc);
    }
    // The defaults come from the params' serde struct, not from the docs, so they cannot drift.
    let defaults = s
        .defaults()
        .with_context(|| format!("the params of {} disagree with their docs", s.name))?;
    println!(
        "  params:{}",
        if s.params.is_empty() { " none" } else { "" }
    );
    for p in s.params {
        let mut block = None;
        let default = match (p.example, defaults.get(p.name)) {
            (Some(example), _) => format!("required, e.g. {example}"),
            (None, None | Some(serde_json::Value::Null)) => "optional".into(),
            (None, Some(serde_json::Value::Object(fields)))
                if !every_field && fields.len() > SUMMARY_FIELDS =>
            {
                format!(
                    "default: {} fields, see `gasflow operators {}`",
                    fields.len(),
                    s.name
                )
            }
            (None, Some(serde_json::Value::Object(fields))) if !fields.is_empty() => {
                block = Some(fields);
                "default below".into()
            }
            (None, Some(v)) => format!("default {}", yaml_flow(v)),
        };
        println!("    {} ({}, {default}): {}", p.name, p.kind, p.doc);
        if let Some(fields) = block {
            print_yaml_block(fields, 6);
        }
    }
    println!();
    Ok(())
}

/// The most fields of a mapping default that the list of every operator shows.
const SUMMARY_FIELDS: usize = 4;

/// `value` as YAML flow style, as a dataflow would write it: `[0.2, -0.4, 0.0]`, `{ a: 1 }`.
fn yaml_flow(value: &serde_json::Value) -> String {
    use serde_json::Value;
    match value {
        Value::String(s) if is_plain_yaml(s) => s.clone(),
        Value::Array(items) => {
            let items: Vec<_> = items.iter().map(yaml_flow).collect();
            format!("[{}]", items.join(", "))
        }
        Value::Object(fields) if fields.is_empty() => "{}".into(),
        Value::Object(fields) => {
            let fields: Vec<_> = fields
                .iter()
                .map(|(k, v)| format!("{k}: {}", yaml_flow(v)))
                .collect();
            format!("{{ {} }}", fields.join(", "))
        }
        // Numbers, booleans, null, and strings YAML would misread: JSON is YAML.
        other => other.to_string(),
    }
}

/// Whether YAML reads `s` unquoted as this same string.
fn is_plain_yaml(s: &str) -> bool {
    let looks_like_other = matches!(s, "" | "true" | "false" | "null" | "~" | "yes" | "no")
        || s.parse::<f64>().is_ok();
    !looks_like_other
        && !s.starts_with(|c: char| "-?:,[]{}#&*!|>'\"%@` ".contains(c))
        && !s.ends_with(' ')
        && !s.contains(": ")
        && !s.contains(" #")
        && !s.contains(|c: char| c.is_control() || "[]{},".contains(c))
}

/// A mapping as YAML block style, one field a line, nested mappings indented by two.
fn print_yaml_block(fields: &serde_json::Map<String, serde_json::Value>, indent: usize) {
    for (k, v) in fields {
        match v {
            serde_json::Value::Object(inner) if !inner.is_empty() => {
                println!("{:indent$}{k}:", "");
                print_yaml_block(inner, indent + 2);
            }
            _ => println!("{:indent$}{k}: {}", "", yaml_flow(v)),
        }
    }
}
