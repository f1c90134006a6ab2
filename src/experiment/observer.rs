//! How a long experiment reports as it goes, without knowing who listens: news lines (stage
//! banners, resumed stages, results) and the progress of each task (a training, an evaluation).
//! The CLI shows them as progress bars or log lines; a Python caller or a sweep may log them or
//! drop them. Nothing here changes a result.

/// The listener of an experiment. Both methods may be called from several threads at once (the
/// ablation trains runs side by side), hence `Sync`.
pub trait Observer: Sync {
    /// One line of news.
    fn note(&self, line: &str);
    /// A task of `total` units (env steps, episodes) named `label` starts; the handle follows it.
    fn task(&self, label: &str, total: u64) -> Box<dyn Task + '_>;
}

/// The progress of one task.
pub trait Task: Send + Sync {
    /// `done` of the task's units are done; `status` is the latest metrics, or empty.
    fn set(&self, done: u64, status: &str);
    /// The task ended (successfully or not).
    fn finish(&self);
}

/// An observer that drops everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Observer for Silent {
    fn note(&self, _line: &str) {}
    fn task(&self, _label: &str, _total: u64) -> Box<dyn Task + '_> {
        Box::new(Silent)
    }
}

impl Task for Silent {
    fn set(&self, _done: u64, _status: &str) {}
    fn finish(&self) {}
}
