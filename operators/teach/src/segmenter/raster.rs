//! Plain image and mask types: width, height and bytes, row-major, no padding.

use crate::TeachError;

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes: R, G, B of pixel (0, 0), then (1, 0), ...
    pub data: Vec<u8>,
}

impl RgbImage {
    /// Checks that `data` holds exactly `width * height * 3` bytes and the image is not empty.
    pub fn new(width: u32, height: u32, data: Vec<u8>) -> Result<Self, TeachError> {
        let image = Self {
            width,
            height,
            data,
        };
        image.validate()?;
        Ok(image)
    }

    pub fn validate(&self) -> Result<(), TeachError> {
        if self.width == 0 || self.height == 0 {
            return Err(TeachError::EmptyImage);
        }
        if self.width > MAX_SIDE || self.height > MAX_SIDE {
            return Err(TeachError::ImageTooLarge {
                width: self.width,
                height: self.height,
                max: MAX_SIDE,
            });
        }
        let expected = self.pixel_count() * 3;
        if self.data.len() != expected {
            return Err(TeachError::BadImageLength {
                expected,
                actual: self.data.len(),
            });
        }
        Ok(())
    }

    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// The largest accepted image side, in pixels (an 8K frame), so a hostile size cannot
/// make the segmenter allocate without bound.
pub const MAX_SIDE: u32 = 8192;

/// A binary mask: one byte per pixel, 0 = background, 255 = object.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Mask {
    pub fn empty(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; width as usize * height as usize],
        }
    }

    pub fn get(&self, x: u32, y: u32) -> bool {
        self.data[y as usize * self.width as usize + x as usize] != 0
    }

    /// Number of object pixels.
    pub fn area(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }
}

/// A per-pixel probability of "object", in `[0, 1]`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbabilityMap {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl ProbabilityMap {
    /// Checks the size and that every value is a finite number in `[0, 1]`.
    pub fn new(width: u32, height: u32, data: Vec<f32>) -> Result<Self, TeachError> {
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(TeachError::BadPriorLength {
                expected,
                actual: data.len(),
            });
        }
        if let Some(i) = data.iter().position(|v| !(0.0..=1.0).contains(v)) {
            return Err(TeachError::BadPriorValue {
                index: i,
                value: data[i],
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// The binary mask `probability > threshold`.
    pub fn threshold(&self, threshold: f32) -> Mask {
        Mask {
            width: self.width,
            height: self.height,
            data: self
                .data
                .iter()
                .map(|&p| if p > threshold { 255 } else { 0 })
                .collect(),
        }
    }
}
