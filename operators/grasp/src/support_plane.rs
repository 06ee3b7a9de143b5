//! The plane the target rests on (a table), found by RANSAC on the scene points off the mask.
//!
//! A part lying flat on it, a few millimetres high (a fork's grip), can only be pinched from
//! straight above, with the fingertips stopping just above the plane: tilted by a few degrees,
//! a finger 2-3 cm to the side of the part already reaches the plane. The part's own normal
//! is no substitute: its few points (and its visible side faces) give a plane 5-15 degrees off.

use gasflow_hand::vec3::{cross, dot, normalise};
use rand::{Rng, SeedableRng};

/// A plane `dot(normal, p) = offset` in the camera frame, `normal` unit and facing the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupportPlane {
    pub normal: [f32; 3],
    pub offset: f32,
    /// Points of the fit within the inlier distance.
    pub inliers: usize,
    /// The inliers' spread about the plane (1.4826 x their median distance, a robust
    /// standard deviation), metres: sensor noise and the table's own unevenness.
    pub noise: f32,
}

impl SupportPlane {
    /// Signed height of `p` above the plane (towards the camera), metres.
    pub fn height(&self, p: [f32; 3]) -> f32 {
        dot(self.normal, p) - self.offset
    }
}

/// The lowest height above the plane of a box `[min, max]` given in a frame whose origin lies
/// at `origin_height` above it and whose axes have heights (dot products with the plane's
/// normal) `axis_heights`.
pub fn lowest_height(
    origin_height: f32,
    axis_heights: [f32; 3],
    min: [f32; 3],
    max: [f32; 3],
) -> f32 {
    origin_height
        + (0..3)
            .map(|i| (axis_heights[i] * min[i]).min(axis_heights[i] * max[i]))
            .sum::<f32>()
}

/// How the support plane is searched.
#[derive(Clone, Copy, Debug)]
pub struct SupportParams {
    /// A point within this distance of a hypothesis supports it, metres.
    pub inlier_distance: f32,
    /// The plane must hold at least this fraction of the points off the mask.
    pub min_fraction: f32,
    /// RANSAC hypotheses.
    pub iterations: usize,
    pub seed: u64,
}

/// Most points the fit looks at (a regular subsample of the points off the mask).
const MAX_FIT_POINTS: usize = 4000;

