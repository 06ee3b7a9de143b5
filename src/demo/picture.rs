//! The report's pictures: clicks as dots and a planned grasp as the gripper's outline projected
//! from 3D (GraspNet's plotting convention), drawn on RGB images.

use gasflow_schemas::{Click, GRASP_ARRAY_LEN};
use image::{Rgb, RgbImage};

pub const GREEN: Rgb<u8> = Rgb([40, 220, 60]);
pub const RED: Rgb<u8> = Rgb([235, 40, 40]);
pub const ORANGE: Rgb<u8> = Rgb([255, 150, 0]);
const WHITE: Rgb<u8> = Rgb([255, 255, 255]);

/// A filled disc of radius `r` pixels centred at `(cx, cy)`.
pub fn disc(img: &mut RgbImage, cx: f64, cy: f64, r: f64, colour: Rgb<u8>) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
    let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
    for y in y0.max(0)..=y1.min(h - 1) {
        for x in x0.max(0)..=x1.min(w - 1) {
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            if dx * dx + dy * dy <= r * r {
                img.put_pixel(x as u32, y as u32, colour);
            }
        }
    }
}

/// A line `thickness` pixels wide from `a` to `b` (pixels; parts outside the image are cut).
pub fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), thickness: f64, colour: Rgb<u8>) {
    let length = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
    // Far outside the image (a point behind the camera projects anywhere): not drawn.
    let limit = 4.0 * (img.width() + img.height()) as f64;
    if !length.is_finite() || [a.0, a.1, b.0, b.1].iter().any(|v| v.abs() > limit) {
        return;
    }
    let steps = (length * 2.0).ceil().max(1.0) as usize;
    for i in 0..=steps {
        let s = i as f64 / steps as f64;
        disc(
            img,
            a.0 + s * (b.0 - a.0),
            a.1 + s * (b.1 - a.1),
            0.5 * thickness,
            colour,
        );
    }
}

/// The clicks of a demonstration: positive green, negative red, each ringed in white.
pub fn clicks(img: &mut RgbImage, clicks: &[Click]) {
    let r = (img.width().max(img.height()) as f64 / 120.0).max(3.0);
    for c in clicks {
        let (x, y) = (c.x as f64 + 0.5, c.y as f64 + 0.5);
        disc(img, x, y, r + 1.5, WHITE);
        disc(img, x, y, r, if c.positive { GREEN } else { RED });
    }
}

/// A grasp (GraspNet's 17 floats, camera frame, metres) drawn as the gripper's outline: the
/// two fingers from the palm to the fingertips, the palm and the approach stem, projected with
/// the pinhole `intrinsics` (row-major 3x3), and a dot on each fingertip (seen from above, the
/// fingers are end-on). Returns false when it lies behind the camera.
pub fn grasp(
    img: &mut RgbImage,
    g: &[f32; GRASP_ARRAY_LEN],
    intrinsics: &[f64; 9],
    colour: Rgb<u8>,
) -> bool {
    let (width, depth) = (g[1] as f64, g[3] as f64);
    let r = |i: usize, j: usize| g[4 + 3 * i + j] as f64;
    let t = [g[13] as f64, g[14] as f64, g[15] as f64];
    // GraspNet's plot: the palm 0.02 m behind the grasp point, a 0.04 m stem behind it.
    let (palm, stem) = (-0.02, -0.06);
    let project = |x: f64, y: f64| -> Option<(f64, f64)> {
        let p: Vec<f64> = (0..3).map(|i| r(i, 0) * x + r(i, 1) * y + t[i]).collect();
        (p[2] > 1e-3).then(|| {
            (
                intrinsics[0] * p[0] / p[2] + intrinsics[2],
                intrinsics[4] * p[1] / p[2] + intrinsics[5],
            )
        })
    };
    let half = 0.5 * width;
    let segments = [
        ((palm, -half), (depth, -half)),
        ((palm, half), (depth, half)),
        ((palm, -half), (palm, half)),
        ((palm, 0.0), (stem, 0.0)),
    ];
    let mut projected = Vec::new();
    for (a, b) in segments {
        match (project(a.0, a.1), project(b.0, b.1)) {
            (Some(a), Some(b)) => projected.push((a, b)),
            _ => return false,
        }
    }
    let thickness = (img.width() as f64 / 200.0).max(2.0);
    let tips = [projected[0].1, projected[1].1];
    for &(a, b) in &projected {
        line(img, a, b, thickness + 2.0, WHITE);
    }
    for &(x, y) in &tips {
        disc(img, x, y, 1.5 * thickness + 1.0, WHITE);
    }
    for (a, b) in projected {
        line(img, a, b, thickness, colour);
    }
    for (x, y) in tips {
        disc(img, x, y, 1.5 * thickness, colour);
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grasp_in_front_of_the_camera_is_drawn_where_it_projects() {
        let mut img = RgbImage::new(200, 100);
        // Approach along the camera's z, closing along x, 0.5 m away on the optical axis.
        let mut g = [0f32; GRASP_ARRAY_LEN];
        g[1] = 0.06;
        g[3] = 0.02;
        let rot = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
        for i in 0..3 {
            for j in 0..3 {
                g[4 + 3 * i + j] = rot[i][j];
            }
        }
        g[15] = 0.5;
        let k = [200.0, 0.0, 100.0, 0.0, 200.0, 50.0, 0.0, 0.0, 1.0];
        assert!(grasp(&mut img, &g, &k, GREEN));
        // The fingers are 0.06 m apart at 0.5 m: 24 pixels at f = 200, centred on (100, 50).
        assert_eq!(*img.get_pixel(88, 50), GREEN);
        assert_eq!(*img.get_pixel(112, 50), GREEN);
        assert_eq!(*img.get_pixel(10, 10), Rgb([0, 0, 0]));
        // Behind the camera: nothing is drawn.
        g[15] = -0.5;
        let mut blank = RgbImage::new(200, 100);
        assert!(!grasp(&mut blank, &g, &k, GREEN));
        assert!(blank.pixels().all(|p| *p == Rgb([0, 0, 0])));
    }

    #[test]
    fn clicks_are_green_or_red() {
        let mut img = RgbImage::new(50, 50);
        clicks(
            &mut img,
            &[
                Click {
                    x: 10,
                    y: 10,
                    positive: true,
                },
                Click {
                    x: 40,
                    y: 40,
                    positive: false,
                },
            ],
        );
        assert_eq!(*img.get_pixel(10, 10), GREEN);
        assert_eq!(*img.get_pixel(40, 40), RED);
    }
}
