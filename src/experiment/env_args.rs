//! The arguments a binding hands in to make a vectorized env (the Python constructor's, spec 1
//! options as JSON plus the CLI's `--traffic`, `--belief`, `--obs` and the engine, autoreset and
//! thread settings by name), parsed and checked here, so that every binding refuses bad ones
//! with the same messages and the fuzz target `env_args` covers them.

use crate::experiment::policy::ObsMode;
use crate::experiment::{ExperimentError, Result};
use crate::model::config::{BeliefMode, ScenarioConfig, Traffic};
use crate::par::Par;
use crate::vecenv::{Autoreset, Engine, VecEnv};

/// A vectorized env as named by strings and counts.
#[derive(Debug, Clone, Copy)]
pub struct EnvArgs<'a> {
    pub num_envs: usize,
    /// a JSON object of scenario keys (unknown keys refused by name); none: the spec's defaults
    pub config_json: Option<&'a str>,
    pub traffic: Option<&'a str>,
    pub belief: Option<&'a str>,
    pub obs: Option<&'a str>,
    pub engine: &'a str,
    pub autoreset: &'a str,
    pub threads: usize,
}

impl Default for EnvArgs<'_> {
    fn default() -> Self {
        EnvArgs {
            num_envs: 1,
            config_json: None,
            traffic: None,
            belief: None,
            obs: None,
            engine: "batch",
            autoreset: "next-step",
            threads: 1,
        }
    }
}

/// A kebab-case enum value by its serde name; the error lists the allowed names.
pub fn enum_of<T: serde::de::DeserializeOwned>(what: &str, name: &str) -> Result<T> {
    serde_json::from_value(serde_json::Value::String(name.to_string()))
        .map_err(|e| ExperimentError::Invalid(format!("{what}={name:?}: {e}")))
}

impl EnvArgs<'_> {
    /// The scenario config: the spec's defaults, then `config_json`, then `traffic`, `belief`
    /// and `obs` as the CLI applies `--traffic`, `--belief` and `--obs`; checked.
    pub fn scenario(&self) -> Result<ScenarioConfig> {
        let mut cfg = match self.config_json {
            Some(j) => serde_json::from_str::<ScenarioConfig>(j)
                .map_err(|e| ExperimentError::Invalid(format!("scenario config: {e}")))?,
            None => ScenarioConfig::default(),
        };
        if let Some(t) = self.traffic {
            cfg.set_traffic(enum_of::<Traffic>("traffic", t)?);
        }
        if let Some(b) = self.belief {
            cfg.belief = Some(enum_of::<BeliefMode>("belief", b)?.config());
        }
        if let Some(o) = self.obs {
            enum_of::<ObsMode>("obs", o)?.apply(&mut cfg);
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// The env these arguments name, with its engine.
    pub fn build(&self) -> Result<(VecEnv, Engine)> {
        if self.num_envs == 0 {
            return Err(ExperimentError::Invalid(
                "num_envs must be at least 1".into(),
            ));
        }
        if !crate::par::threads_ok(self.threads) {
            return Err(ExperimentError::Invalid(format!(
                "threads must be in 1..={}, got {}",
                crate::par::MAX_THREADS,
                self.threads
            )));
        }
        let cfg = self.scenario()?;
        let engine: Engine = enum_of("engine", self.engine)?;
        let autoreset: Autoreset = enum_of("autoreset", self.autoreset)?;
        let env = VecEnv::new(
            cfg,
            self.num_envs,
            engine,
            autoreset,
            Par::threads(self.threads),
        )?;
        Ok((env, engine))
    }
}
