//! Outlier elimination (the paper's post-processing) and the IoU metric, on byte masks.
//!
//! Label the 8-connected components of a binary mask and drop those whose area is under 50 %
//! of the largest one.

use image::{GrayImage, Luma};

/// The paper's threshold: components under this fraction of the largest area are dropped.
pub const MIN_FRACTION_OF_LARGEST: f64 = 0.5;

/// 8-connected component labels (0 = background, 1..=n) and each component's area
/// (`areas[k - 1]` for label `k`).
pub fn connected_components(mask: &GrayImage) -> (Vec<u32>, Vec<usize>) {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let fg = mask.as_raw();
    let mut labels = vec![0u32; w * h];
    let mut areas = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if fg[start] == 0 || labels[start] != 0 {
            continue;
        }
        let label = areas.len() as u32 + 1;
        let mut area = 0;
        labels[start] = label;
        stack.push(start);
        while let Some(i) = stack.pop() {
            area += 1;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for dy in -1..=1i64 {
                for dx in -1..=1i64 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if fg[j] != 0 && labels[j] == 0 {
                        labels[j] = label;
                        stack.push(j);
                    }
                }
            }
        }
        areas.push(area);
    }
    (labels, areas)
}

/// Keep the components whose area is at least `min_fraction` of the largest one's; the output
/// is 255 on kept pixels, 0 elsewhere.
pub fn eliminate_outliers(mask: &GrayImage, min_fraction: f64) -> GrayImage {
    let (labels, areas) = connected_components(mask);
    let largest = areas.iter().copied().max().unwrap_or(0);
    let keep: Vec<bool> = areas
        .iter()
        .map(|&a| a as f64 >= min_fraction * largest as f64)
        .collect();
    let data = labels
        .iter()
        .map(|&l| {
            if l > 0 && keep[l as usize - 1] {
                255
            } else {
                0
            }
        })
        .collect();
    GrayImage::from_raw(mask.width(), mask.height(), data).expect("same size")
}

/// Intersection over union of two masks (> 0 is foreground); 1 when both are empty.
pub fn iou(prediction: &GrayImage, truth: &GrayImage) -> f64 {
    assert_eq!(
        prediction.dimensions(),
        truth.dimensions(),
        "IoU of masks of different sizes"
    );
    let (mut inter, mut union) = (0usize, 0usize);
    for (&p, &t) in prediction.as_raw().iter().zip(truth.as_raw()) {
        let (p, t) = (p > 0, t > 0);
        inter += (p && t) as usize;
        union += (p || t) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// A binary mask (255 / 0) from probabilities thresholded at `threshold` (`p >= threshold`).
pub fn threshold(width: u32, height: u32, probability: &[f32], threshold: f32) -> GrayImage {
    GrayImage::from_fn(width, height, |x, y| {
        Luma([if probability[(y * width + x) as usize] >= threshold {
            255
        } else {
            0
        }])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(rows: &[&str]) -> GrayImage {
        let h = rows.len() as u32;
        let w = rows[0].len() as u32;
        GrayImage::from_fn(w, h, |x, y| {
            Luma([if rows[y as usize].as_bytes()[x as usize] == b'#' {
                255
            } else {
                0
            }])
        })
    }

    #[test]
    fn diagonal_pixels_are_connected() {
        let m = mask(&["#...", ".#..", "..#.", "...."]);
        let (_, areas) = connected_components(&m);
        assert_eq!(areas, vec![3]);
    }

    #[test]
    fn small_components_are_dropped_half_size_ones_kept() {
        let m = mask(&["####....#.", "####......", "......##..", "......##.."]);
        let (_, areas) = connected_components(&m);
        assert_eq!(areas, vec![8, 1, 4]);
        let out = eliminate_outliers(&m, MIN_FRACTION_OF_LARGEST);
        let expected = mask(&["####......", "####......", "......##..", "......##.."]);
        assert_eq!(out.as_raw(), expected.as_raw());
        assert_eq!(
            eliminate_outliers(&GrayImage::new(3, 3), 0.5).as_raw(),
            &vec![0; 9]
        );
    }

    #[test]
    fn iou_counts_pixels() {
        let a = mask(&["##..", "...."]);
        let b = mask(&[".##.", "...."]);
        assert!((iou(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou(&GrayImage::new(2, 2), &GrayImage::new(2, 2)), 1.0);
    }
}
