//! Which grasps of a set an executor may execute: both executors refuse grasps that are stale,
//! outside the workspace or too wide ([`crate::safety`]), and skip malformed ones (bytes
//! from the network are untrusted). What passes is kept in rank order (best first).

use crate::safety::{Refusal, SafetyConfig, check};
use gasflow_hand::grasp::{Grasp, is_rigid, pose4};
use gasflow_schemas::{ExecutionResult, GraspSet};

/// Why one grasp of a set was not executed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Skip {
    #[error("{0}")]
    Refused(Refusal),
    #[error("malformed grasp: {0}")]
    Malformed(String),
}

/// Why a whole set leads to no execution.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum NotExecutable {
    /// The set holds no grasp (the planner's reason, when it gave one).
    #[error("no grasp to execute: {reason}")]
    NoGrasp { reason: String },
    /// Every grasp was refused or malformed; one entry per grasp, in rank order.
    #[error("{}", describe_skips(.skips))]
    Refused { skips: Vec<(u32, Skip)> },
    /// The set contradicts itself (e.g. a TCP pose missing for some grasp).
    #[error("malformed grasp set: {0}")]
    BadSet(String),
}

impl NotExecutable {
    /// The result message to publish for a set that leads to no execution.
    pub fn to_result(&self, set: &GraspSet) -> ExecutionResult {
        let outcome = match self {
            NotExecutable::NoGrasp { .. } => "no_grasp",
            NotExecutable::Refused { .. } => "refused",
            NotExecutable::BadSet(_) => "error",
        };
        ExecutionResult {
            scene: set.scene.clone(),
            frame_index: set.frame_index,
            grasp_rank: None,
            success: false,
            outcome: outcome.into(),
            detail: self.to_string(),
        }
    }
}

/// A person-readable summary of skipped grasps: one reason when they all share it (a stale set
/// is stale for every grasp), else the first few by rank.
pub fn describe_skips(skips: &[(u32, Skip)]) -> String {
    if let Some((
        _,
        Skip::Refused(first @ (Refusal::Stale { .. } | Refusal::FromTheFuture { .. })),
    )) = skips.first()
    {
        let all_time = skips.iter().all(|(_, s)| {
            matches!(
                s,
                Skip::Refused(Refusal::Stale { .. } | Refusal::FromTheFuture { .. })
            )
        });
        if all_time {
            return format!("refused all {} grasps: {first}", skips.len());
        }
    }
    const SHOWN: usize = 3;
    let mut parts: Vec<String> = skips
        .iter()
        .take(SHOWN)
        .map(|(rank, s)| format!("rank {rank}: {s}"))
        .collect();
    if skips.len() > SHOWN {
        parts.push(format!("and {} more", skips.len() - SHOWN));
    }
    format!(
        "refused {} grasp{}: {}",
        skips.len(),
        if skips.len() == 1 { "" } else { "s" },
        parts.join("; ")
    )
}

/// The grasps of a set that pass the safety checks, best first, and those skipped.
#[derive(Clone, Debug, PartialEq)]
pub struct Selection {
    /// Ranks (indices into the set) that may be executed, ascending.
    pub executable: Vec<u32>,
    /// Ranks skipped, with the reason, ascending.
    pub skipped: Vec<(u32, Skip)>,
}

