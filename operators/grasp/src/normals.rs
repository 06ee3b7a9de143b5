//! Surface normals by PCA over the neighbours within a radius, oriented towards the camera.

use crate::voxel_grid::VoxelGrid;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// The unit normal at `points[index]`: the eigenvector of the smallest eigenvalue of the
/// neighbours' covariance, flipped to face the camera origin. `None` with fewer than
/// `min_neighbours` neighbours within `radius` metres.
pub fn pca_normal(
    points: &[[f32; 3]],
    grid: &VoxelGrid,
    index: usize,
    radius: f32,
    min_neighbours: usize,
) -> Option<[f32; 3]> {
    pca_normal_among(points, grid, index, radius, min_neighbours, |_| true)
}

/// [`pca_normal`] over the neighbours `keep` accepts (by point index) only: the normal of
/// one surface where another lies within the radius (a thin part on a table: mixed, the two
/// parallel planes a few millimetres apart tilt the fitted plane by 15-20 degrees).
pub fn pca_normal_among(
    points: &[[f32; 3]],
    grid: &VoxelGrid,
    index: usize,
    radius: f32,
    min_neighbours: usize,
    keep: impl Fn(u32) -> bool,
) -> Option<[f32; 3]> {
    let c = points[index];
    let mut n = 0usize;
    let mut mean = Vector3::<f64>::zeros();
    let mut outer = Matrix3::<f64>::zeros();
    grid.for_each_within(points, c, radius, |j| {
        if !keep(j) {
            return;
        }
        let p = points[j as usize];
        let q = Vector3::new(
            (p[0] - c[0]) as f64,
            (p[1] - c[1]) as f64,
            (p[2] - c[2]) as f64,
        );
        mean += q;
        outer += q * q.transpose();
        n += 1;
    });
    if n < min_neighbours.max(3) {
        return None;
    }
    let nf = n as f64;
    mean /= nf;
    let cov = outer / nf - mean * mean.transpose();
    let eig = SymmetricEigen::new(cov);
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let mut nv = eig.eigenvectors.column(imin).into_owned();
    let norm = nv.norm();
    if !norm.is_finite() || norm < 1e-9 {
        return None;
    }
    nv /= norm;
    // Camera at the origin: the normal faces it when n . (0 - p) > 0.
    let towards = -(nv.x * c[0] as f64 + nv.y * c[1] as f64 + nv.z * c[2] as f64);
    if towards < 0.0 {
        nv = -nv;
    }
    Some([nv.x as f32, nv.y as f32, nv.z as f32])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_facing_the_camera_has_its_normal_towards_it() {
        // The plane z = 0.5 - 0.5 x (tilted), sampled on a grid.
        let mut pts = Vec::new();
        for i in -10..=10 {
            for j in -10..=10 {
                let (x, y) = (i as f32 * 0.003, j as f32 * 0.003);
                pts.push([x, y, 0.5 - 0.5 * x]);
            }
        }
        let grid = VoxelGrid::new(&pts, 0.02);
        let n = pca_normal(&pts, &grid, 220, 0.012, 6).expect("enough neighbours");
        let expect = [-0.5f32 / 1.25f32.sqrt(), 0.0, -1.0 / 1.25f32.sqrt()];
        let d = n[0] * expect[0] + n[1] * expect[1] + n[2] * expect[2];
        assert!(d > 0.999, "{n:?}");
        assert!(pca_normal(&pts[..2], &VoxelGrid::new(&pts[..2], 0.02), 0, 0.012, 6).is_none());
    }

    #[test]
    fn a_strip_on_a_plane_keeps_its_own_normal_among_its_own_points() {
        // A 2.4 cm strip 5 mm above the plane z = 0.5 (camera looking along +z): mixed, the
        // two levels tilt the fit; among the strip's points it is the plane's normal.
        let mut pts = Vec::new();
        let mut on_strip = Vec::new();
        for i in -10..=10 {
            for j in -10..=10 {
                let (x, y) = (i as f32 * 0.002, j as f32 * 0.002);
                let strip = x > -0.004 && x < 0.02;
                pts.push([x, y, if strip { 0.495 } else { 0.5 }]);
                on_strip.push(strip);
            }
        }
        let grid = VoxelGrid::new(&pts, 0.02);
        // A point at the strip's edge.
        let i = (0..pts.len()).find(|&i| on_strip[i] && pts[i][0] < -0.001 && pts[i][1] == 0.0);
        let i = i.expect("an edge point");
        let mixed = pca_normal(&pts, &grid, i, 0.012, 6).unwrap();
        let own = pca_normal_among(&pts, &grid, i, 0.012, 6, |j| on_strip[j as usize]).unwrap();
        assert!(own[2] < -0.9999, "{own:?}");
        assert!(mixed[2] > -0.99, "{mixed:?}");
    }
}
