//! Overlay pictures of predictions, for people: the image darkened, predicted pixels tinted
//! red, ground-truth boundary pixels green.

use image::{GrayImage, Rgb, RgbImage};

/// The overlay of `prediction` (and the boundary of `truth`, if given) on `image`.
pub fn overlay(image: &RgbImage, prediction: &GrayImage, truth: Option<&GrayImage>) -> RgbImage {
    let (w, h) = image.dimensions();
    assert_eq!(
        prediction.dimensions(),
        (w, h),
        "overlay of a mask of another size"
    );
    let on = |m: &GrayImage, x: i64, y: i64| {
        x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && m.get_pixel(x as u32, y as u32)[0] > 0
    };
    RgbImage::from_fn(w, h, |x, y| {
        let p = image.get_pixel(x, y).0.map(|v| v as f32 * 0.6);
        let mut out = if prediction.get_pixel(x, y)[0] > 0 {
            [p[0] * 0.4 + 153.0, p[1] * 0.4, p[2] * 0.4]
        } else {
            p
        };
        if let Some(t) = truth {
            let (xi, yi) = (x as i64, y as i64);
            let inside = on(t, xi, yi);
            let edge = inside
                && [(-1, 0), (1, 0), (0, -1), (0, 1)]
                    .iter()
                    .any(|(dx, dy)| !on(t, xi + dx, yi + dy));
            if edge {
                out = [0.0, 255.0, 0.0];
            }
        }
        Rgb(out.map(|v| v.round().clamp(0.0, 255.0) as u8))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    #[test]
    fn prediction_is_red_and_truth_edge_green() {
        let image = RgbImage::from_pixel(6, 6, Rgb([100, 100, 100]));
        let mut pred = GrayImage::new(6, 6);
        pred.put_pixel(0, 0, Luma([255]));
        let mut truth = GrayImage::new(6, 6);
        for y in 2..5 {
            for x in 2..5 {
                truth.put_pixel(x, y, Luma([255]));
            }
        }
        let o = overlay(&image, &pred, Some(&truth));
        assert!(o.get_pixel(0, 0)[0] > o.get_pixel(0, 0)[1]);
        assert_eq!(o.get_pixel(2, 2).0, [0, 255, 0]);
        assert_ne!(o.get_pixel(3, 3).0, [0, 255, 0]);
    }
}
