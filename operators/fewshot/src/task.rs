//! Tasks as plain data, and their conversion to model tensors.
//!
//! A task is a few images of one object with the grasp-area mask of each (mask pixels > 0 are
//! foreground). The paper's split: support = images 0, 2, 4, 6, 8; query = the others (1, 3, 5,
//! 7 of its 9); on longer tasks, such as `gasflow dataset parts --images-per-task 19`, every even
//! image is support and every odd one query.

use burn::prelude::*;
use image::imageops::{self, FilterType};
use image::{GrayImage, RgbImage};
use rand::Rng;

use crate::error::FewshotError;

/// Which images of a task are support (adapted on) and which are query (predicted, scored).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Split {
    /// The paper's: support the even images (0, 2, 4, 6, 8 of a GAS task's 9), query the odd
    /// ones (1, 3, 5, 7).
    #[default]
    Paper,
    /// Support images 0..n, query the rest: the custom set (10 + 2), or GAS tasks at 8 shots
    /// (8 + 1), as the paper's tables count shots beyond five.
    First(usize),
}

/// One task: images and their masks, index by index.
#[derive(Debug, Clone)]
pub struct Task {
    /// A name for messages (task id, object name).
    pub name: String,
    /// RGB images.
    pub images: Vec<RgbImage>,
    /// Grasp-area masks, same size as the image of the same index; > 0 is foreground.
    pub masks: Vec<GrayImage>,
    /// Support / query split.
    pub split: Split,
}

impl Task {
    /// Checks counts, per-index sizes and that no mask is empty.
    pub fn validate(&self) -> Result<(), FewshotError> {
        if self.images.is_empty() {
            return Err(FewshotError::NoImages {
                task: self.name.clone(),
            });
        }
        if self.images.len() != self.masks.len() {
            return Err(FewshotError::CountMismatch {
                task: self.name.clone(),
                images: self.images.len(),
                masks: self.masks.len(),
            });
        }
        for (index, (image, mask)) in self.images.iter().zip(&self.masks).enumerate() {
            check_pair(&self.name, index, image, mask)?;
        }
        Ok(())
    }

    /// Support indices present in this task (by its [`Split`]).
    pub fn support_indices(&self) -> Vec<usize> {
        let n = self.images.len();
        match self.split {
            Split::Paper => (0..n).step_by(2).collect(),
            Split::First(k) => (0..k.min(n)).collect(),
        }
    }

    /// Query indices: every image that is not a support image.
    pub fn query_indices(&self) -> Vec<usize> {
        let n = self.images.len();
        match self.split {
            Split::Paper => (1..n).step_by(2).collect(),
            Split::First(k) => (k.min(n)..n).collect(),
        }
    }
}

/// Checks that a mask has its image's size and at least one foreground pixel.
pub fn check_pair(
    task: &str,
    index: usize,
    image: &RgbImage,
    mask: &GrayImage,
) -> Result<(), FewshotError> {
    if image.dimensions() != mask.dimensions() {
        return Err(FewshotError::SizeMismatch {
            task: task.to_string(),
            what: format!("mask {index}"),
            expected_w: image.width(),
            expected_h: image.height(),
            got_w: mask.width(),
            got_h: mask.height(),
        });
    }
    if image.width() == 0 || image.height() == 0 {
        return Err(FewshotError::SizeMismatch {
            task: task.to_string(),
            what: format!("image {index}"),
            expected_w: 1,
            expected_h: 1,
            got_w: image.width(),
            got_h: image.height(),
        });
    }
    if !mask.as_raw().iter().any(|&v| v > 0) {
        return Err(FewshotError::EmptyMask {
            task: task.to_string(),
            index,
        });
    }
    Ok(())
}

/// Resize an image to `size x size` (bicubic, as the reference) unless it already is.
pub fn resize_image(image: &RgbImage, size: u32) -> RgbImage {
    if image.dimensions() == (size, size) {
        image.clone()
    } else {
        imageops::resize(image, size, size, FilterType::CatmullRom)
    }
}

