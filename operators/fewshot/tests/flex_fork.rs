//! Numerics of the burn-flex fork (vendor/burn-flex/FORK.md): each operation it replaces gives
//! what burn-backend's default path gives, within 1e-4 relative, forward and every gradient,
//! and a short meta-training run follows the default path's loss curve.
//!
//! The fork's switch back to the default paths is process-wide, so every test holds `SWITCH`.

use std::sync::Mutex;

use burn::prelude::*;
use burn::tensor::module::{
    batch_norm_train, conv_transpose2d, conv2d, max_pool2d, max_pool2d_with_indices,
};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions, MaxPoolOptions};
use burn::tensor::{Distribution, FloatDType};
use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};
use gasflow_fewshot::{MetaLearner, TrainConfig, UNetConfig};

static SWITCH: Mutex<()> = Mutex::new(());

/// Runs `f` on the fork's paths, then on upstream's, and returns both results.
fn both<T>(f: impl Fn() -> T) -> (T, T) {
    let _guard = SWITCH.lock().unwrap_or_else(|e| e.into_inner());
    burn_flex::set_upstream_paths(false);
    let fork = f();
    burn_flex::set_upstream_paths(true);
    let upstream = f();
    burn_flex::set_upstream_paths(false);
    (fork, upstream)
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// `max |a - b| / max |b|`.
fn relative_error(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b
        .iter()
        .fold(0f32, |m, v| m.max(v.abs()))
        .max(f32::MIN_POSITIVE);
    let diff = a.iter().zip(b).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    diff / scale
}

fn assert_close(what: &str, fork: &[Vec<f32>], upstream: &[Vec<f32>]) {
    for (i, (a, b)) in fork.iter().zip(upstream).enumerate() {
        let err = relative_error(a, b);
        assert!(
            err <= 1e-4,
            "{what}: output {i} differs from upstream's by {err:.2e} (relative)"
        );
    }
}

fn random<const D: usize>(shape: [usize; D], seed: u64, device: &Device) -> Tensor<D> {
    device.seed(seed);
    Tensor::random(shape, Distribution::Normal(0.0, 1.0), device)
}

/// Output, and the gradients of `sum(out * r)` for the input, weight and bias.
fn conv_case(
    x: [usize; 4],
    w: [usize; 4],
    stride: usize,
    padding: usize,
    transposed: bool,
    dtype: FloatDType,
) -> Vec<Vec<f32>> {
    let device = Device::flex().autodiff();
    let xt = random(x, 1, &device).cast(dtype).require_grad();
    let wt = random(w, 2, &device).cast(dtype).require_grad();
    let bias_len = if transposed { w[1] } else { w[0] };
    let bt = random([bias_len], 3, &device).cast(dtype).require_grad();
    let out = if transposed {
        let options = ConvTransposeOptions::new([stride; 2], [padding; 2], [0; 2], [1; 2], 1);
        conv_transpose2d(xt.clone(), wt.clone(), Some(bt.clone()), options)
    } else {
        let options = ConvOptions::new([stride; 2], [padding; 2], [1; 2], 1);
        conv2d(xt.clone(), wt.clone(), Some(bt.clone()), options)
    };
    let r = random(out.dims(), 4, &device).cast(dtype);
    let grads = (out.clone() * r).sum().backward();
    vec![
        values(out),
        values(xt.grad(&grads).unwrap()),
        values(wt.grad(&grads).unwrap()),
        values(bt.grad(&grads).unwrap()),
    ]
}

#[test]
fn convolution_and_its_gradients_equal_upstreams() {
    // (input, weight, stride, padding): the U-Net's 3x3 and 1x1 convolutions at batch 1, 4 and
    // 5, odd sizes, 3 to 256 channels; a stride-2 one (the transposed convolution's gradient).
    // Widths 32 and 16 take the in-place path a row at a time (whole strips of the AVX-512 and
    // AVX2 kernels), the others through the padded-width buffer; heights 40 and 70 make more
    // than one band of rows per image.
    let cases: [([usize; 4], [usize; 4], usize, usize); 10] = [
        ([1, 3, 13, 11], [16, 3, 3, 3], 1, 1),
        ([2, 8, 40, 32], [8, 8, 3, 3], 1, 1),
        ([1, 4, 70, 16], [6, 4, 3, 3], 1, 1),
        ([4, 16, 9, 7], [32, 16, 3, 3], 1, 1),
        ([5, 32, 17, 15], [16, 32, 3, 3], 1, 1),
        ([5, 256, 5, 3], [256, 256, 3, 3], 1, 1),
        ([4, 64, 7, 9], [128, 64, 3, 3], 1, 0),
        ([5, 16, 11, 13], [1, 16, 1, 1], 1, 0),
        ([1, 8, 15, 9], [12, 8, 3, 3], 2, 1),
        ([5, 7, 10, 12], [5, 7, 2, 2], 2, 0),
    ];
    // f32 takes the AVX2 kernels, and the AVX-512 ones where the CPU has AVX-512F (the only
    // test that switches between them; the others run on the default).
    for avx512 in [false, true] {
        burn_flex::set_avx512_kernels(avx512);
        if avx512 != burn_flex::avx512_kernels() {
            continue;
        }
        for (x, w, stride, padding) in cases {
            let (fork, upstream) =
                both(|| conv_case(x, w, stride, padding, false, FloatDType::F32));
            let what = format!("conv2d {x:?} * {w:?}, AVX-512 kernels {avx512}");
            assert_close(&what, &fork, &upstream);
        }
    }
    // f64 always takes the `gemm` crate's path, the one that f32 takes on CPUs without AVX2.
    for (x, w, stride, padding) in &cases[..4] {
        let (x, w, stride, padding) = (*x, *w, *stride, *padding);
        let (fork, upstream) = both(|| conv_case(x, w, stride, padding, false, FloatDType::F64));
        assert_close(&format!("f64 conv2d {x:?} * {w:?}"), &fork, &upstream);
    }
}

/// Bits of a tensor's values, so that NaNs compare equal.
fn bits<const D: usize>(t: Tensor<D>) -> Vec<u32> {
    values(t).iter().map(|v| v.to_bits()).collect()
}

#[test]
fn max_pooling_and_its_gradient_equal_upstreams() {
    // The U-Net's 2x2 / stride 2 pooling, even and odd sides, batch 1, 4 and 5. Values are
    // rounded to halves so that windows hold ties, and a NaN sits in one window: the fork must
    // pick the same element (its index, its gradient) as upstream, bit for bit.
    for shape in [[1, 3, 8, 8], [4, 16, 9, 7], [5, 32, 17, 15]] {
        let case = || {
            let device = Device::flex().autodiff();
            let x = (random(shape, 5, &device) * 2.0).round() / 2.0;
            let mut data = x.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
            data[shape[3] + 1] = f32::NAN;
            let x = Tensor::<4>::from_data(TensorData::new(data, shape), &device).require_grad();
            let options = MaxPoolOptions::new([2, 2]);
            let (pooled, indices) = max_pool2d_with_indices(x.clone(), options.clone());
            let out = max_pool2d(x.clone(), options);
            let r = random(out.dims(), 6, &device);
            let grads = (out.clone() * r).sum().backward();
            let indices: Vec<i64> = indices
                .into_data()
                .convert::<i64>()
                .try_to_vec::<i64>()
                .unwrap();
            (
                bits(pooled),
                bits(out),
                indices,
                bits(x.grad(&grads).unwrap()),
            )
        };
        let (fork, upstream) = both(case);
        assert!(
            fork == upstream,
            "max_pool2d {shape:?} differs from upstream's"
        );
    }
}

#[test]
fn transposed_convolution_gradients_equal_upstreams() {
    // The U-Net's 2x2 stride-2 up-convolutions: their input gradient is a convolution.
    for (x, w) in [
        ([5, 32, 4, 3], [32, 16, 2, 2]),
        ([1, 256, 3, 5], [256, 128, 2, 2]),
    ] {
        let (fork, upstream) = both(|| conv_case(x, w, 2, 0, true, FloatDType::F32));
        assert_close(&format!("conv_transpose2d {x:?} * {w:?}"), &fork, &upstream);
    }
}

#[test]
fn batch_norm_and_its_gradients_equal_upstreams() {
    for shape in [
        [1, 3, 7, 9],
        [4, 16, 13, 11],
        [5, 256, 3, 5],
        [5, 32, 16, 16],
    ] {
        let case = || {
            let device = Device::flex().autodiff();
            let x = (random(shape, 1, &device) * 3.0 + 0.5).require_grad();
            let gamma = random([shape[1]], 2, &device).require_grad();
            let beta = random([shape[1]], 3, &device).require_grad();
            let out = batch_norm_train(x.clone(), gamma.clone(), beta.clone(), 1e-5);
            let r = random(shape, 4, &device);
            let grads = (out.output.clone() * r).sum().backward();
            vec![
                values(out.output),
                values(out.mean),
                values(out.variance),
                values(x.grad(&grads).unwrap()),
                values(gamma.grad(&grads).unwrap()),
                values(beta.grad(&grads).unwrap()),
            ]
        };
        let (fork, upstream) = both(case);
        assert_close(&format!("batch_norm_train {shape:?}"), &fork, &upstream);
    }
}

#[test]
fn meta_training_follows_upstreams_loss_curve() {
    let spec = SyntheticTasks {
        tasks: 10,
        images_per_task: 10,
        size: 32,
    };
    let tasks = generate_tasks(&spec, 1);
    let mut config = TrainConfig {
        model: UNetConfig::new().with_base_width(4).with_depth(2),
        ..TrainConfig::default()
    };
    config.reptile.image_size = 32;
    config.reptile.test_image_size = 32;
    config.reptile.inner_adam.lr = 3e-3;
    let (fork, upstream) = both(|| {
        let mut learner = MetaLearner::new(config.clone(), &Device::flex()).unwrap();
        (0..20)
            .map(|_| learner.meta_iteration(&tasks).unwrap().loss)
            .collect::<Vec<f32>>()
    });
    // Summation order differs, so single iterations drift apart as training amplifies rounding
    // (about 2 % by iteration 20 at this tiny size); each 5-iteration mean agrees within 1 %.
    assert!(
        (fork[0] - upstream[0]).abs() <= 1e-5 * upstream[0],
        "{fork:?}\n{upstream:?}"
    );
    for (i, (a, b)) in fork.chunks(5).zip(upstream.chunks(5)).enumerate() {
        let (a, b) = (a.iter().sum::<f32>() / 5.0, b.iter().sum::<f32>() / 5.0);
        assert!(
            (a - b).abs() <= 0.01 * b,
            "iterations {}..{}: mean loss {a} on the fork, {b} upstream\nfork {fork:?}\nupstream {upstream:?}",
            5 * i,
            5 * i + 5
        );
    }
}
