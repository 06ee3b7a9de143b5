//! The dataset verbs without the `gasflow` binary, for benchmarks and quick looks:
//! `cargo run -p gasflow-datasets --example dataset -- synth --out data/graspnet --scenes 1`.

use clap::Parser;
use gasflow_datasets::cli::{DatasetCommand, run};

#[derive(Parser)]
#[command(
    name = "dataset",
    about = "gasflow dataset verbs (synth, gas, custom, inspect)"
)]
struct Args {
    #[command(subcommand)]
    cmd: DatasetCommand,
}

fn main() -> anyhow::Result<()> {
    run(Args::parse().cmd)
}
