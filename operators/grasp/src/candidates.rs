//! Candidate gripper orientations: GraspNet's view / in-plane angle grid around a point
//! (REFERENCE.md §2), restricted to approaches close to the camera ray through the point (the
//! hand then moves through space the camera has seen to be free).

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

/// GraspNet's base frame of an approach `ax` (unit): `ay = (-ax.y, ax.x, 0)` normalised
/// (`(0, 1, 0)` when zero), `az = ax x ay`. Returns `(ay, az)`.
pub fn approach_basis(ax: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    let mut ay = [-ax[1], ax[0], 0.0];
    let n = (ay[0] * ay[0] + ay[1] * ay[1]).sqrt();
    if n < 1e-6 {
        ay = [0.0, 1.0, 0.0];
    } else {
        ay = [ay[0] / n, ay[1] / n, 0.0];
    }
    let az = cross(ax, ay);
    (ay, az)
}

/// GraspNet's rotation `R = [ax, ay, az] Rx(angle)`, row-major (columns: approach, closing,
/// height).
pub fn graspnet_rotation(ax: [f32; 3], angle: f32) -> [[f32; 3]; 3] {
    let (ay0, az0) = approach_basis(ax);
    let (s, c) = angle.sin_cos();
    let ay = lin(ay0, c, az0, s);
    let az = lin(ay0, -s, az0, c);
    std::array::from_fn(|i| [ax[i], ay[i], az[i]])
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

#[inline]
pub fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub fn normalise(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt().max(1e-12);
    [a[0] / n, a[1] / n, a[2] / n]
}
#[inline]
fn lin(a: [f32; 3], s: f32, b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] * s + b[0] * t,
        a[1] * s + b[1] * t,
        a[2] * s + b[2] * t,
    ]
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

    #[test]
    fn rotation_is_proper_and_starts_at_the_approach() {
        for &ax in &[
            [0.0, 0.0, 1.0],
            normalise([0.2, -0.4, 0.9]),
            [1.0, 0.0, 0.0],
        ] {
            for k in 0..12 {
                let r = graspnet_rotation(ax, k as f32 * std::f32::consts::PI / 12.0);
                let col = |j: usize| [r[0][j], r[1][j], r[2][j]];
                assert!((dot(col(0), ax) - 1.0).abs() < 1e-5);
                assert!(dot(col(0), col(1)).abs() < 1e-5 && dot(col(1), col(2)).abs() < 1e-5);
                let c = cross(col(0), col(1));
                assert!((dot(c, col(2)) - 1.0).abs() < 1e-5, "right-handed");
            }
        }
    }
}
