//! A meta-training run's log, `train-log.jsonl` in its directory: one JSON line per
//! iteration, kept consistent with the checkpoint on resume. Written alike by `gasflow train`
//! and `metatrain/coordinator`.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::adapt::{AdaptConfig, evaluate_task, mean_miou};
use crate::error::FewshotError;
use crate::reptile::{MetaLearner, TaskSource};

/// File name of the log in a run directory.
pub const LOG_FILE: &str = "train-log.jsonl";

/// One line of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Iterations done.
    pub iteration: u64,
    pub meta_lr: f64,
    /// Mean loss of the iteration's tasks.
    pub loss: f32,
    /// Validation mIoU, on iterations that validated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_miou: Option<f64>,
    /// Seconds since this process started the run.
    pub seconds: f64,
    /// Workers alive at the end of the iteration (distributed runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub workers: Option<u32>,
    /// The iteration's compute on its busiest worker, seconds (distributed runs only): the
    /// rest of the iteration's time is the distribution's overhead.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compute_s: Option<f64>,
    /// Bytes the iteration moved between coordinator and workers (distributed runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bytes: Option<u64>,
}

/// The open log of a run.
pub struct RunLog {
    path: PathBuf,
    file: std::fs::File,
}

impl RunLog {
    /// Opens `dir`'s log for appending, first dropping lines past `iteration` (a run killed
    /// after its last checkpoint logged iterations that a resume repeats).
    pub fn open(dir: &Path, iteration: u64) -> Result<Self, FewshotError> {
        Self::open_file(&dir.join(LOG_FILE), "iteration", iteration)
    }

    /// Opens the JSON-lines log `path` for appending, first dropping the lines whose field
    /// `key` is past `upto` (or that do not parse): the log of any resumable loop.
    pub fn open_file(path: &Path, key: &str, upto: u64) -> Result<Self, FewshotError> {
        let path = path.to_path_buf();
        if let Ok(text) = std::fs::read_to_string(&path) {
            let kept: Vec<&str> = text
                .lines()
                .filter(|line| {
                    serde_json::from_str::<serde_json::Value>(line)
                        .ok()
                        .and_then(|v| v[key].as_u64())
                        .is_some_and(|i| i <= upto)
                })
                .collect();
            if kept.len() != text.lines().count() {
                let mut out = kept.join("\n");
                if !out.is_empty() {
                    out.push('\n');
                }
                std::fs::write(&path, out).map_err(FewshotError::io(&path))?;
            }
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(FewshotError::io(&path))?;
        Ok(Self { path, file })
    }

    /// Appends one line.
    pub fn append(&mut self, line: &impl Serialize) -> Result<(), FewshotError> {
        let text = serde_json::to_string(line).expect("log line serialises");
        writeln!(self.file, "{text}").map_err(FewshotError::io(&self.path))
    }
}

/// Mean mIoU of the run's current meta-weights on the first `validation_tasks` tasks of `val`,
/// each adapted with the validation inner steps on all its support images.
pub fn validation_miou(
    learner: &MetaLearner,
    val: &(impl TaskSource + ?Sized),
) -> Result<f64, FewshotError> {
    let r = &learner.config.reptile;
    let config = AdaptConfig::validation_of(r);
    let mut scores = Vec::new();
    for i in 0..r.validation_tasks.min(val.len()) {
        let task = val.task(i)?;
        let shots = task.support_indices().len();
        scores.push(evaluate_task(
            &learner.model,
            &learner.adam,
            &task,
            shots,
            &config,
            learner.device(),
        )?);
    }
    Ok(mean_miou(&scores, false))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reopening_drops_lines_past_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let line = |iteration| LogLine {
            iteration,
            meta_lr: 1.0,
            loss: 0.5,
            val_miou: None,
            seconds: 1.0,
            workers: None,
            compute_s: None,
            bytes: None,
        };
        let mut log = RunLog::open(dir.path(), 0).unwrap();
        for i in 1..=5 {
            log.append(&line(i)).unwrap();
        }
        drop(log);
        let mut log = RunLog::open(dir.path(), 3).unwrap();
        log.append(&line(4)).unwrap();
        let text = std::fs::read_to_string(dir.path().join(LOG_FILE)).unwrap();
        let its: Vec<u64> = text
            .lines()
            .map(|l| serde_json::from_str::<LogLine>(l).unwrap().iteration)
            .collect();
        assert_eq!(its, [1, 2, 3, 4]);
    }
}
