//! `gasflow bench grasp` without the gasflow binary, synthetic or GraspNet-format scenes:
//! `cargo run --release -p gasflow-execute --example bench_scenes -- --scenes data/custom --frames 4`
use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: gasflow_grasp::cli::BenchGraspArgs,
}

fn main() -> anyhow::Result<()> {
    gasflow_execute::scene_bench::run_bench_grasp(&Cli::parse().args)
}
