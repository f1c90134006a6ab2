//! Progress display: an indicatif bar on a terminal, plain log lines on stderr otherwise; the
//! experiment layer's news lines on stderr. `Console` is the CLI's `experiment::Observer`.

use coopmerge::experiment::{Observer, Task};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

pub struct Progress {
    bar: Option<ProgressBar>,
    total: usize,
    label: String,
    start: Instant,
    last_logged: AtomicUsize,
    /// milliseconds since `start` of the last plain line
    last_ms: AtomicUsize,
}

impl Progress {
    /// `quiet` hides everything (machine-readable runs keep stdout clean either way).
    pub fn new(label: &str, total: usize, quiet: bool) -> Self {
        let bar = if !quiet && std::io::stderr().is_terminal() {
            // One terminal display for every bar, so concurrent stages (ablation cells) stack.
            static MULTI: std::sync::OnceLock<MultiProgress> = std::sync::OnceLock::new();
            let b = MULTI
                .get_or_init(MultiProgress::new)
                .add(ProgressBar::new(total as u64));
            b.set_style(
                ProgressStyle::with_template(
                    "{prefix} [{bar:40}] {pos}/{len} {per_sec} ETA {eta} {msg}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            b.set_prefix(label.to_string());
            Some(b)
        } else {
            None
        };
        let last = if quiet { usize::MAX } else { 0 };
        Progress {
            bar,
            total,
            label: label.to_string(),
            start: Instant::now(),
            last_logged: AtomicUsize::new(last),
            last_ms: AtomicUsize::new(0),
        }
    }

    /// `set`, with a status text (the latest metrics) on the bar and in the plain lines.
    pub fn set_with(&self, done: usize, status: &str) {
        if let Some(b) = &self.bar {
            b.set_position(done as u64);
            b.set_message(status.to_string());
            return;
        }
        // Plain lines at every 10 %, at most one per 5 s, so quick runs stay quiet.
        let tenth = (self.total / 10).max(1);
        let last = self.last_logged.load(Ordering::Relaxed);
        let now_ms = self.start.elapsed().as_millis() as usize;
        if last != usize::MAX
            && done >= last + tenth
            && now_ms >= self.last_ms.load(Ordering::Relaxed) + 5000
            && self
                .last_logged
                .compare_exchange(last, done, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            self.last_ms.store(now_ms, Ordering::Relaxed);
            eprintln!(
                "{}: {done}/{} ({:.1} s) {status}",
                self.label,
                self.total,
                now_ms as f64 / 1000.0
            );
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

impl Task for Progress {
    fn set(&self, done: u64, status: &str) {
        self.set_with(done as usize, status);
    }
    fn finish(&self) {
        Progress::finish(self);
    }
}

/// The CLI's observer: news on stderr, a progress display per task.
pub struct Console;

impl Observer for Console {
    fn note(&self, line: &str) {
        eprintln!("{line}");
    }
    fn task(&self, label: &str, total: u64) -> Box<dyn Task + '_> {
        Box::new(Progress::new(label, total as usize, false))
    }
}
