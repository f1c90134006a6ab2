//! `coopmerge render`: draw a scene file, or an evaluation episode of a run directory, the way
//! `reproduce` draws its figures (spec 14: cars coloured by cooperation level, the ego
//! highlighted). A `.png` / `.svg` of a scene is a top-down picture; of an episode, the
//! time-space diagram with the ego's belief (the paper's Fig. 3); a `.gif` is a top-down
//! animation at 6 frames per second.

use super::eval::ObsMode;
use super::figures::{self, Format};
use super::reproduce::{policy_of, PolicyId, ReproduceConfig};
use super::train::{RunConfig, POLICY_FILE};
use anyhow::{Context, Result};
use clap::Args;
use coopmerge::config::ScenarioConfig;
use coopmerge::eval::{episode_rng, episode_start, record_episode, BaselinePolicy, Policy};
use coopmerge::scenario::DT;
use coopmerge::scene::SceneFile;
use std::path::{Path, PathBuf};

#[derive(Args)]
#[command(group = clap::ArgGroup::new("source").required(true).args(["scene", "run"]))]
pub struct RenderArgs {
    /// a scene file (the `rollout` format)
    #[arg(long)]
    scene: Option<PathBuf>,
    /// a `reproduce` output directory or a `train` run directory
    #[arg(long)]
    run: Option<PathBuf>,
    /// evaluation episode of the run to draw (episode e starts from stream (eval seed, e))
    #[arg(long, default_value_t = 0)]
    episode: u64,
    /// with --run of a reproduce directory: which policy (default belief-rl); with --scene and
    /// a .gif: the policy rolled out from the scene, keep or random (default keep)
    #[arg(long)]
    policy: Option<String>,
    /// with --run of a reproduce directory: the training seed index of a learned policy
    #[arg(long, default_value_t = 0)]
    seed_index: usize,
    /// the picture: .png, .svg or .gif
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: RenderArgs) -> Result<()> {
    let format = Format::of(&a.out)?;
    if let Some(path) = &a.scene {
        let scene = SceneFile::load(path)?;
        let sc = scene.to_scenario();
        if format != Format::Gif {
            figures::scene(&sc, &a.out)?;
        } else {
            let cfg = ScenarioConfig {
                observe_cooperation: scene.observe_cooperation,
                ..ScenarioConfig::default()
            };
            let policy: Policy = match a.policy.as_deref().unwrap_or("keep") {
                "keep" => BaselinePolicy::Keep.into(),
                "random" => BaselinePolicy::Random.into(),
                p => anyhow::bail!("--policy {p}: a scene rolls out keep or random"),
            };
            let (_, frames) = record_episode(sc, &cfg, &policy, &mut episode_rng(0, 0));
            figures::episode(&frames, &a.out)?;
        }
        eprintln!("wrote {}", a.out.display());
        return Ok(());
    }
    let dir = a.run.as_ref().expect("clap requires --scene or --run");
    let (cfg, policy, seed, name) = run_policy(dir, &a)?;
    let (stats, frames) = record_episode(
        episode_start(&cfg, seed, a.episode),
        &cfg,
        &policy,
        &mut episode_rng(seed, a.episode),
    );
    if format == Format::Gif {
        figures::episode(&frames, &a.out)?;
    } else {
        let title = format!(
            "{name}, evaluation episode {} (seed {seed}), {}-{} cars",
            a.episode, cfg.min_cars, cfg.max_cars
        );
        figures::trajectory(&frames, DT, &title, &a.out)?;
    }
    eprintln!(
        "wrote {} ({} steps, {})",
        a.out.display(),
        stats.steps,
        if stats.goal {
            "goal"
        } else if stats.collision {
            "collision"
        } else {
            "time-out"
        }
    );
    Ok(())
}

/// The scenario, policy, evaluation seed and label of a run directory.
fn run_policy(dir: &Path, a: &RenderArgs) -> Result<(ScenarioConfig, Policy, u64, String)> {
    let text = std::fs::read_to_string(dir.join("config.toml")).with_context(|| {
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
        let p = PolicyId::parse(a.policy.as_deref().unwrap_or("belief-rl"))?;
        let policy = policy_of(&cfg, dir, p, p.learned().map(|_| a.seed_index))?;
        Ok((
            cfg.eval_scenario(p),
            policy,
            cfg.reproduce.eval_seed,
            p.label().into(),
        ))
    } else {
        anyhow::ensure!(
            a.policy.is_none(),
            "--policy: a train run directory has one policy"
        );
        let mut cfg: RunConfig =
            toml::from_str(&text).with_context(|| format!("{}/config.toml", dir.display()))?;
        cfg.finish()?;
        let policy = super::eval::policy_from_file(&dir.join(POLICY_FILE))?;
        let obs = match cfg.train.obs {
            ObsMode::Plain => "RL",
            ObsMode::Fo => "RL (FO)",
            ObsMode::Belief => "Belief RL",
        };
        let label = match cfg.train.algo {
            super::train::Algo::Drqn => format!("DRQN, {obs}"),
            _ => obs.to_string(),
        };
        // The seed of the run's own final evaluation.
        Ok((cfg.scenario, policy, cfg.train.seed + 1_000_000, label))
    }
}
