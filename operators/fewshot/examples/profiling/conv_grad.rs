//! Seconds and GFLOP/s of the U-Net's 3x3 convolutions, forward and each gradient, at batch 5,
//! on the fork's paths and (with `BURN_FLEX_UPSTREAM=1`) upstream's. A profiling aid:
//! `cargo run -p gasflow-fewshot --example conv_grad [BASE [SIZE]]` (16, 128).
use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;

/// Median seconds of `f` over 5 runs after a warm-up.
fn time(mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..5)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[2]
}

fn main() {
    let arg = |i: usize, default: usize| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(default)
    };
    let (base, size) = (arg(1, 16), arg(2, 128));
    let device = Device::flex().autodiff();
    let options = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
    let mut totals = [0.0; 3];
    println!(
        "{:>4} {:>4} {:>4}  {:>16} {:>16} {:>16}",
        "cin", "cout", "px", "forward", "x-grad", "w-grad"
    );
    let mut layers = vec![(3, base, size), (base, base, size)];
    for i in 1..=4 {
        let s = size >> i;
        layers.push((base << (i - 1), base << i, s));
        layers.push((base << i, base << i, s));
    }
    for i in (0..4).rev() {
        let s = size >> i;
        layers.push((base << (i + 1), base << i, s));
        layers.push((base << i, base << i, s));
    }
    for (cin, cout, s) in layers {
        let x = Tensor::<4>::random([5, cin, s, s], Distribution::Default, &device);
        let w =
            Tensor::<4>::random([cout, cin, 3, 3], Distribution::Default, &device).require_grad();
        let gflop = 2.0 * 5.0 * (cin * cout * 9 * s * s) as f64 / 1e9;
        let fwd = time(|| {
            let _ = conv2d(x.clone(), w.clone(), None, options.clone()).into_data();
        });
        let w_only = time(|| {
            let grads = conv2d(x.clone(), w.clone(), None, options.clone())
                .sum()
                .backward();
            let _ = w.grad(&grads).unwrap().into_data();
        }) - fwd;
        let xr = x.clone().require_grad();
        let both = time(|| {
            let grads = conv2d(xr.clone(), w.clone(), None, options.clone())
                .sum()
                .backward();
            let _ = xr.grad(&grads).unwrap().into_data();
        }) - fwd;
        let cells = [fwd, both - w_only, w_only];
        for (t, c) in totals.iter_mut().zip(cells) {
            *t += c;
        }
        let cell = |t: f64| format!("{:.4}s {:5.1}GF/s", t, gflop / t);
        println!(
            "{cin:>4} {cout:>4} {s:>4}  {:>16} {:>16} {:>16}",
            cell(cells[0]),
            cell(cells[1]),
            cell(cells[2])
        );
    }
    println!(
        "total: forward {:.3} s, x-grad {:.3} s, w-grad {:.3} s",
        totals[0], totals[1], totals[2]
    );
}
