//! `coopmerge train`: DQN / Double DQN on merge-v0 with the reference's hyperparameters (spec
//! 9.1), then a greedy evaluation of the trained network. Writes a run directory:
//! `command.txt`, `scenario.toml`, `train.json`, `metrics.csv`, `policy.safetensors`, `eval.json`
//! (each written atomically).

use super::eval::ObsMode;
use super::progress::Progress;
use super::ScenarioArgs;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use coopmerge::eval::{evaluate_baseline, summarise, Policy};
use coopmerge::learn::MergeVecEnv;
use coopmerge::par::Par;
use coopmerge_algos::dqn::{Dqn, DqnConfig};
use coopmerge_algos::env::VecEnv as _;
use coopmerge_algos::learner::train;
use coopmerge_algos::mlp::Mlp;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// DQN (target network picks the bootstrap action)
    Dqn,
    /// Double DQN (the reference's setting)
    Ddqn,
}

#[derive(Args)]
pub struct TrainArgs {
    #[arg(long, value_enum, default_value_t = Algo::Ddqn)]
    algo: Algo,
    /// what the agent observes
    #[arg(long, value_enum, default_value_t = ObsMode::Plain)]
    obs: ObsMode,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// env steps (transitions) to train for; the reference's run is 3e6
    #[arg(long, default_value_t = 3_000_000)]
    steps: u64,
    /// parallel environments (each vector step is this many env steps)
    #[arg(long, default_value_t = 8)]
    envs: usize,
    /// learning rate (Adam)
    #[arg(long, default_value_t = 1e-4)]
    lr: f32,
    /// uniform replay instead of the reference's prioritized replay
    #[arg(long)]
    uniform_replay: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// env worker threads (results do not depend on it)
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// greedy evaluation episodes after training (seeded apart from training)
    #[arg(long, default_value_t = 1000)]
    eval_episodes: usize,
    /// run directory (default runs/merge-v0__ALGO__OBS__seedK__UNIXTIME)
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Write `bytes` to `path` through a temporary file and a rename, so a reader never sees half.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut f =
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

pub fn run(a: TrainArgs) -> Result<()> {
    anyhow::ensure!(
        a.envs > 0 && a.steps > 0 && a.threads > 0,
        "--envs, --steps and --threads must be at least 1"
    );
    let mut cfg = a.scenario.resolve()?;
    match a.obs {
        ObsMode::Plain => {}
        ObsMode::Fo => cfg.observe_cooperation = true,
        ObsMode::Belief => {
            cfg.belief.get_or_insert_with(Default::default);
        }
    }
    let algo = format!("{:?}", a.algo).to_lowercase();
    let obs = format!("{:?}", a.obs).to_lowercase();
    let dir = a.out.clone().unwrap_or_else(|| {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from(format!(
            "runs/{}__{algo}__{obs}__seed{}__{now}",
            coopmerge::config::SCENARIO_ID,
            a.seed
        ))
    });
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    write_atomic(
        &dir.join("command.txt"),
        std::env::args().collect::<Vec<_>>().join(" ").as_bytes(),
    )?;
    write_atomic(&dir.join("scenario.toml"), cfg.to_toml().as_bytes())?;

    let dqn_cfg = DqnConfig {
        max_steps: a.steps,
        double_q: a.algo == Algo::Ddqn,
        prioritized: if a.uniform_replay {
            None
        } else {
            DqnConfig::default().prioritized
        },
        net: coopmerge_algos::qnet::QNetConfig {
            learning_rate: a.lr,
            ..Default::default()
        },
        ..DqnConfig::default()
    };
    write_atomic(&dir.join("train.json"), format!("{dqn_cfg:#?}").as_bytes())?;
    let mut env = MergeVecEnv::new(cfg.clone(), a.envs, Par::threads(a.threads))?;
    let outcomes = env.outcomes();
    let mut dqn = Dqn::new(env.obs_dim(), env.n_actions(), dqn_cfg, a.seed);

    let mut csv = String::from("env_steps,episodes,charts/episodic_return,rollout/exploration_rate,losses/td_loss,train/collision_rate,train/timeout_rate,time/env_sps,wall_s\n");
    let log_every = (a.steps / 200).max(1000);
    let (mut next_log, mut window_returns, mut last) = (
        log_every,
        Vec::new(),
        (0u64, coopmerge::learn::Outcomes::default(), 0.0f64),
    );
    let progress = Progress::new("train", a.steps as usize, false);
    let start = Instant::now();
    let eps_of = |t: u64| coopmerge_algos::dqn::epsilon(t, a.steps, 0.5, 0.01);
    train(&mut dqn, &mut env, a.steps, a.seed, |p| {
        window_returns.extend_from_slice(&p.finished_returns);
        if p.env_steps >= next_log || p.env_steps >= a.steps {
            next_log += log_every;
            let o = *outcomes.lock().expect("outcomes");
            let eps_done = (o.episodes - last.1.episodes).max(1) as f64;
            let wall = start.elapsed().as_secs_f64();
            let mean_ret = window_returns.iter().sum::<f32>() / window_returns.len().max(1) as f32;
            csv += &format!(
                "{},{},{mean_ret},{},{},{},{},{},{wall}\n",
                p.env_steps,
                p.episodes,
                eps_of(p.env_steps),
                p.loss.map_or(String::new(), |l| l.to_string()),
                (o.collisions - last.1.collisions) as f64 / eps_done,
                (o.timeouts - last.1.timeouts) as f64 / eps_done,
                (p.env_steps - last.0) as f64 / (wall - last.2).max(1e-9),
            );
            window_returns.clear();
            last = (p.env_steps, o, wall);
            progress.set(p.env_steps as usize);
        }
    })
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    progress.finish();
    let train_s = start.elapsed().as_secs_f64();
    write_atomic(&dir.join("metrics.csv"), csv.as_bytes())?;
    let policy_path = dir.join("policy.safetensors");
    write_atomic(&policy_path, &dqn.online.to_safetensors())?;
    eprintln!(
        "trained {} env steps in {train_s:.1} s ({:.0} env steps/s); policy in {}",
        a.steps,
        a.steps as f64 / train_s,
        policy_path.display()
    );

    // Greedy evaluation on seeds apart from training (seed + 1e6).
    let net = std::sync::Arc::new(Mlp::load(&policy_path)?);
    let eps = evaluate_baseline(
        &cfg,
        Policy::Network(net),
        a.eval_episodes,
        a.seed + 1_000_000,
        Par::threads(a.threads),
        &|_| {},
    );
    let s = summarise(&eps);
    let report = serde_json::json!({
        "scenario": coopmerge::config::SCENARIO_ID, "algo": a.algo, "obs": a.obs, "env_steps": a.steps, "train_seconds": train_s,
        "eval_seed": a.seed + 1_000_000, "eval": s,
    });
    write_atomic(
        &dir.join("eval.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
