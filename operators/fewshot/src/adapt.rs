//! Test time: adapt a meta-initialisation to a few support pairs, predict new images, score
//! tasks (IoU per query image, mean per task, with and without outlier elimination).

use std::path::Path;

use burn::prelude::*;
use burn::tensor::activation::sigmoid;
use image::imageops::{self, FilterType};
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::InnerAdam;
use crate::error::FewshotError;
use crate::loss::LossKind;
use crate::model::UNet;
use crate::outlier::{MIN_FRACTION_OF_LARGEST, eliminate_outliers, iou, threshold};
use crate::reptile::{ReptileConfig, inner_loop};
use crate::task::{Task, TensorSet, check_pair, images_tensor, scaled_crops, scaled_dims};
use crate::tuning::StepsChoice;

/// Adaptation settings; defaults are the paper's test time (60 steps, batch 5, 360 px input,
/// BCE + Dice, probability threshold 0.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptConfig {
    /// Adam steps on the support set.
    pub steps: usize,
    /// Support pairs per step, drawn with replacement.
    pub inner_batch: usize,
    /// Side of the square model input, pixels (with `input_width`: the side of the crops
    /// adapted on).
    pub image_size: u32,
    /// The run's fixed-scale input (`ReptileConfig::input_width`; 0: the paper's square
    /// resize).
    pub input_width: u32,
    /// Crops per support image when `input_width` is on.
    pub crops_per_image: usize,
    /// Loss of the adaptation.
    pub loss: LossKind,
    /// Foreground where the probability is at least this (the reference thresholds raw logits
    /// at 0.5; we threshold the probability, as REFERENCE §1 asks).
    pub threshold: f32,
    /// Seed of the support-batch draws.
    pub seed: u64,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        Self {
            steps: 60,
            inner_batch: 5,
            image_size: 360,
            input_width: 0,
            crops_per_image: 4,
            loss: LossKind::BceDice,
            threshold: 0.5,
            seed: 0,
        }
    }
}

impl AdaptConfig {
    /// Test-time settings of a run (`inner_steps_test`, `test_image_size`, its loss).
    pub fn test_of(r: &ReptileConfig) -> Self {
        Self {
            steps: r.inner_steps_test,
            inner_batch: r.inner_batch,
            image_size: r.test_image_size,
            input_width: r.input_width,
            crops_per_image: r.crops_per_image,
            loss: r.loss,
            ..Self::default()
        }
    }

    /// Validation settings of a run (`inner_steps_val`, training `image_size`).
    pub fn validation_of(r: &ReptileConfig) -> Self {
        Self {
            steps: r.inner_steps_val,
            image_size: r.image_size,
            ..Self::test_of(r)
        }
    }
}

/// A predicted mask at the input image's size.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Foreground probability per pixel, row-major, `width x height`.
    pub probability: Vec<f32>,
    /// 255 where `probability >= threshold`, else 0.
    pub mask: GrayImage,
}

/// A model adapted to one task.
#[derive(Clone)]
pub struct AdaptedModel {
    /// The adapted U-Net (on an autodiff device: BatchNorm uses batch statistics).
    pub model: UNet,
    /// Model input side, pixels (unused with `input_width`).
    pub image_size: u32,
    /// Fixed-scale input: predict on the whole image resized to this width (0: square resize).
    pub input_width: u32,
    /// Probability threshold.
    pub threshold: f32,
    /// The inner Adam after adaptation (its state may seed a re-adaptation).
    pub adam: InnerAdam,
    /// Loss of the last adaptation step (NaN after 0 steps).
    pub last_loss: f32,
    /// Adaptation steps taken.
    pub steps: usize,
}

