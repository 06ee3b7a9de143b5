//! A model's weights by module path: read them out, write them back, and Reptile's arithmetic.
//!
//! Paths (`downs.0.conv.conv1.weight`) are stable across processes, unlike burn's `ParamId`s,
//! so the same keys serve checkpoints and optimizer state. BatchNorm running statistics are
//! visited too by burn's visitors; [`Selection`] says whether they are included.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

use crate::model::is_running_stat;

/// Which float tensors of a module to take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Selection {
    /// Trainable parameters only (what Adam and Reptile touch).
    Parameters,
    /// Parameters and BatchNorm running statistics (what a checkpoint stores).
    All,
}

impl Selection {
    fn takes(self, path: &str) -> bool {
        self == Selection::All || !is_running_stat(path)
    }
}

/// A tensor of a model that [`Weights::apply_to`] could not fill.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WeightProblem {
    #[error("no tensor `{path}`")]
    Missing { path: String },
    #[error("`{path}` has shape {has:?}, the model wants {wants:?}")]
    Shape {
        path: String,
        has: Vec<usize>,
        wants: Vec<usize>,
    },
}

/// Weights that do not fit a model: every selected tensor of the model without an entry of its
/// shape, in the model's order. Shows the first few.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}", first_few(problems))]
pub struct WeightsMismatch {
    pub problems: Vec<WeightProblem>,
}

/// Problems shown by [`WeightsMismatch`]'s message; the rest are counted.
const SHOWN_PROBLEMS: usize = 4;

fn first_few(problems: &[WeightProblem]) -> String {
    let mut message = problems
        .iter()
        .take(SHOWN_PROBLEMS)
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ");
    if problems.len() > SHOWN_PROBLEMS {
        message.push_str(&format!("; and {} more", problems.len() - SHOWN_PROBLEMS));
    }
    message
}

/// One tensor, flattened, on the device without autodiff, with its shape.
#[derive(Debug, Clone)]
pub struct Weight {
    /// The tensor's shape.
    pub shape: Vec<usize>,
    /// Its values, flattened (row-major).
    pub value: Tensor<1>,
}

/// Weights by module path.
#[derive(Debug, Clone, Default)]
pub struct Weights {
    /// Path -> weight, sorted by path.
    pub entries: BTreeMap<String, Weight>,
}

impl Weights {
    /// Read the selected tensors of `model` (detached, without autodiff).
    pub fn of<M: Module>(model: &M, selection: Selection) -> Self {
        struct Reader {
            path: Vec<String>,
            selection: Selection,
            out: BTreeMap<String, Weight>,
        }
        impl ModuleVisitor for Reader {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.path.push(name.to_string());
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.path.pop();
            }
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let path = self.path.join(".");
                if self.selection.takes(&path) {
                    let value = param.val().without_autodiff();
                    let shape = value.dims().to_vec();
                    let n = shape.iter().product::<usize>();
                    self.out.insert(
                        path,
                        Weight {
                            shape,
                            value: value.reshape([n]),
                        },
                    );
                }
            }
        }
        let mut reader = Reader {
            path: Vec::new(),
            selection,
            out: BTreeMap::new(),
        };
        model.visit(&mut reader);
        Self {
            entries: reader.out,
        }
    }

    /// Write these weights into `model`, path by path. Every selected tensor of the model must
    /// have an entry of its shape; the error lists those that do not.
    pub fn apply_to<M: Module>(
        &self,
        model: M,
        selection: Selection,
    ) -> Result<M, WeightsMismatch> {
        let mut writer = Writer {
            path: Vec::new(),
            selection,
            weights: self,
            problems: Vec::new(),
        };
        let model = model.map(&mut writer);
        if writer.problems.is_empty() {
            Ok(model)
        } else {
            Err(WeightsMismatch {
                problems: writer.problems,
            })
        }
    }

    /// Element-wise `self + other` (same paths and shapes).
    pub fn add(&self, other: &Weights) -> Weights {
        self.zip(other, |a, b| a + b)
    }

    /// Element-wise `self * factor`.
    pub fn scale(&self, factor: f64) -> Weights {
        let entries = self
            .entries
            .iter()
            .map(|(k, w)| {
                (
                    k.clone(),
                    Weight {
                        shape: w.shape.clone(),
                        value: w.value.clone().mul_scalar(factor),
                    },
                )
            })
            .collect();
        Weights { entries }
    }

    fn zip(&self, other: &Weights, f: impl Fn(Tensor<1>, Tensor<1>) -> Tensor<1>) -> Weights {
        let entries = self
            .entries
            .iter()
            .map(|(k, w)| {
                let o = other
                    .entries
                    .get(k)
                    .unwrap_or_else(|| panic!("weights without `{k}`"));
                (
                    k.clone(),
                    Weight {
                        shape: w.shape.clone(),
                        value: f(w.value.clone(), o.value.clone()),
                    },
                )
            })
            .collect();
        Weights { entries }
    }

    /// Number of scalars.
    pub fn num_elements(&self) -> usize {
        self.entries
            .values()
            .map(|w| w.shape.iter().product::<usize>())
            .sum()
    }
}

