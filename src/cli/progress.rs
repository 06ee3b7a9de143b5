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

/// Draws the progress bar of a training run from the `train_progress` messages published on
/// `key` (a `metatrain/coordinator`'s `progress` output), until the stream ends. The bar is
/// hidden when stderr is not a terminal.
pub async fn train_progress_bar(
    session: &zenoh::Session,
    key: String,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let subscriber = session
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow::anyhow!("watching {key}: {e}"))?;
    Ok(tokio::spawn(async move {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} it  {per_sec}  eta {eta}  {msg}")
                .expect("template"),
        );
        while let Ok(sample) = subscriber.recv_async().await {
            let bytes = arrow_buffer::Buffer::from_vec(sample.payload().to_bytes().into_owned());
            let Ok(p) = gasflow_schemas::decode::<gasflow_schemas::TrainProgress>(bytes) else {
                // The end of the stream (an empty payload) or another producer's bytes.
                if sample.payload().is_empty() {
                    break;
                }
                continue;
            };
            bar.set_length(p.iterations);
            bar.set_position(p.iteration);
            let val = p
                .val_miou
                .map(|v| format!("  val mIoU {v:.3}"))
                .unwrap_or_default();
            bar.set_message(format!("loss {:.4}{val}  workers {}", p.loss, p.workers));
        }
        bar.finish();
    }))
}
