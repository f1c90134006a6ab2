//! The experiment layer: what `coopmerge train`, `eval`, `reproduce` and `ablation` do, as
//! library functions that take a config and an output directory and return typed, serde
//! summaries, so that the CLI, a Python caller and a cluster sweep run the same code. The CLI
//! only parses arguments, shows progress (through an [`Observer`]) and prints.
//!
//! - [`eval`]: episodes of any policy (baselines, Q-networks, planners) with the paper's
//!   metrics (spec 11.4); [`learn`]: the merge env behind the learners' `VecEnv` trait;
//! - [`overrides`]: config files and `--set key=value` edits of one TOML tree; [`env_args`]: an
//!   env named by strings and counts, as the Python constructor names it;
//! - [`policy`]: observation modes, Q-network files and policies by name;
//! - [`evaluate`]: one policy on seeded episodes with the paper's metrics (spec 11.4);
//! - [`train`]: a training run directory, with checkpoints, resume and the curriculum (spec 8.3, 9);
//! - [`paper`]: the paper's table: its policies, labels and published values (spec 11.1);
//! - [`reproduce`]: the paper's experiment (spec 11) with its table and figures;
//! - [`ablation`]: a grid of (algorithm x observation x seed) runs;
//! - [`soak`]: the batch engine stepped for billions of env steps with every invariant checked;
//! - [`figures`] (feature `figures`): the paper's figures and top-down renders.
//!
//! Every file is written atomically, and every stage that finished is kept: rerunning a call on
//! the same directory resumes it.
//!
//! ```no_run
//! use coopmerge::experiment::overrides::Sources;
//! use coopmerge::experiment::reproduce::{reproduce, ReproduceConfig};
//! use coopmerge::experiment::Silent;
//! # fn main() -> coopmerge::experiment::Result<()> {
//! // `coopmerge reproduce --quick --set reproduce.eval_episodes=100 --out runs/my-repro`:
//! let sets = vec!["reproduce.eval_episodes=100".to_string()];
//! let cfg = ReproduceConfig::resolve(&Sources { sets: &sets, ..Sources::default() }, true)?;
//! let summary = reproduce(&cfg, "runs/my-repro".as_ref(), "my script", &Silent)?;
//! println!("{}", summary.table); // the rows are in summary.rows and runs/my-repro/results.csv
//! # Ok(())
//! # }
//! ```

pub mod ablation;
pub mod env_args;
pub mod error;
pub mod eval;
pub mod evaluate;
#[cfg(feature = "figures")]
pub mod figures;
pub mod fit;
pub mod learn;
pub mod observer;
pub mod overrides;
pub mod paper;
pub mod policy;
pub mod preset;
#[cfg(feature = "figures")]
pub mod render;
pub mod reproduce;
pub mod soak;
pub mod train;

pub use error::{Context, ExperimentError, Result};
pub use observer::{Observer, Silent, Task};

use coopmerge_algos::checkpoint::write_atomic;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::path::Path;

/// Read a JSON file an experiment wrote, naming the file in any error.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: corrupt", path.display()))
}

/// One CSV record with its line end, quoted where a field needs it (RFC 4180, by the csv
/// crate): every CSV file the experiments write is made of these.
pub fn csv_record<T: AsRef<[u8]>>(fields: impl IntoIterator<Item = T>) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(fields)
        .expect("writing to memory cannot fail");
    let bytes = w.into_inner().expect("flushing to memory cannot fail");
    String::from_utf8(bytes).expect("the fields are UTF-8")
}

/// Write `value` as pretty JSON, atomically.
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    write_atomic(path, serde_json::to_string_pretty(value)?.as_bytes())?;
    Ok(())
}

/// Run jobs `0..n` on `at_once` scoped threads, each thread taking the next job in turn: the
/// one copy of the job queue of `reproduce`'s trainings and `ablation`'s runs. Every job is a
/// function of its own index, so how many run at once changes their wall times, never their
/// results. Job i's result is at index i. With `stop_on_failure`, no job starts after one has
/// failed (the running ones finish) and those never started are `None`.
pub(crate) fn run_jobs<T: Send>(
    n: usize,
    at_once: usize,
    stop_on_failure: bool,
    job: impl Fn(usize) -> Result<T> + Sync,
) -> Vec<Option<Result<T>>> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::Mutex;
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let results: Vec<Mutex<Option<Result<T>>>> = (0..n).map(|_| Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..at_once.max(1).min(n) {
            scope.spawn(|| loop {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= n {
                    break;
                }
                let r = job(i);
                if stop_on_failure && r.is_err() {
                    stop.store(true, Ordering::Relaxed);
                }
                *results[i].lock().expect("no panics hold it") = Some(r);
            });
        }
    });
    results
        .into_iter()
        .map(|r| r.into_inner().expect("threads joined"))
        .collect()
}