/// Adapt `meta` to the support pairs with `config.steps` Adam steps, starting from `adam`
/// (the checkpoint's carried state, as the reference does, or a fresh one).
pub fn adapt(
    meta: &UNet,
    mut adam: InnerAdam,
    images: &[RgbImage],
    masks: &[GrayImage],
    config: &AdaptConfig,
    device: &Device,
) -> Result<AdaptedModel, FewshotError> {
    let task = "support set";
    if images.is_empty() {
        return Err(FewshotError::NoImages { task: task.into() });
    }
    if images.len() != masks.len() {
        return Err(FewshotError::CountMismatch {
            task: task.into(),
            images: images.len(),
            masks: masks.len(),
        });
    }
    for (i, (image, mask)) in images.iter().zip(masks).enumerate() {
        check_pair(task, i, image, mask)?;
    }
    if config.inner_batch == 0 || config.image_size < (1 << meta.depth()) {
        return Err(FewshotError::InvalidConfig(format!(
            "adaptation needs inner_batch >= 1 and image_size >= {} (got {} and {})",
            1 << meta.depth(),
            config.inner_batch,
            config.image_size
        )));
    }
    let device = device.clone().autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let set = if config.input_width > 0 {
        let (images, masks) = scaled_crops(
            images,
            masks,
            config.input_width as f64,
            config.image_size,
            config.crops_per_image.max(1),
            1 << meta.depth(),
            &mut rng,
        );
        TensorSet::new(&images, &masks, config.image_size, &device)
    } else {
        TensorSet::new(images, masks, config.image_size, &device)
    };
    let result = inner_loop(
        meta.clone(),
        &mut adam,
        &set,
        config.steps,
        config.inner_batch,
        config.loss,
        &mut rng,
    );
    Ok(AdaptedModel {
        model: result.model,
        image_size: config.image_size,
        input_width: config.input_width,
        threshold: config.threshold,
        adam,
        last_loss: result.last_loss,
        steps: config.steps,
    })
}

/// A meta-checkpoint loaded for test time: the model, its carried inner Adam, the run's
/// test-time settings, and the steps `gasflow tune` chose per shot count (`adaptation.json`).
/// What `fewshot/segment` and `gasflow demo` adapt from.
pub struct MetaModel {
    pub model: UNet,
    pub adam: InnerAdam,
    pub config: AdaptConfig,
    /// Steps per shot count, unless fixed steps were asked for.
    pub steps_by_shots: Option<StepsChoice>,
    pub device: Device,
}

impl MetaModel {
    /// Load `checkpoint` (a file or a run directory) with the run's test-time settings;
    /// `steps` fixes the adaptation steps (else the tuned choice, else the run's), `image_size`
    /// the model input side.
    pub fn load(
        checkpoint: &Path,
        steps: Option<usize>,
        image_size: Option<u32>,
        device: Device,
    ) -> Result<Self, FewshotError> {
        let loaded = crate::checkpoint::load(checkpoint, &device)?;
        let mut config = AdaptConfig::test_of(&loaded.config.reptile);
        config.steps = steps.unwrap_or(config.steps);
        config.image_size = image_size.unwrap_or(config.image_size);
        let steps_by_shots = match steps {
            Some(_) => None,
            None => StepsChoice::load(checkpoint)?,
        };
        Ok(Self {
            model: loaded.model,
            adam: loaded.adam,
            config,
            steps_by_shots,
            device,
        })
    }

    /// Adapt to the support pairs, with the steps chosen for their number.
    pub fn adapt(
        &self,
        images: &[RgbImage],
        masks: &[GrayImage],
    ) -> Result<AdaptedModel, FewshotError> {
        let mut config = self.config.clone();
        if let Some(steps) = self
            .steps_by_shots
            .as_ref()
            .and_then(|c| c.steps_for(images.len()))
        {
            config.steps = steps;
        }
        adapt(
            &self.model,
            self.adam.clone(),
            images,
            masks,
            &config,
            &self.device,
        )
    }
}

impl AdaptedModel {
    /// Predict all `images` in one batch (BatchNorm normalises with the batch's statistics, as
    /// the reference predicts its query set); outputs have each input's size.
    pub fn predict(&self, images: &[RgbImage]) -> Result<Vec<Prediction>, FewshotError> {
        if self.input_width > 0 {
            let multiple = 1 << self.model.depth();
            predict_at(&self.model, images, self.threshold, |w, h| {
                scaled_dims(w, h, self.input_width as f64, multiple)
            })
        } else {
            predict(&self.model, images, self.image_size, self.threshold)
        }
    }

