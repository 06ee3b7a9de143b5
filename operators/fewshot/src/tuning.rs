//! Adaptation steps chosen per shot count on validation tasks (`RUN/adaptation.json`, written
//! by `gasflow tune`). One step count does not suit every shot count: with one support image,
//! the 60 steps of the paper overfit a small model. `gasflow eval` and `fewshot/segment` use
//! the choice when it is there and no steps are given.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::FewshotError;

/// File name of the choice in a run directory.
pub const STEPS_FILE: &str = "adaptation.json";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepsChoice {
    /// The tasks they were chosen on (shards and split: validation tasks, never test ones).
    pub chosen_on: String,
    /// Shot count -> adaptation steps.
    pub steps: BTreeMap<usize, usize>,
}

impl StepsChoice {
    /// Steps for `shots` support images: those of the largest tuned shot count not above
    /// `shots`, else of the smallest tuned one.
    pub fn steps_for(&self, shots: usize) -> Option<usize> {
        self.steps
            .range(..=shots)
            .next_back()
            .or_else(|| self.steps.iter().next())
            .map(|(_, &s)| s)
    }

    /// Where the choice of a run (directory or checkpoint file) lives.
    pub fn path(run: &Path) -> PathBuf {
        let dir = if run.is_dir() {
            run
        } else {
            run.parent().unwrap_or(Path::new("."))
        };
        dir.join(STEPS_FILE)
    }

    /// The run's choice, `None` when it has none.
    pub fn load(run: &Path) -> Result<Option<Self>, FewshotError> {
        let path = Self::path(run);
        if !path.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(FewshotError::io(&path))?;
        let choice: Self = serde_json::from_str(&text).map_err(|source| FewshotError::Config {
            path: path.clone(),
            source,
        })?;
        if choice.steps.is_empty() || choice.steps.iter().any(|(&k, &s)| k == 0 || s == 0) {
            return Err(FewshotError::InvalidConfig(format!(
                "{}: shot counts and steps must be at least 1, and at least one given",
                path.display()
            )));
        }
        Ok(Some(choice))
    }

    /// This choice with `newer`'s steps on top: the shot counts `newer` did not tune keep their
    /// steps, and `chosen_on` then names both sources (a second `gasflow tune` for another shot
    /// count, for example on tasks with more support images, loses nothing of the first).
    pub fn merged_with(self, newer: Self) -> Self {
        let kept = self.steps.keys().any(|k| !newer.steps.contains_key(k));
        let mut steps = self.steps;
        steps.extend(newer.steps);
        let chosen_on = if kept {
            format!("{}; {}", self.chosen_on, newer.chosen_on)
        } else {
            newer.chosen_on
        };
        Self { chosen_on, steps }
    }

    pub fn save(&self, run: &Path) -> Result<PathBuf, FewshotError> {
        let path = Self::path(run);
        let text = serde_json::to_string_pretty(self).expect("serialisable") + "\n";
        std::fs::write(&path, text).map_err(FewshotError::io(&path))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_for_the_nearest_tuned_shot_count_below() {
        let c = StepsChoice {
            chosen_on: "val".into(),
            steps: [(1, 5), (5, 30), (10, 60)].into_iter().collect(),
        };
        let got: Vec<_> = [1, 2, 5, 9, 10, 20].map(|k| c.steps_for(k).unwrap()).into();
        assert_eq!(got, vec![5, 5, 30, 30, 60, 60]);
        let only_five = StepsChoice {
            chosen_on: "val".into(),
            steps: [(5, 12)].into_iter().collect(),
        };
        assert_eq!(only_five.steps_for(1), Some(12));
    }

    #[test]
    fn a_newer_choice_replaces_its_shot_counts_and_keeps_the_others() {
        let first = StepsChoice {
            chosen_on: "a for 1, 5 shots".into(),
            steps: [(1, 12), (5, 30)].into_iter().collect(),
        };
        let tenth = StepsChoice {
            chosen_on: "b for 10 shots".into(),
            steps: [(10, 60)].into_iter().collect(),
        };
        let merged = first.clone().merged_with(tenth.clone());
        assert_eq!(merged.chosen_on, "a for 1, 5 shots; b for 10 shots");
        let steps: Vec<_> = merged.steps.into_iter().collect();
        assert_eq!(steps, vec![(1, 12), (5, 30), (10, 60)]);
        let again = StepsChoice {
            chosen_on: "c for 1, 5 shots".into(),
            steps: [(1, 5), (5, 12)].into_iter().collect(),
        };
        assert_eq!(first.merged_with(again.clone()), again);
    }

    #[test]
    fn saved_choice_loads_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(StepsChoice::load(dir.path()).unwrap(), None);
        let c = StepsChoice {
            chosen_on: "data/gas val".into(),
            steps: [(1, 5), (10, 60)].into_iter().collect(),
        };
        c.save(dir.path()).unwrap();
        assert_eq!(StepsChoice::load(dir.path()).unwrap(), Some(c));
        std::fs::write(
            dir.path().join(STEPS_FILE),
            r#"{"chosen_on": "x", "steps": {"1": 0}}"#,
        )
        .unwrap();
        let e = StepsChoice::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains(STEPS_FILE) && e.contains("at least 1"), "{e}");
        std::fs::write(dir.path().join(STEPS_FILE), "{").unwrap();
        let e = StepsChoice::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains(STEPS_FILE), "{e}");
    }
}
