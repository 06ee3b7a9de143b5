//! Seconds and resident memory of repeated predictions of one 640x360 frame at 360 x 360 (the
//! paper's test size), as `fewshot/segment` predicts each frame, with a freshly initialised
//! U-Net. A profiling aid: `cargo run -p gasflow-fewshot --example predict_frames [BASE [N]]`
//! (16, 10).

use std::time::Instant;

use gasflow_fewshot::adapt::predict;
use gasflow_fewshot::memory::status_kib;
use gasflow_fewshot::{Device, UNetConfig};

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map_while(|s| s.parse().ok())
        .collect();
    let (base, n) = (
        args.first().copied().unwrap_or(16),
        args.get(1).copied().unwrap_or(10),
    );
    let device = Device::flex().autodiff();
    let model = UNetConfig::new().with_base_width(base).init(&device);
    let frame = image::RgbImage::from_fn(640, 360, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 128])
    });
    for i in 0..n {
        let t = Instant::now();
        predict(&model, std::slice::from_ref(&frame), 360, 0.5).expect("prediction");
        println!(
            "prediction {i}: {:.3} s, resident {:.0} MiB",
            t.elapsed().as_secs_f64(),
            status_kib("VmRSS:").map_or(f64::NAN, |kib| kib / 1024.0)
        );
    }
}
