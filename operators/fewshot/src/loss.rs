//! Segmentation losses: mean binary cross-entropy with logits, plus the paper's Dice term.

use burn::prelude::*;
use burn::tensor::activation::sigmoid;
use serde::{Deserialize, Serialize};

/// Which loss the inner loop minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Mean BCE with logits + Dice (the paper's best setting, Table 1).
    #[default]
    BceDice,
    /// Mean BCE with logits only (the paper's ablation).
    Bce,
}

/// Mean binary cross-entropy with logits, `max(x, 0) - x t + log(1 + exp(-|x|))` (stable).
///
/// # Shapes
/// - `logits`, `targets` `[batch, 1, h, w]` (targets in {0, 1}) -> `[1]`
pub fn bce_with_logits(logits: Tensor<4>, targets: Tensor<4>) -> Tensor<1> {
    let softplus_neg_abs = logits.clone().abs().neg().exp().log1p();
    (logits.clone().clamp_min(0.0) - logits * targets + softplus_neg_abs).mean()
}

/// Dice loss over the whole batch: `1 - (2 sum(p t) + 1) / (sum p + sum t + 1)`, `p = sigmoid(x)`.
///
/// # Shapes
/// - `logits`, `targets` `[batch, 1, h, w]` -> `[1]`
pub fn dice_loss(logits: Tensor<4>, targets: Tensor<4>) -> Tensor<1> {
    let p = sigmoid(logits);
    let intersection = (p.clone() * targets.clone()).sum();
    let union = p.sum() + targets.sum();
    intersection
        .mul_scalar(2.0)
        .add_scalar(1.0)
        .div(union.add_scalar(1.0))
        .neg()
        .add_scalar(1.0)
}

/// The configured loss.
///
/// # Shapes
/// - `logits`, `targets` `[batch, 1, h, w]` -> `[1]`
pub fn segmentation_loss(kind: LossKind, logits: Tensor<4>, targets: Tensor<4>) -> Tensor<1> {
    match kind {
        LossKind::Bce => bce_with_logits(logits, targets),
        LossKind::BceDice => {
            bce_with_logits(logits.clone(), targets.clone()) + dice_loss(logits, targets)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(values: &[f32], device: &Device) -> Tensor<4> {
        Tensor::<1>::from_floats(values, device).reshape([1, 1, 1, values.len()])
    }

    fn scalar(x: Tensor<1>) -> f32 {
        x.into_scalar::<f32>()
    }

    #[test]
    fn bce_matches_the_closed_form() {
        let device = Device::flex();
        let logits = [-3.0f32, -0.5, 0.0, 2.0, 40.0, -40.0];
        let targets = [0.0f32, 1.0, 1.0, 0.0, 1.0, 0.0];
        let expected: f32 = logits
            .iter()
            .zip(targets)
            .map(|(&x, y)| {
                let p = 1.0 / (1.0 + (-x as f64).exp());
                let p = p.clamp(1e-30, 1.0 - 1e-16);
                -(y as f64 * p.ln() + (1.0 - y as f64) * (1.0 - p).ln()) as f32
            })
            .sum::<f32>()
            / logits.len() as f32;
        let got = scalar(bce_with_logits(t(&logits, &device), t(&targets, &device)));
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    }

    #[test]
    fn dice_is_zero_for_a_perfect_prediction_and_near_one_for_the_opposite() {
        let device = Device::flex();
        let targets = [1.0f32, 0.0, 1.0, 0.0];
        let perfect = [50.0f32, -50.0, 50.0, -50.0];
        let opposite = [-50.0f32, 50.0, -50.0, 50.0];
        assert!(scalar(dice_loss(t(&perfect, &device), t(&targets, &device))) < 1e-5);
        // 1 - 1 / (2 + 2 + 1) = 0.8
        let d = scalar(dice_loss(t(&opposite, &device), t(&targets, &device)));
        assert!((d - 0.8).abs() < 1e-5, "{d}");
        let both = scalar(segmentation_loss(
            LossKind::BceDice,
            t(&opposite, &device),
            t(&targets, &device),
        ));
        let bce = scalar(segmentation_loss(
            LossKind::Bce,
            t(&opposite, &device),
            t(&targets, &device),
        ));
        assert!((both - bce - 0.8).abs() < 1e-4);
    }

    #[test]
    fn loss_kinds_read_from_json() {
        assert_eq!(
            serde_json::from_str::<LossKind>("\"bce\"").unwrap(),
            LossKind::Bce
        );
        assert_eq!(
            serde_json::from_str::<LossKind>("\"bce_dice\"").unwrap(),
            LossKind::BceDice
        );
    }
}
