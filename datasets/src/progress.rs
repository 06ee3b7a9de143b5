//! How long dataset work reports how far it is, without drawing anything: the `gasflow` binary
//! shows a progress bar, a test or a library caller passes [`Silent`].

/// Receives the progress of long work, one stage after another (`models`, `frames`, ...).
/// Called from worker threads too, hence `Sync`.
pub trait Progress: Sync {
    /// A stage of `len` steps starts.
    fn start(&self, stage: &str, len: u64);
    /// `steps` more steps of the current stage are done.
    fn advance(&self, steps: u64);
    /// What the current stage works on now (a shard name, ...).
    fn note(&self, _note: &str) {}
    /// The current stage is done.
    fn finish(&self) {}
}

/// Progress that goes nowhere.
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _stage: &str, _len: u64) {}
    fn advance(&self, _steps: u64) {}
}
