//! Augmentation of training support images (REFERENCE §1), plain Rust on `image` buffers.
//!
//! Per task, with probability `zoom_p`, a zoom: a square crop of half-size drawn from
//! `zoom_half_sizes` (pixels of the original image) around each image's mask centroid,
//! clamped to the image. Per image: horizontal and vertical flips (p 0.5 each), a rotation by
//! one of `rotations_deg` (nearest, fill 0, the same for the mask), a 3x3 Gaussian blur with
//! sigma in `blur_sigma`, and a colour jitter (brightness, contrast, saturation, hue as
//! torchvision's `ColorJitter`, in random order). The images are augmented once per visit of
//! the task, after the resize to the model's input size (the zoom before it).

use image::{GrayImage, Luma, Rgb, RgbImage, imageops};
use rand::Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

/// Augmentation settings; defaults are the paper's code.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Augment at all (the paper's ablation compares with and without).
    pub enabled: bool,
    /// Probability of a horizontal flip.
    pub hflip_p: f64,
    /// Probability of a vertical flip.
    pub vflip_p: f64,
    /// Rotation angles, degrees, one drawn per image.
    pub rotations_deg: Vec<f32>,
    /// Range of the 3x3 Gaussian blur's sigma, pixels.
    pub blur_sigma: [f32; 2],
    /// Colour jitter: brightness factor in `1 +- brightness`.
    pub brightness: f32,
    /// Contrast factor in `1 +- contrast`.
    pub contrast: f32,
    /// Saturation factor in `1 +- saturation`.
    pub saturation: f32,
    /// Hue shift in `+- hue` of the colour circle.
    pub hue: f32,
    /// Probability of a zoom, per task.
    pub zoom_p: f64,
    /// Half-sizes of the zoom crop, pixels of the original image.
    pub zoom_half_sizes: Vec<u32>,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            hflip_p: 0.5,
            vflip_p: 0.5,
            rotations_deg: vec![
                -90.0, -60.0, -45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0, 60.0, 90.0,
            ],
            blur_sigma: [0.1, 2.0],
            brightness: 0.45,
            contrast: 0.35,
            saturation: 0.35,
            hue: 0.3,
            zoom_p: 0.5,
            zoom_half_sizes: vec![64, 92, 128, 182, 256, 512],
        }
    }
}

/// The per-task zoom (see the module docs); pairs are returned unchanged without a zoom.
pub fn zoom_task(
    images: &[RgbImage],
    masks: &[GrayImage],
    config: &AugmentConfig,
    rng: &mut impl Rng,
) -> (Vec<RgbImage>, Vec<GrayImage>) {
    if !config.enabled
        || config.zoom_half_sizes.is_empty()
        || !rng.random_bool(config.zoom_p.clamp(0.0, 1.0))
    {
        return (images.to_vec(), masks.to_vec());
    }
    let half = config.zoom_half_sizes[rng.random_range(0..config.zoom_half_sizes.len())];
    images
        .iter()
        .zip(masks)
        .map(|(image, mask)| {
            let (w, h) = image.dimensions();
            let side = (2 * half).min(w).min(h).max(1);
            let (cx, cy) = centroid(mask).unwrap_or((w as f64 / 2.0, h as f64 / 2.0));
            let x0 = (cx - side as f64 / 2.0)
                .round()
                .clamp(0.0, (w - side) as f64) as u32;
            let y0 = (cy - side as f64 / 2.0)
                .round()
                .clamp(0.0, (h - side) as f64) as u32;
            (
                imageops::crop_imm(image, x0, y0, side, side).to_image(),
                imageops::crop_imm(mask, x0, y0, side, side).to_image(),
            )
        })
        .unzip()
}

fn centroid(mask: &GrayImage) -> Option<(f64, f64)> {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for (x, y, p) in mask.enumerate_pixels() {
        if p[0] > 0 {
            sx += x as f64;
            sy += y as f64;
            n += 1;
        }
    }
    (n > 0).then(|| (sx / n as f64, sy / n as f64))
}

