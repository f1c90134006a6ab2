//! Drawings of users' scenes and runs (`coopmerge render`), the way `reproduce` draws its
//! figures (spec 14: cars coloured by cooperation level, the ego highlighted). A `.png` /
//! `.svg` of a scene is a top-down picture; of an episode, the time-space diagram with the ego's
//! belief (the paper's Fig. 3); a `.gif` is a top-down animation at 6 frames per second.

use super::error::{bail, ensure, Context, Result};
use super::figures::{self, Format};
use super::paper::PolicyId;
use super::policy::policy_from_file;
use super::reproduce::{policy_of, ReproduceConfig};
use super::train::{Algo, RunConfig, CONFIG_FILE, FINAL_EVAL_SEED_OFFSET, POLICY_FILE};
use crate::experiment::eval::{
    episode_rng, episode_start, record_episode, BaselinePolicy, EpisodeStats, Policy,
};
use crate::model::config::ScenarioConfig;
use crate::model::scenario::DT;
use crate::model::scene::SceneFile;
use std::path::Path;

/// The learning curves of the train run directories `dirs` in one figure (`.png` or `.svg`),
/// each run labelled with its learner and observation (and its directory's name).
pub fn render_curves(dirs: &[std::path::PathBuf], out: &Path) -> Result<()> {
    let mut runs = Vec::new();
    for dir in dirs {
        let cfg = RunConfig::load(dir)?;
        let path = dir.join("metrics.csv");
        let csv = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: no metrics.csv", dir.display()))?;
        let points = figures::curve_of_metrics(&csv).with_context(|| path.display().to_string())?;
        let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("run");
        runs.push((
            format!(
                "{} ({}), {name}",
                cfg.train.algo.label(),
                cfg.train.obs.name()
            ),
            points,
        ));
    }
    figures::learning_curves(&runs, out)
}

/// Draw `scene` to `out`: a still of the scene, or for a `.gif` the episode that `rollout`
/// (`keep` or `random`; default `keep`) drives from it.
pub fn render_scene(scene: &SceneFile, rollout: Option<&str>, out: &Path) -> Result<()> {
    let format = Format::of(out)?;
    let sc = scene.to_scenario();
    if format != Format::Gif {
        return figures::scene(&sc, out);
    }
    let cfg = ScenarioConfig {
        observe_cooperation: scene.observe_cooperation,
        ..ScenarioConfig::default()
    };
    let policy: Policy = match rollout.unwrap_or("keep") {
        "keep" => BaselinePolicy::Keep.into(),
        "random" => BaselinePolicy::Random.into(),
        p => bail!("--policy {p}: a scene rolls out keep or random"),
    };
    let (_, frames) = record_episode(sc, &cfg, &policy, &mut episode_rng(0, 0));
    figures::episode(&frames, out)
}

/// Draw evaluation episode `episode` of the run directory `dir` (a `reproduce` output, whose
/// `policy` and `seed_index` pick the row, default belief RL, or a `train` run) to `out`; returns
/// the episode's outcome.
pub fn render_run(
    dir: &Path,
    episode: u64,
    policy: Option<&str>,
    seed_index: usize,
    out: &Path,
) -> Result<EpisodeStats> {
    let format = Format::of(out)?;
    let (cfg, policy, seed, name) = run_policy(dir, policy, seed_index)?;
    let (stats, frames) = record_episode(
        episode_start(&cfg, seed, episode),
        &cfg,
        &policy,
        &mut episode_rng(seed, episode),
    );
    if format == Format::Gif {
        figures::episode(&frames, out)?;
    } else {
        let title = format!(
            "{name}, evaluation episode {episode} (seed {seed}), {}-{} cars",
            cfg.min_cars, cfg.max_cars
        );
        figures::trajectory(&frames, DT, &title, out)?;
    }
    Ok(stats)
}

/// The scenario, policy, evaluation seed and label of a run directory.
fn run_policy(
    dir: &Path,
    policy: Option<&str>,
    seed_index: usize,
) -> Result<(ScenarioConfig, Policy, u64, String)> {
    let text = std::fs::read_to_string(dir.join(CONFIG_FILE)).with_context(|| {
        format!(
            "--run {}: no config.toml (not a reproduce or train directory)",
            dir.display()
        )
    })?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}/config.toml", dir.display()))?;
    if table.contains_key("reproduce") {
        let cfg: ReproduceConfig =
            toml::from_str(&text).with_context(|| format!("{}/config.toml", dir.display()))?;
        let p = PolicyId::parse(policy.unwrap_or("belief-rl"))?;
        let policy = policy_of(&cfg, dir, p, p.learned().map(|_| seed_index))?;
        Ok((
            cfg.eval_scenario(p),
            policy,
            cfg.reproduce.eval_seed,
            p.label().into(),
        ))
    } else {
        ensure!(
            policy.is_none(),
            "--policy: a train run directory has one policy"
        );
        let cfg = RunConfig::load(dir)?;
        let policy = policy_from_file(&dir.join(POLICY_FILE))?;
        let obs = cfg.train.obs.paper_label();
        let label = match cfg.train.algo {
            Algo::Drqn => format!("DRQN, {obs}"),
            Algo::Pqn => format!("PQN, {obs}"),
            Algo::Rpqn => format!("recurrent PQN, {obs}"),
            _ => obs.to_string(),
        };
        // The seed of the run's own final evaluation.
        Ok((
            cfg.scenario,
            policy,
            cfg.train.seed + FINAL_EVAL_SEED_OFFSET,
            label,
        ))
    }
}