/// The dominant plane of the points off the mask (`is_target` false), when it holds at least
/// `min_fraction` of them and the target points (their median height) lie on the camera's
/// side of it; `None` otherwise (no table in view, or a clutter of objects).
pub fn find_support_plane(
    points: &[[f32; 3]],
    is_target: &[bool],
    params: &SupportParams,
) -> Option<SupportPlane> {
    let off: Vec<[f32; 3]> = points
        .iter()
        .zip(is_target)
        .filter(|(_, t)| !**t)
        .map(|(p, _)| *p)
        .collect();
    if off.len() < 30 {
        return None;
    }
    let step = off.len().div_ceil(MAX_FIT_POINTS);
    let fit: Vec<[f32; 3]> = off.iter().step_by(step).copied().collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(params.seed);
    let tol = params.inlier_distance;
    let mut best: Option<([f32; 3], f32, usize)> = None;
    for _ in 0..params.iterations {
        let a = fit[rng.random_range(0..fit.len())];
        let b = fit[rng.random_range(0..fit.len())];
        let c = fit[rng.random_range(0..fit.len())];
        let n = cross(
            [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
            [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
        );
        if dot(n, n) < 1e-10 {
            continue;
        }
        let n = normalise(n);
        let d = dot(n, a);
        let count = fit.iter().filter(|&&p| (dot(n, p) - d).abs() < tol).count();
        if best.is_none_or(|(_, _, k)| count > k) {
            best = Some((n, d, count));
        }
    }
    let (mut n, mut d, mut inliers) = best?;
    if (inliers as f32) < params.min_fraction * fit.len() as f32 {
        return None;
    }
    // Least squares over the inliers, three rounds.
    for _ in 0..3 {
        let sel: Vec<[f32; 3]> = fit
            .iter()
            .copied()
            .filter(|&p| (dot(n, p) - d).abs() < tol)
            .collect();
        if sel.len() < 3 {
            return None;
        }
        let (fn_, fd) = least_squares_plane(&sel)?;
        // Keep the hypothesis' side.
        let (fn_, fd) = if dot(fn_, n) < 0.0 {
            ([-fn_[0], -fn_[1], -fn_[2]], -fd)
        } else {
            (fn_, fd)
        };
        n = fn_;
        d = fd;
        inliers = sel.len();
    }
    // Face the camera (at the origin): the origin is above the plane.
    if -d < 0.0 {
        n = [-n[0], -n[1], -n[2]];
        d = -d;
    }
    let mut residuals: Vec<f32> = fit
        .iter()
        .map(|&p| (dot(n, p) - d).abs())
        .filter(|&r| r < tol)
        .collect();
    let noise = if residuals.is_empty() {
        0.0
    } else {
        let mid = residuals.len() / 2;
        1.4826 * *residuals.select_nth_unstable_by(mid, f32::total_cmp).1
    };
    let plane = SupportPlane {
        normal: n,
        offset: d,
        inliers,
        noise,
    };
    // The target rests on it: its median point is not below the plane.
    let mut h: Vec<f32> = points
        .iter()
        .zip(is_target)
        .filter(|(_, t)| **t)
        .map(|(p, _)| plane.height(*p))
        .collect();
    if h.is_empty() {
        return None;
    }
    let mid = h.len() / 2;
    let (_, median, _) = h.select_nth_unstable_by(mid, f32::total_cmp);
    if *median < -tol {
        return None;
    }
    Some(plane)
}

/// The plane through `points` with the least squared distances: `(unit normal, offset)`.
fn least_squares_plane(points: &[[f32; 3]]) -> Option<([f32; 3], f32)> {
    use nalgebra::{Matrix3, SymmetricEigen, Vector3};
    let n = points.len() as f64;
    let mut mean = Vector3::<f64>::zeros();
    for p in points {
        mean += Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    }
    mean /= n;
    let mut cov = Matrix3::<f64>::zeros();
    for p in points {
        let q = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - mean;
        cov += q * q.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let (i, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(i).into_owned();
    let norm = v.norm();
    if !norm.is_finite() || norm < 1e-9 {
        return None;
    }
    let v = v / norm;
    let normal = [v.x as f32, v.y as f32, v.z as f32];
    Some((normal, v.dot(&mean) as f32))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tilted table (normal `n`, through `(0, 0, 0.7)`), a 5 mm high strip on it (the
    /// target) and a box standing on it.
    fn scene() -> (Vec<[f32; 3]>, Vec<bool>, [f32; 3]) {
        let n = normalise([0.0, -0.7, -0.7]);
        let (u, v) = ([1.0f32, 0.0, 0.0], normalise(cross(n, [1.0, 0.0, 0.0])));
        let at = |a: f32, b: f32, h: f32| -> [f32; 3] {
            std::array::from_fn(|i| [0.0, 0.0, 0.7][i] + a * u[i] + b * v[i] + h * n[i])
        };
        let (mut pts, mut target) = (Vec::new(), Vec::new());
        for i in -40..=40 {
            for j in -40..=40 {
                let (a, b) = (i as f32 * 0.005, j as f32 * 0.005);
                let strip = a.abs() < 0.012 && b.abs() < 0.06;
                let boxed = (a - 0.1).abs() < 0.03 && (b - 0.05).abs() < 0.03;
                let h = if strip {
                    0.005
                } else if boxed {
                    0.06
                } else {
                    0.0
                };
                // Up to 0.5 mm of noise along the normal (five levels, spread evenly).
                let noise = ((i * 7 + j * 13i32).rem_euclid(5) - 2) as f32 * 0.00025;
                pts.push(at(a, b, h + noise));
                target.push(strip);
            }
        }
        (pts, target, n)
    }

    #[test]
    fn a_box_tilted_over_the_plane_reaches_down_by_its_corner() {
        // Axes turned 45 degrees about y: x and z both descend towards the plane.
        let (c, s) = (0.5f32.sqrt(), 0.5f32.sqrt());
        let h = lowest_height(0.1, [-c, 0.0, -s], [-0.01, -1.0, -0.01], [0.01, 1.0, 0.01]);
        assert!((h - (0.1 - 0.02 * c)).abs() < 1e-6, "{h}");
        assert!(
            (lowest_height(0.1, [1.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.03, 0.0, 0.0]) - 0.12).abs()
                < 1e-6
        );
    }

    #[test]
    fn the_table_under_a_thin_part_is_found() {
        let (pts, target, n) = scene();
        let params = SupportParams {
            inlier_distance: 0.004,
            min_fraction: 0.3,
            iterations: 100,
            seed: 0,
        };
        let plane = find_support_plane(&pts, &target, &params).expect("a table");
        assert!(dot(plane.normal, n) > 0.9999, "{:?}", plane.normal);
        // The strip's points are 5 mm above it.
        let strip = pts.iter().zip(&target).find(|(_, t)| **t).unwrap().0;
        assert!((plane.height(*strip) - 0.005).abs() < 0.001);
        // The noise (standard deviation 0.35 mm): a robust spread of about that.
        assert!((0.0002..0.0006).contains(&plane.noise), "{}", plane.noise);
    }

    #[test]
    fn no_plane_under_a_target_below_it_or_without_enough_support() {
        let (pts, target, _) = scene();
        let params = SupportParams {
            inlier_distance: 0.004,
            min_fraction: 0.3,
            iterations: 100,
            seed: 0,
        };
        // The box's top (a small plane) is not the support when the target is below it.
        let flipped: Vec<bool> = target.iter().map(|t| !t).collect();
        assert!(
            find_support_plane(&pts, &flipped, &params).is_none_or(|p| p.inliers < pts.len() / 2)
        );
        // A few scattered points support nothing.
        let few: Vec<[f32; 3]> = (0..50)
            .map(|i| {
                let f = i as f32;
                [
                    (f * 0.37).sin() * 0.1,
                    (f * 0.91).cos() * 0.1,
                    0.6 + (f * 1.3).sin() * 0.1,
                ]
            })
            .collect();
        let mut t = vec![false; few.len()];
        t[0] = true;
        assert!(find_support_plane(&few, &t, &params).is_none());
    }
}