/// Flips, rotation, blur and colour jitter of one pair (see the module docs).
pub fn augment_pair(
    image: &RgbImage,
    mask: &GrayImage,
    config: &AugmentConfig,
    rng: &mut impl Rng,
) -> (RgbImage, GrayImage) {
    if !config.enabled {
        return (image.clone(), mask.clone());
    }
    let (mut image, mut mask) = (image.clone(), mask.clone());
    if rng.random_bool(config.hflip_p.clamp(0.0, 1.0)) {
        image = imageops::flip_horizontal(&image);
        mask = imageops::flip_horizontal(&mask);
    }
    if rng.random_bool(config.vflip_p.clamp(0.0, 1.0)) {
        image = imageops::flip_vertical(&image);
        mask = imageops::flip_vertical(&mask);
    }
    if !config.rotations_deg.is_empty() {
        let angle = config.rotations_deg[rng.random_range(0..config.rotations_deg.len())];
        if angle != 0.0 {
            image = rotate_nearest(&image, angle, Rgb([0, 0, 0]));
            mask = rotate_nearest(&mask, angle, Luma([0]));
        }
    }
    let [lo, hi] = config.blur_sigma;
    if hi > 0.0 {
        let sigma = if hi > lo {
            rng.random_range(lo..hi)
        } else {
            hi
        };
        image = blur3(&image, sigma);
    }
    jitter(&mut image, config, rng);
    (image, mask)
}

/// Rotate about the centre by `angle_deg` (counter-clockwise), nearest neighbour, `fill`
/// outside.
fn rotate_nearest<P: image::Pixel + 'static>(
    image: &image::ImageBuffer<P, Vec<P::Subpixel>>,
    angle_deg: f32,
    fill: P,
) -> image::ImageBuffer<P, Vec<P::Subpixel>> {
    let (w, h) = image.dimensions();
    let (s, c) = (angle_deg.to_radians() as f64).sin_cos();
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    image::ImageBuffer::from_fn(w, h, |x, y| {
        // Inverse map: output pixel -> source pixel (y axis points down).
        let (dx, dy) = (x as f64 - cx, y as f64 - cy);
        let sx = c * dx - s * dy + cx;
        let sy = s * dx + c * dy + cy;
        let (ix, iy) = (sx.round(), sy.round());
        if ix >= 0.0 && iy >= 0.0 && ix < w as f64 && iy < h as f64 {
            *image.get_pixel(ix as u32, iy as u32)
        } else {
            fill
        }
    })
}

/// 3x3 Gaussian blur, reflected borders.
fn blur3(image: &RgbImage, sigma: f32) -> RgbImage {
    let k1 = (-1.0 / (2.0 * sigma * sigma)).exp();
    let norm = 1.0 + 2.0 * k1;
    let k = [k1 / norm, 1.0 / norm, k1 / norm];
    let (w, h) = image.dimensions();
    let reflect = |i: i64, n: u32| -> u32 {
        let n = n as i64;
        if n == 1 {
            0
        } else if i < 0 {
            (-i) as u32
        } else if i >= n {
            (2 * n - 2 - i) as u32
        } else {
            i as u32
        }
    };
    let pass = |src: &image::ImageBuffer<Rgb<f32>, Vec<f32>>, horizontal: bool| {
        image::ImageBuffer::from_fn(w, h, |x, y| {
            let mut acc = [0.0f32; 3];
            for (j, kj) in k.iter().enumerate() {
                let o = j as i64 - 1;
                let (sx, sy) = if horizontal {
                    (reflect(x as i64 + o, w), y)
                } else {
                    (x, reflect(y as i64 + o, h))
                };
                let p = src.get_pixel(sx, sy);
                for ch in 0..3 {
                    acc[ch] += kj * p[ch];
                }
            }
            Rgb(acc)
        })
    };
    let src: image::ImageBuffer<Rgb<f32>, Vec<f32>> =
        image::ImageBuffer::from_fn(w, h, |x, y| Rgb(image.get_pixel(x, y).0.map(|v| v as f32)));
    let out = pass(&pass(&src, true), false);
    RgbImage::from_fn(w, h, |x, y| {
        Rgb(out
            .get_pixel(x, y)
            .0
            .map(|v| v.round().clamp(0.0, 255.0) as u8))
    })
}

fn gray(p: [f32; 3]) -> f32 {
    0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
}

