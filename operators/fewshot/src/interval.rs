//! 95 % bootstrap intervals of a mean IoU over query images.
//!
//! The statistic is the one the tables print: the mean over tasks of each task's mean IoU over
//! its query images. A resample is two-stage, as for clustered data: it draws as many tasks as
//! there are, with replacement, then, within each drawn task, as many of its query images as
//! it has, with replacement. So the interval says how much the figure would move with other
//! query images, of these or of like tasks: with one query image a task (GAS at 8 shots) it is
//! the plain bootstrap over images, and a single task's row resamples its images only. The
//! stream is seeded: the same scores always give the same interval.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Resamples drawn per interval.
pub const RESAMPLES: usize = 2000;

/// A 95 % percentile interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

/// The 95 % percentile bootstrap interval of the mean over `tasks` of each task's mean IoU,
/// resampling tasks, then each drawn task's query images, with replacement. `None` when there
/// are no tasks or a task has no query image.
pub fn miou_interval(tasks: &[&[f64]]) -> Option<Interval> {
    if tasks.is_empty() || tasks.iter().any(|t| t.is_empty()) {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0x9A5F_1047);
    let mut means: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            (0..tasks.len())
                .map(|_| {
                    let ious = tasks[rng.random_range(0..tasks.len())];
                    (0..ious.len())
                        .map(|_| ious[rng.random_range(0..ious.len())])
                        .sum::<f64>()
                        / ious.len() as f64
                })
                .sum::<f64>()
                / tasks.len() as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((RESAMPLES - 1) as f64 * q).round() as usize];
    Some(Interval {
        lo: at(0.025),
        hi: at(0.975),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_scores_give_a_point() {
        let a = [0.5, 0.5, 0.5];
        assert_eq!(miou_interval(&[&a]), Some(Interval { lo: 0.5, hi: 0.5 }));
    }

    #[test]
    fn interval_brackets_the_mean_and_narrows_with_more_images() {
        let few: Vec<f64> = (0..4).map(|i| (i % 2) as f64).collect();
        let many: Vec<f64> = (0..100).map(|i| (i % 2) as f64).collect();
        let f = miou_interval(&[&few]).unwrap();
        let m = miou_interval(&[&many]).unwrap();
        assert!(f.lo <= 0.5 && 0.5 <= f.hi, "{f:?}");
        assert!(m.lo <= 0.5 && 0.5 <= m.hi, "{m:?}");
        assert!(m.hi - m.lo < (f.hi - f.lo) / 2.0, "{f:?} {m:?}");
        // Binomial standard error at n = 100 is 0.05: the interval is about +-0.1 wide.
        assert!((m.hi - m.lo - 0.196).abs() < 0.04, "{m:?}");
    }

    #[test]
    fn two_stage_over_tasks_and_images() {
        // One query image a task: the plain bootstrap over those images (not a point).
        let singles: Vec<[f64; 1]> = (0..50).map(|i| [(i % 2) as f64]).collect();
        let refs: Vec<&[f64]> = singles.iter().map(|s| &s[..]).collect();
        let i = miou_interval(&refs).unwrap();
        assert!(i.lo < 0.4 && i.hi > 0.6, "{i:?}");
        // Constant tasks that differ: only the draw of tasks moves the mean.
        let (a, b) = ([0.2, 0.2], [0.8, 0.8, 0.8]);
        let i = miou_interval(&[&a, &b]).unwrap();
        assert!(
            i.lo < 0.5 && i.hi > 0.5 && i.lo >= 0.2 && i.hi <= 0.8 + 1e-12,
            "{i:?}"
        );
        // Equal constant tasks: nothing moves it.
        let i = miou_interval(&[&a, &a]).unwrap();
        assert!(
            (i.lo - 0.2).abs() < 1e-12 && (i.hi - 0.2).abs() < 1e-12,
            "{i:?}"
        );
        assert_eq!(miou_interval(&[&a, &[]]), None);
        assert_eq!(miou_interval(&[]), None);
    }
}
