//! Safety checks shared by both executors (`sim`, `ros2`): refuse grasps that are stale, outside
//! the workspace, or wider than the gripper opens. Each refusal says why.

use serde::{Deserialize, Serialize};

/// Limits an executor enforces. Defaults: 2 s time-to-live, a box within the Panda's reach in
/// front of its base (x 0.2..0.8, y -0.4..0.4, z 0.0..0.6 m, robot base frame), the Panda's
/// 0.08 m maximum opening.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Oldest grasp accepted, seconds after the frame it was planned on was captured.
    pub ttl_s: f64,
    /// Workspace box for the TCP, robot base frame, metres.
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// Widest opening accepted, metres.
    pub max_width: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            ttl_s: 2.0,
            workspace_min: [0.2, -0.4, 0.0],
            workspace_max: [0.8, 0.4, 0.6],
            max_width: 0.08,
        }
    }
}

/// Why a grasp was refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error, Serialize, Deserialize)]
pub enum Refusal {
    #[error("grasp is {age_s:.3} s old, older than the {ttl_s} s time-to-live")]
    Stale { age_s: f64, ttl_s: f64 },
    #[error("grasp is stamped {ahead_s:.3} s in the future (clocks out of sync?)")]
    FromTheFuture { ahead_s: f64 },
    #[error("TCP position {position:?} m is outside the workspace box {min:?}..{max:?}")]
    OutsideWorkspace {
        position: [f64; 3],
        min: [f64; 3],
        max: [f64; 3],
    },
    #[error("opening {width:.4} m is wider than the gripper's {max:.4} m")]
    TooWide { width: f64, max: f64 },
    #[error("grasp pose or width is not finite")]
    NotFinite,
}

/// Largest clock skew tolerated for a stamp ahead of `now`, seconds.
const FUTURE_TOLERANCE_S: f64 = 0.05;

/// Checks a grasp whose TCP sits at `tcp_position` (robot base frame) with opening `width`,
/// planned on a frame captured at `captured_ns`, at time `now_ns` (both nanoseconds since the
/// Unix epoch).
pub fn check(
    tcp_position: [f64; 3],
    width: f64,
    captured_ns: u64,
    now_ns: u64,
    cfg: &SafetyConfig,
) -> Result<(), Refusal> {
    if tcp_position.iter().any(|v| !v.is_finite()) || !width.is_finite() {
        return Err(Refusal::NotFinite);
    }
    if captured_ns > now_ns {
        let ahead_s = (captured_ns - now_ns) as f64 * 1e-9;
        if ahead_s > FUTURE_TOLERANCE_S {
            return Err(Refusal::FromTheFuture { ahead_s });
        }
    } else {
        let age_s = (now_ns - captured_ns) as f64 * 1e-9;
        if age_s > cfg.ttl_s {
            return Err(Refusal::Stale {
                age_s,
                ttl_s: cfg.ttl_s,
            });
        }
    }
    let inside = (0..3).all(|i| {
        tcp_position[i] >= cfg.workspace_min[i] && tcp_position[i] <= cfg.workspace_max[i]
    });
    if !inside {
        return Err(Refusal::OutsideWorkspace {
            position: tcp_position,
            min: cfg.workspace_min,
            max: cfg.workspace_max,
        });
    }
    if width > cfg.max_width + 1e-9 {
        return Err(Refusal::TooWide {
            width,
            max: cfg.max_width,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_700_000_000_000_000_000;

    #[test]
    fn a_fresh_grasp_inside_the_box_passes() {
        assert_eq!(
            check(
                [0.5, 0.0, 0.2],
                0.05,
                NOW - 500_000_000,
                NOW,
                &SafetyConfig::default()
            ),
            Ok(())
        );
    }

    #[test]
    fn stale_grasps_are_refused() {
        let r = check(
            [0.5, 0.0, 0.2],
            0.05,
            NOW - 3_000_000_000,
            NOW,
            &SafetyConfig::default(),
        );
        assert!(
            matches!(r, Err(Refusal::Stale { age_s, .. }) if (age_s - 3.0).abs() < 1e-9),
            "{r:?}"
        );
        assert!(r.unwrap_err().to_string().contains("time-to-live"));
        let r = check(
            [0.5, 0.0, 0.2],
            0.05,
            NOW + 1_000_000_000,
            NOW,
            &SafetyConfig::default(),
        );
        assert!(matches!(r, Err(Refusal::FromTheFuture { .. })), "{r:?}");
    }

    #[test]
    fn grasps_outside_the_workspace_are_refused() {
        for p in [
            [0.1, 0.0, 0.2],
            [0.5, 0.5, 0.2],
            [0.5, 0.0, -0.01],
            [0.5, 0.0, 0.7],
        ] {
            let r = check(p, 0.05, NOW, NOW, &SafetyConfig::default());
            assert!(
                matches!(r, Err(Refusal::OutsideWorkspace { .. })),
                "{p:?}: {r:?}"
            );
        }
        assert!(matches!(
            check(
                [f64::NAN, 0.0, 0.2],
                0.05,
                NOW,
                NOW,
                &SafetyConfig::default()
            ),
            Err(Refusal::NotFinite)
        ));
    }

    #[test]
    fn grasps_wider_than_the_gripper_are_refused() {
        let r = check([0.5, 0.0, 0.2], 0.081, NOW, NOW, &SafetyConfig::default());
        assert!(matches!(r, Err(Refusal::TooWide { .. })), "{r:?}");
        assert!(check([0.5, 0.0, 0.2], 0.08, NOW, NOW, &SafetyConfig::default()).is_ok());
    }
}
