//! The GAS mask recipe of the paper's code (`REFERENCE.md` §3): grasp location map, 5x5
//! Gaussian (sigma 4 by default), 7x7 erosion, two 15x15 dilations, threshold > 1, times
//! the object mask. Plain functions on plain 8-bit images.

use serde::{Deserialize, Serialize};

use crate::graspnet::Grasp;

/// An 8-bit single-channel image, row-major.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl GrayImage {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; width as usize * height as usize],
        }
    }
    /// Non-zero pixels.
    pub fn area(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }
}

/// Which Gaussian the recipe uses.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BlurVariant {
    /// The paper's code: `cv2.GaussianBlur(map, (5, 5), 4)`, sigma 4 (nearly a box filter).
    #[default]
    Code,
    /// The paper's text, "a 5x5 Gaussian kernel": OpenCV's default sigma for 5x5,
    /// 0.3 ((5 - 1) / 2 - 1) + 0.8 = 1.1.
    PaperText,
}

impl BlurVariant {
    pub fn sigma(self) -> f64 {
        match self {
            Self::Code => 4.0,
            Self::PaperText => 1.1,
        }
    }
}

/// The grasp location map: for each grasp, both fingertips projected with `k` (row-major
/// 3x3, camera frame), their midpoint rounded, that pixel set to 255 (outside: skipped).
pub fn grasp_location_map(grasps: &[Grasp], k: &[f64; 9], width: u32, height: u32) -> GrayImage {
    let mut map = GrayImage::new(width, height);
    for g in grasps {
        if let Some((u, v)) = grasp_pixel(g, k)
            && u >= 0
            && v >= 0
            && (u as u32) < width
            && (v as u32) < height
        {
            map.data[v as usize * width as usize + u as usize] = 255;
        }
    }
    map
}

/// The rounded midpoint of a grasp's projected fingertips, or `None` behind the camera.
pub fn grasp_pixel(g: &Grasp, k: &[f64; 9]) -> Option<(i64, i64)> {
    let mut su = 0.0;
    let mut sv = 0.0;
    for tip in g.fingertips() {
        let (x, y, z) = (tip[0] as f64, tip[1] as f64, tip[2] as f64);
        if z <= 1e-6 {
            return None;
        }
        su += k[0] * x / z + k[1] * y / z + k[2];
        sv += k[4] * y / z + k[5];
    }
    Some(((su / 2.0).round() as i64, (sv / 2.0).round() as i64))
}

/// OpenCV's BORDER_REFLECT_101 index.
fn reflect101(i: i64, n: i64) -> usize {
    if n == 1 {
        return 0;
    }
    let mut i = i;
    loop {
        if i < 0 {
            i = -i;
        } else if i >= n {
            i = 2 * (n - 1) - i;
        } else {
            return i as usize;
        }
    }
}

/// The normalised 1-D Gaussian kernel of `size` taps.
pub fn gaussian_kernel(size: usize, sigma: f64) -> Vec<f64> {
    let c = (size as f64 - 1.0) / 2.0;
    let w: Vec<f64> = (0..size)
        .map(|i| (-((i as f64 - c).powi(2)) / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f64 = w.iter().sum();
    w.into_iter().map(|v| v / s).collect()
}

/// Separable 5x5 Gaussian blur, border reflect-101, rounded back to 8 bits.
pub fn gaussian_blur_5x5(img: &GrayImage, sigma: f64) -> GrayImage {
    let k = gaussian_kernel(5, sigma);
    let (w, h) = (img.width as i64, img.height as i64);
    let mut tmp = vec![0.0f64; img.data.len()];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (t, kv) in k.iter().enumerate() {
                s += kv * img.data[(y * w) as usize + reflect101(x + t as i64 - 2, w)] as f64;
            }
            tmp[(y * w + x) as usize] = s;
        }
    }
    let mut out = GrayImage::new(img.width, img.height);
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (t, kv) in k.iter().enumerate() {
                s += kv * tmp[reflect101(y + t as i64 - 2, h) * w as usize + x as usize];
            }
            out.data[(y * w + x) as usize] = s.round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// Square min (erode) or max (dilate) filter of side `size` (odd); pixels outside the image
/// are ignored, as OpenCV's default morphology border does.
pub fn morph(img: &GrayImage, size: usize, dilate: bool) -> GrayImage {
    let r = (size / 2) as i64;
    let (w, h) = (img.width as i64, img.height as i64);
    let pick = |a: u8, b: u8| if dilate { a.max(b) } else { a.min(b) };
    let init = if dilate { 0u8 } else { 255u8 };
    // Separable: rows then columns (a square structuring element).
    let mut tmp = vec![init; img.data.len()];
    for y in 0..h {
        for x in 0..w {
            let mut v = init;
            for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                v = pick(v, img.data[(y * w + xx) as usize]);
            }
            tmp[(y * w + x) as usize] = v;
        }
    }
    let mut out = GrayImage::new(img.width, img.height);
    for y in 0..h {
        for x in 0..w {
            let mut v = init;
            for yy in (y - r).max(0)..=(y + r).min(h - 1) {
                v = pick(v, tmp[(yy * w + x) as usize]);
            }
            out.data[(y * w + x) as usize] = v;
        }
    }
    out
}

/// Blur, erode 7x7, dilate 15x15 twice, threshold > 1: the frame's grasp-area map (0 / 255),
/// before it is split by object.
pub fn grasp_area(map: &GrayImage, blur: BlurVariant) -> GrayImage {
    let b = gaussian_blur_5x5(map, blur.sigma());
    let e = morph(&b, 7, false);
    let d = morph(&morph(&e, 15, true), 15, true);
    GrayImage {
        width: d.width,
        height: d.height,
        data: d
            .data
            .into_iter()
            .map(|v| if v > 1 { 255 } else { 0 })
            .collect(),
    }
}

/// The object's mask: grasp area times (label == object id + 1), 0 / 255.
pub fn object_mask(area: &GrayImage, label: &[u8], object_id: u32) -> GrayImage {
    let want = (object_id + 1) as u8;
    GrayImage {
        width: area.width,
        height: area.height,
        data: area
            .data
            .iter()
            .zip(label)
            .map(|(&a, &l)| if a > 1 && l == want { 255 } else { 0 })
            .collect(),
    }
}
