//! `gasflow bench fewshot`: seconds per U-Net training step, meta-iteration and adaptation,
//! against the same benchmark in PyTorch in the same run.

use std::path::Path;

use gasflow_fewshot::Device;
use gasflow_fewshot::bench::{BenchConfig, run_bench, run_pytorch};

/// Print seconds per training step, meta-iteration and adaptation (base 16, 128 px, batch 5).
pub fn run(device: &Device, pytorch: Option<&Path>) -> anyhow::Result<()> {
    let config = BenchConfig::default();
    // PyTorch first: a Python without torch fails in seconds, not after our run.
    let pytorch = pytorch
        .map(|python| run_pytorch(&config, python))
        .transpose()
        .map_err(|e| {
            anyhow::anyhow!(
                "{e}\n(--pytorch needs a Python that imports torch: \
                 operators/fewshot/bench/install-pytorch.sh makes one)"
            )
        })?;
    let mut report = run_bench(&config, device);
    report.pytorch = pytorch;
    println!("{report}");
    Ok(())
}
