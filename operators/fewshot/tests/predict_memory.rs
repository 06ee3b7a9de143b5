//! Predicting frame after frame, as `fewshot/segment` does, holds memory bounded: a forward
//! pass with parameters that require gradients would keep each frame's autodiff graph (every
//! layer's activations) for good. Alone in its test binary, so that the resident set is this
//! test's own.

use gasflow_fewshot::adapt::predict;
use gasflow_fewshot::memory::status_kib;
use gasflow_fewshot::{Device, UNetConfig};

/// Resident memory of this process, MiB.
fn rss_mib() -> f64 {
    status_kib("VmRSS:").expect("VmRSS in /proc/self/status") / 1024.0
}

#[test]
fn repeated_predictions_do_not_accumulate_memory() {
    // A model as adaptation leaves it: on the autodiff device, parameters requiring gradients.
    let device = Device::flex().autodiff();
    let model = UNetConfig::new().with_base_width(8).init(&device);
    let frame = image::RgbImage::from_fn(160, 120, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
    });
    let frame = std::slice::from_ref(&frame);
    predict(&model, frame, 128, 0.5).expect("prediction");
    let before = rss_mib();
    for _ in 0..30 {
        predict(&model, frame, 128, 0.5).expect("prediction");
    }
    // Each kept graph held about 14 MiB at this size (430 MiB over 30 frames without the fix).
    let growth = rss_mib() - before;
    assert!(
        growth < 40.0,
        "30 predictions grew the resident set by {growth:.0} MiB"
    );
}
