//! `gasflow bench grasp` without the gasflow binary:
//! `cargo run --release -p gasflow-grasp --example bench_grasp -- --scenes 20 --real-frame DIR`
use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: gasflow_grasp::cli::BenchGraspArgs,
}

fn main() -> anyhow::Result<()> {
    gasflow_grasp::cli::run_bench_grasp(&Cli::parse().args)
}
