//! The planner's plain inputs: a depth image in millimetres, a mask, pinhole intrinsics.

/// A depth image: `width * height` values in millimetres, row-major, 0 = no reading.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    /// Depth in millimetres, row-major (`v * width + u`), 0 where the sensor saw nothing.
    pub data: Vec<u16>,
}

/// A binary mask: non-zero bytes are inside (the grasp area).
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    /// Row-major bytes, non-zero = inside.
    pub data: Vec<u8>,
}

impl Mask {
    /// Whether pixel (u, v) is inside the mask; false outside the image.
    pub fn contains(&self, u: i64, v: i64) -> bool {
        if u < 0 || v < 0 || u >= self.width as i64 || v >= self.height as i64 {
            return false;
        }
        self.data[(v as usize) * self.width as usize + u as usize] != 0
    }

    /// Number of pixels inside.
    pub fn area(&self) -> usize {
        self.data.iter().filter(|&&b| b != 0).count()
    }

    /// Dilates (`px > 0`) or erodes (`px < 0`) with a `(2|px|+1)` square, separably.
    pub fn grown(&self, px: i32) -> Mask {
        let mask = self;
        if px == 0 {
            return mask.clone();
        }
        let (w, h) = (mask.width as usize, mask.height as usize);
        let r = px.unsigned_abs() as usize;
        let grow = px > 0;
        let pass = |src: &[u8], horizontal: bool| -> Vec<u8> {
            let mut out = vec![0u8; src.len()];
            for v in 0..h {
                for u in 0..w {
                    let (pos, len) = if horizontal { (u, w) } else { (v, h) };
                    let lo = pos.saturating_sub(r);
                    let hi = (pos + r).min(len - 1);
                    let at = |k: usize| {
                        if horizontal {
                            src[v * w + k]
                        } else {
                            src[k * w + u]
                        }
                    };
                    let on = if grow {
                        (lo..=hi).any(|k| at(k) != 0)
                    } else {
                        // Outside the image counts as outside the mask.
                        pos >= r && pos + r < len && (lo..=hi).all(|k| at(k) != 0)
                    };
                    out[v * w + u] = if on { 255 } else { 0 };
                }
            }
            out
        };
        let once = pass(&mask.data, true);
        Mask {
            width: mask.width,
            height: mask.height,
            data: pass(&once, false),
        }
    }
}

/// Pinhole intrinsics of a camera in the OpenCV convention (x right, y down, z forward), pixels.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Intrinsics {
    /// From a 3x3 camera matrix `K` (row-major: `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`).
    pub fn from_matrix(k: [[f64; 3]; 3]) -> Self {
        Intrinsics {
            fx: k[0][0] as f32,
            fy: k[1][1] as f32,
            cx: k[0][2] as f32,
            cy: k[1][2] as f32,
        }
    }

    /// The Kinect intrinsics of GraspNet-1Billion (REFERENCE.md section 2, the example frame).
    pub fn graspnet_kinect() -> Self {
        Intrinsics {
            fx: 631.5486,
            fy: 631.2075,
            cx: 638.4352,
            cy: 366.499,
        }
    }

    /// Whether the focal lengths are finite and positive and the centre finite.
    pub fn is_valid(&self) -> bool {
        self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite()
    }

    /// Camera-frame point (metres) of pixel (u, v) at depth `z` metres.
    #[inline]
    pub fn back_project(&self, u: f32, v: f32, z: f32) -> [f32; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// Pixel (u, v) of a camera-frame point, `None` behind the camera.
    #[inline]
    pub fn project(&self, p: [f32; 3]) -> Option<[f32; 2]> {
        if p[2] <= 0.0 {
            return None;
        }
        Some([
            self.fx * p[0] / p[2] + self.cx,
            self.fy * p[1] / p[2] + self.cy,
        ])
    }

    /// Whether a camera-frame point projects onto a pixel inside `mask` (nearest pixel).
    pub fn projects_into(&self, p: [f32; 3], mask: &Mask) -> bool {
        match self.project(p) {
            Some([u, v]) => mask.contains(u.round() as i64, v.round() as i64),
            None => false,
        }
    }
}

/// Reading a depth image or mask from a PNG file failed.
#[derive(Debug, thiserror::Error)]
pub enum ImageReadError {
    #[error("{path}: {source}")]
    Decode {
        path: String,
        source: image::ImageError,
    },
    #[error("{path}: expected a {expected} PNG, found {found:?}")]
    Format {
        path: String,
        expected: &'static str,
        found: image::ColorType,
    },
}

impl DepthImage {
    /// Reads a 16-bit single-channel PNG of millimetres (GraspNet's `depth/NNNN.png`).
    pub fn read_png(path: &std::path::Path) -> Result<Self, ImageReadError> {
        let p = path.display().to_string();
        let img = image::open(path).map_err(|source| ImageReadError::Decode {
            path: p.clone(),
            source,
        })?;
        match img {
            image::DynamicImage::ImageLuma16(b) => Ok(DepthImage {
                width: b.width(),
                height: b.height(),
                data: b.into_raw(),
            }),
            other => Err(ImageReadError::Format {
                path: p,
                expected: "16-bit grey",
                found: other.color(),
            }),
        }
    }
}

impl Mask {
    /// Reads a PNG as a mask: a pixel is inside when any channel is non-zero.
    pub fn read_png(path: &std::path::Path) -> Result<Self, ImageReadError> {
        let p = path.display().to_string();
        let img = image::open(path).map_err(|source| ImageReadError::Decode { path: p, source })?;
        Ok(Mask::from_image(&img))
    }

    /// A mask from any decoded image: inside where any colour channel is non-zero (alpha is
    /// ignored). 16-bit images are tested before any scaling, so a value of 1 counts.
    pub fn from_image(img: &image::DynamicImage) -> Mask {
        let (width, height) = (img.width(), img.height());
        let on = |b: bool| if b { 255u8 } else { 0 };
        let data = match img {
            image::DynamicImage::ImageLuma8(b) => b.as_raw().iter().map(|&v| on(v != 0)).collect(),
            image::DynamicImage::ImageLuma16(b) => b.as_raw().iter().map(|&v| on(v != 0)).collect(),
            image::DynamicImage::ImageLumaA8(b) => {
                b.as_raw().chunks(2).map(|p| on(p[0] != 0)).collect()
            }
            image::DynamicImage::ImageLumaA16(b) => {
                b.as_raw().chunks(2).map(|p| on(p[0] != 0)).collect()
            }
            image::DynamicImage::ImageRgb16(b) => b
                .as_raw()
                .chunks(3)
                .map(|p| on(p.iter().any(|&v| v != 0)))
                .collect(),
            image::DynamicImage::ImageRgba16(b) => b
                .as_raw()
                .chunks(4)
                .map(|p| on(p[..3].iter().any(|&v| v != 0)))
                .collect(),
            other => other
                .to_rgb8()
                .as_raw()
                .chunks(3)
                .map(|p| on(p.iter().any(|&v| v != 0)))
                .collect(),
        };
        Mask {
            width,
            height,
            data,
        }
    }
}
