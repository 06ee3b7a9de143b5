//! Two-contact force closure (Nguyen 1988) and GraspNet's friction-coefficient ladder.
//!
//! With inward contact normals `n1`, `n2` (the directions the fingers push) and the line
//! between the contacts, the grasp is in force closure at friction `mu` when both angles between
//! a normal and the line towards the other contact are at most `atan(mu)` (REFERENCE.md §4).

use crate::vec3::{dot, norm, sub};

/// GraspNet's friction ladder: the score of a grasp is the smallest of these that passes.
pub const MU_LADDER: [f32; 6] = [0.2, 0.4, 0.6, 0.8, 1.0, 1.2];

/// The smallest friction coefficient at which the two contacts are in force closure:
/// `tan` of the larger angle between an inward normal and the line to the other contact.
/// Infinite when a normal points away from the other contact (angle >= 90 degrees) or the
/// input is degenerate.
pub fn required_friction(
    c1: [f32; 3],
    n1_inward: [f32; 3],
    c2: [f32; 3],
    n2_inward: [f32; 3],
) -> f32 {
    let line = sub(c2, c1);
    let len = norm(line);
    let (l1, l2) = (norm(n1_inward), norm(n2_inward));
    if !(len > 1e-9 && l1 > 1e-9 && l2 > 1e-9) {
        return f32::INFINITY;
    }
    let cos1 = dot(n1_inward, line) / (len * l1);
    let cos2 = -dot(n2_inward, line) / (len * l2);
    let cos = cos1.min(cos2);
    if cos.is_nan() || cos <= 1e-6 {
        return f32::INFINITY;
    }
    let cos = cos.min(1.0);
    (1.0 - cos * cos).sqrt() / cos
}

/// The smallest mu of [`MU_LADDER`] that is at least `required`, `None` when none is.
pub fn ladder_mu(required: f32) -> Option<f32> {
    // A hair of tolerance so that an exact tan(atan(mu)) does not miss its own rung.
    MU_LADDER.iter().copied().find(|&mu| required <= mu + 1e-5)
}

/// Whether the contacts are in force closure at friction `mu`.
pub fn in_force_closure(
    c1: [f32; 3],
    n1_inward: [f32; 3],
    c2: [f32; 3],
    n2_inward: [f32; 3],
    mu: f32,
) -> bool {
    required_friction(c1, n1_inward, c2, n2_inward) <= mu + 1e-5
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn antipodal_contacts_need_no_friction() {
        let r = required_friction(
            [0.0, -0.02, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.02, 0.0],
            [0.0, -1.0, 0.0],
        );
        assert!(r.abs() < 1e-6);
        assert_eq!(ladder_mu(r), Some(0.2));
    }

    #[test]
    fn tilted_normal_needs_tan_of_its_angle() {
        // One normal tilted by 30 degrees from the line: mu = tan 30 = 0.577 -> rung 0.6.
        let a = 30f32.to_radians();
        let r = required_friction(
            [0.0, -0.02, 0.0],
            [a.sin(), a.cos(), 0.0],
            [0.0, 0.02, 0.0],
            [0.0, -1.0, 0.0],
        );
        assert!((r - a.tan()).abs() < 1e-4, "{r}");
        assert_eq!(ladder_mu(r), Some(0.6));
        assert!(!in_force_closure(
            [0.0, -0.02, 0.0],
            [a.sin(), a.cos(), 0.0],
            [0.0, 0.02, 0.0],
            [0.0, -1.0, 0.0],
            0.4
        ));
        // 45 degrees: mu exactly 1.0; 50 degrees: 1.19 -> 1.2; 60 degrees: 1.73, no rung.
        for (deg, rung) in [(45f32, Some(1.0)), (50.0, Some(1.2)), (60.0, None)] {
            let a = deg.to_radians();
            let r = required_friction(
                [0.0, -0.02, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.02, 0.0],
                [a.sin(), -a.cos(), 0.0],
            );
            assert_eq!(ladder_mu(r), rung, "{deg} degrees: {r}");
        }
    }

    #[test]
    fn offset_contacts_tilt_the_line() {
        // Parallel faces, but contacts offset along the face by the face distance: the line is
        // at 45 degrees to both normals, so mu = 1.
        let r = required_friction(
            [0.0, -0.02, 0.0],
            [0.0, 1.0, 0.0],
            [0.04, 0.02, 0.0],
            [0.0, -1.0, 0.0],
        );
        assert!((r - 1.0).abs() < 1e-4, "{r}");
    }

    #[test]
    fn normals_pointing_apart_never_close() {
        let r = required_friction(
            [0.0, -0.02, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.02, 0.0],
            [0.0, 1.0, 0.0],
        );
        assert!(r.is_infinite());
        assert_eq!(ladder_mu(r), None);
    }
}
