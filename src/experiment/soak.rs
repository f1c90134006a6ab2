//! The soak (issue 34): the batch engine stepped for a given number of env steps in every
//! configuration of `merge-v0` (dense and mixed traffic, the cooperation distributions, the IDM
//! negative-gap variant, FO, each belief filter and encoding, both autoreset modes), with every
//! step checked by `vecenv::audit` and compared with the scalar reference engine on a sample:
//! a mirror of a few envs run by the scalar engine beside the batch (their columns and states
//! equal bit for bit at every step, beliefs included), and one env a step, picked at random,
//! stepped again from its pre-step state by `Scenario::step`. The first broken invariant stops
//! the soak with an error naming the variant, shard, env and step.
//!
//! The work is a list of jobs, (variant, shard), each a `VecEnv` of `envs` envs on the calling
//! thread of its worker, so the threads (`Par`) change only the wall time; job (v, j) resets with
//! the seed `stream_seed(seed, v << 16 | j, Domain::Soak)` and draws its random actions from
//! `stream(seed, v << 16 | j, Domain::Policy)`. With an output directory, each finished job's
//! counts are stored (`jobs/VARIANT-SHARD.json`), and a rerun on the same directory skips them.

use crate::experiment::error::{bail, ensure};
use crate::experiment::{claim_dir, read_json, write_json, Context, Observer, Result};
use crate::model::config::{BeliefMode, Cooperation, NegativeGap, ScenarioConfig, Traffic};
use crate::model::scenario::Scenario;
use crate::par::Par;
use crate::rng::{stream, stream_seed, Domain};
use crate::vecenv::audit::{same_state, Audit, Violation};
use crate::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

/// One configuration the soak steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// the defaults: dense traffic, c uniform on {0, 1}, next-step autoreset
    Dense,
    /// mixed traffic (5 to 12 cars)
    Mixed,
    /// c uniform on [0, 1]
    CooperationUniform,
    /// c on the 101-point grid
    CooperationGrid,
    /// IDM braking at -d_max on a negative gap (ADM 0.7.12)
    NegativeGapBrake,
    /// the true cooperation levels observed (RL (FO))
    Fo,
    /// the binary belief filter, probability encoding
    BeliefProbability,
    /// the binary belief filter, the reference's encoding
    BeliefReference,
    /// the grid belief filter
    BeliefGrid,
    /// same-step autoreset (the ending step starts the next episode)
    SameStep,
}

impl Variant {
    pub const ALL: [Variant; 10] = [
        Variant::Dense,
        Variant::Mixed,
        Variant::CooperationUniform,
        Variant::CooperationGrid,
        Variant::NegativeGapBrake,
        Variant::Fo,
        Variant::BeliefProbability,
        Variant::BeliefReference,
        Variant::BeliefGrid,
        Variant::SameStep,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Dense => "dense",
            Variant::Mixed => "mixed",
            Variant::CooperationUniform => "cooperation-uniform",
            Variant::CooperationGrid => "cooperation-grid",
            Variant::NegativeGapBrake => "negative-gap-brake",
            Variant::Fo => "fo",
            Variant::BeliefProbability => "belief-probability",
            Variant::BeliefReference => "belief-reference",
            Variant::BeliefGrid => "belief-grid",
            Variant::SameStep => "same-step",
        }
    }

    /// The scenario and autoreset mode of this variant, from the spec's defaults.
    pub fn setting(self) -> (ScenarioConfig, Autoreset) {
        let mut cfg = ScenarioConfig::default();
        let mut mode = Autoreset::NextStep;
        match self {
            Variant::Dense => {}
            Variant::Mixed => cfg.set_traffic(Traffic::Mixed),
            Variant::CooperationUniform => cfg.cooperation = Cooperation::Uniform,
            Variant::CooperationGrid => cfg.cooperation = Cooperation::Grid,
            Variant::NegativeGapBrake => cfg.idm_negative_gap = NegativeGap::Brake,
            Variant::Fo => cfg.observe_cooperation = true,
            Variant::BeliefProbability => cfg.belief = Some(BeliefMode::Probability.config()),
            Variant::BeliefReference => cfg.belief = Some(BeliefMode::Reference.config()),
            Variant::BeliefGrid => cfg.belief = Some(BeliefMode::Grid.config()),
            Variant::SameStep => mode = Autoreset::SameStep,
        }
        (cfg, mode)
    }
}