/// torchvision `ColorJitter` semantics on [0, 255] values, the four in random order.
fn jitter(image: &mut RgbImage, config: &AugmentConfig, rng: &mut impl Rng) {
    let factor = |rng: &mut dyn rand::RngCore, amount: f32| {
        if amount > 0.0 {
            rng.random_range((1.0 - amount).max(0.0)..1.0 + amount)
        } else {
            1.0
        }
    };
    let brightness = factor(rng, config.brightness);
    let contrast = factor(rng, config.contrast);
    let saturation = factor(rng, config.saturation);
    let hue = if config.hue > 0.0 {
        rng.random_range(-config.hue..config.hue)
    } else {
        0.0
    };
    let mut order = [0u8, 1, 2, 3];
    order.shuffle(rng);
    let mut px: Vec<[f32; 3]> = image.pixels().map(|p| p.0.map(|v| v as f32)).collect();
    let clamp = |v: f32| v.clamp(0.0, 255.0);
    for op in order {
        match op {
            0 => px
                .iter_mut()
                .for_each(|p| *p = p.map(|v| clamp(v * brightness))),
            1 => {
                let mean = px.iter().map(|&p| gray(p)).sum::<f32>() / px.len().max(1) as f32;
                px.iter_mut()
                    .for_each(|p| *p = p.map(|v| clamp(mean + (v - mean) * contrast)));
            }
            2 => px.iter_mut().for_each(|p| {
                let g = gray(*p);
                *p = p.map(|v| clamp(g + (v - g) * saturation));
            }),
            _ => {
                if hue != 0.0 {
                    px.iter_mut().for_each(|p| *p = shift_hue(*p, hue));
                }
            }
        }
    }
    for (dst, p) in image.pixels_mut().zip(px) {
        *dst = Rgb(p.map(|v| v.round() as u8));
    }
}

/// Shift the hue by `shift` of the colour circle (HSV).
fn shift_hue([r, g, b]: [f32; 3], shift: f32) -> [f32; 3] {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    if delta <= 0.0 {
        return [r, g, b];
    }
    let h = if max == r {
        ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        (b - r) / delta + 2.0
    } else {
        (r - g) / delta + 4.0
    } / 6.0;
    let h = (h + shift).rem_euclid(1.0) * 6.0;
    let (v, s) = (max, delta / max);
    let i = h.floor();
    let f = h - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i as i32 % 6 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn geometry_moves_image_and_mask_together() {
        // A mask that marks exactly the red pixels: after any augmentation the mask still
        // covers the (reddest) pixels it moved with.
        let mut image = RgbImage::from_pixel(24, 24, Rgb([0, 0, 200]));
        let mut mask = GrayImage::new(24, 24);
        for y in 3..9 {
            for x in 4..12 {
                image.put_pixel(x, y, Rgb([250, 0, 0]));
                mask.put_pixel(x, y, Luma([255]));
            }
        }
        let config = AugmentConfig {
            brightness: 0.0,
            contrast: 0.0,
            saturation: 0.0,
            hue: 0.0,
            blur_sigma: [0.0, 0.0],
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let (im, m) = augment_pair(&image, &mask, &config, &mut rng);
            for (p, mp) in im.pixels().zip(m.pixels()) {
                assert_eq!(mp[0] > 0, p[0] == 250, "mask and image moved apart");
            }
            assert!(m.pixels().any(|p| p[0] > 0));
        }
    }

    #[test]
    fn rotation_by_90_degrees_is_exact_on_odd_sizes() {
        let mut m = GrayImage::new(5, 5);
        m.put_pixel(4, 2, Luma([255]));
        let r = rotate_nearest(&m, 90.0, Luma([0]));
        assert_eq!(r.as_raw().iter().filter(|&&v| v > 0).count(), 1);
    }

    #[test]
    fn hue_shift_by_a_full_turn_is_identity_and_jitter_keeps_grey() {
        let p = [200.0, 50.0, 10.0];
        let q = shift_hue(p, 1.0);
        assert!((0..3).all(|i| (p[i] - q[i]).abs() < 1e-3), "{q:?}");
        let g = shift_hue([90.0, 90.0, 90.0], 0.25);
        assert_eq!(g, [90.0, 90.0, 90.0]);
    }

    #[test]
    fn zoom_crops_around_the_mask() {
        let image = RgbImage::from_pixel(100, 60, Rgb([1, 2, 3]));
        let mut mask = GrayImage::new(100, 60);
        mask.put_pixel(90, 50, Luma([255]));
        let config = AugmentConfig {
            zoom_p: 1.0,
            zoom_half_sizes: vec![10],
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let (ims, ms) = zoom_task(&[image], &[mask], &config, &mut rng);
        assert_eq!(ims[0].dimensions(), (20, 20));
        assert_eq!(ms[0].as_raw().iter().filter(|&&v| v > 0).count(), 1);
    }
}