/// Resize a mask to `size x size` (nearest, as the reference) unless it already is.
pub fn resize_mask(mask: &GrayImage, size: u32) -> GrayImage {
    if mask.dimensions() == (size, size) {
        mask.clone()
    } else {
        imageops::resize(mask, size, size, FilterType::Nearest)
    }
}

/// The sides of a `width x height` image resized to `target_width` (aspect kept), each rounded
/// to a multiple of `multiple` and at least one: the U-Net halves its input `depth` times.
pub fn scaled_dims(width: u32, height: u32, target_width: f64, multiple: u32) -> (u32, u32) {
    let scale = target_width / width as f64;
    let side = |v: u32| ((v as f64 * scale / multiple as f64).round() as u32).max(1) * multiple;
    (side(width), side(height))
}

/// The training pairs of the fixed-scale input (`input_width`): each pair resized to
/// `target_width` (aspect kept, sides a multiple of `multiple`), then `per_image` square crops
/// of side `size` (the scaled image's shorter side when that is less). Crops 0, 2, 4, ... are
/// centred near a random pixel of the mask (within a quarter of the side), crops 1, 3, ... lie
/// anywhere, so the model sees the part and the rest of the scene at the scale it will
/// predict at.
pub fn scaled_crops(
    images: &[RgbImage],
    masks: &[GrayImage],
    target_width: f64,
    size: u32,
    per_image: usize,
    multiple: u32,
    rng: &mut impl Rng,
) -> (Vec<RgbImage>, Vec<GrayImage>) {
    let mut out_images = Vec::with_capacity(images.len() * per_image);
    let mut out_masks = Vec::with_capacity(images.len() * per_image);
    for (image, mask) in images.iter().zip(masks) {
        let (w, h) = scaled_dims(image.width(), image.height(), target_width, multiple);
        let image = imageops::resize(image, w, h, FilterType::CatmullRom);
        // Where the part lies, from the full-size mask (a thin part may vanish when scaled).
        let (fx, fy) = (
            w as f64 / mask.width() as f64,
            h as f64 / mask.height() as f64,
        );
        let part: Vec<(u32, u32)> = mask
            .enumerate_pixels()
            .filter(|p| p.2.0[0] > 0)
            .map(|(x, y, _)| {
                (
                    ((x as f64 + 0.5) * fx) as u32,
                    ((y as f64 + 0.5) * fy) as u32,
                )
            })
            .collect();
        let mask = imageops::resize(mask, w, h, FilterType::Nearest);
        let side = size.min(w).min(h);
        let origin = |centre: u32, extent: u32, rng: &mut dyn rand::RngCore| -> u32 {
            let jitter = rng.random_range(-(side as i64) / 4..=(side as i64) / 4);
            (centre as i64 + jitter - side as i64 / 2).clamp(0, (extent - side) as i64) as u32
        };
        for k in 0..per_image {
            let (x0, y0) = if k % 2 == 0 && !part.is_empty() {
                let (cx, cy) = part[rng.random_range(0..part.len())];
                (origin(cx, w, rng), origin(cy, h, rng))
            } else {
                (
                    rng.random_range(0..=w - side),
                    rng.random_range(0..=h - side),
                )
            };
            out_images.push(imageops::crop_imm(&image, x0, y0, side, side).to_image());
            out_masks.push(imageops::crop_imm(&mask, x0, y0, side, side).to_image());
        }
    }
    (out_images, out_masks)
}

