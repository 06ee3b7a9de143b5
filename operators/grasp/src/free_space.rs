//! What the camera has seen to be free: a point is known free when it lies in front of the
//! observed surface along its camera ray. The hand must stay in known free space, so a finger
//! that would slide into the shadow behind an object (where the far side of the object may be)
//! is refused.

use crate::frame::{DepthImage, Intrinsics};

/// The depth image as metres, for occlusion tests.
pub struct FreeSpace {
    width: u32,
    height: u32,
    depth_m: Vec<f32>,
    k: Intrinsics,
    /// A point this far behind the observed surface counts as occluded, metres.
    margin: f32,
}

impl FreeSpace {
    pub fn new(depth: &DepthImage, k: &Intrinsics, margin: f32) -> Self {
        FreeSpace {
            width: depth.width,
            height: depth.height,
            depth_m: depth.data.iter().map(|&d| d as f32 * 0.001).collect(),
            k: *k,
            margin,
        }
    }

    /// Whether a camera-frame point lies behind the observed surface (more than `margin`).
    /// Points outside the image, behind the camera, or on pixels without a reading count as
    /// free: the camera cannot tell.
    pub fn occluded(&self, p: [f32; 3]) -> bool {
        let Some([u, v]) = self.k.project(p) else {
            return false;
        };
        let (u, v) = (u.round(), v.round());
        if u < 0.0 || v < 0.0 || u >= self.width as f32 || v >= self.height as f32 {
            return false;
        }
        let z = self.depth_m[v as usize * self.width as usize + u as usize];
        z > 0.0 && p[2] > z + self.margin
    }
}
