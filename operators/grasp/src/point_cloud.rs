//! Depth image to a voxel-downsampled scene cloud in the camera frame (metres), each point
//! marked as target (from masked pixels) or not.

use crate::voxel_grid::{CellMap, cell_key, cell_of};
use gasflow_hand::frame::{DepthImage, Intrinsics, Mask};

/// The scene as the planner sees it. Target and non-target pixels never share a voxel, so a
/// target point comes from masked pixels only.
#[derive(Clone, Debug, Default)]
pub struct SceneCloud {
    /// Camera-frame points, metres.
    pub points: Vec<[f32; 3]>,
    /// Whether the point comes from masked pixels.
    pub is_target: Vec<bool>,
}

impl SceneCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
    pub fn target_count(&self) -> usize {
        self.is_target.iter().filter(|&&t| t).count()
    }
}

/// How the cloud is built from the depth image.
#[derive(Clone, Copy, Debug)]
pub struct CloudParams {
    /// Voxel edge, metres.
    pub voxel_size: f32,
    /// Valid depth range, metres.
    pub min_depth: f32,
    pub max_depth: f32,
    /// Use every n-th pixel in each direction (1 = all).
    pub pixel_stride: u32,
}

/// One row band's voxels: key -> slot, and per slot (key, target, accumulator).
type Band = (CellMap<usize>, Vec<(u64, bool, Acc)>);

struct Acc {
    sum: [f64; 3],
    count: u32,
    /// One member point, used where the centroid would project off the mask.
    member: [f32; 3],
}

/// Back-projects every valid pixel (depth within range), voxel-averages target and non-target
/// points separately. A target voxel whose centroid does not project onto a masked pixel is
/// replaced by one of its member points, so every target point projects into the mask.
///
/// The mask and depth image must have the same size (checked by the caller).
pub fn build_scene_cloud(
    depth: &DepthImage,
    mask: &Mask,
    k: &Intrinsics,
    params: &CloudParams,
) -> SceneCloud {
    use rayon::prelude::*;
    let w = depth.width as usize;
    let h = depth.height as usize;
    let stride = params.pixel_stride.max(1) as usize;
    let lo_mm = (params.min_depth * 1000.0).max(1.0);
    let hi_mm = params.max_depth * 1000.0;
    // Row bands accumulate on their own, then merge by voxel key.
    let bands = rayon::current_num_threads().max(1) * 2;
    let rows: Vec<usize> = (0..h).step_by(stride).collect();
    let band_len = rows.len().div_ceil(bands).max(1);
    let partial: Vec<Band> = rows
        .par_chunks(band_len)
        .map(|band| {
            let mut map: CellMap<usize> = CellMap::default();
            let mut accs: Vec<(u64, bool, Acc)> = Vec::new();
            for &v in band {
                for u in (0..w).step_by(stride) {
                    let i = v * w + u;
                    let d = depth.data[i] as f32;
                    if d < lo_mm || d > hi_mm {
                        continue;
                    }
                    let p = k.back_project(u as f32, v as f32, d * 0.001);
                    let target = mask.data[i] != 0;
                    let c = cell_of(p, params.voxel_size);
                    // Target and non-target points never share a key (z cells are doubled).
                    let key = cell_key(c[0], c[1], c[2] * 2 + target as i32);
                    let slot = *map.entry(key).or_insert_with(|| {
                        accs.push((
                            key,
                            target,
                            Acc {
                                sum: [0.0; 3],
                                count: 0,
                                member: p,
                            },
                        ));
                        accs.len() - 1
                    });
                    let a = &mut accs[slot].2;
                    a.sum[0] += p[0] as f64;
                    a.sum[1] += p[1] as f64;
                    a.sum[2] += p[2] as f64;
                    a.count += 1;
                }
            }
            (map, accs)
        })
        .collect();
    let mut parts = partial.into_iter();
    let (mut map, mut accs) = parts.next().unwrap_or_default();
    for (_, more) in parts {
        for (key, target, a) in more {
            match map.get(&key) {
                Some(&slot) => {
                    let b = &mut accs[slot].2;
                    for i in 0..3 {
                        b.sum[i] += a.sum[i];
                    }
                    b.count += a.count;
                }
                None => {
                    map.insert(key, accs.len());
                    accs.push((key, target, a));
                }
            }
        }
    }
    let mut cloud = SceneCloud {
        points: Vec::with_capacity(accs.len()),
        is_target: Vec::with_capacity(accs.len()),
    };
    for (_, target, a) in accs {
        let n = a.count as f64;
        let mut p = [
            (a.sum[0] / n) as f32,
            (a.sum[1] / n) as f32,
            (a.sum[2] / n) as f32,
        ];
        if target && !k.projects_into(p, mask) {
            p = a.member;
        }
        cloud.points.push(p);
        cloud.is_target.push(target);
    }
    cloud
}

/// Keeps one point per cube of side `cell` (the first seen), for coarse collision checks.
pub fn downsample(points: &[[f32; 3]], cell: f32) -> Vec<[f32; 3]> {
    let mut seen: CellMap<()> = CellMap::default();
    let mut out = Vec::new();
    for &p in points {
        let c = cell_of(p, cell);
        if seen.insert(cell_key(c[0], c[1], c[2]), ()).is_none() {
            out.push(p);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn back_projection_keeps_target_and_background_apart() {
        // A 40 x 30 image at 0.5 m; the left half masked.
        let (w, h) = (40u32, 30u32);
        let depth = DepthImage {
            width: w,
            height: h,
            data: vec![500; (w * h) as usize],
        };
        let mask = Mask {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| if i % w < 20 { 255 } else { 0 })
                .collect(),
        };
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 20.0,
            cy: 15.0,
        };
        let p = CloudParams {
            voxel_size: 0.01,
            min_depth: 0.1,
            max_depth: 2.0,
            pixel_stride: 1,
        };
        let cloud = build_scene_cloud(&depth, &mask, &k, &p);
        assert!(cloud.target_count() > 0 && cloud.target_count() < cloud.len());
        for (pt, &t) in cloud.points.iter().zip(&cloud.is_target) {
            assert!((pt[2] - 0.5).abs() < 1e-6);
            assert_eq!(k.projects_into(*pt, &mask), t, "{pt:?}");
        }
        // Out-of-range depth is ignored.
        let far = DepthImage {
            data: vec![3000; (w * h) as usize],
            ..depth
        };
        assert!(build_scene_cloud(&far, &mask, &k, &p).is_empty());
    }
}