/// What to soak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SoakConfig {
    /// env steps in all, shared evenly by the variants' jobs (rounded up to whole vector steps)
    pub env_steps: u64,
    /// envs of each job's `VecEnv`
    pub envs: usize,
    /// jobs per variant
    pub shards: usize,
    /// envs of each job run by the scalar engine beside the batch, compared at every step
    pub mirror_envs: usize,
    pub seed: u64,
    pub variants: Vec<Variant>,
}

impl Default for SoakConfig {
    fn default() -> Self {
        SoakConfig {
            env_steps: 10_000_000_000,
            envs: 1024,
            shards: 4,
            mirror_envs: 4,
            seed: 0,
            variants: Variant::ALL.to_vec(),
        }
    }
}

impl SoakConfig {
    pub fn validate(&self) -> Result<()> {
        ensure!(self.env_steps >= 1, "soak env_steps must be at least 1");
        ensure!(
            (1..=1 << 20).contains(&self.envs),
            "soak envs must be in 1..=1048576, got {}",
            self.envs
        );
        ensure!(
            (1..=1 << 16).contains(&self.shards),
            "soak shards must be in 1..=65536, got {}",
            self.shards
        );
        ensure!(
            self.mirror_envs <= self.envs,
            "soak mirror_envs = {} is more than the {} envs of a job",
            self.mirror_envs,
            self.envs
        );
        ensure!(!self.variants.is_empty(), "soak variants: none given");
        for (k, v) in self.variants.iter().enumerate() {
            if self.variants[..k].contains(v) {
                bail!("soak variants: {} given twice", v.name());
            }
        }
        Ok(())
    }

    /// Vector steps of each job.
    pub fn job_steps(&self) -> u64 {
        let jobs = (self.variants.len() * self.shards * self.envs) as u64;
        self.env_steps.div_ceil(jobs)
    }
}

/// The counts of one job (or, summed, of a variant).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SoakCounts {
    pub env_steps: u64,
    /// episodes that ended (terminated or truncated)
    pub episodes: u64,
    pub collisions: u64,
    pub goals: u64,
    pub timeouts: u64,
    /// steps that were terminated and truncated at once (a collision or the goal in the time
    /// limit's step)
    pub terminal_at_time_limit: u64,
    /// env steps of the scalar mirror compared bit for bit with the batch
    pub mirror_env_steps: u64,
    /// single envs stepped again by `Scenario::step` and compared
    pub sampled_steps: u64,
}

impl SoakCounts {
    fn add(&mut self, o: &SoakCounts) {
        self.env_steps += o.env_steps;
        self.episodes += o.episodes;
        self.collisions += o.collisions;
        self.goals += o.goals;
        self.timeouts += o.timeouts;
        self.terminal_at_time_limit += o.terminal_at_time_limit;
        self.mirror_env_steps += o.mirror_env_steps;
        self.sampled_steps += o.sampled_steps;
    }
}

/// The result of a clean soak.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SoakReport {
    pub config: SoakConfig,
    pub threads: usize,
    /// the counts per variant, in the config's order
    pub variants: Vec<(Variant, SoakCounts)>,
    pub total: SoakCounts,
    /// jobs of this call (the others were finished by an earlier call on the directory)
    pub jobs_run: usize,
    /// wall time of this call, s, and its env steps per second
    pub wall_s: f64,
    pub env_steps_per_s: f64,
}