    /// Predict one image alone, as `fewshot/segment` predicts each frame; with
    /// `outlier_elimination` the mask keeps only components of at least half the largest's
    /// area (the probability stays as predicted).
    pub fn predict_one(
        &self,
        image: RgbImage,
        outlier_elimination: bool,
    ) -> Result<Prediction, FewshotError> {
        let mut p = self.predict(&[image])?.remove(0);
        if outlier_elimination {
            p.mask = eliminate_outliers(&p.mask, MIN_FRACTION_OF_LARGEST);
        }
        Ok(p)
    }
}

/// Predict `images` with `model` at `image_size` (see [`AdaptedModel::predict`]).
pub fn predict(
    model: &UNet,
    images: &[RgbImage],
    image_size: u32,
    threshold_p: f32,
) -> Result<Vec<Prediction>, FewshotError> {
    predict_at(model, images, threshold_p, |_, _| (image_size, image_size))
}

/// Predict `images` with `model`, each resized to `input(width, height)`; images that share
/// an input size form one batch (BatchNorm normalises with the batch's statistics). Outputs
/// have each image's own size.
pub fn predict_at(
    model: &UNet,
    images: &[RgbImage],
    threshold_p: f32,
    input: impl Fn(u32, u32) -> (u32, u32),
) -> Result<Vec<Prediction>, FewshotError> {
    if let Some(i) = images
        .iter()
        .position(|im| im.width() == 0 || im.height() == 0)
    {
        return Err(FewshotError::SizeMismatch {
            task: "prediction".into(),
            what: format!("image {i}"),
            expected_w: 1,
            expected_h: 1,
            got_w: images[i].width(),
            got_h: images[i].height(),
        });
    }
    let device = model_device(model).autodiff();
    // Parameters that require gradients would make every forward build an autodiff graph that
    // holds each layer's activations and that nothing frees without a backward pass (about
    // 220 MiB a 360 x 360 frame at base 16, kept for good). The input stays on the autodiff
    // device, so BatchNorm still normalises with the batch's statistics.
    let model = model.clone().no_grad();
    let dims: Vec<(u32, u32)> = images
        .iter()
        .map(|im| input(im.width(), im.height()))
        .collect();
    let mut out: Vec<Option<Prediction>> = vec![None; images.len()];
    for i in 0..images.len() {
        if out[i].is_some() {
            continue;
        }
        let (w, h) = dims[i];
        let batch: Vec<usize> = (i..images.len()).filter(|&j| dims[j] == (w, h)).collect();
        let resized: Vec<RgbImage> = batch
            .iter()
            .map(|&j| {
                let im = &images[j];
                if im.dimensions() == (w, h) {
                    im.clone()
                } else {
                    imageops::resize(im, w, h, FilterType::CatmullRom)
                }
            })
            .collect();
        let x = images_tensor(&resized, &device);
        let p = sigmoid(model.forward(x)).without_autodiff();
        let values: Vec<f32> = p.into_data().try_to_vec().expect("f32 probabilities");
        let plane = (w * h) as usize;
        for (k, &j) in batch.iter().enumerate() {
            let im = &images[j];
            let small: ImageBuffer<Luma<f32>, Vec<f32>> =
                ImageBuffer::from_raw(w, h, values[k * plane..(k + 1) * plane].to_vec())
                    .expect("plane size");
            let probability = if im.dimensions() == (w, h) {
                small.into_raw()
            } else {
                imageops::resize(&small, im.width(), im.height(), FilterType::Triangle)
                    .into_raw()
                    .into_iter()
                    .map(|v| v.clamp(0.0, 1.0))
                    .collect()
            };
            let mask = threshold(im.width(), im.height(), &probability, threshold_p);
            out[j] = Some(Prediction { probability, mask });
        }
    }
    Ok(out
        .into_iter()
        .map(|p| p.expect("every image predicted"))
        .collect())
}

