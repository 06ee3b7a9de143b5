//! Non-maximum suppression of grasps: a grasp is dropped when a better one lies within both
//! the translation and the rotation threshold (GraspNet: 3 cm, 30 degrees).

use gasflow_hand::grasp::Grasp;

/// Rotation angle between two grasps, radians, treating the 180-degree turn about the approach
/// as the same grasp (the jaws are symmetric).
pub fn rotation_distance(a: &[[f32; 3]; 3], b: &[[f32; 3]; 3]) -> f32 {
    // trace(A^T B) and, for B turned about its x axis (y and z columns negated),
    // trace(A^T B Rx(pi)) = c00 - c11 - c22 where c = A^T B diagonal terms.
    let mut c = [0.0f32; 3];
    for (k, ck) in c.iter_mut().enumerate() {
        for i in 0..3 {
            *ck += a[i][k] * b[i][k];
        }
    }
    let t1 = c[0] + c[1] + c[2];
    let t2 = c[0] - c[1] - c[2];
    let t = t1.max(t2);
    ((t - 1.0) * 0.5).clamp(-1.0, 1.0).acos()
}

/// Keeps at most `keep` grasps, best `quality` first, dropping any grasp within
/// `max_translation` metres AND `max_rotation` radians of one already kept.
pub fn non_maximum_suppression(
    mut grasps: Vec<Grasp>,
    max_translation: f32,
    max_rotation: f32,
    keep: usize,
) -> Vec<Grasp> {
    grasps.sort_by(|a, b| b.quality.total_cmp(&a.quality));
    let mut kept: Vec<Grasp> = Vec::new();
    for g in grasps {
        if kept.len() >= keep {
            break;
        }
        let near = kept.iter().any(|k| {
            let d = [
                g.translation[0] - k.translation[0],
                g.translation[1] - k.translation[1],
                g.translation[2] - k.translation[2],
            ];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() < max_translation
                && rotation_distance(&g.rotation, &k.rotation) < max_rotation
        });
        if !near {
            kept.push(g);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use gasflow_hand::grasp::graspnet_rotation;

    fn grasp(t: [f32; 3], angle: f32, quality: f32) -> Grasp {
        Grasp {
            score: 0.9,
            friction: 0.2,
            required_friction: 0.0,
            quality,
            width: 0.05,
            contact_width: 0.04,
            height: 0.02,
            depth: 0.02,
            rotation: graspnet_rotation([0.0, 0.0, 1.0], angle),
            translation: t,
            contacts: [t, t],
            object_id: -1,
        }
    }

    #[test]
    fn near_duplicates_are_suppressed() {
        let d = 10f32.to_radians();
        let gs = vec![
            grasp([0.0, 0.0, 0.5], 0.0, 0.5),
            grasp([0.01, 0.0, 0.5], d, 0.9),                 // best
            grasp([0.0, 0.01, 0.5], 0.0, 0.7),               // 1.4 cm, 10 degrees from best: gone
            grasp([0.0, 0.0, 0.5], 60f32.to_radians(), 0.6), // same place, other angle: kept
            grasp([0.1, 0.0, 0.5], 0.0, 0.4),                // 9 cm away: kept
            grasp([0.0, 0.0, 0.5], std::f32::consts::PI + d, 0.3), // the jaws turned: gone
        ];
        let kept = non_maximum_suppression(gs, 0.03, 30f32.to_radians(), 10);
        let q: Vec<f32> = kept.iter().map(|g| g.quality).collect();
        assert_eq!(q, vec![0.9, 0.6, 0.4]);
    }

    #[test]
    fn keep_caps_the_count() {
        let gs = (0..20)
            .map(|i| grasp([i as f32 * 0.1, 0.0, 0.5], 0.0, i as f32))
            .collect();
        assert_eq!(non_maximum_suppression(gs, 0.03, 0.5, 5).len(), 5);
    }
}
