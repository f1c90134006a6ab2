//! `coopmerge rollout`: step the scalar engine from a scene file and print every step.

use super::{enum_arg, ScenarioArgs};
use anyhow::{bail, Context, Result};
use clap::Args;
use coopmerge::belief::Belief;
use coopmerge::experiment::eval::BaselinePolicy;
use coopmerge::model::action::{is_valid, KEEP, N_ACTIONS};
use coopmerge::model::config::ScenarioConfig;
use coopmerge::model::geometry::Lane;
use coopmerge::model::observation::OBS_DIM;
use coopmerge::model::scenario::Scenario;
use coopmerge::model::scene::SceneFile;
use coopmerge::par::Par;
use coopmerge::rng::{stream, Domain};
use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use rand::RngExt;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args)]
pub struct RolloutArgs {
    /// scene file (JSON): {"ego":{"lane":"merge","s":35.0,"v":5.0,"a":0.0}, "cars":[...], "observe_cooperation":false}
    #[arg(
        long,
        required_unless_present = "episode_seed",
        conflicts_with = "episode_seed"
    )]
    scene: Option<PathBuf>,
    /// start instead from the episode that env --env of a `VecEnv` begins after `reset(S)`
    /// (the episode Python's `MergeEnv().reset(seed=S)` starts, for env 0)
    #[arg(long, value_name = "S")]
    episode_seed: Option<u64>,
    /// which env of that `VecEnv` (stream (S, I) of rng.rs's rule)
    #[arg(long, value_name = "I", default_value_t = 0, requires = "episode_seed")]
    env: usize,
    /// comma-separated actions in 1..=7, applied in order (the rollout stops when they run out)
    #[arg(
        long,
        value_delimiter = ',',
        conflicts_with = "policy",
        required_unless_present = "policy"
    )]
    actions: Option<Vec<u8>>,
    /// built-in policy instead of an action list
    #[arg(long, value_parser = enum_arg::<BaselinePolicy>, value_name = "keep|random")]
    policy: Option<BaselinePolicy>,
    /// stop after this many steps (the episode itself is truncated at the config's time limit)
    #[arg(long)]
    max_steps: Option<u32>,
    /// seed of the random policy's action stream
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// one JSON object per line
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct EgoOut {
    lane: Lane,
    s: f64,
    v: f64,
    a: f64,
}

#[derive(Serialize)]
struct CarOut {
    id: usize,
    s: f64,
    v: f64,
    a: f64,
}

#[derive(Serialize)]
struct BeliefOut {
    id: usize,
    theta: f64,
}

#[derive(Serialize)]
struct Line {
    step: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    action: Option<u8>,
    ego: EgoOut,
    cars: Vec<CarOut>,
    #[serde(skip_serializing_if = "Option::is_none")]
    reward: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    terminated: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    truncated: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    collision: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    goal: Option<bool>,
    obs: [f32; OBS_DIM],
    #[serde(skip_serializing_if = "Option::is_none")]
    belief: Option<Vec<BeliefOut>>,
}

fn state_line(sc: &Scenario, cfg: &ScenarioConfig, belief: Option<&Belief>, step: u32) -> Line {
    let mut obs = [0.0f32; OBS_DIM];
    sc.observe(cfg.observe_cooperation, &mut obs);
    if let (Some(b), Some(bc)) = (belief, &cfg.belief) {
        b.encode(sc, bc.encoding, &mut obs);
    }
    Line {
        step,
        action: None,
        ego: EgoOut {
            lane: sc.ego.lane,
            s: sc.ego.s,
            v: sc.ego.v,
            a: sc.ego.a,
        },
        cars: (0..sc.n_cars())
            .map(|k| CarOut {
                id: k + 2,
                s: sc.car_s()[k],
                v: sc.car_v[k],
                a: sc.car_a[k],
            })
            .collect(),
        reward: None,
        terminated: None,
        truncated: None,
        collision: None,
        goal: None,
        obs,
        belief: belief.map(|b| {
            (0..sc.n_cars())
                .map(|k| BeliefOut {
                    id: k + 2,
                    theta: b.estimate(k),
                })
                .collect()
        }),
    }
}

fn print_line(l: &Line, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(l)?);
    } else {
        let lane = match l.ego.lane {
            Lane::Merge => "merge",
            Lane::Main => "main",
        };
        let act = l
            .action
            .map(|a| a.to_string())
            .unwrap_or_else(|| "-".into());
        let flags = match (l.terminated, l.truncated, l.collision, l.goal) {
            (_, _, Some(true), _) => "collision",
            (_, _, _, Some(true)) => "goal",
            (_, Some(true), _, _) => "time-out",
            _ => "",
        };
        println!(
            "step {:>3}  action {act:>2}  ego {lane:<5} s {:>8.3} v {:>6.3} a {:>5.2}  reward {:>4}  {flags}",
            l.step,
            l.ego.s,
            l.ego.v,
            l.ego.a,
            l.reward.map(|r| r.to_string()).unwrap_or_default()
        );
    }
    Ok(())
}

pub fn run(a: RolloutArgs) -> Result<()> {
    let mut cfg = a.scenario.resolve()?;
    if let Some(list) = &a.actions {
        if let Some((i, bad)) = list.iter().enumerate().find(|(_, &x)| !is_valid(x)) {
            bail!(
                "--actions: entry {} is {bad}; actions are 1..={N_ACTIONS}",
                i + 1
            );
        }
    }
    let (mut sc, mut belief) = match (&a.scene, a.episode_seed) {
        (Some(path), _) => {
            let scene = SceneFile::load(path)?;
            cfg.observe_cooperation = scene.observe_cooperation;
            (scene.to_scenario(), cfg.belief.as_ref().map(Belief::new))
        }
        (None, Some(seed)) => {
            // The env's own first episode (burn-in and all), and its belief after the burn-in.
            let n = a.env.checked_add(1).context("--env: too large")?;
            let mut env = VecEnv::new(
                cfg.clone(),
                n,
                Engine::Scalar,
                Autoreset::Disabled,
                Par::Seq,
            )?;
            env.reset(seed, &mut StepBatch::new(n))?;
            (env.scenario(a.env), env.belief(a.env).cloned())
        }
        (None, None) => bail!("give --scene or --episode-seed"),
    };
    print_line(&state_line(&sc, &cfg, belief.as_ref(), 0), a.json)?;
    let mut rng = stream(a.seed, 0, Domain::Policy);
    let max_steps = a.max_steps.unwrap_or(cfg.time_limit);
    for k in 0..max_steps {
        let action = match (&a.actions, a.policy) {
            (Some(list), _) => match list.get(k as usize) {
                Some(&x) => x,
                None => break,
            },
            (None, Some(BaselinePolicy::Keep)) => KEEP,
            (None, Some(BaselinePolicy::Random)) => rng.random_range(1..=N_ACTIONS as u8),
            (None, None) => bail!("give --actions or --policy"),
        };
        let prev = sc;
        let o = sc.step(action, &cfg);
        if let Some(b) = &mut belief {
            b.update(&prev, action, &sc, &cfg);
        }
        let mut line = state_line(&sc, &cfg, belief.as_ref(), sc.t);
        line.action = Some(action);
        line.reward = Some(o.reward);
        line.terminated = Some(o.terminated);
        line.truncated = Some(o.truncated);
        line.collision = Some(o.collision);
        line.goal = Some(o.goal);
        print_line(&line, a.json).context("writing the rollout")?;
        if o.terminated || o.truncated {
            break;
        }
    }
    Ok(())
}