fn model_device(model: &UNet) -> Device {
    use burn::module::Module;
    model
        .devices()
        .into_iter()
        .next()
        .unwrap_or_else(Device::flex)
}

/// Scores of one task at one number of shots.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TaskScore {
    /// Task name.
    pub task: String,
    /// Support images used.
    pub shots: usize,
    /// IoU per query image.
    pub ious: Vec<f64>,
    /// Mean IoU over the query images.
    pub miou: f64,
    /// IoU per query image after outlier elimination.
    pub ious_outlier_elim: Vec<f64>,
    /// Mean IoU after outlier elimination.
    pub miou_outlier_elim: f64,
}

/// Adapt on the first `shots` support images of `task` (0, 2, 4, ...), predict its query
/// images, score them against their masks.
pub fn evaluate_task(
    meta: &UNet,
    adam: &InnerAdam,
    task: &Task,
    shots: usize,
    config: &AdaptConfig,
    device: &Device,
) -> Result<TaskScore, FewshotError> {
    evaluate_task_predictions(meta, adam, task, shots, config, device).map(|(score, _)| score)
}

/// [`evaluate_task`], also returning the predictions of the query images (in
/// `task.query_indices()` order).
pub fn evaluate_task_predictions(
    meta: &UNet,
    adam: &InnerAdam,
    task: &Task,
    shots: usize,
    config: &AdaptConfig,
    device: &Device,
) -> Result<(TaskScore, Vec<Prediction>), FewshotError> {
    task.validate()?;
    let support = task.support_indices();
    if shots == 0 || support.len() < shots {
        return Err(FewshotError::NotEnoughImages {
            task: task.name.clone(),
            shots,
            available: support.len(),
        });
    }
    let query = task.query_indices();
    if query.is_empty() {
        return Err(FewshotError::NoImages {
            task: format!("{} (query set)", task.name),
        });
    }
    let pick = |idx: &[usize]| -> (Vec<RgbImage>, Vec<GrayImage>) {
        (
            idx.iter().map(|&i| task.images[i].clone()).collect(),
            idx.iter().map(|&i| task.masks[i].clone()).collect(),
        )
    };
    let (si, sm) = pick(&support[..shots]);
    let (qi, qm) = pick(&query);
    let adapted = adapt(meta, adam.clone(), &si, &sm, config, device)?;
    let predictions = adapted.predict(&qi)?;
    let ious: Vec<f64> = predictions
        .iter()
        .zip(&qm)
        .map(|(p, m)| iou(&p.mask, m))
        .collect();
    let ious_elim: Vec<f64> = predictions
        .iter()
        .zip(&qm)
        .map(|(p, m)| iou(&eliminate_outliers(&p.mask, MIN_FRACTION_OF_LARGEST), m))
        .collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let score = TaskScore {
        task: task.name.clone(),
        shots,
        miou: mean(&ious),
        miou_outlier_elim: mean(&ious_elim),
        ious,
        ious_outlier_elim: ious_elim,
    };
    Ok((score, predictions))
}

