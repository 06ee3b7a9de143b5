//! Progress bars for long work, drawn on stderr: [`Bars`] shows each stage that a library
//! reports through [`gasflow_datasets::Progress`] as a bar of its own.

use std::sync::Mutex;

use gasflow_datasets::Progress;
use indicatif::{ProgressBar, ProgressStyle};

/// One bar per stage, left on screen when the stage is done; nothing at all when hidden.
pub struct Bars {
    current: Mutex<ProgressBar>,
    hidden: bool,
}

impl Bars {
    /// Bars on stderr, or none (`--quiet`).
    pub fn new(show: bool) -> Self {
        Bars {
            current: Mutex::new(ProgressBar::hidden()),
            hidden: !show,
        }
    }

    fn bar(&self) -> ProgressBar {
        self.current
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

impl Progress for Bars {
    fn start(&self, stage: &str, len: u64) {
        let bar = if self.hidden {
            ProgressBar::hidden()
        } else {
            let b = ProgressBar::new(len);
            b.set_style(
                ProgressStyle::with_template(
                    "{prefix:>10} [{bar:40}] {pos}/{len} {per_sec} eta {eta} {msg}",
                )
                .expect("template")
                .progress_chars("=> "),
            );
            b.set_prefix(stage.to_string());
            b
        };
        *self.current.lock().unwrap_or_else(|e| e.into_inner()) = bar;
    }

    fn advance(&self, steps: u64) {
        self.bar().inc(steps);
    }

    fn note(&self, note: &str) {
        self.bar().set_message(note.to_string());
    }

    fn finish(&self) {
        self.bar().finish();
    }
}
