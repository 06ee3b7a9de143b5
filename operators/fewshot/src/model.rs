//! The U-Net of the paper (milesial layout, transposed-convolution upsampling).
//!
//! DoubleConv = (3x3 conv without bias, BatchNorm, ReLU) x 2; `depth` downsamplings (max-pool 2
//! then DoubleConv, doubling the width); each up step is a 2x2 stride-2 transposed convolution
//! halving the width, zero padding to the skip's size, concatenation `[skip, up]` and a
//! DoubleConv; a 1x1 convolution gives one logit per pixel. With the paper's base width 64 and
//! depth 4 the widths are 64-128-256-512-1024 and the model has 31,037,633 parameters.
//!
//! BatchNorm is burn's: it uses batch statistics when the input is on an autodiff device and the
//! module is in training mode, which is how the reference always runs it (never `eval()`), also
//! when it predicts. Keep the model and its inputs on an autodiff device.

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use std::collections::BTreeMap;

use crate::weights::{Selection, Weights};
use burn::tensor::activation::relu;
use burn::tensor::ops::PadMode;

/// U-Net hyper-parameters. Defaults are the paper's (base width 64, depth 4, RGB in, 1 logit out).
#[derive(Config, Debug, PartialEq)]
pub struct UNetConfig {
    /// Width of the first DoubleConv; each downsampling doubles it (paper: 64).
    #[config(default = 64)]
    pub base_width: usize,
    /// Number of downsamplings (paper: 4).
    #[config(default = 4)]
    pub depth: usize,
    /// Input channels (RGB: 3).
    #[config(default = 3)]
    pub in_channels: usize,
}

impl Default for UNetConfig {
    fn default() -> Self {
        Self::new()
    }
}

impl UNetConfig {
    /// Channel widths from the top level to the bottleneck: `base * 2^i`, `i = 0..=depth`.
    pub fn widths(&self) -> Vec<usize> {
        (0..=self.depth).map(|i| self.base_width << i).collect()
    }

    /// Trainable parameters (convolution weights and biases, BatchNorm gamma and beta; the
    /// BatchNorm running statistics are buffers, as in PyTorch), computed without building it.
    pub fn num_params(&self) -> usize {
        let double_conv =
            |cin: usize, cout: usize| 9 * cin * cout + 2 * cout + 9 * cout * cout + 2 * cout;
        let w = self.widths();
        let mut n = double_conv(self.in_channels, w[0]);
        for i in 1..=self.depth {
            n += double_conv(w[i - 1], w[i]);
        }
        for i in (1..=self.depth).rev() {
            n += 4 * w[i] * w[i - 1] + w[i - 1]; // transposed conv with bias
            n += double_conv(2 * w[i - 1], w[i - 1]);
        }
        n + w[0] + 1 // 1x1 output conv with bias
    }

    /// Initialise the model on `device` (use an autodiff device: BatchNorm then uses batch
    /// statistics, as the paper's code does).
    pub fn init(&self, device: &Device) -> UNet {
        assert!(
            self.base_width > 0 && self.in_channels > 0,
            "U-Net widths must be positive"
        );
        let w = self.widths();
        let inc = DoubleConv::new(self.in_channels, w[0], device);
        let downs = (1..=self.depth)
            .map(|i| Down {
                pool: MaxPool2dConfig::new([2, 2]).init(),
                conv: DoubleConv::new(w[i - 1], w[i], device),
            })
            .collect();
        let ups = (1..=self.depth)
            .rev()
            .map(|i| Up {
                up: ConvTranspose2dConfig::new([w[i], w[i - 1]], [2, 2])
                    .with_stride([2, 2])
                    .init(device),
                conv: DoubleConv::new(2 * w[i - 1], w[i - 1], device),
            })
            .collect();
        let outc = Conv2dConfig::new([w[0], 1], [1, 1]).init(device);
        UNet {
            inc,
            downs,
            ups,
            outc,
        }
    }