struct Writer<'a> {
    path: Vec<String>,
    selection: Selection,
    weights: &'a Weights,
    problems: Vec<WeightProblem>,
}

impl ModuleMapper for Writer<'_> {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.path.join(".");
        if !self.selection.takes(&path) {
            return param;
        }
        let (id, old, mapper) = param.consume();
        let dims = old.dims();
        let Some(weight) = self.weights.entries.get(&path) else {
            self.problems.push(WeightProblem::Missing { path });
            return Param::from_mapped_value(id, old, mapper);
        };
        if weight.shape != dims {
            self.problems.push(WeightProblem::Shape {
                path,
                has: weight.shape.clone(),
                wants: dims.to_vec(),
            });
            return Param::from_mapped_value(id, old, mapper);
        }
        let value = restore_like(&old, weight.value.clone().reshape(dims));
        Param::from_mapped_value(id, value, mapper)
    }
}

/// Give a freshly computed tensor (no autodiff) the autodiff association and `require_grad`
/// flag of the parameter it replaces, on that parameter's device.
pub(crate) fn restore_like<const D: usize>(old: &Tensor<D>, value: Tensor<D>) -> Tensor<D> {
    let device = old.device().without_autodiff();
    let mut value = value.without_autodiff().to_device(&device);
    if old.is_autodiff() {
        value = value.autodiff();
    }
    if old.is_require_grad() {
        value = value.require_grad();
    }
    value
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::UNetConfig;

    #[test]
    fn read_modify_write_round_trip() {
        let device = Device::flex().autodiff();
        let model = UNetConfig::new()
            .with_base_width(2)
            .with_depth(1)
            .init(&device);
        let params = Weights::of(&model, Selection::Parameters);
        let all = Weights::of(&model, Selection::All);
        assert!(all.entries.len() > params.entries.len());
        assert!(params.entries.keys().all(|k| !is_running_stat(k)));
        assert!(
            params.entries.contains_key("downs.0.conv.conv1.weight"),
            "{:?}",
            params.entries.keys()
        );

        let doubled = params.scale(2.0);
        let model = doubled.apply_to(model, Selection::Parameters).unwrap();
        let back = Weights::of(&model, Selection::Parameters);
        let a = params.entries["outc.weight"]
            .value
            .clone()
            .mul_scalar(2.0)
            .into_data();
        back.entries["outc.weight"]
            .value
            .clone()
            .into_data()
            .assert_eq(&a, true);
        // Parameters stay trainable leaves on the autodiff device.
        struct Check(bool);
        impl ModuleVisitor for Check {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                self.0 &= p.val().is_autodiff();
            }
        }
        let mut check = Check(true);
        model.visit(&mut check);
        assert!(check.0);
    }

    #[test]
    fn shape_mismatch_is_reported() {
        let device = Device::flex().autodiff();
        let small = UNetConfig::new()
            .with_base_width(2)
            .with_depth(1)
            .init(&device);
        let other = UNetConfig::new()
            .with_base_width(3)
            .with_depth(1)
            .init(&device);
        let err = Weights::of(&small, Selection::All)
            .apply_to(other, Selection::All)
            .unwrap_err();
        assert!(
            matches!(&err.problems[0], WeightProblem::Shape { .. }),
            "{err}"
        );
        assert!(err.to_string().contains("has shape"), "{err}");
        assert!(err.to_string().ends_with(" more"), "{err}");
    }
}
