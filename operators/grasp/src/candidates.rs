//! Candidate gripper orientations: GraspNet's view / in-plane angle grid around a point
//! (REFERENCE.md §2), restricted to approaches close to the camera ray through the point (the
//! hand then moves through space the camera has seen to be free).

use gasflow_hand::vec3::{dot, normalise};

/// GraspNet's `n` views on a Fibonacci sphere: `z = (2i+1)/n - 1`,
/// `x = sqrt(1-z^2) cos(2 pi i phi)`, `y = sqrt(1-z^2) sin(2 pi i phi)`, `phi = (sqrt 5 - 1)/2`.
/// The approach of view `i` is `-view`.
pub fn fibonacci_views(n: usize) -> Vec<[f32; 3]> {
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    (0..n)
        .map(|i| {
            let z = (2.0 * i as f64 + 1.0) / n as f64 - 1.0;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let a = 2.0 * std::f64::consts::PI * i as f64 * phi;
            [(r * a.cos()) as f32, (r * a.sin()) as f32, z as f32]
        })
        .collect()
}

/// The approaches to try at a camera-frame `point` with surface `normal` (facing the camera):
/// the camera ray through the point, the views of `views` within `cone` radians of that ray,
/// and `-normal` when it is within `normal_cone` radians of the ray.
pub fn approach_directions(
    point: [f32; 3],
    normal: [f32; 3],
    views: &[[f32; 3]],
    cone: f32,
    normal_cone: f32,
) -> Vec<[f32; 3]> {
    let ray = normalise(point);
    let mut out = vec![ray];
    let cos_cone = cone.cos();
    for v in views {
        let a = [-v[0], -v[1], -v[2]];
        if dot(a, ray) >= cos_cone && dot(a, ray) < 0.9999 {
            out.push(a);
        }
    }
    let an = [-normal[0], -normal[1], -normal[2]];
    if dot(an, ray) >= normal_cone.cos() && dot(an, ray) < 0.9999 {
        out.push(normalise(an));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_are_unit_and_spread() {
        let v = fibonacci_views(300);
        assert_eq!(v.len(), 300);
        for p in &v {
            assert!((dot(*p, *p) - 1.0).abs() < 1e-5);
        }
        // Every direction has a view within 10 degrees.
        let test = normalise([0.3, -0.5, 0.8]);
        assert!(v.iter().any(|p| dot(*p, test) > 10f32.to_radians().cos()));
    }
}
