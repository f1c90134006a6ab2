//! The experiment layer's one error type: every failure of a run, an evaluation, a reproduction
//! or an ablation, with the context that says which file, key or stage it concerns.

use std::fmt::Display;

/// What went wrong in an experiment. The message is complete on its own (`to_string()` gives
/// the whole chain of contexts), so a CLI, a Python exception or a sweep's log can show it as is.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A setting, a combination of settings or a stored result that the experiment refuses; the
    /// message names it.
    #[error("{0}")]
    Invalid(String),
    /// `context` (a file, a key, a stage) around the error that caused it.
    #[error("{context}: {cause}")]
    Context {
        context: String,
        cause: Box<ExperimentError>,
    },
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Scenario(#[from] crate::model::config::ConfigError),
    #[error(transparent)]
    Env(#[from] crate::vecenv::EnvError),
    /// A broken invariant of the env found by the soak.
    #[error("invariant broken: {0}")]
    Violation(#[from] crate::vecenv::audit::Violation),
    #[error(transparent)]
    Checkpoint(#[from] coopmerge_algos::checkpoint::CheckpointError),
    #[error(transparent)]
    Model(#[from] coopmerge_algos::mlp::ModelError),
    #[error(transparent)]
    Backend(#[from] coopmerge_algos::backend::BackendError),
    #[error(transparent)]
    Pqn(#[from] coopmerge_algos::pqn::PqnConfigError),
    #[error(transparent)]
    TomlRead(#[from] toml::de::Error),
    #[error(transparent)]
    TomlWrite(#[from] toml::ser::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// An error of a learner-side environment or of a drawing backend, kept as its message.
    #[error("{0}")]
    Other(String),
}

pub type Result<T, E = ExperimentError> = std::result::Result<T, E>;

/// Context for a result or an option, as `anyhow::Context` gives it in binaries.
pub trait Context<T> {
    fn context(self, context: impl Display) -> Result<T>;
    fn with_context<C: Display>(self, context: impl FnOnce() -> C) -> Result<T>;
}

impl<T, E: Into<ExperimentError>> Context<T> for std::result::Result<T, E> {
    fn context(self, context: impl Display) -> Result<T> {
        self.map_err(|e| ExperimentError::Context {
            context: context.to_string(),
            cause: Box::new(e.into()),
        })
    }
    fn with_context<C: Display>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.map_err(|e| ExperimentError::Context {
            context: context().to_string(),
            cause: Box::new(e.into()),
        })
    }
}

impl<T> Context<T> for Option<T> {
    fn context(self, context: impl Display) -> Result<T> {
        self.ok_or_else(|| ExperimentError::Invalid(context.to_string()))
    }
    fn with_context<C: Display>(self, context: impl FnOnce() -> C) -> Result<T> {
        self.ok_or_else(|| ExperimentError::Invalid(context().to_string()))
    }
}

/// Return `ExperimentError::Invalid` with a formatted message.
macro_rules! bail {
    ($($arg:tt)*) => {
        return Err($crate::experiment::ExperimentError::Invalid(format!($($arg)*)))
    };
}

/// `bail!` unless `cond` holds.
macro_rules! ensure {
    ($cond:expr, $($arg:tt)*) => {
        if !$cond {
            $crate::experiment::error::bail!($($arg)*);
        }
    };
}

pub(crate) use {bail, ensure};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contexts_chain_into_one_message() {
        let e: Result<()> = Err(ExperimentError::Invalid(
            "train.steps must be at least 1".into(),
        ));
        let e = e
            .context("the training of rl")
            .context("reproduce")
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "reproduce: the training of rl: train.steps must be at least 1"
        );
        let none: Option<u8> = None;
        assert_eq!(
            none.context("no checkpoint").unwrap_err().to_string(),
            "no checkpoint"
        );
    }

    #[test]
    fn ensure_and_bail_name_the_setting() {
        fn check(n: usize) -> Result<()> {
            ensure!(n > 0, "train.envs must be at least 1, got {n}");
            if n > 10 {
                bail!("train.envs = {n} is too many");
            }
            Ok(())
        }
        assert!(check(3).is_ok());
        assert_eq!(
            check(0).unwrap_err().to_string(),
            "train.envs must be at least 1, got 0"
        );
        assert!(check(11).unwrap_err().to_string().contains("too many"));
    }
}
