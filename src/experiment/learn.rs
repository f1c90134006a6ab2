//! The merge env as a learners' `VecEnv` (the trait of coopmerge-algos): the batch engine with
//! same-step autoreset, actions 0..=6 mapped to the spec's 1..=7, plus running counts of how
//! the episodes ended for training logs.

use crate::model::action::action_of_index;
use crate::model::config::ScenarioConfig;
use crate::model::observation::OBS_DIM;
use crate::par::Par;
use crate::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use coopmerge_algos::env::{EnvBatch, EnvError};
use std::sync::{Arc, Mutex};

/// How the episodes of a run ended so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Outcomes {
    pub episodes: u64,
    pub collisions: u64,
    pub goals: u64,
    pub timeouts: u64,
}

/// `merge-v0` for learners.
pub struct MergeVecEnv {
    env: VecEnv,
    batch: StepBatch,
    actions: Vec<u8>,
    outcomes: Arc<Mutex<Outcomes>>,
}

impl MergeVecEnv {
    pub fn new(
        cfg: ScenarioConfig,
        n_envs: usize,
        par: Par,
    ) -> Result<Self, crate::vecenv::EnvError> {
        Ok(MergeVecEnv {
            env: VecEnv::new(cfg, n_envs, Engine::Batch, Autoreset::SameStep, par)?,
            batch: StepBatch::new(n_envs),
            actions: vec![0; n_envs],
            outcomes: Arc::default(),
        })
    }

    /// The step's helper threads (`VecEnv::helpers`).
    pub fn helpers(&self) -> Option<Arc<rayon::ThreadPool>> {
        self.env.helpers()
    }

    /// Write the envs' full state to `dir/env.json` (atomically).
    pub fn save(
        &self,
        dir: &std::path::Path,
    ) -> Result<(), coopmerge_algos::checkpoint::CheckpointError> {
        let o = *self.outcomes.lock().expect("outcome counts");
        let doc = serde_json::json!({
            "version": coopmerge_algos::checkpoint::FORMAT_VERSION,
            "env": self.env.snapshot(),
            "outcomes": [o.episodes, o.collisions, o.goals, o.timeouts],
        });
        coopmerge_algos::checkpoint::write_atomic(&dir.join("env.json"), doc.to_string().as_bytes())
    }

    /// Restore the state written by `save`.
    pub fn load(
        &mut self,
        dir: &std::path::Path,
    ) -> Result<(), coopmerge_algos::checkpoint::CheckpointError> {
        #[derive(serde::Deserialize)]
        struct Doc {
            env: crate::vecenv::VecEnvState,
            outcomes: [u64; 4],
        }
        let d: Doc = coopmerge_algos::checkpoint::read_json(&dir.join("env.json"))?;
        self.env
            .restore(d.env)
            .map_err(|e| coopmerge_algos::checkpoint::CheckpointError::Mismatch(e.to_string()))?;
        let [episodes, collisions, goals, timeouts] = d.outcomes;
        *self.outcomes.lock().expect("outcome counts") = Outcomes {
            episodes,
            collisions,
            goals,
            timeouts,
        };
        Ok(())
    }

    /// Car-count range of the episodes that start from now on (curriculum stages).
    pub fn set_car_range(
        &mut self,
        min_cars: usize,
        max_cars: usize,
    ) -> Result<(), crate::vecenv::EnvError> {
        self.env.set_car_range(min_cars, max_cars)
    }

    /// A shared handle on the running outcome counts.
    pub fn outcomes(&self) -> Arc<Mutex<Outcomes>> {
        self.outcomes.clone()
    }
}

impl coopmerge_algos::env::VecEnv for MergeVecEnv {
    fn n_envs(&self) -> usize {
        self.env.n_envs()
    }
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }
    fn n_actions(&self) -> usize {
        crate::model::action::N_ACTIONS
    }
    fn reset(&mut self, seed: u64, out: &mut EnvBatch) -> Result<(), EnvError> {
        self.env.reset(seed, &mut self.batch)?;
        out.obs.copy_from_slice(&self.batch.obs);
        Ok(())
    }
    fn current_obs(&self, out: &mut EnvBatch) {
        self.env.current_obs(&mut out.obs);
    }
    fn step(&mut self, actions: &[u8], out: &mut EnvBatch) -> Result<(), EnvError> {
        for (a, &x) in self.actions.iter_mut().zip(actions) {
            *a = action_of_index(x as usize);
        }
        self.env.step(&self.actions, &mut self.batch)?;
        let b = &self.batch;
        out.obs.copy_from_slice(&b.obs);
        out.reward.copy_from_slice(&b.reward);
        out.terminated.copy_from_slice(&b.terminated);
        out.truncated.copy_from_slice(&b.truncated);
        out.final_obs.copy_from_slice(&b.final_obs);
        out.has_final_obs.copy_from_slice(&b.has_final_obs);
        out.episode_return.copy_from_slice(&b.episode_return);
        out.episode_length.copy_from_slice(&b.episode_length);
        let mut o = self.outcomes.lock().expect("outcome counts");
        for i in 0..b.n_envs() {
            if b.has_final_obs[i] {
                o.episodes += 1;
                o.collisions += b.collision[i] as u64;
                o.goals += b.goal[i] as u64;
                o.timeouts += b.timeout[i] as u64;
            }
        }
        Ok(())
    }
}
