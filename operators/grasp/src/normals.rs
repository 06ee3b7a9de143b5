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
    let c = points[index];
    let mut n = 0usize;
    let mut mean = Vector3::<f64>::zeros();
    let mut outer = Matrix3::<f64>::zeros();
    grid.for_each_within(points, c, radius, |j| {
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
}