/// Mean of the tasks' mIoU (`outlier_elim` picks which), the paper's figure.
pub fn mean_miou(scores: &[TaskScore], outlier_elim: bool) -> f64 {
    if scores.is_empty() {
        return f64::NAN;
    }
    scores
        .iter()
        .map(|s| {
            if outlier_elim {
                s.miou_outlier_elim
            } else {
                s.miou
            }
        })
        .sum::<f64>()
        / scores.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::adam::AdamSettings;
    use crate::model::UNetConfig;
    use crate::synthetic::{SyntheticTasks, generate_tasks};
    use image::Rgb;

    fn small() -> (UNet, Device) {
        let device = Device::flex().autodiff();
        (
            UNetConfig::new()
                .with_base_width(2)
                .with_depth(2)
                .init(&device),
            device,
        )
    }

    #[test]
    fn bad_support_sets_are_refused_clearly() {
        let (model, device) = small();
        let task = &generate_tasks(
            &SyntheticTasks {
                tasks: 1,
                images_per_task: 4,
                size: 16,
            },
            0,
        )[0];
        let adam = InnerAdam::new(AdamSettings::default());
        let config = AdaptConfig {
            steps: 1,
            image_size: 16,
            ..Default::default()
        };
        let err = evaluate_task(&model, &adam, task, 5, &config, &device).unwrap_err();
        assert!(
            matches!(
                err,
                FewshotError::NotEnoughImages {
                    shots: 5,
                    available: 2,
                    ..
                }
            ),
            "{err}"
        );
        let mut empty = task.masks[..1].to_vec();
        empty[0] = GrayImage::new(16, 16);
        let err = adapt(
            &model,
            adam.clone(),
            &task.images[..1],
            &empty,
            &config,
            &device,
        )
        .err()
        .unwrap();
        assert!(
            matches!(err, FewshotError::EmptyMask { index: 0, .. }),
            "{err}"
        );
        let wrong = vec![GrayImage::from_pixel(15, 16, Luma([255]))];
        let err = adapt(
            &model,
            adam.clone(),
            &task.images[..1],
            &wrong,
            &config,
            &device,
        )
        .err()
        .unwrap();
        assert!(err.to_string().contains("15x16, expected 16x16"), "{err}");
        let err = adapt(&model, adam, &[], &[], &config, &device)
            .err()
            .unwrap();
        assert!(matches!(err, FewshotError::NoImages { .. }), "{err}");
    }

    #[test]
    fn predictions_have_the_input_size() {
        let (model, device) = small();
        let task = &generate_tasks(
            &SyntheticTasks {
                tasks: 1,
                images_per_task: 3,
                size: 20,
            },
            0,
        )[0];
        let config = AdaptConfig {
            steps: 2,
            image_size: 16,
            ..Default::default()
        };
        let adapted = adapt(
            &model,
            InnerAdam::new(AdamSettings::default()),
            &task.images,
            &task.masks,
            &config,
            &device,
        )
        .unwrap();
        let out = adapted.predict(&task.images[..2]).unwrap();
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].mask.dimensions(), (20, 20));
        assert_eq!(out[0].probability.len(), 400);
        assert!(out[0].probability.iter().all(|p| (0.0..=1.0).contains(p)));
    }

    #[test]
    fn fixed_scale_predicts_the_whole_scaled_frame() {
        let (model, device) = small();
        // 40x24 frames at width 20: 20x12 inputs (multiples of 4 for depth 2), 8 px crops.
        let frames: Vec<RgbImage> = (0..3)
            .map(|i| RgbImage::from_fn(40, 24, |x, y| Rgb([(x * 6) as u8, (y * 10) as u8, i * 80])))
            .collect();
        let masks: Vec<GrayImage> = (0..3)
            .map(|_| {
                GrayImage::from_fn(40, 24, |x, y| Luma([if x > 30 && y < 6 { 255 } else { 0 }]))
            })
            .collect();
        let config = AdaptConfig {
            steps: 2,
            image_size: 8,
            input_width: 20,
            crops_per_image: 2,
            ..Default::default()
        };
        let adapted = adapt(
            &model,
            InnerAdam::new(AdamSettings::default()),
            &frames,
            &masks,
            &config,
            &device,
        )
        .unwrap();
        assert_eq!(adapted.input_width, 20);
        // Two sizes in one call: each comes back at its own size.
        let other = RgbImage::from_pixel(24, 40, Rgb([9, 9, 9]));
        let out = adapted
            .predict(&[frames[0].clone(), other, frames[1].clone()])
            .unwrap();
        assert_eq!(out[0].mask.dimensions(), (40, 24));
        assert_eq!(out[1].mask.dimensions(), (24, 40));
        assert_eq!(out[2].probability.len(), 40 * 24);
        assert!(
            out.iter()
                .all(|p| p.probability.iter().all(|v| (0.0..=1.0).contains(v)))
        );
    }
}