    /// [`init`](Self::init), with every convolution's weights and biases drawn from `seed`
    /// alone: uniform in +-1/sqrt(fan_in), burn's (and PyTorch's) default for convolutions,
    /// fan_in = input channels x kernel area (output channels for a transposed convolution,
    /// as burn counts it). burn draws from its device's one random state, which any other
    /// thread drawing or seeding at the same time moves on; this does not depend on it.
    /// BatchNorm starts at 1 and 0 either way.
    pub fn init_seeded(&self, device: &Device, seed: u64) -> UNet {
        use rand::{Rng, SeedableRng};
        let model = self.init(device);
        let mut weights = Weights::of(&model, Selection::Parameters);
        let fan_in: BTreeMap<String, usize> = weights
            .entries
            .iter()
            .filter(|(_, w)| w.shape.len() == 4)
            .map(|(path, w)| {
                let layer = path.strip_suffix(".weight").unwrap_or(path).to_string();
                (layer, w.shape[1] * w.shape[2] * w.shape[3])
            })
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for (path, w) in weights.entries.iter_mut() {
            let layer = path
                .strip_suffix(".weight")
                .or_else(|| path.strip_suffix(".bias"))
                .unwrap_or(path);
            let Some(&fan) = fan_in.get(layer) else {
                continue; // BatchNorm
            };
            let bound = 1.0 / (fan as f32).sqrt();
            let n: usize = w.shape.iter().product();
            let values: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..bound)).collect();
            w.value = Tensor::from_data(TensorData::new(values, [n]), &w.value.device());
        }
        weights
            .apply_to(model, Selection::Parameters)
            .expect("the weights were read from this model")
    }
}

/// (3x3 conv without bias, BatchNorm, ReLU) x 2.
#[derive(Module, Debug)]
pub struct DoubleConv {
    conv1: Conv2d,
    bn1: BatchNorm,
    conv2: Conv2d,
    bn2: BatchNorm,
}

impl DoubleConv {
    fn new(cin: usize, cout: usize, device: &Device) -> Self {
        let conv = |a, b| {
            Conv2dConfig::new([a, b], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .with_bias(false)
                .init(device)
        };
        Self {
            conv1: conv(cin, cout),
            bn1: BatchNormConfig::new(cout).init(device),
            conv2: conv(cout, cout),
            bn2: BatchNormConfig::new(cout).init(device),
        }
    }

    /// # Shapes
    /// - input `[batch, cin, h, w]` -> `[batch, cout, h, w]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = relu(self.bn1.forward(self.conv1.forward(x)));
        relu(self.bn2.forward(self.conv2.forward(x)))
    }
}

/// Max-pool 2 then DoubleConv.
#[derive(Module, Debug)]
pub struct Down {
    pool: MaxPool2d,
    conv: DoubleConv,
}

/// Transposed conv (c -> c/2, 2x2, stride 2), pad to the skip, concat `[skip, up]`, DoubleConv.
#[derive(Module, Debug)]
pub struct Up {
    up: ConvTranspose2d,
    conv: DoubleConv,
}

impl Up {
    /// # Shapes
    /// - `x` `[batch, c, h, w]`, `skip` `[batch, c/2, hs, ws]` with `hs >= 2h`, `ws >= 2w`
    /// - output `[batch, c/2, hs, ws]`
    fn forward(&self, x: Tensor<4>, skip: Tensor<4>) -> Tensor<4> {
        let x = self.up.forward(x);
        let [_, _, h, w] = x.dims();
        let [_, _, hs, ws] = skip.dims();
        let (dy, dx) = (hs - h, ws - w);
        let x = if dy > 0 || dx > 0 {
            // (left, right, top, bottom), as F.pad(x, [dx//2, dx - dx//2, dy//2, dy - dy//2]).
            x.pad(
                (dx / 2, dx - dx / 2, dy / 2, dy - dy / 2),
                PadMode::Constant(0.0),
            )
        } else {
            x
        };
        self.conv.forward(Tensor::cat(vec![skip, x], 1))
    }
}

/// The U-Net: one logit per pixel.
#[derive(Module, Debug)]
pub struct UNet {
    inc: DoubleConv,
    downs: Vec<Down>,
    ups: Vec<Up>,
    outc: Conv2d,
}

impl UNet {
    /// # Shapes
    /// - input `[batch, 3, h, w]`, RGB in `[0, 1]`; any `h, w >= 2^depth`
    /// - output `[batch, 1, h, w]` logits
    pub fn forward(&self, input: Tensor<4>) -> Tensor<4> {
        self.outc.forward(self.features(input))
    }

