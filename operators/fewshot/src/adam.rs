//! The inner-loop Adam, PyTorch semantics (L2 weight decay added to the gradient, bias
//! correction, `eps` outside the square root), with its state keyed by module path.
//!
//! Reptile carries this state from task to task and across meta-iterations (the paper's code
//! keeps one `state_dict` and loads it into every task's optimizer), so one `InnerAdam` is
//! passed along. Keying by path rather than burn's per-process `ParamId` lets the state be
//! checkpointed and resumed exactly, and lets a clone of the meta-model (same paths) use it.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::Gradients;
use serde::{Deserialize, Serialize};

use crate::model::is_running_stat;
use crate::weights::restore_like;

/// Adam hyper-parameters. Defaults are the paper's inner optimizer: lr 3e-4, betas (0, 0.999),
/// eps 1e-8 (PyTorch's; burn's own `AdamConfig` defaults to 1e-5), weight decay 1e-7.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamSettings {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay (0: no momentum, as the paper).
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to the bias-corrected root of the second moment.
    pub eps: f64,
    /// L2 penalty added to the gradient (PyTorch `Adam(weight_decay=..)`, not AdamW).
    pub weight_decay: f64,
}

impl Default for AdamSettings {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            beta1: 0.0,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-7,
        }
    }
}

/// Per-parameter Adam state.
#[derive(Debug, Clone)]
pub struct Moments {
    /// Steps taken on this parameter.
    pub step: u64,
    /// First moment, flattened.
    pub m: Tensor<1>,
    /// Second moment, flattened.
    pub v: Tensor<1>,
}

/// Adam whose state survives cloning the model it steps (state keyed by module path).
#[derive(Debug, Clone)]
pub struct InnerAdam {
    /// Hyper-parameters.
    pub settings: AdamSettings,
    /// Path -> moments (empty until the first step).
    pub state: BTreeMap<String, Moments>,
}

impl InnerAdam {
    /// A fresh optimizer (no state).
    pub fn new(settings: AdamSettings) -> Self {
        Self {
            settings,
            state: BTreeMap::new(),
        }
    }

    /// Whether the first moments matter: with `beta1 = 0` (the paper's) each step overwrites
    /// them with its gradient before reading them, so they need not be stored or sent.
    pub fn keeps_first_moment(&self) -> bool {
        self.settings.beta1 != 0.0
    }

    /// The mean of the states of optimizers that took the same steps from one starting state
    /// (the tasks of a `per_iteration` meta-iteration): moments summed in the order given, then
    /// scaled, so the same states in the same order always give the same bits. `None` for no
    /// state.
    pub fn mean_of(states: &[InnerAdam]) -> Option<InnerAdam> {
        let (first, rest) = states.split_first()?;
        let scale = 1.0 / states.len() as f64;
        let state = first
            .state
            .iter()
            .map(|(path, moments)| {
                let (mut m, mut v) = (moments.m.clone(), moments.v.clone());
                for other in rest {
                    let o = &other.state[path];
                    m = m + o.m.clone();
                    v = v + o.v.clone();
                }
                let merged = Moments {
                    step: moments.step,
                    m: m.mul_scalar(scale),
                    v: v.mul_scalar(scale),
                };
                (path.clone(), merged)
            })
            .collect();
        Some(InnerAdam {
            settings: first.settings,
            state,
        })
    }

    /// One Adam step on every parameter of `model` that has a gradient in `grads`.
    pub fn step<M: Module>(&mut self, model: M, grads: &Gradients) -> M {
        let mut mapper = AdamMapper {
            path: Vec::new(),
            adam: self,
            grads,
        };
        model.map(&mut mapper)
    }
}

struct AdamMapper<'a> {
    path: Vec<String>,
    adam: &'a mut InnerAdam,
    grads: &'a Gradients,
}

impl ModuleMapper for AdamMapper<'_> {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.path.join(".");
        if is_running_stat(&path) {
            return param;
        }
        let (id, p, mapper) = param.consume();
        let Some(grad) = p.grad(self.grads) else {
            return Param::from_mapped_value(id, p, mapper);
        };
        let s = self.adam.settings;
        let dims = p.dims();
        let n = dims.iter().product::<usize>();
        let value = p.clone().without_autodiff().reshape([n]);
        let mut g = grad.reshape([n]);
        if s.weight_decay != 0.0 {
            g = g + value.clone().mul_scalar(s.weight_decay);
        }
        let (step, m, v) = match self.adam.state.remove(&path) {
            Some(prev) => (
                prev.step + 1,
                prev.m.mul_scalar(s.beta1) + g.clone().mul_scalar(1.0 - s.beta1),
                prev.v.mul_scalar(s.beta2) + g.square().mul_scalar(1.0 - s.beta2),
            ),
            None => (
                1,
                g.clone().mul_scalar(1.0 - s.beta1),
                g.square().mul_scalar(1.0 - s.beta2),
            ),
        };
        let bias1 = 1.0 - s.beta1.powi(step as i32);
        let bias2 = 1.0 - s.beta2.powi(step as i32);
        let denom = v.clone().sqrt().div_scalar(bias2.sqrt()).add_scalar(s.eps);
        let updated = value - m.clone().div(denom).mul_scalar(s.lr / bias1);
        self.adam.state.insert(path, Moments { step, m, v });
        Param::from_mapped_value(id, restore_like(&p, updated.reshape(dims)), mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};

    #[derive(Module, Debug)]
    struct Tiny {
        linear: Linear,
    }

    /// Two Adam steps by hand (PyTorch's algorithm) on `loss = sum(w x + b)`.
    #[test]
    fn matches_pytorch_adam_by_hand() {
        let device = Device::flex().autodiff();
        let mut model = Tiny {
            linear: LinearConfig::new(2, 1).init(&device),
        };
        let settings = AdamSettings {
            lr: 0.1,
            beta1: 0.5,
            beta2: 0.9,
            eps: 1e-8,
            weight_decay: 0.01,
        };
        let mut adam = InnerAdam::new(settings);
        let x = Tensor::<2>::from_floats([[1.0, -2.0]], &device);
        let w0: Vec<f32> = model.linear.weight.val().into_data().try_to_vec().unwrap();

        // Expected, in f64: grad of sum(w x) w.r.t. w is x.
        let xs = [1.0f64, -2.0];
        let mut w: Vec<f64> = w0.iter().map(|&v| v as f64).collect();
        let (mut m, mut v) = (vec![0.0; 2], vec![0.0; 2]);
        for t in 1..=2 {
            for i in 0..2 {
                let g = xs[i] + 0.01 * w[i];
                m[i] = 0.5 * m[i] + 0.5 * g;
                v[i] = 0.9 * v[i] + 0.1 * g * g;
                let mh = m[i] / (1.0 - 0.5f64.powi(t));
                let denom = (v[i] / (1.0 - 0.9f64.powi(t))).sqrt() + 1e-8;
                w[i] -= 0.1 * mh / denom;
            }
            let grads = model.linear.forward(x.clone()).sum().backward();
            model = adam.step(model, &grads);
        }
        let got: Vec<f32> = model.linear.weight.val().into_data().try_to_vec().unwrap();
        for i in 0..2 {
            assert!((got[i] as f64 - w[i]).abs() < 1e-5, "{got:?} vs {w:?}");
        }
        assert_eq!(adam.state["linear.weight"].step, 2);
        assert!(model.linear.weight.val().is_require_grad());
    }
}
