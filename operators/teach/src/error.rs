//! Errors of the teaching crate.

/// What can go wrong when segmenting or evaluating.
#[derive(Debug, thiserror::Error)]
pub enum TeachError {
    #[error("image is empty (width or height is 0)")]
    EmptyImage,
    #[error("image is {width}x{height} pixels; each side must be at most {max}")]
    ImageTooLarge { width: u32, height: u32, max: u32 },
    #[error("image data has {actual} bytes; width * height * 3 = {expected} expected")]
    BadImageLength { expected: usize, actual: usize },
    #[error("prior has {actual} values; width * height = {expected} expected")]
    BadPriorLength { expected: usize, actual: usize },
    #[error("prior value {value} at index {index} is not a probability in [0, 1]")]
    BadPriorValue { index: usize, value: f32 },
    #[error("click ({x}, {y}) lies outside the {width}x{height} image")]
    ClickOutside {
        x: u32,
        y: u32,
        width: u32,
        height: u32,
    },
    #[error("mask is {mask_width}x{mask_height} pixels but the image is {width}x{height}")]
    SizeMismatch {
        width: u32,
        height: u32,
        mask_width: u32,
        mask_height: u32,
    },
}