/// Soak every variant of `cfg` on `par`'s threads, storing finished jobs in `out` when given.
pub fn soak(
    cfg: &SoakConfig,
    par: Par,
    out: Option<&Path>,
    obs: &dyn Observer,
) -> Result<SoakReport> {
    cfg.validate()?;
    if let Some(dir) = out {
        claim_dir(
            dir,
            "soak.toml",
            cfg,
            |_| Ok(()),
            |old| {
                format!(
                    "{} holds another soak ({} env steps, seed {}); use another --out or remove it",
                    dir.display(),
                    old.env_steps,
                    old.seed
                )
            },
        )?;
        std::fs::create_dir_all(dir.join("jobs"))?;
    }
    let jobs: Vec<(usize, usize)> = (0..cfg.variants.len())
        .flat_map(|v| (0..cfg.shards).map(move |j| (v, j)))
        .collect();
    let file = |v: usize, j: usize| {
        out.map(|d| {
            d.join("jobs")
                .join(format!("{}-{j}.json", cfg.variants[v].name()))
        })
    };
    let mut done: Vec<Option<SoakCounts>> = Vec::with_capacity(jobs.len());
    for &(v, j) in &jobs {
        done.push(match file(v, j) {
            Some(p) if p.exists() => Some(read_json(&p)?),
            _ => None,
        });
    }
    let todo: Vec<usize> = (0..jobs.len()).filter(|&k| done[k].is_none()).collect();
    let steps = cfg.job_steps();
    let total = steps * (jobs.len() * cfg.envs) as u64;
    let already = (jobs.len() - todo.len()) as u64 * steps * cfg.envs as u64;
    obs.note(&format!(
        "soak: {} variants x {} shards x {} envs x {steps} steps = {total} env steps{}",
        cfg.variants.len(),
        cfg.shards,
        cfg.envs,
        if already > 0 {
            format!(" ({already} done before)")
        } else {
            String::new()
        }
    ));
    let task = obs.task("soak", total);
    let progress = AtomicU64::new(already);
    let stop = AtomicBool::new(false);
    let start = Instant::now();
    let run = |k: usize| -> Result<SoakCounts> {
        let (v, j) = jobs[k];
        let counts = soak_job(cfg, cfg.variants[v], v, j, &stop, &|n| {
            let now = progress.fetch_add(n, Ordering::Relaxed) + n;
            task.set(now, "");
        });
        if counts.is_err() {
            stop.store(true, Ordering::Relaxed);
        }
        let counts =
            counts.with_context(|| format!("soak {} shard {j}", cfg.variants[v].name()))?;
        if let Some(p) = file(v, j) {
            write_json(&p, &counts)?;
        }
        Ok(counts)
    };
    let results: Vec<(usize, Result<SoakCounts>)> = match par.pool() {
        None => todo.iter().map(|&k| (k, run(k))).collect(),
        Some(pool) => {
            use rayon::prelude::*;
            pool.install(|| todo.par_iter().map(|&k| (k, run(k))).collect())
        }
    };
    task.finish();
    let jobs_run = results.len();
    for (k, r) in results {
        done[k] = Some(r?);
    }
    let wall_s = start.elapsed().as_secs_f64();
    let mut variants: Vec<(Variant, SoakCounts)> = cfg
        .variants
        .iter()
        .map(|&v| (v, SoakCounts::default()))
        .collect();
    let mut sum = SoakCounts::default();
    for (&(v, _), c) in jobs.iter().zip(&done) {
        let c = c.as_ref().expect("every job finished or failed above");
        variants[v].1.add(c);
        sum.add(c);
    }
    let ran = jobs_run as u64 * steps * cfg.envs as u64;
    let report = SoakReport {
        config: cfg.clone(),
        threads: par.n_threads(),
        variants,
        total: sum,
        jobs_run,
        wall_s,
        env_steps_per_s: ran as f64 / wall_s.max(1e-9),
    };
    if let Some(dir) = out {
        write_json(&dir.join("report.json"), &report)?;
    }
    Ok(report)
}

