//! `coopmerge bench env|mcts|update|train`: env-steps per second of either engine (random
//! actions, autoreset on), planner decisions per second, one learner update's time, and the
//! whole training loop's env-steps per second with the share of each part.

use super::{enum_arg, ScenarioArgs};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use coopmerge::model::action::N_ACTIONS;
use coopmerge::par::Par;
use coopmerge::rng::{stream, Domain};
use coopmerge::vecenv::{Autoreset, Engine, StepBatch, VecEnv};
use rand::RngExt;
use serde::Serialize;
use std::time::Instant;

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Vectorized env throughput (random actions, same-step autoreset with burn-in)
    Env(EnvBench),
    /// Planner decisions per second on dense traffic (MCTS (FO) by default, 100 iterations,
    /// depth 40; --policy names another planner, --shield adds the shield)
    Mcts(MctsBench),
    /// The safety shield's look-ahead: time per decision, along episodes that keep their
    /// acceleration through the merge
    Shield(ShieldBench),
    /// Time of one learner update (DQN over an MLP, or DRQN over the LSTM) on a backend
    Update(UpdateBench),
    /// The whole training loop (acting, env stepping, storing, updates) on merge-v0
    Train(TrainBenchArgs),
}

#[derive(Args)]
struct TrainBenchArgs {
    /// the learner
    #[arg(long, value_parser = enum_arg::<coopmerge::experiment::train::Algo>, default_value = "pqn", value_name = "dqn|ddqn|drqn|pqn|rpqn")]
    algo: coopmerge::experiment::train::Algo,
    #[command(flatten)]
    obs: super::ObsArg,
    /// parallel envs (default: the algorithm's, 256 for PQN and 8 otherwise)
    #[arg(long)]
    envs: Option<usize>,
    /// env steps to time, after an untimed warm-up of a tenth as many
    #[arg(long, default_value_t = 3_000_000)]
    steps: u64,
    /// threads of the envs and of the learner (results do not depend on it)
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// override a run-config value, e.g. --set pqn.epochs=2 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// print one JSON object
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
enum NetKind {
    /// Double DQN update with uniform replay over a 15-W1-W2-7 MLP
    Mlp,
    /// DRQN update of B windows of T steps over LSTM(15 -> H) -> 32 -> 7
    Lstm,
}

#[derive(Args)]
struct UpdateBench {
    /// Q-network backend (tch needs a build with --features tch)
    #[arg(long, default_value = "native", value_name = "native|tch")]
    backend: coopmerge_algos::backend::BackendKind,
    /// device of the tch backend
    #[arg(long, default_value = "cpu", value_name = "cpu|cuda|auto")]
    device: coopmerge_algos::backend::DeviceKind,
    #[arg(long, value_enum, default_value_t = NetKind::Mlp)]
    net: NetKind,
    /// batch sizes (MLP: transitions; LSTM: windows), comma-separated
    #[arg(long, value_delimiter = ',', default_value = "32,256,4096")]
    batch: Vec<usize>,
    /// MLP hidden widths, e.g. 64-32,256-256
    #[arg(long, value_delimiter = ',', default_value = "64-32,256-256")]
    widths: Vec<String>,
    /// LSTM widths H, comma-separated
    #[arg(long, value_delimiter = ',', default_value = "64")]
    hidden: Vec<usize>,
    /// LSTM window lengths T, comma-separated
    #[arg(long, value_delimiter = ',', default_value = "8,40")]
    trace_length: Vec<usize>,
    /// timed updates per configuration (after a tenth as many untimed ones)
    #[arg(long, default_value_t = 200)]
    updates: usize,
    /// threads: the native DRQN's side-by-side unrolls, or libtorch's CPU threads (0: its
    /// default)
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// print one JSON object
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct UpdateRow {
    net: NetKind,
    batch: usize,
    widths: Vec<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    trace_length: Option<usize>,
    updates: usize,
    median_us: f64,
    mean_us: f64,
    p90_us: f64,
    updates_per_s: f64,
}

#[derive(Args)]
struct MctsBench {
    /// decisions to time (taken along episodes of the planner itself)
    #[arg(long, default_value_t = 2000)]
    decisions: usize,
    #[arg(long, default_value_t = 100)]
    iterations: usize,
    #[arg(long, default_value_t = 40)]
    depth: usize,
    /// worker threads (each plans its own episodes)
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// the planner: mcts-fo, mcts-cX, mcts-belief, mcts-guided or mcts-belief-guided
    #[arg(long, default_value = "mcts-fo")]
    policy: String,
    /// the guided planners' Q-network (feed-forward safetensors)
    #[arg(long, value_name = "PATH")]
    guide: Option<String>,
    #[command(flatten)]
    obs: super::ObsArg,
    /// put the default safety shield around the planner
    #[arg(long)]
    shield: bool,
    #[command(flatten)]
    scenario: ScenarioArgs,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct ShieldBench {
    /// decisions to time
    #[arg(long, default_value_t = 20000)]
    decisions: usize,
    /// the look-ahead
    #[arg(long, value_parser = enum_arg::<coopmerge::shield::ShieldKind>, default_value = "hypotheses", value_name = "hypotheses|worst-case|reference")]
    kind: coopmerge::shield::ShieldKind,
    /// the look-ahead's horizon, decisions
    #[arg(long, default_value_t = coopmerge::shield::ShieldConfig::default().horizon)]
    horizon: u32,
    #[command(flatten)]
    scenario: ScenarioArgs,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct EnvBench {
    /// engine to measure
    #[arg(long, value_parser = enum_arg::<Engine>, default_value = "batch", value_name = "scalar|batch")]
    engine: Engine,
    /// number of parallel envs
    #[arg(long, default_value_t = 4096)]
    envs: usize,
    /// vector steps to time (each is `envs` env steps), after a warm-up of steps / 10
    #[arg(long, default_value_t = 500)]
    steps: usize,
    /// worker threads
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// print one JSON object
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct EnvReport {
    engine: &'static str,
    envs: usize,
    steps: usize,
    threads: usize,
    min_cars: usize,
    max_cars: usize,
    env_steps: u64,
    seconds: f64,
    env_steps_per_s: f64,
    /// env_steps_per_s x (1 + mean main-lane cars per env at the end of the run)
    vehicle_steps_per_s: f64,
    mean_cars: f64,
    episodes_finished: u64,
    /// share of the threads' time in the timed steps' parallel parts spent stepping envs, the
    /// rest waiting for the last thread of each step (null on one thread)
    thread_utilisation: Option<f64>,
    /// CPU model (with family and model numbers where known) and cores available
    machine: String,
}

pub fn run(a: BenchArgs) -> Result<()> {
    match a.what {
        BenchWhat::Env(b) => env(b),
        BenchWhat::Mcts(b) => mcts(b),
        BenchWhat::Shield(b) => shield(b),
        BenchWhat::Update(b) => update(b),
        BenchWhat::Train(b) => train(b),
    }
}

fn train(b: TrainBenchArgs) -> Result<()> {
    use coopmerge::experiment::overrides::{value_of, Sources};
    use coopmerge::experiment::train::{bench_train, RunConfig};
    let mut values = vec![
        ("train.algo", value_of(b.algo)),
        ("train.steps", super::toml_int("--steps", b.steps)?),
        (
            "train.threads",
            super::toml_int("--threads", b.threads as u64)?,
        ),
    ];
    if let Some(n) = b.envs {
        values.push(("train.envs", super::toml_int("--envs", n as u64)?));
    }
    if let Some(o) = b.obs.obs {
        values.push(("train.obs", value_of(o)));
    }
    let sources = Sources {
        values,
        sets: &b.set,
        ..Sources::default()
    };
    let cfg: RunConfig = sources.resolve(RunConfig::defaults_tree(), "run config")?;
    let r = bench_train(&cfg)?;
    if b.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "{} ({}), {} envs, {} thread(s): {:.0} k env-steps/s over {} env steps ({} updates); acting {:.0} %, envs {:.0} %, storing {:.0} %, updates {:.0} %",
            r.algo.label(),
            r.obs.name(),
            r.envs,
            r.threads,
            r.env_steps_per_s / 1e3,
            r.env_steps,
            r.updates,
            100.0 * r.act_share,
            100.0 * r.env_share,
            100.0 * r.observe_share,
            100.0 * r.update_share
        );
    }
    Ok(())
}

fn env(b: EnvBench) -> Result<()> {
    anyhow::ensure!(
        b.envs > 0 && b.steps > 0 && coopmerge::par::threads_ok(b.threads),
        "--envs and --steps must be at least 1, --threads in 1..={}",
        coopmerge::par::MAX_THREADS
    );
    let cfg = b.scenario.resolve()?;
    let mut env = VecEnv::new(
        cfg.clone(),
        b.envs,
        b.engine,
        Autoreset::SameStep,
        Par::threads(b.threads),
    )?;
    let mut out = StepBatch::new(b.envs);
    env.reset(0, &mut out)?;
    // A ring of pre-drawn random action vectors keeps action sampling out of the timing.
    let mut rng = stream(0, 0, Domain::Policy);
    let table: Vec<Vec<u8>> = (0..64)
        .map(|_| {
            (0..b.envs)
                .map(|_| rng.random_range(1..=N_ACTIONS as u8))
                .collect()
        })
        .collect();
    for k in 0..(b.steps / 10).max(1) {
        env.step(&table[k % table.len()], &mut out)?;
    }
    let mut episodes = 0u64;
    let times_before = env.thread_times();
    let start = Instant::now();
    for k in 0..b.steps {
        env.step(&table[k % table.len()], &mut out)?;
        episodes += out.has_final_obs.iter().filter(|&&x| x).count() as u64;
    }
    let seconds = start.elapsed().as_secs_f64();
    let thread_utilisation = env.thread_times().utilisation_since(&times_before);
    let env_steps = (b.envs * b.steps) as u64;
    let mean_cars = (0..b.envs)
        .map(|i| env.scenario(i).n_cars() as f64)
        .sum::<f64>()
        / b.envs as f64;
    let sps = env_steps as f64 / seconds;
    let r = EnvReport {
        engine: match b.engine {
            Engine::Scalar => "scalar",
            Engine::Batch => "batch",
        },
        envs: b.envs,
        steps: b.steps,
        threads: b.threads,
        min_cars: cfg.min_cars,
        max_cars: cfg.max_cars,
        env_steps,
        seconds,
        env_steps_per_s: sps,
        vehicle_steps_per_s: sps * (1.0 + mean_cars),
        mean_cars,
        episodes_finished: episodes,
        thread_utilisation,
        machine: coopmerge::experiment::machine_info(),
    };
    if b.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "{} engine, {} envs x {} steps, {} thread(s): {:.3} M env-steps/s, {:.1} M vehicle-steps/s ({} episodes)",
            r.engine,
            r.envs,
            r.steps,
            r.threads,
            sps / 1e6,
            r.vehicle_steps_per_s / 1e6,
            episodes
        );
        if let Some(u) = thread_utilisation {
            println!(
                "threads busy {:.1} % of the steps' parallel parts",
                100.0 * u
            );
        }
    }
    Ok(())
}

fn mcts(b: MctsBench) -> Result<()> {
    use coopmerge::experiment::eval::{decision_times, Policy};
    use coopmerge::experiment::policy::{policy_by_name, ObsMode, PlannerOptions};
    use rayon::prelude::*;
    anyhow::ensure!(
        b.decisions > 0 && coopmerge::par::threads_ok(b.threads),
        "--decisions must be at least 1, --threads in 1..={}",
        coopmerge::par::MAX_THREADS
    );
    anyhow::ensure!(
        b.policy.starts_with("mcts-"),
        "--policy {}: bench mcts times planners (mcts-...)",
        b.policy
    );
    let mut cfg = b.scenario.resolve()?;
    let obs = b.obs.obs.unwrap_or(ObsMode::Plain);
    obs.apply(&mut cfg);
    let planner = PlannerOptions {
        iterations: b.iterations,
        depth: b.depth,
        guide: b.guide.clone(),
        guide_obs: obs,
        ..PlannerOptions::default()
    };
    let mut policy = policy_by_name(&b.policy, &planner)?;
    if b.shield {
        policy = Policy::shielded(policy, Default::default())?;
    }
    let per_thread = b.decisions.div_ceil(b.threads);
    // Each worker plans along its own episodes (seed 1, episodes 1000·w on) and reports its
    // decision times.
    let work =
        |w: usize| -> Vec<f64> { decision_times(&cfg, &policy, per_thread, 1, 1000 * w as u64) };
    let start = Instant::now();
    let mut times: Vec<f64> = match Par::threads(b.threads).pool() {
        Some(pool) => pool.install(|| (0..b.threads).into_par_iter().flat_map(work).collect()),
        None => work(0),
    };
    let seconds = start.elapsed().as_secs_f64();
    times.sort_by(f64::total_cmp);
    let median_ms = 1e3 * times[times.len() / 2];
    let p90_ms = 1e3 * times[(times.len() * 9 / 10).min(times.len() - 1)];
    let report = serde_json::json!({
        "policy": b.policy, "shield": b.shield,
        "decisions": times.len(), "threads": b.threads, "iterations": b.iterations, "depth": b.depth,
        "seconds": seconds, "decisions_per_s": times.len() as f64 / seconds, "median_decision_ms": median_ms,
        "p90_decision_ms": p90_ms,
        "machine": coopmerge::experiment::machine_info(),
    });
    if b.json {
        println!("{report}");
    } else {
        println!("{}: {} decisions in {seconds:.2} s on {} thread(s): {:.0} decisions/s, median {median_ms:.3} ms, p90 {p90_ms:.3} ms", b.policy, times.len(), b.threads, times.len() as f64 / seconds);
    }
    Ok(())
}

fn shield(b: ShieldBench) -> Result<()> {
    use coopmerge::model::action::KEEP;
    use coopmerge::model::scenario::Scenario;
    use coopmerge::shield::{assess, ShieldConfig};
    anyhow::ensure!(b.decisions > 0, "--decisions must be at least 1");
    let cfg = b.scenario.resolve()?;
    let shield = ShieldConfig {
        kind: b.kind,
        horizon: b.horizon,
        ..ShieldConfig::default()
    };
    shield.validate().map_err(anyhow::Error::msg)?;
    let mut env_rng = stream(1, 0, Domain::Scenario);
    let mut sc = Scenario::sample(&cfg, &mut env_rng);
    let mut times = Vec::with_capacity(b.decisions);
    let mut unsafe_actions = 0usize;
    let start = Instant::now();
    while times.len() < b.decisions {
        let t0 = Instant::now();
        let v = std::hint::black_box(assess(&sc, &cfg, &shield, None));
        times.push(t0.elapsed().as_secs_f64());
        unsafe_actions += v.iter().filter(|x| x.is_some()).count();
        let o = sc.step(KEEP, &cfg);
        if o.terminated || o.truncated {
            sc = Scenario::sample(&cfg, &mut env_rng);
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    times.sort_by(f64::total_cmp);
    let median_us = 1e6 * times[times.len() / 2];
    let mean_us = 1e6 * times.iter().sum::<f64>() / times.len() as f64;
    let p90_us = 1e6 * times[(times.len() * 9 / 10).min(times.len() - 1)];
    let report = serde_json::json!({
        "kind": b.kind, "horizon": b.horizon, "decisions": times.len(), "seconds": seconds,
        "median_decision_us": median_us, "mean_decision_us": mean_us, "p90_decision_us": p90_us,
        "unsafe_action_share": unsafe_actions as f64 / (7 * times.len()) as f64,
        "machine": coopmerge::experiment::machine_info(),
    });
    if b.json {
        println!("{report}");
    } else {
        println!("shield {:?}, horizon {}: {} decisions, median {median_us:.1} µs, mean {mean_us:.1} µs, p90 {p90_us:.1} µs per decision", b.kind, b.horizon, times.len());
    }
    Ok(())
}

fn update(b: UpdateBench) -> Result<()> {
    use coopmerge_algos::backend::BackendConfig;
    use coopmerge_algos::bench::{filled_dqn, filled_drqn, time_updates};
    use coopmerge_algos::dqn::DqnConfig;
    use coopmerge_algos::drqn::DrqnConfig;
    use coopmerge_algos::lstm::RecurrentShape;
    use coopmerge_algos::qnet::QNetConfig;
    anyhow::ensure!(b.updates > 0, "--updates must be at least 1");
    anyhow::ensure!(
        b.batch.iter().all(|&x| x > 0),
        "--batch sizes must be at least 1"
    );
    let backend = BackendConfig {
        kind: b.backend,
        device: b.device,
        threads: if b.backend == coopmerge_algos::backend::BackendKind::Tch {
            b.threads
        } else {
            0
        },
    };
    let widths: Vec<Vec<usize>> = b
        .widths
        .iter()
        .map(|w| {
            w.split('-')
                .map(|x| x.parse::<usize>().ok().filter(|&v| v > 0))
                .collect::<Option<Vec<usize>>>()
                .filter(|v| !v.is_empty())
                .with_context(|| format!("--widths: `{w}` is not like 64-32"))
        })
        .collect::<Result<_>>()?;
    let warmup = (b.updates / 10).max(1);
    let row = |net, batch, widths: Vec<usize>, trace_length, times: Vec<f64>| {
        let n = times.len();
        let mean = times.iter().sum::<f64>() / n as f64;
        UpdateRow {
            net,
            batch,
            widths,
            trace_length,
            updates: n,
            median_us: 1e6 * times[n / 2],
            mean_us: 1e6 * mean,
            p90_us: 1e6 * times[(n * 9 / 10).min(n - 1)],
            updates_per_s: 1.0 / mean,
        }
    };
    let mut rows = Vec::new();
    let mut placement = String::new();
    match b.net {
        NetKind::Mlp => {
            for w in &widths {
                for &batch in &b.batch {
                    let mut sizes = vec![15];
                    sizes.extend(w);
                    sizes.push(7);
                    let mut dqn = filled_dqn(DqnConfig {
                        net: QNetConfig {
                            sizes,
                            ..QNetConfig::default()
                        },
                        batch_size: batch,
                        prioritized_replay: false,
                        double_q: true,
                        backend: backend.clone(),
                        ..DqnConfig::default()
                    })?;
                    placement = dqn.placement();
                    let times = time_updates(&mut dqn, warmup, b.updates);
                    rows.push(row(NetKind::Mlp, batch, w.clone(), None, times));
                }
            }
        }
        NetKind::Lstm => {
            for &hidden in &b.hidden {
                for &t in &b.trace_length {
                    for &batch in &b.batch {
                        let mut drqn = filled_drqn(DrqnConfig {
                            net: RecurrentShape {
                                hidden,
                                ..RecurrentShape::default()
                            },
                            batch_size: batch,
                            trace_length: t,
                            threads: b.threads.max(1),
                            backend: backend.clone(),
                            ..DrqnConfig::default()
                        })?;
                        placement = drqn.placement();
                        let times = time_updates(&mut drqn, warmup, b.updates);
                        rows.push(row(NetKind::Lstm, batch, vec![hidden, 32], Some(t), times));
                    }
                }
            }
        }
    }
    if b.json {
        let report = serde_json::json!({
            "backend": b.backend, "device": b.device, "placement": placement, "threads": b.threads,
            "machine": coopmerge::experiment::machine_info(), "results": rows,
        });
        println!("{report}");
    } else {
        for r in &rows {
            let t = r
                .trace_length
                .map(|t| format!(" T={t}"))
                .unwrap_or_default();
            println!(
                "{:?} on {:?}, {} batch {}{t} widths {:?}: median {:.1} µs, mean {:.1} µs ({:.0} updates/s)",
                b.backend,
                b.device,
                match r.net {
                    NetKind::Mlp => "DQN/MLP",
                    NetKind::Lstm => "DRQN/LSTM",
                },
                r.batch,
                r.widths,
                r.median_us,
                r.mean_us,
                r.updates_per_s
            );
        }
    }
    Ok(())
}
