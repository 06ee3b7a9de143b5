//! Where a training step's time goes (forward, backward, Adam), batch 5. A profiling aid:
//! `cargo run -p gasflow-fewshot --example profile_step [BASE [SIZE [DEPTH]]]` (16, 128, 4).

use std::time::Instant;

use burn::prelude::*;
use gasflow_fewshot::adam::InnerAdam;
use gasflow_fewshot::loss::{LossKind, segmentation_loss};
use gasflow_fewshot::model::UNetConfig;

fn main() {
    let device = Device::flex().autodiff();
    let base: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(16);
    let arg = |i: usize, default: usize| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(default)
    };
    let (size, depth) = (arg(2, 128), arg(3, 4));
    let config = UNetConfig::new().with_base_width(base).with_depth(depth);
    let model = config.init(&device);
    let x = Tensor::<4>::random(
        [5, 3, size, size],
        burn::tensor::Distribution::Default,
        &device,
    );
    let y = Tensor::<4>::random(
        [5, 1, size, size],
        burn::tensor::Distribution::Default,
        &device,
    )
    .greater_elem(0.5)
    .float();
    let mut adam = InnerAdam::new(Default::default());
    let mut model = model;
    for i in 0..3 {
        let t = Instant::now();
        let out = model.forward(x.clone());
        let loss = segmentation_loss(LossKind::BceDice, out, y.clone());
        let l = loss.clone().into_scalar::<f32>();
        let t_fwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let grads = loss.backward();
        let t_bwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        model = adam.step(model, &grads);
        let _ = gasflow_fewshot::weights::Weights::of(
            &model,
            gasflow_fewshot::weights::Selection::Parameters,
        )
        .entries["outc.weight"]
            .value
            .clone()
            .into_data();
        let t_adam = t.elapsed().as_secs_f64();
        println!(
            "step {i}: forward {t_fwd:.3} s, backward {t_bwd:.3} s, adam {t_adam:.3} s (loss {l:.4})"
        );
    }
    let inner = Device::flex();
    let model_i = config.init(&inner);
    let xi = x.clone().without_autodiff();
    let t = Instant::now();
    let _ = model_i.forward(xi).into_data();
    println!(
        "forward without autodiff (BatchNorm on running stats): {:.3} s",
        t.elapsed().as_secs_f64()
    );
}