/// One (variant, shard) job: `cfg.job_steps()` audited vector steps. `progress` hears env steps
/// as they are done; `stop` (set by a failing job) ends the others early.
fn soak_job(
    cfg: &SoakConfig,
    variant: Variant,
    v: usize,
    shard: usize,
    stop: &AtomicBool,
    progress: &dyn Fn(u64),
) -> Result<SoakCounts> {
    let (scenario, mode) = variant.setting();
    let index = (v as u64) << 16 | shard as u64;
    let seed = stream_seed(cfg.seed, index, Domain::Soak);
    let mut rng = stream(cfg.seed, index, Domain::Policy);
    let n = cfg.envs;
    let m = cfg.mirror_envs;
    let mut env = VecEnv::new(scenario.clone(), n, Engine::Batch, mode, Par::Seq)?;
    let mut out = StepBatch::new(n);
    env.reset(seed, &mut out)?;
    let mut mirror = if m > 0 {
        let mut s = VecEnv::new(scenario.clone(), m, Engine::Scalar, mode, Par::Seq)?;
        let mut o = StepBatch::new(m);
        s.reset(seed, &mut o)?;
        compare_mirror(&env, &out, &s, &o, 0)?;
        Some((s, o))
    } else {
        None
    };
    let mut audit = Audit::new(&env, &out)?;
    let mut actions = vec![0u8; n];
    let mut counts = SoakCounts::default();
    let steps = cfg.job_steps();
    // Progress and the stop flag about every million env steps.
    let report_every = (1 << 20) / n as u64 + 1;
    let mut reported = 0;
    for step in 1..=steps {
        for a in actions.iter_mut() {
            *a = rng.random_range(1..=7u8);
        }
        let pick = rng.random_range(0..n);
        let before: Option<Scenario> = (!env.is_done(pick)).then(|| env.scenario(pick));
        env.step(&actions, &mut out)?;
        audit.check_step(&env, &out)?;
        if let Some(pre) = before {
            sampled_step(&env, &out, pick, pre, actions[pick], step)?;
            counts.sampled_steps += 1;
        }
        if let Some((s, o)) = &mut mirror {
            s.step(&actions[..m], o)?;
            compare_mirror(&env, &out, s, o, step)?;
            counts.mirror_env_steps += m as u64;
        }
        for i in 0..n {
            let ended = out.terminated[i] | out.truncated[i];
            counts.episodes += ended as u64;
            counts.collisions += out.collision[i] as u64;
            counts.goals += out.goal[i] as u64;
            counts.timeouts += out.timeout[i] as u64;
            counts.terminal_at_time_limit += (out.terminated[i] & out.truncated[i]) as u64;
        }
        counts.env_steps += n as u64;
        if step % report_every == 0 || step == steps {
            progress((step - reported) * n as u64);
            reported = step;
            if stop.load(Ordering::Relaxed) {
                bail!("stopped: another job failed");
            }
        }
    }
    Ok(counts)
}

/// The mirror's envs against the batch's first envs: every column and state bit for bit.
fn compare_mirror(
    env: &VecEnv,
    out: &StepBatch,
    mirror: &VecEnv,
    o: &StepBatch,
    step: u64,
) -> std::result::Result<(), Violation> {
    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    for i in 0..mirror.n_envs() {
        let fail = |what: String| Violation {
            env: i,
            step,
            what: format!("scalar mirror: {what}"),
        };
        if bits(out.obs_row(i)) != bits(o.obs_row(i)) {
            return Err(fail(format!(
                "observation {:?} where the scalar engine gives {:?}",
                out.obs_row(i),
                o.obs_row(i)
            )));
        }
        let cols = |b: &StepBatch| {
            (
                b.reward[i].to_bits(),
                b.terminated[i],
                b.truncated[i],
                b.collision[i],
                b.goal[i],
                b.timeout[i],
                b.episode_length[i],
                b.episode_return[i].to_bits(),
                b.has_final_obs[i],
            )
        };
        if cols(out) != cols(o) {
            return Err(fail(format!(
                "columns {:?} where the scalar engine gives {:?}",
                cols(out),
                cols(o)
            )));
        }
        if let Some(what) = same_state(&env.scenario(i), &mirror.scenario(i)) {
            return Err(fail(what));
        }
    }
    Ok(())
}

/// Env `i`, stepped from `pre` with `action` by the scalar engine, against the batch's step.
fn sampled_step(
    env: &VecEnv,
    out: &StepBatch,
    i: usize,
    mut pre: Scenario,
    action: u8,
    step: u64,
) -> std::result::Result<(), Violation> {
    let o = pre.step(action, env.config());
    let fail = |what: String| Violation {
        env: i,
        step,
        what: format!("sampled scalar step: {what}"),
    };
    let flags = (
        o.terminated,
        o.truncated,
        o.collision,
        o.goal,
        o.reward as f32,
    );
    let got = (
        out.terminated[i],
        out.truncated[i],
        out.collision[i],
        out.goal[i],
        out.reward[i],
    );
    if flags != got {
        return Err(fail(format!(
            "outcome {got:?} where the scalar engine gives {flags:?}"
        )));
    }
    // A same-step reset replaced the ended episode; otherwise the states are equal.
    let ended = o.terminated || o.truncated;
    if !(ended && env.autoreset() == Autoreset::SameStep) {
        if let Some(what) = same_state(&env.scenario(i), &pre) {
            return Err(fail(what));
        }
    }
    Ok(())
}