/// Images (all `size x size`) as one tensor, RGB scaled to `[0, 1]`.
///
/// # Shapes
/// - output `[images.len(), 3, size, size]`
pub fn images_tensor(images: &[RgbImage], device: &Device) -> Tensor<4> {
    let (w, h) = images[0].dimensions();
    let (w, h) = (w as usize, h as usize);
    let mut data = Vec::with_capacity(images.len() * 3 * w * h);
    for image in images {
        assert_eq!(
            image.dimensions(),
            (w as u32, h as u32),
            "images of one batch share a size"
        );
        let raw = image.as_raw();
        for c in 0..3 {
            data.extend(raw[c..].iter().step_by(3).map(|&v| v as f32 / 255.0));
        }
    }
    Tensor::from_data(TensorData::new(data, [images.len(), 3, h, w]), device)
}

/// Masks (all one size) as one tensor of 0 / 1.
///
/// # Shapes
/// - output `[masks.len(), 1, h, w]`
pub fn masks_tensor(masks: &[GrayImage], device: &Device) -> Tensor<4> {
    let (w, h) = masks[0].dimensions();
    let mut data = Vec::with_capacity(masks.len() * (w * h) as usize);
    for mask in masks {
        assert_eq!(mask.dimensions(), (w, h), "masks of one batch share a size");
        data.extend(
            mask.as_raw()
                .iter()
                .map(|&v| if v > 0 { 1.0f32 } else { 0.0 }),
        );
    }
    Tensor::from_data(
        TensorData::new(data, [masks.len(), 1, h as usize, w as usize]),
        device,
    )
}

/// A set of image / mask pairs resized to the model's input size, as tensors on one device.
#[derive(Debug, Clone)]
pub struct TensorSet {
    /// `[n, 3, size, size]`, RGB in `[0, 1]`.
    pub images: Tensor<4>,
    /// `[n, 1, size, size]`, 0 / 1.
    pub masks: Tensor<4>,
}

