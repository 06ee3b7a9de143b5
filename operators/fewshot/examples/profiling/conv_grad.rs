//! Timing of a 3x3 convolution's gradients on flex: burn's default (x: transposed conv; weight:
//! a convolution with the output gradient as kernel) against conv2d with the flipped kernel and
//! unfold + matmul. A profiling aid: `cargo run -p gasflow-fewshot --example conv_grad`
use std::time::Instant;

use burn::prelude::*;
use burn::tensor::module::{conv_transpose2d, conv2d, unfold4d};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions, UnfoldOptions};

fn time<F: FnMut() -> Tensor<4>>(mut f: F) -> (f64, Tensor<4>) {
    let mut out = f();
    let _ = out.clone().into_data();
    let t = Instant::now();
    let n = 3;
    for _ in 0..n {
        out = f();
        let _ = out.clone().into_data();
    }
    (t.elapsed().as_secs_f64() / n as f64, out)
}

fn main() {
    let device = Device::flex();
    for &(n, cin, cout, s) in &[
        (5usize, 16usize, 16usize, 128usize),
        (5, 32, 32, 64),
        (5, 64, 64, 32),
        (5, 128, 128, 16),
        (5, 3, 16, 128),
    ] {
        let x = Tensor::<4>::random([n, cin, s, s], burn::tensor::Distribution::Default, &device);
        let w = Tensor::<4>::random(
            [cout, cin, 3, 3],
            burn::tensor::Distribution::Default,
            &device,
        );
        let gy = Tensor::<4>::random(
            [n, cout, s, s],
            burn::tensor::Distribution::Default,
            &device,
        );
        let (t_fwd, _) = time(|| {
            conv2d(
                x.clone(),
                w.clone(),
                None,
                ConvOptions::new([1, 1], [1, 1], [1, 1], 1),
            )
        });
        // Default x-grad: transposed convolution.
        let (t_dx0, dx0) = time(|| {
            conv_transpose2d(
                gy.clone(),
                w.clone(),
                None,
                ConvTransposeOptions::new([1, 1], [1, 1], [0, 0], [1, 1], 1),
            )
        });
        // conv2d with the kernel flipped and in/out swapped.
        let wt = w.clone().swap_dims(0, 1).flip([2, 3]);
        let (t_dx1, dx1) = time(|| {
            conv2d(
                gy.clone(),
                wt.clone(),
                None,
                ConvOptions::new([1, 1], [1, 1], [1, 1], 1),
            )
        });
        // Default weight-grad: swap batch and channels, gy as the kernel.
        let (t_dw0, dw0) = time(|| {
            conv2d(
                x.clone().swap_dims(0, 1),
                gy.clone().swap_dims(0, 1),
                None,
                ConvOptions::new([1, 1], [1, 1], [1, 1], 1),
            )
            .swap_dims(0, 1)
        });
        // unfold + one matmul per image, summed.
        let (t_dw1, dw1) = time(|| {
            let cols = unfold4d(
                x.clone(),
                [3, 3],
                UnfoldOptions::new([1, 1], [1, 1], [1, 1]),
            ); // [n, cin*9, s*s]
            let g = gy.clone().reshape([n, cout, s * s]);
            g.matmul(cols.swap_dims(1, 2))
                .sum_dim(0)
                .reshape([cout, cin, 3, 3])
        });
        let err = |a: Tensor<4>, b: Tensor<4>| {
            let d = (a.clone() - b).abs().max().into_scalar::<f32>();
            d / a.abs().max().into_scalar::<f32>()
        };
        println!(
            "n {n} cin {cin} cout {cout} {s}x{s}: fwd {:.1} ms | dx transposed {:.1} ms, flipped conv {:.1} ms (rel err {:.1e}) | dw default {:.1} ms, unfold+matmul {:.1} ms (rel err {:.1e})",
            t_fwd * 1e3,
            t_dx0 * 1e3,
            t_dx1 * 1e3,
            err(dx0, dx1),
            t_dw0 * 1e3,
            t_dw1 * 1e3,
            err(dw0, dw1)
        );
    }
}
