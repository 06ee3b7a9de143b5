//! `cargo run -p gasflow-fewshot --example bench [--release]`: seconds per training step,
//! meta-iteration and adaptation at base width 16, 128 x 128 px, batch 5.

fn main() {
    let config = gasflow_fewshot::bench::BenchConfig::default();
    let report = gasflow_fewshot::bench::run_bench(&config, &gasflow_fewshot::Device::flex());
    println!("{report}");
}
