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
    /// Whether a jaw may touch the point: the target's points, and where the planner has a
    /// `mask_tolerance`, the other points that project into the mask grown by it.
    pub contact_allowed: Vec<bool>,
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
    /// Use every n-th pixel in each direction (1 = all), and every pixel of the objects' outlines
    /// (the near side of depth edges) up to `outline_max_depth`.
    pub pixel_stride: u32,
    /// Outline pixels are kept up to this depth, metres: beyond the hand's reach they change no
    /// grasp, and the sensor's noise (it grows with depth squared) reads as edges everywhere.
    pub outline_max_depth: f32,
}

/// A depth step larger than this (millimetres) is an object's outline; smaller ones (a flat fork
/// on the table is 3-5 mm) are not.
const EDGE_JUMP_MM: f32 = 10.0;

/// One row band's voxels: key -> slot, and per slot (key, target, accumulator).
type Band = (CellMap<usize>, Vec<(u64, bool, Acc)>);

struct Acc {
    sum: [f64; 3],
    count: u32,
    /// One member point, used where the centroid would project off the mask.
    member: [f32; 3],
}

/// Back-projects the valid pixels (depth within range) of the stride's grid and of the objects'
/// outlines, voxel-averages target and non-target points separately. A target voxel whose
/// centroid does not project onto a masked pixel is replaced by one of its member points, so
/// every target point projects into the mask.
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
    let valid = |i: usize| {
        let d = depth.data[i] as f32;
        d >= lo_mm && d <= hi_mm
    };
    // Off the stride's grid, a pixel is kept where it outlines an object: on the near side of a
    // depth edge, where the next pixels have no reading or lie farther than the surface's slope
    // through the opposite neighbour by more than `EDGE_JUMP_MM` (a plane seen at a grazing
    // angle steps more than that from pixel to pixel, and is no edge). Without them a stride of
    // n moves silhouettes up to n - 1 pixels inwards, and the same scene plans differently at a
    // finer resolution. (Adding the mask's border was tried: fork grips at 1280 x 720 then fell
    // from 75 % to 53 %.)
    let outline_mm = params.outline_max_depth * 1000.0;
    let on_outline = |u: usize, v: usize| {
        let d = depth.data[v * w + u] as f32;
        if d > outline_mm {
            return false;
        }
        // The pixel n steps along (du, dv), if inside the image.
        let at = |du: isize, dv: isize, n: isize| {
            let (x, y) = (u as isize + du * n, v as isize + dv * n);
            (x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h)
                .then(|| y as usize * w + x as usize)
        };
        let dep = |j: usize| depth.data[j] as f32;
        // The nearest reading within two pixels that way, and its distance: a single missing
        // pixel (the sensor's random dropouts) is looked across, two are a silhouette.
        let reading = |du: isize, dv: isize| {
            (1..=2).find_map(|n| at(du, dv, n).filter(|&j| valid(j)).map(|j| (j, n)))
        };
        [(1, 0), (-1, 0), (0, 1), (0, -1)]
            .into_iter()
            .any(|(du, dv)| {
                if at(du, dv, 1).is_none() {
                    return false;
                }
                let Some((j, n)) = reading(du, dv) else {
                    return true;
                };
                // The surface's slope a pixel: behind this pixel, or else beyond the reading.
                let slope = match reading(-du, -dv) {
                    Some((o, m)) => (d - dep(o)) / m as f32,
                    None => at(du, dv, n + 1)
                        .filter(|&f| valid(f))
                        .map_or(0.0, |f| dep(f) - dep(j)),
                };
                dep(j) - d - n as f32 * slope > EDGE_JUMP_MM
            })
    };
    // Row bands accumulate on their own, then merge by voxel key.
    let bands = rayon::current_num_threads().max(1) * 2;
    let rows: Vec<usize> = (0..h).collect();
    let band_len = rows.len().div_ceil(bands).max(1);
    let partial: Vec<Band> = rows
        .par_chunks(band_len)
        .map(|band| {
            let mut map: CellMap<usize> = CellMap::default();
            let mut accs: Vec<(u64, bool, Acc)> = Vec::new();
            for &v in band {
                let grid_row = v % stride == 0;
                for u in 0..w {
                    let i = v * w + u;
                    if !valid(i) {
                        continue;
                    }
                    let on_grid = grid_row && u % stride == 0;
                    if !on_grid && !on_outline(u, v) {
                        continue;
                    }
                    let d = depth.data[i] as f32;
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
        contact_allowed: Vec::new(),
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
    cloud.contact_allowed = cloud.is_target.clone();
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

    /// fx = fy = 100 px, the principal point at (cx, cy).
    fn camera(cx: f32, cy: f32) -> Intrinsics {
        Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx,
            cy,
        }
    }

    /// Depths 0.1-2 m, outlines everywhere in that range.
    fn params(voxel_size: f32, pixel_stride: u32) -> CloudParams {
        CloudParams {
            voxel_size,
            min_depth: 0.1,
            max_depth: 2.0,
            pixel_stride,
            outline_max_depth: 2.0,
        }
    }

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
        let k = camera(20.0, 15.0);
        let p = params(0.01, 1);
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

    #[test]
    fn a_stride_keeps_the_outline_of_objects() {
        // A 60 x 60 table at 0.5 m with a box 50 mm nearer over columns and rows 10..=29; the box
        // is the mask. At stride 3 the grid's last box column is 27: column 29 is the outline.
        let (w, h) = (60u32, 60u32);
        let on_box = |i: u32| (10..30).contains(&(i % w)) && (10..30).contains(&(i / w));
        let depth = DepthImage {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| if on_box(i) { 450 } else { 500 })
                .collect(),
        };
        let mask = Mask {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| if on_box(i) { 255 } else { 0 })
                .collect(),
        };
        let k = camera(30.0, 30.0);
        let p = params(0.001, 3);
        let cloud = build_scene_cloud(&depth, &mask, &k, &p);
        let columns: Vec<f32> = cloud
            .points
            .iter()
            .zip(&cloud.is_target)
            .filter(|(_, t)| **t)
            .map(|(q, _)| q[0] / q[2] * k.fx + k.cx)
            .collect();
        let max = columns.iter().cloned().fold(f32::MIN, f32::max);
        let min = columns.iter().cloned().fold(f32::MAX, f32::min);
        assert!(
            (max - 29.0).abs() < 0.01 && (min - 10.0).abs() < 0.01,
            "{min}..{max}"
        );
        // The box's inside stays on the grid: its 6 x 6 grid pixels (columns and rows 12..=27)
        // and the 76 pixels of its border, none of which is on the grid.
        assert_eq!(cloud.target_count(), 6 * 6 + 76);
    }

    #[test]
    fn a_steep_plane_or_a_lone_dropout_is_no_outline() {
        // A 30 x 30 plane stepping 15 mm a row (steeper than the edge threshold), one pixel off
        // the stride's grid without a reading: at stride 3 only the 10 x 10 grid pixels remain.
        let (w, h) = (30u32, 30u32);
        let mut data: Vec<u16> = (0..w * h).map(|i| (500 + 15 * (i / w)) as u16).collect();
        data[(16 * w + 16) as usize] = 0;
        let depth = DepthImage {
            width: w,
            height: h,
            data,
        };
        let mask = Mask {
            width: w,
            height: h,
            data: vec![0; (w * h) as usize],
        };
        let k = camera(15.0, 15.0);
        let p = params(0.001, 3);
        assert_eq!(build_scene_cloud(&depth, &mask, &k, &p).len(), 100);
    }
}
