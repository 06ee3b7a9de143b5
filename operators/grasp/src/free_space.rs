//! What the camera has seen to be free: a point is known free when it lies in front of the
//! observed surface along its camera ray. The hand must stay in known free space, so a finger
//! that would slide into the shadow behind an object (where the far side of the object may be)
//! is refused.
//!
//! Where the camera has no reading, the surface is not known to be absent:
//! - a pixel without depth takes the smallest (nearest) reading within `hole_px` pixels: such
//!   holes lie mostly on silhouettes, where the surface turns away from the camera and a finger
//!   sliding past would meet it (a can's side, missing over 6 % of its mask);
//! - a point outside the image is tested against the nearest border pixel: the scene is taken
//!   to go on beyond the border as it leaves it (a ball cut by the border goes on at its depth),
//!   with `outside_margin` (the collision margin) instead of `margin`: `margin` allows for the
//!   noise of observed silhouettes, and there the surface is a guess.
//!
//! A pixel with no reading within `hole_px` still counts as free.

use gasflow_hand::frame::{DepthImage, Intrinsics};

/// The depth image as metres, holes filled, for occlusion tests.
pub struct FreeSpace {
    width: u32,
    height: u32,
    /// Metres; holes filled (see the module); 0 where no reading lies within `hole_px`.
    depth_m: Vec<f32>,
    k: Intrinsics,
    /// A point this far behind the observed surface counts as occluded, metres.
    margin: f32,
    /// The same, outside the image (behind the nearest border pixel), metres.
    outside_margin: f32,
}

impl FreeSpace {
    /// `margin`, `outside_margin`: metres behind the surface a point may lie, in and outside
    /// the image; `hole_px`: a pixel without a reading takes the smallest reading within this
    /// many pixels (square window; 0: none).
    pub fn new(
        depth: &DepthImage,
        k: &Intrinsics,
        margin: f32,
        outside_margin: f32,
        hole_px: u32,
    ) -> Self {
        let (w, h) = (depth.width as usize, depth.height as usize);
        let raw: Vec<f32> = depth.data.iter().map(|&d| d as f32 * 0.001).collect();
        let mut depth_m = raw.clone();
        let r = hole_px as usize;
        if r > 0 {
            for v in 0..h {
                for u in 0..w {
                    if raw[v * w + u] > 0.0 {
                        continue;
                    }
                    let nearest = (v.saturating_sub(r)..(v + r + 1).min(h))
                        .flat_map(|vv| {
                            raw[vv * w + u.saturating_sub(r)..vv * w + (u + r + 1).min(w)].iter()
                        })
                        .copied()
                        .filter(|&z| z > 0.0)
                        .fold(f32::INFINITY, f32::min);
                    if nearest.is_finite() {
                        depth_m[v * w + u] = nearest;
                    }
                }
            }
        }
        FreeSpace {
            width: depth.width,
            height: depth.height,
            depth_m,
            k: *k,
            margin,
            outside_margin,
        }
    }

    /// Whether a camera-frame point lies more than `margin` behind the observed surface (holes
    /// filled, the image extended past its border: see the module). Points behind the camera
    /// and pixels with no reading near them count as free: the camera cannot tell.
    pub fn occluded(&self, p: [f32; 3]) -> bool {
        self.behind(p).is_some_and(|(b, margin)| b > margin)
    }

    /// How far a camera-frame point lies behind the observed surface (holes filled, the image
    /// extended past its border), metres, negative in front, with the margin that applies
    /// there; `None` where the camera cannot tell (behind it, no reading near the pixel).
    pub fn behind(&self, p: [f32; 3]) -> Option<(f32, f32)> {
        let [u, v] = self.k.project(p)?;
        let (u, v) = (u.round(), v.round());
        let (w, h) = (self.width as f32, self.height as f32);
        let margin = if u < 0.0 || v < 0.0 || u >= w || v >= h {
            self.outside_margin
        } else {
            self.margin
        };
        let (u, v) = (
            u.clamp(0.0, w - 1.0) as usize,
            v.clamp(0.0, h - 1.0) as usize,
        );
        let z = self.depth_m[v * self.width as usize + u];
        (z > 0.0).then_some((p[2] - z, margin))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 10.0,
            cy: 10.0,
        }
    }

    /// A 20 x 20 image of a surface at 0.5 m with a 3-pixel hole at its centre.
    fn holed() -> DepthImage {
        let mut data = vec![500u16; 400];
        for v in 9..12 {
            for u in 9..12 {
                data[v * 20 + u] = 0;
            }
        }
        DepthImage {
            width: 20,
            height: 20,
            data,
        }
    }

    #[test]
    fn a_hole_takes_the_surface_around_it() {
        let behind = [0.0, 0.0, 0.55]; // projects onto the hole's centre, 5 cm behind
        let filled = FreeSpace::new(&holed(), &k(), 0.01, 0.003, 3);
        assert!(filled.occluded(behind));
        assert!(!filled.occluded([0.0, 0.0, 0.45]));
        // Without the fill the hole reads as free.
        assert!(!FreeSpace::new(&holed(), &k(), 0.01, 0.003, 0).occluded(behind));
        // A fill radius that reaches no reading leaves it free.
        assert!(!FreeSpace::new(&holed(), &k(), 0.01, 0.003, 1).occluded(behind));
    }

    #[test]
    fn past_the_border_the_border_pixel_stands() {
        let fs = FreeSpace::new(&holed(), &k(), 0.01, 0.003, 3);
        // u = 100 x / z + 10 = 30: ten pixels past the right border.
        assert!(fs.occluded([0.11, 0.0, 0.55]));
        assert!(!fs.occluded([0.11, 0.0, 0.45]));
        // 5 mm behind: within the margin inside the image, past the outside margin beyond it.
        assert!(!fs.occluded([0.0, 0.0, 0.505]));
        assert!(fs.occluded([0.101, 0.0, 0.505]));
        // How far behind, with the margin that applies.
        let (b, m) = fs.behind([0.0, 0.0, 0.505]).expect("a reading");
        assert!((b - 0.005).abs() < 1e-4 && m == 0.01);
        assert_eq!(fs.behind([0.0, 0.0, -0.1]), None);
    }
}