impl TensorSet {
    /// Resize and convert pairs (already validated).
    pub fn new(images: &[RgbImage], masks: &[GrayImage], size: u32, device: &Device) -> Self {
        let images: Vec<_> = images.iter().map(|i| resize_image(i, size)).collect();
        let masks: Vec<_> = masks.iter().map(|m| resize_mask(m, size)).collect();
        Self {
            images: images_tensor(&images, device),
            masks: masks_tensor(&masks, device),
        }
    }

    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.images.dims()[0]
    }

    /// True when there is no pair.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The pairs at `indices` (repeats allowed), as one batch.
    pub fn batch(&self, indices: &[usize]) -> (Tensor<4>, Tensor<4>) {
        let device = self.images.device();
        let idx: Vec<i64> = indices.iter().map(|&i| i as i64).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [indices.len()]), &device);
        (
            self.images.clone().select(0, idx.clone()),
            self.masks.clone().select(0, idx),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Luma, Rgb};

    fn task(n: usize) -> Task {
        let mut mask = GrayImage::new(4, 4);
        mask.put_pixel(1, 1, Luma([255]));
        Task {
            name: "t".into(),
            images: vec![RgbImage::from_pixel(4, 4, Rgb([10, 20, 30])); n],
            masks: vec![mask; n],
            split: Split::Paper,
        }
    }

    #[test]
    fn scaled_crops_keep_the_scale_and_find_the_part() {
        use rand::SeedableRng;
        assert_eq!(scaled_dims(640, 360, 256.0, 16), (256, 144));
        assert_eq!(scaled_dims(1280, 720, 256.0, 16), (256, 144));
        assert_eq!(
            scaled_dims(10, 10, 0.1, 16),
            (16, 16),
            "at least one multiple"
        );
        // A 2x2 part in the corner of a 200x100 frame; at width 100 the frame is 100x48 (x16).
        let image = RgbImage::from_fn(200, 100, |x, y| Rgb([x as u8, y as u8, 0]));
        let mut mask = GrayImage::new(200, 100);
        for (x, y) in [(190, 4), (191, 4), (190, 5), (191, 5)] {
            mask.put_pixel(x, y, Luma([255]));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (ims, ms) = scaled_crops(
            &[image.clone()],
            &[mask.clone()],
            100.0,
            32,
            6,
            16,
            &mut rng,
        );
        assert_eq!(ims.len(), 6);
        assert!(
            ims.iter()
                .chain(std::iter::once(&ims[0]))
                .all(|i| i.dimensions() == (32, 32))
        );
        for (k, m) in ms.iter().enumerate() {
            assert_eq!(m.dimensions(), (32, 32));
            if k % 2 == 0 {
                // Crops around the part hold it, even where nearest-neighbour scaling keeps
                // only one of its pixels.
                assert!(
                    m.as_raw().iter().any(|&v| v > 0),
                    "crop {k} misses the part"
                );
            }
        }
        // The crop side shrinks to the scaled frame's shorter side.
        let (ims, _) = scaled_crops(&[image], &[mask], 100.0, 64, 1, 16, &mut rng);
        assert_eq!(ims[0].dimensions(), (48, 48));
    }

    #[test]
    fn paper_split_of_nine_ten_and_nineteen_images() {
        assert_eq!(task(9).support_indices(), vec![0, 2, 4, 6, 8]);
        assert_eq!(task(9).query_indices(), vec![1, 3, 5, 7]);
        assert_eq!(task(10).query_indices(), vec![1, 3, 5, 7, 9]);
        assert_eq!(task(3).support_indices(), vec![0, 2]);
        // Longer tasks (part tasks of 19 images): every even image support, every odd one query.
        assert_eq!(
            task(19).support_indices(),
            (0..19).step_by(2).collect::<Vec<_>>()
        );
        assert_eq!(
            task(19).query_indices(),
            (1..19).step_by(2).collect::<Vec<_>>()
        );
    }

    #[test]
    fn first_n_split_of_the_custom_set_and_gas_at_eight_shots() {
        let custom = Task {
            split: Split::First(10),
            ..task(12)
        };
        assert_eq!(custom.support_indices(), (0..10).collect::<Vec<_>>());
        assert_eq!(custom.query_indices(), vec![10, 11]);
        let gas = Task {
            split: Split::First(8),
            ..task(9)
        };
        assert_eq!(gas.query_indices(), vec![8]);
        let short = Task {
            split: Split::First(10),
            ..task(4)
        };
        assert_eq!(short.support_indices(), vec![0, 1, 2, 3]);
        assert!(short.query_indices().is_empty());
    }

    #[test]
    fn validation_names_the_problem() {
        let mut t = task(3);
        t.masks[2] = GrayImage::new(4, 4);
        assert!(matches!(
            t.validate(),
            Err(FewshotError::EmptyMask { index: 2, .. })
        ));
        let mut t = task(3);
        t.masks[1] = GrayImage::from_pixel(5, 4, Luma([1]));
        let err = t.validate().unwrap_err();
        assert!(
            err.to_string().contains("mask 1 is 5x4, expected 4x4"),
            "{err}"
        );
        let mut t = task(3);
        t.masks.pop();
        assert!(matches!(
            t.validate(),
            Err(FewshotError::CountMismatch {
                images: 3,
                masks: 2,
                ..
            })
        ));
    }

    #[test]
    fn tensors_are_channel_first_and_binary() {
        let device = Device::flex();
        let t = task(2);
        let set = TensorSet::new(&t.images, &t.masks, 4, &device);
        assert_eq!(set.images.dims(), [2, 3, 4, 4]);
        let px = set
            .images
            .clone()
            .slice([0..1, 1..2, 0..1, 0..1])
            .into_scalar::<f32>();
        assert!((px - 20.0 / 255.0).abs() < 1e-6);
        assert_eq!(set.masks.clone().sum().into_scalar::<f32>(), 2.0);
        let (x, y) = set.batch(&[1, 1, 0]);
        assert_eq!(x.dims(), [3, 3, 4, 4]);
        assert_eq!(y.dims(), [3, 1, 4, 4]);
    }
}