/// Checks every grasp of `set`, planned on a frame captured at `captured_ns`, at `now_ns`
/// (both ns since the Unix epoch): the TCP position in the robot base frame
/// (`set.tcp_in_base`) against the workspace box, the opening (array entry 1) against the
/// gripper's maximum, the capture time against the time-to-live.
pub fn select(
    set: &GraspSet,
    captured_ns: u64,
    now_ns: u64,
    cfg: &SafetyConfig,
) -> Result<Selection, NotExecutable> {
    if set.grasps.is_empty() {
        let reason = set
            .reason
            .clone()
            .unwrap_or_else(|| "the grasp set is empty (no reason given)".into());
        return Err(NotExecutable::NoGrasp { reason });
    }
    if set.tcp_in_base.len() != set.grasps.len() {
        return Err(NotExecutable::BadSet(format!(
            "{} grasps but {} TCP poses in `tcp_in_base`",
            set.grasps.len(),
            set.tcp_in_base.len()
        )));
    }
    let mut executable = Vec::new();
    let mut skipped = Vec::new();
    for (rank, (array, tcp)) in set.grasps.iter().zip(&set.tcp_in_base).enumerate() {
        let rank = rank as u32;
        let verdict = Grasp::from_graspnet_array(array)
            .map_err(|e| Skip::Malformed(e.to_string()))
            .and_then(|_| {
                let tcp = pose4(tcp);
                if !is_rigid(&tcp) {
                    return Err(Skip::Malformed(
                        "`tcp_in_base` is not a rigid transform".into(),
                    ));
                }
                check(
                    [tcp[0][3], tcp[1][3], tcp[2][3]],
                    array[1] as f64,
                    captured_ns,
                    now_ns,
                    cfg,
                )
                .map_err(Skip::Refused)
            });
        match verdict {
            Ok(()) => executable.push(rank),
            Err(skip) => skipped.push((rank, skip)),
        }
    }
    if executable.is_empty() {
        return Err(NotExecutable::Refused { skips: skipped });
    }
    Ok(Selection {
        executable,
        skipped,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_700_000_000_000_000_000;

    fn array(width: f32) -> [f32; 17] {
        let mut a = [0.0; 17];
        a[0] = 0.9;
        a[1] = width;
        a[2] = 0.02;
        a[3] = 0.02;
        for i in 0..3 {
            a[4 + 4 * i] = 1.0;
        }
        a[15] = 0.5;
        a[16] = -1.0;
        a
    }

    fn tcp(x: f64) -> [f64; 16] {
        let mut m = [0.0; 16];
        for i in 0..4 {
            m[5 * i] = 1.0;
        }
        m[3] = x;
        m[11] = 0.2;
        m
    }

    fn set(grasps: Vec<[f32; 17]>, tcps: Vec<[f64; 16]>) -> GraspSet {
        GraspSet {
            scene: "s".into(),
            frame_index: 3,
            task: None,
            grasps,
            tcp_in_base: tcps,
            reason: None,
        }
    }

    #[test]
    fn refused_grasps_are_skipped_and_the_rest_kept_in_rank_order() {
        let s = set(
            vec![array(0.05), array(0.09), array(0.05), array(0.05)],
            vec![tcp(0.5), tcp(0.5), tcp(0.0), tcp(0.6)],
        );
        let sel = select(&s, NOW, NOW, &SafetyConfig::default()).unwrap();
        assert_eq!(sel.executable, vec![0, 3]);
        assert!(matches!(
            sel.skipped[0],
            (1, Skip::Refused(Refusal::TooWide { .. }))
        ));
        assert!(matches!(
            sel.skipped[1],
            (2, Skip::Refused(Refusal::OutsideWorkspace { .. }))
        ));
    }

    #[test]
    fn a_stale_set_is_refused_with_one_reason() {
        let s = set(vec![array(0.05), array(0.05)], vec![tcp(0.5), tcp(0.5)]);
        let e = select(&s, NOW - 5_000_000_000, NOW, &SafetyConfig::default()).unwrap_err();
        let r = e.to_result(&s);
        assert_eq!(
            (r.outcome.as_str(), r.success, r.grasp_rank),
            ("refused", false, None)
        );
        assert!(
            r.detail
                .starts_with("refused all 2 grasps: grasp is 5.000 s old"),
            "{}",
            r.detail
        );
    }

    #[test]
    fn empty_and_inconsistent_sets() {
        let mut s = set(vec![], vec![]);
        s.reason = Some("the mask is empty".into());
        let r = select(&s, NOW, NOW, &SafetyConfig::default())
            .unwrap_err()
            .to_result(&s);
        assert_eq!(r.outcome, "no_grasp");
        assert!(r.detail.contains("the mask is empty"));
        let s = set(vec![array(0.05)], vec![]);
        let r = select(&s, NOW, NOW, &SafetyConfig::default())
            .unwrap_err()
            .to_result(&s);
        assert_eq!(r.outcome, "error");
        assert!(
            r.detail.contains("1 grasps but 0 TCP poses"),
            "{}",
            r.detail
        );
    }
}