    /// Everything but the 1x1 output convolution: `base_width` features per pixel (what a
    /// head of other outputs, as supervised pre-training's, reads).
    ///
    /// # Shapes
    /// - input `[batch, 3, h, w]` -> `[batch, base_width, h, w]`
    pub fn features(&self, input: Tensor<4>) -> Tensor<4> {
        let mut x = self.inc.forward(input);
        let mut skips = Vec::with_capacity(self.downs.len());
        for down in &self.downs {
            skips.push(x.clone());
            x = down.conv.forward(down.pool.forward(x));
        }
        for up in &self.ups {
            let skip = skips.pop().expect("one skip per up step");
            x = up.forward(x, skip);
        }
        x
    }

    /// Number of downsamplings.
    pub fn depth(&self) -> usize {
        self.downs.len()
    }
}

/// True for BatchNorm running statistics: buffers that module visitors also see, but that are
/// no weights (skipped by Adam, by Reptile's weight arithmetic and by the parameter count).
pub fn is_running_stat(path: &str) -> bool {
    path.ends_with("running_mean") || path.ends_with("running_var")
}

/// Count trainable parameters (running statistics excluded) of a built model.
pub fn count_params<M: Module>(model: &M) -> usize {
    struct Counter {
        path: Vec<String>,
        n: usize,
    }
    impl ModuleVisitor for Counter {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if !is_running_stat(&self.path.join(".")) {
                self.n += param.val().shape().num_elements();
            }
        }
    }
    let mut counter = Counter {
        path: Vec::new(),
        n: 0,
    };
    model.visit(&mut counter);
    counter.n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_config_has_the_papers_parameter_count() {
        let config = UNetConfig::new();
        assert_eq!(config.widths(), vec![64, 128, 256, 512, 1024]);
        assert_eq!(config.num_params(), 31_037_633);
    }

    #[test]
    fn built_model_matches_the_analytic_count() {
        let device = Device::flex().autodiff();
        for (base, depth) in [(4, 2), (3, 3), (8, 1)] {
            let config = UNetConfig::new().with_base_width(base).with_depth(depth);
            let model = config.init(&device);
            assert_eq!(
                count_params(&model),
                config.num_params(),
                "base {base} depth {depth}"
            );
        }
    }

    #[test]
    fn seeded_weights_ignore_the_devices_random_state() {
        let device = Device::flex().autodiff();
        let config = UNetConfig::new().with_base_width(2).with_depth(2);
        let a = Weights::of(&config.init_seeded(&device, 7), Selection::All);
        // Another thread seeding and drawing in between (as parallel tests or workers do).
        device.seed(123);
        let _ =
            Tensor::<1>::random([1000], burn::tensor::Distribution::Default, &device).into_data();
        let b = Weights::of(&config.init_seeded(&device, 7), Selection::All);
        let c = Weights::of(&config.init_seeded(&device, 8), Selection::All);
        let values = |w: &Weights| -> Vec<f32> {
            w.entries
                .values()
                .flat_map(|e| e.value.clone().into_data().try_to_vec::<f32>().unwrap())
                .collect()
        };
        assert_eq!(values(&a), values(&b));
        assert_ne!(values(&a), values(&c));
        // Within burn's bounds: +-1/sqrt(fan_in), BatchNorm at 1 and 0.
        let w = &a.entries["outc.weight"];
        let bound = 1.0 / (w.shape[1] as f32).sqrt();
        let v = w.value.clone().into_data().try_to_vec::<f32>().unwrap();
        assert!(v.iter().all(|x| x.abs() <= bound) && v.iter().any(|x| *x != 0.0));
        let gamma = a
            .entries
            .iter()
            .find(|(p, e)| p.starts_with("inc.bn1") && e.shape.len() == 1 && !p.contains("running"))
            .map(|(_, e)| e.value.clone().into_data().try_to_vec::<f32>().unwrap())
            .unwrap();
        assert!(gamma.iter().all(|&g| g == 1.0 || g == 0.0));
    }

    #[test]
    fn forward_keeps_odd_sizes() {
        let device = Device::flex().autodiff();
        let model = UNetConfig::new()
            .with_base_width(2)
            .with_depth(3)
            .init(&device);
        let x = Tensor::<4>::ones([2, 3, 27, 22], &device);
        assert_eq!(model.forward(x).dims(), [2, 1, 27, 22]);
    }
}