/// Whether an output directory was new or held this experiment already.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Claim {
    /// the directory had no config: it was created and the config written
    Fresh,
    /// the directory holds the same experiment: its finished stages are to be kept
    Resumed,
}

/// Claim `dir` for the experiment `cfg`, whose config lives in `dir/file`: a new directory gets
/// it; one that holds the same config (after `normalise` has cleared what may differ between
/// calls, such as the number of seeds to add) is resumed, and its config is rewritten if the
/// text changed; one that holds another config is refused with `mismatch`'s message, never
/// overwritten. This is the one copy of the resume rule of `train`, `reproduce` and `ablation`.
pub fn claim_dir<C>(
    dir: &Path,
    file: &str,
    cfg: &C,
    normalise: impl FnOnce(&mut C) -> Result<()>,
    mismatch: impl FnOnce(&C) -> String,
) -> Result<Claim>
where
    C: Serialize + DeserializeOwned + PartialEq,
{
    let saved = dir.join(file);
    let text = toml::to_string(cfg)?;
    if saved.exists() {
        let old_text = std::fs::read_to_string(&saved)
            .with_context(|| format!("reading {}", saved.display()))?;
        let mut old: C =
            toml::from_str(&old_text).with_context(|| format!("{}: corrupt", saved.display()))?;
        normalise(&mut old)?;
        if &old != cfg {
            return Err(ExperimentError::Invalid(mismatch(&old)));
        }
        if old_text != text {
            write_atomic(&saved, text.as_bytes())?;
        }
        Ok(Claim::Resumed)
    } else {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_atomic(&saved, text.as_bytes())?;
        Ok(Claim::Fresh)
    }
}

/// A stage's stored result at `path`: `Some` when it exists and `same` accepts it (the stage
/// is then kept), an error naming the file when it holds another result, `None` when there is
/// none yet. The one copy of the evaluation caching of `reproduce` and `ablation`.
pub fn stored<T: DeserializeOwned>(
    path: &Path,
    same: impl FnOnce(&T) -> bool,
) -> Result<Option<T>> {
    if !path.exists() {
        return Ok(None);
    }
    let old: T = read_json(path)?;
    if !same(&old) {
        return Err(ExperimentError::Invalid(format!(
            "{} holds another evaluation; use another --out or remove it",
            path.display()
        )));
    }
    Ok(Some(old))
}

/// The CPU model and the cores this process may use, for reports. On x86 Linux the CPU family
/// and model numbers come too: a VM's model name alone ("AMD EPYC") told a Zen 1 core from a
/// Zen 3 one apart only by them, and benchmark figures differ by up to 2x between the two.
pub fn machine_info() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == key))
            .and_then(|l| l.split(':').nth(1))
            .map(|v| v.trim().to_string())
    };
    let mut cpu = field("model name").unwrap_or_else(|| "unknown CPU".into());
    if let (Some(family), Some(model)) = (field("cpu family"), field("model")) {
        cpu = format!("{cpu} (family {family}, model {model})");
    }
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("{cpu}, {cores} cores available")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Cfg {
        steps: u64,
        seeds: usize,
    }

    #[test]
    fn a_directory_is_claimed_once_resumed_with_the_same_config_and_kept_from_another() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("run");
        let cfg = Cfg { steps: 5, seeds: 1 };
        let ok = |_: &mut Cfg| Ok(());
        let msg = |_: &Cfg| "another config".to_string();
        assert_eq!(
            claim_dir(&d, "config.toml", &cfg, ok, msg).unwrap(),
            Claim::Fresh
        );
        assert_eq!(
            claim_dir(&d, "config.toml", &cfg, ok, msg).unwrap(),
            Claim::Resumed
        );
        let other = Cfg { steps: 6, seeds: 1 };
        let e = claim_dir(&d, "config.toml", &other, ok, msg).unwrap_err();
        assert_eq!(e.to_string(), "another config");
        // A normalised field may differ; the saved config then takes the new value.
        let more = Cfg { steps: 5, seeds: 3 };
        let seeds = |old: &mut Cfg| {
            old.seeds = 3;
            Ok(())
        };
        assert_eq!(
            claim_dir(&d, "config.toml", &more, seeds, msg).unwrap(),
            Claim::Resumed
        );
        let text = std::fs::read_to_string(d.join("config.toml")).unwrap();
        assert_eq!(toml::from_str::<Cfg>(&text).unwrap(), more);
    }

    #[test]
    fn a_stored_result_is_kept_only_when_it_is_the_same() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("eval.json");
        assert!(stored::<Cfg>(&p, |_| true).unwrap().is_none());
        write_json(&p, &Cfg { steps: 1, seeds: 2 }).unwrap();
        assert_eq!(
            stored::<Cfg>(&p, |c| c.steps == 1).unwrap().unwrap().seeds,
            2
        );
        let e = stored::<Cfg>(&p, |c| c.steps == 2).unwrap_err().to_string();
        assert!(e.contains("holds another evaluation"), "{e}");
    }
}
