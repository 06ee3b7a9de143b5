//! The `gasflow bench clicks` command on its own, for working on the segmenter:
//! `cargo run -p gasflow-teach --example bench_clicks -- --images ../shared/benchmarks/grabcut`

use clap::Parser;
use gasflow_teach::cli::{BenchClicksArgs, run_bench_clicks};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: BenchClicksArgs,
}

fn main() -> anyhow::Result<()> {
    run_bench_clicks(Cli::parse().args)
}
