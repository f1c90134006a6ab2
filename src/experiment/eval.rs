//! Evaluation of a policy over seeded episodes with the paper's metrics (spec 11.4): collision
//! (the episode ended in a collision), time-out (n_steps >= the time limit), mean steps over all
//! episodes, with Wilson intervals for rates and t intervals for means. Episode e starts from
//! stream (seed, e), so the result is the same for any thread count. A policy is a baseline, a
//! network, a planner (the paper's, belief MCTS, RL-guided MCTS) or any of them behind the
//! safety shield (`crate::shield`), whose decisions are counted.

use super::error::{ExperimentError, Result};
use crate::belief::Belief;
use crate::experiment::policy::ObsMode;
use crate::model::action::{action_of_index, index_of_action, KEEP, N_ACTIONS};
use crate::model::config::{BeliefConfig, ScenarioConfig, MAX_CARS};
use crate::model::observation::{neighbours_sorted, OBS_DIM};
use crate::model::scenario::Scenario;
use crate::par::Par;
use crate::plan::{
    Assumption, BeliefSampler, DesiredSpeedBelief, DesiredSpeedFilter, MergeModel, NetGuide,
    PlannerReward,
};
use crate::rng::{stream, Domain};
use crate::shield::{self, Decision, ShieldConfig};
use coopmerge_algos::lstm::RecurrentQNet;
use coopmerge_algos::mcts::{Dpw, DpwConfig, FixedRoot, GuideConfig};
use coopmerge_algos::mlp::Mlp;
use coopmerge_algos::stats::{mean_interval, wilson_interval, Z95};
use rand::RngExt;
use rayon::prelude::*;
use serde::Serialize;
use std::sync::Arc;

/// A policy to evaluate: a built-in baseline, a greedy Q-network or a planner. The networks and
/// the planner's settings are checked when they are wrapped (`MergeNet::new`,
/// `PlannerPolicy::new`, or `policy::policy_from_safetensors`), so an evaluation never meets a
/// network of another shape or a planner it cannot build.
#[derive(Debug, Clone)]
pub enum Policy {
    Baseline(BaselinePolicy),
    /// greedy in the Q-values of a feed-forward network over the (normalised, belief-encoded)
    /// observation; action = index of the first maximum + 1
    Network(MergeNet<Mlp>),
    /// greedy in the Q-values of a recurrent network whose LSTM state starts at zero each
    /// episode and advances with every decision (DRQN)
    Recurrent(MergeNet<RecurrentQNet>),
    /// MCTS-DPW on the merge model under a driver assumption (spec 10), optionally guided by
    /// a Q-network
    Planner(PlannerPolicy),
    /// another policy behind the safety shield (`crate::shield`); built with `Policy::shielded`
    Shielded(Box<Policy>, ShieldConfig),
}

impl Policy {
    /// `inner` behind the shield `cfg`, checked (a shield around a shielded policy is refused).
    pub fn shielded(inner: Policy, cfg: ShieldConfig) -> Result<Policy> {
        cfg.validate().map_err(ExperimentError::Invalid)?;
        if matches!(inner, Policy::Shielded(..)) {
            return Err(ExperimentError::Invalid(
                "the policy is already shielded".into(),
            ));
        }
        Ok(Policy::Shielded(Box::new(inner), cfg))
    }

    /// The policy reads the ego's belief (belief MCTS, or a guide fed the belief), so an
    /// episode runs a filter even where the scenario has no `[belief]` table.
    pub fn needs_belief(&self) -> bool {
        match self {
            Policy::Planner(p) => {
                p.assumption == Assumption::Belief
                    || p.guide.as_ref().is_some_and(|g| g.obs == ObsMode::Belief)
            }
            Policy::Shielded(inner, s) => inner.needs_belief() || s.reads_belief(),
            _ => false,
        }
    }
}

/// A Q-network checked to map merge-v0's 15 observations to its 7 actions.
#[derive(Debug, Clone)]
pub struct MergeNet<N>(Arc<N>);

/// The widths of a Q-network's input and output.
pub trait QNetShape {
    fn inputs_outputs(&self) -> (usize, usize);
}

impl QNetShape for Mlp {
    fn inputs_outputs(&self) -> (usize, usize) {
        (self.inputs(), self.outputs())
    }
}

impl QNetShape for RecurrentQNet {
    fn inputs_outputs(&self) -> (usize, usize) {
        (self.shape.inputs, self.shape.outputs)
    }
}

impl<N: QNetShape> MergeNet<N> {
    /// `net` if it maps 15 inputs to 7 outputs; an error naming its shape otherwise.
    pub fn new(net: impl Into<Arc<N>>) -> Result<Self> {
        let net = net.into();
        let (inputs, outputs) = net.inputs_outputs();
        check_shape(inputs, outputs)?;
        Ok(MergeNet(net))
    }
}

impl<N> std::ops::Deref for MergeNet<N> {
    type Target = N;
    fn deref(&self) -> &N {
        &self.0
    }
}

fn check_shape(inputs: usize, outputs: usize) -> Result<()> {
    if inputs == OBS_DIM && outputs == N_ACTIONS {
        Ok(())
    } else {
        Err(ExperimentError::Invalid(format!(
            "the network maps {inputs} inputs to {outputs} outputs; merge-v0 needs {OBS_DIM} -> {N_ACTIONS}"
        )))
    }
}

/// A planner: MCTS-DPW settings that `DpwConfig::validate` accepts, the driver assumption its
/// model of the scene makes, the reward its tree backs up, and an optional Q-network guide.
#[derive(Debug, Clone)]
pub struct PlannerPolicy {
    assumption: Assumption,
    dpw: DpwConfig,
    reward: PlannerReward,
    guide: Option<GuideSpec>,
    desired_speeds: DesiredSpeedBelief,
}

/// The Q-network that guides a planner (RL-guided MCTS), what it observes, and how it enters
/// the search.
#[derive(Debug, Clone)]
pub struct GuideSpec {
    pub net: MergeNet<Mlp>,
    pub obs: ObsMode,
    pub cfg: GuideConfig,
}

impl PlannerPolicy {
    /// The planner, or an error naming the first setting `DpwConfig::validate` refuses.
    pub fn new(assumption: Assumption, dpw: DpwConfig) -> Result<Self> {
        dpw.validate()
            .map_err(|e| ExperimentError::Invalid(e.to_string()))?;
        Ok(PlannerPolicy {
            assumption,
            dpw,
            reward: PlannerReward::Progress,
            guide: None,
            desired_speeds: DesiredSpeedBelief::default(),
        })
    }

    /// This planner guided by `guide` (its settings checked); the tree then backs up merge-v0's
    /// own reward, the return the network predicts, unless `with_reward` says otherwise.
    pub fn with_guide(mut self, guide: GuideSpec) -> Result<Self> {
        guide
            .cfg
            .validate()
            .map_err(|e| ExperimentError::Invalid(e.to_string()))?;
        self.guide = Some(guide);
        self.reward = PlannerReward::Env;
        Ok(self)
    }

    /// Where belief MCTS draws the desired speeds from (filtered by default).
    pub fn with_desired_speeds(mut self, d: DesiredSpeedBelief) -> Self {
        self.desired_speeds = d;
        self
    }

    pub fn with_reward(mut self, reward: PlannerReward) -> Self {
        self.reward = reward;
        self
    }

    pub fn reward(&self) -> PlannerReward {
        self.reward
    }

    pub fn guide(&self) -> Option<&GuideSpec> {
        self.guide.as_ref()
    }

    pub fn assumption(&self) -> &Assumption {
        &self.assumption
    }

    pub fn dpw(&self) -> &DpwConfig {
        &self.dpw
    }
}

impl From<BaselinePolicy> for Policy {
    fn from(b: BaselinePolicy) -> Self {
        Policy::Baseline(b)
    }
}

/// Built-in baseline policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BaselinePolicy {
    /// always action 4 (keep the current acceleration)
    Keep,
    /// uniform over the 7 actions
    Random,
}

/// One finished episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeStats {
    pub steps: u32,
    pub collision: bool,
    pub goal: bool,
    pub timeout: bool,
    pub ret: f64,
    pub filter: FilterStats,
    /// what the shield did (None: no shield)
    pub shield: Option<ShieldStats>,
}

/// A shield's decisions in one episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ShieldStats {
    /// decisions where the policy's action was unsafe and a safe one replaced it
    pub replaced: u32,
    /// decisions where no action was safe (the least unsafe was taken)
    pub none_safe: u32,
}

/// Belief-filter accuracy counts: each (step, neighbour car) pair once the car has been one of
/// the ego's four neighbours for at least `FILTER_WARMUP_STEPS` steps.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FilterStats {
    /// pairs judged
    pub judged: u64,
    /// pairs where estimate > 0.5 agrees with c > 0.5
    pub correct: u64,
    /// sum of |estimate - c| over the judged pairs
    pub abs_error: f64,
}

/// Steps a car must have been observed before its estimate is judged.
pub const FILTER_WARMUP_STEPS: u32 = 5;

/// One decision of a recorded episode: the scene after the step, the action that led to it
/// (none for the initial frame), its reward, and the ego's belief after the update (one estimate
/// per car slot, for the cars present).
#[derive(Debug, Clone, Serialize)]
pub struct Frame {
    pub scenario: Scenario,
    pub action: Option<u8>,
    pub reward: f64,
    pub belief: Option<Vec<f64>>,
}

impl Frame {
    fn of(sc: &Scenario, action: Option<u8>, reward: f64, belief: Option<&Belief>) -> Self {
        Frame {
            scenario: *sc,
            action,
            reward,
            belief: belief.map(|b| b.estimates()[..sc.n_cars()].to_vec()),
        }
    }
}

/// Run one episode of `policy` from `sc`, using `rng` for random actions; with `cfg.belief`
/// the filter runs along and its accuracy is counted.
pub fn run_episode(
    sc: Scenario,
    cfg: &ScenarioConfig,
    policy: &Policy,
    rng: &mut crate::rng::Rng,
) -> EpisodeStats {
    run_episode_observed(sc, cfg, policy, rng, &mut |_, _, _, _| {})
}

/// `run_episode`, keeping every frame (for figures and renders).
pub fn record_episode(
    sc: Scenario,
    cfg: &ScenarioConfig,
    policy: &Policy,
    rng: &mut crate::rng::Rng,
) -> (EpisodeStats, Vec<Frame>) {
    // The initial belief is the prior, which a filter built from the config holds.
    let prior = cfg.belief.as_ref().map(Belief::new);
    let mut frames = vec![Frame::of(&sc, None, 0.0, prior.as_ref())];
    let stats = run_episode_observed(sc, cfg, policy, rng, &mut |sc, a, r, b| {
        frames.push(Frame::of(sc, Some(a), r, b))
    });
    (stats, frames)
}

/// The wall time of each of `decisions` decisions of `policy`, s, taken along episodes
/// `first_episode, first_episode + 1, ...` of `seed` (what `bench mcts` measures). A decision's
/// time runs from the previous step's end to this step's end, so it includes the env step and
/// the filter update (a few µs) besides the policy and the shield.
pub fn decision_times(
    cfg: &ScenarioConfig,
    policy: &Policy,
    decisions: usize,
    seed: u64,
    first_episode: u64,
) -> Vec<f64> {
    let mut times = Vec::with_capacity(decisions);
    let mut e = first_episode;
    while times.len() < decisions {
        let mut last = std::time::Instant::now();
        let sc = episode_start(cfg, seed, e);
        run_episode_observed(
            sc,
            cfg,
            policy,
            &mut episode_rng(seed, e),
            &mut |_, _, _, _| {
                let now = std::time::Instant::now();
                if times.len() < decisions {
                    times.push((now - last).as_secs_f64());
                }
                last = now;
            },
        );
        e += 1;
    }
    times
}

/// The initial scene of evaluation episode `e` of `seed`: the same for every policy and
/// observation mode (the observation options draw nothing), so policies are compared on the
/// same states.
pub fn episode_start(cfg: &ScenarioConfig, seed: u64, e: u64) -> Scenario {
    Scenario::sample(cfg, &mut stream(seed, e, Domain::Scenario))
}

/// The policy's own stream for evaluation episode `e` of `seed` (random actions, planners).
pub fn episode_rng(seed: u64, e: u64) -> crate::rng::Rng {
    stream(seed, e, Domain::Policy)
}

/// What a learned policy observes: the 15 features, with the belief in the cooperation slots
/// when the scenario tracks one.
fn observation(sc: &Scenario, cfg: &ScenarioConfig, belief: Option<&Belief>) -> [f32; OBS_DIM] {
    let mut obs = [0.0f32; OBS_DIM];
    sc.observe(cfg.observe_cooperation, &mut obs);
    if let (Some(b), Some(bc)) = (belief, &cfg.belief) {
        b.encode(sc, bc.encoding, &mut obs);
    }
    obs
}

/// Called after every step with the new scene, the action, its reward and the updated belief.
type StepObserver<'a> = dyn FnMut(&Scenario, u8, f64, Option<&Belief>) + 'a;

fn run_episode_observed(
    mut sc: Scenario,
    cfg: &ScenarioConfig,
    policy: &Policy,
    rng: &mut crate::rng::Rng,
    on_step: &mut StepObserver,
) -> EpisodeStats {
    let mut ret = 0.0;
    // A planner that reads the belief runs the default filter where the scenario has none.
    let mut belief = cfg.belief.as_ref().map(Belief::new).or_else(|| {
        policy
            .needs_belief()
            .then(|| Belief::new(&BeliefConfig::default()))
    });
    let encoding = cfg
        .belief
        .as_ref()
        .map_or(BeliefConfig::default().encoding, |b| b.encoding);
    let (policy, shield) = match policy {
        Policy::Shielded(inner, s) => (&**inner, Some(*s)),
        p => (p, None),
    };
    let mut shield_stats = shield.map(|_| ShieldStats::default());
    // Belief MCTS's desired-speed posterior, updated after every step.
    let mut speed_filter = match policy {
        Policy::Planner(p)
            if p.assumption == Assumption::Belief
                && p.desired_speeds == DesiredSpeedBelief::Filtered =>
        {
            Some(DesiredSpeedFilter::new(cfg.desired_speed))
        }
        _ => None,
    };
    let mut planner = match policy {
        Policy::Planner(p) => Some(
            Dpw::new(
                MergeModel {
                    cfg: cfg.clone(),
                    reward: p.reward,
                },
                p.dpw.clone(),
            )
            .expect("PlannerPolicy::new checked the settings with DpwConfig::validate"),
        ),
        _ => None,
    };
    let mut seen = [0u32; MAX_CARS];
    let mut filter = FilterStats::default();
    let mut recurrent = match policy {
        Policy::Recurrent(net) => {
            let h = net.shape.hidden;
            Some((
                vec![0.0f32; h],
                vec![0.0f32; h],
                coopmerge_algos::lstm::Workspace::default(),
            ))
        }
        _ => None,
    };
    loop {
        // The policy's action, with its Q-values where it has them (the shield's preference).
        let mut q_values: Option<[f64; N_ACTIONS]> = None;
        let action = match policy {
            Policy::Baseline(BaselinePolicy::Keep) => KEEP,
            Policy::Baseline(BaselinePolicy::Random) => rng.random_range(1..=N_ACTIONS as u8),
            Policy::Network(net) => {
                let obs = observation(&sc, cfg, belief.as_ref());
                let x: Vec<f64> = obs.iter().map(|&o| o as f64).collect();
                let q = net
                    .forward(&x)
                    .expect("MergeNet::new checked the network's 15 inputs");
                let a = coopmerge_algos::argmax::argmax_first(&q);
                if shield.is_some() {
                    q_values = Some(std::array::from_fn(|i| q[i]));
                }
                action_of_index(a)
            }
            Policy::Recurrent(net) => {
                let obs = observation(&sc, cfg, belief.as_ref());
                let (h, c, ws) = recurrent.as_mut().expect("built above");
                let mut a = [0u8];
                coopmerge_algos::drqn::Drqn::greedy_step(net, &obs, 1, h, c, ws, &mut a);
                if shield.is_some() {
                    let q = ws.q();
                    q_values = Some(std::array::from_fn(|i| q[i] as f64));
                }
                action_of_index(a[0] as usize)
            }
            Policy::Planner(pp) => {
                let p = planner.as_mut().expect("built above");
                let root = pp.assumption.model_of(&sc);
                let mut guide = pp.guide.as_ref().map(|g| {
                    (
                        NetGuide {
                            net: &g.net,
                            observe_cooperation: g.obs == ObsMode::Fo,
                            belief: belief
                                .as_ref()
                                .filter(|_| g.obs == ObsMode::Belief)
                                .map(|b| (b, encoding)),
                        },
                        g.cfg,
                    )
                });
                let guide = guide.as_mut().map(|(g, c)| (g, *c));
                let a = if pp.assumption == Assumption::Belief {
                    let mut sampler = BeliefSampler {
                        belief: belief.as_ref().expect("needs_belief made a filter"),
                        desired_speed: cfg.desired_speed,
                        speeds: speed_filter.as_ref(),
                    };
                    p.plan_with(&root, &mut sampler, guide, rng).0
                } else {
                    p.plan_with(&root, &mut FixedRoot, guide, rng).0
                };
                action_of_index(a)
            }
            Policy::Shielded(..) => unreachable!("Policy::shielded refuses a nested shield"),
        };
        let action = match (&shield, &mut shield_stats) {
            (Some(sh), Some(stats)) => {
                let verdict = shield::assess(&sc, cfg, sh, belief.as_ref());
                let (i, d) = shield::choose(
                    index_of_action(action),
                    q_values.as_ref().map(|q| &q[..]),
                    sc.ego.a,
                    &verdict,
                );
                match d {
                    Decision::Kept => {}
                    Decision::Replaced => stats.replaced += 1,
                    Decision::NoneSafe => stats.none_safe += 1,
                }
                action_of_index(i)
            }
            _ => action,
        };
        let prev = sc;
        let o = sc.step(action, cfg);
        ret += o.reward;
        if let Some(b) = &mut belief {
            b.update(&prev, action, &sc, cfg);
            if let Some(f) = &mut speed_filter {
                f.update(&prev, &sc, cfg, b);
            }
            let n = sc.n_cars();
            let order = sc.order();
            let mut observed = [false; MAX_CARS];
            for (k, _) in neighbours_sorted(sc.ego.lane, sc.ego.s, &sc.car_s()[..n], &order[..n])
                .into_iter()
                .flatten()
            {
                observed[k] = true;
            }
            for k in (0..n).filter(|&k| observed[k]) {
                seen[k] += 1;
                if seen[k] >= FILTER_WARMUP_STEPS {
                    let (est, c) = (b.estimate(k), sc.cooperation[k]);
                    filter.judged += 1;
                    filter.correct += ((est > 0.5) == (c > 0.5)) as u64;
                    filter.abs_error += (est - c).abs();
                }
            }
        }
        on_step(&sc, action, o.reward, belief.as_ref());
        if o.terminated || o.truncated {
            return EpisodeStats {
                steps: sc.t,
                collision: o.collision,
                goal: o.goal,
                timeout: sc.t >= cfg.time_limit,
                ret,
                filter,
                shield: shield_stats,
            };
        }
    }
}

/// Aggregated metrics in percent, with 95 % intervals.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct EvalSummary {
    pub episodes: usize,
    pub collision_pct: f64,
    pub avg_steps: f64,
    pub timeout_pct: f64,
    pub avg_steps_success: f64,
    pub success_pct: f64,
    pub avg_return: f64,
    pub collision_pct_ci95: [f64; 2],
    pub timeout_pct_ci95: [f64; 2],
    pub success_pct_ci95: [f64; 2],
    pub avg_steps_ci95: [f64; 2],
    pub avg_steps_success_ci95: [f64; 2],
    /// belief filter: share of judged (step, neighbour) pairs whose estimate > 0.5 matches
    /// c > 0.5, in % (only with a belief filter)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filter_accuracy_pct: Option<f64>,
    /// belief filter: mean |estimate - c| over the judged pairs
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filter_mae: Option<f64>,
    /// belief filter: number of judged pairs
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filter_judged: Option<u64>,
    /// shield: share of decisions whose action it replaced by a safe one, in %
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shield_replaced_pct: Option<f64>,
    /// shield: decisions where no action was safe
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shield_none_safe: Option<u64>,
}

fn pct_interval(k: usize, n: usize) -> [f64; 2] {
    let (lo, hi) = wilson_interval(k as u64, n as u64, Z95);
    [100.0 * lo, 100.0 * hi]
}

fn mean_ci(values: &[f64]) -> (f64, [f64; 2]) {
    let m = mean_interval(values);
    (m.mean, [m.mean - m.half_width, m.mean + m.half_width])
}

/// Summarise finished episodes (in episode order).
pub fn summarise(eps: &[EpisodeStats]) -> EvalSummary {
    let n = eps.len();
    let collisions = eps.iter().filter(|e| e.collision).count();
    let timeouts = eps.iter().filter(|e| e.timeout).count();
    let goals = eps.iter().filter(|e| e.goal).count();
    let steps: Vec<f64> = eps.iter().map(|e| e.steps as f64).collect();
    let steps_success: Vec<f64> = eps
        .iter()
        .filter(|e| e.goal)
        .map(|e| e.steps as f64)
        .collect();
    let (avg_steps, avg_steps_ci95) = mean_ci(&steps);
    let (avg_steps_success, avg_steps_success_ci95) = mean_ci(&steps_success);
    let judged: u64 = eps.iter().map(|e| e.filter.judged).sum();
    let correct: u64 = eps.iter().map(|e| e.filter.correct).sum();
    let abs_error: f64 = eps.iter().map(|e| e.filter.abs_error).sum();
    let with_filter = |x: f64| (judged > 0).then_some(x);
    let shielded: Vec<(u32, ShieldStats)> = eps
        .iter()
        .filter_map(|e| e.shield.map(|s| (e.steps, s)))
        .collect();
    let decisions: u64 = shielded.iter().map(|(t, _)| *t as u64).sum();
    let pct = |k: usize| {
        if n == 0 {
            f64::NAN
        } else {
            100.0 * k as f64 / n as f64
        }
    };
    EvalSummary {
        episodes: n,
        collision_pct: pct(collisions),
        avg_steps,
        timeout_pct: pct(timeouts),
        avg_steps_success,
        success_pct: pct(goals),
        avg_return: eps.iter().map(|e| e.ret).sum::<f64>() / n.max(1) as f64,
        collision_pct_ci95: pct_interval(collisions, n),
        timeout_pct_ci95: pct_interval(timeouts, n),
        success_pct_ci95: pct_interval(goals, n),
        avg_steps_ci95,
        avg_steps_success_ci95,
        filter_accuracy_pct: with_filter(100.0 * correct as f64 / judged.max(1) as f64),
        filter_mae: with_filter(abs_error / judged.max(1) as f64),
        filter_judged: (judged > 0).then_some(judged),
        shield_replaced_pct: (!shielded.is_empty()).then(|| {
            100.0 * shielded.iter().map(|(_, s)| s.replaced as f64).sum::<f64>()
                / decisions.max(1) as f64
        }),
        shield_none_safe: (!shielded.is_empty())
            .then(|| shielded.iter().map(|(_, s)| s.none_safe as u64).sum()),
    }
}

/// Evaluate a baseline on episodes `0..episodes` of `seed`, in parallel; `progress` is called
/// with the number of finished episodes from time to time (from any thread).
pub fn evaluate_baseline(
    cfg: &ScenarioConfig,
    policy: impl Into<Policy>,
    episodes: usize,
    seed: u64,
    par: Par,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<EpisodeStats> {
    let policy: Policy = policy.into();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let one = |e: usize| {
        let sc = episode_start(cfg, seed, e as u64);
        let stats = run_episode(sc, cfg, &policy, &mut episode_rng(seed, e as u64));
        let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        if k % 64 == 0 || k == episodes {
            progress(k);
        }
        stats
    };
    match par.pool() {
        Some(pool) => pool.install(|| (0..episodes).into_par_iter().map(one).collect()),
        None => (0..episodes).map(one).collect(),
    }
}

#[cfg(test)]
mod policy_checks {
    use super::*;
    use coopmerge_algos::qnet::QNet;
    use rand::SeedableRng;

    fn mlp(sizes: &[usize]) -> Mlp {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(1);
        Mlp::from_safetensors(&QNet::new(sizes, &mut rng).to_safetensors()).unwrap()
    }

    #[test]
    fn a_network_of_another_shape_is_refused_by_name_not_a_panic_in_evaluation() {
        // Before the check, Policy::Network of a 14-input network panicked inside the episode
        // loop ("the network's input size was checked against 15").
        for (sizes, shape) in [
            (&[14, 8, 7][..], "14 inputs to 7 outputs"),
            (&[15, 8, 6], "15 inputs to 6 outputs"),
        ] {
            let e = MergeNet::new(mlp(sizes)).unwrap_err().to_string();
            assert!(
                e.contains(shape) && e.contains("merge-v0 needs 15 -> 7"),
                "{e}"
            );
        }
        let ok = Policy::Network(MergeNet::new(mlp(&[15, 8, 7])).unwrap());
        let s = summarise(&evaluate_baseline(
            &ScenarioConfig::default(),
            ok,
            3,
            0,
            Par::Seq,
            &|_| {},
        ));
        assert_eq!(s.episodes, 3);
    }

    #[test]
    fn a_planner_that_cannot_be_built_is_refused_before_any_episode() {
        let bad = DpwConfig {
            exploration: 0.0,
            ..DpwConfig::default()
        };
        let e = PlannerPolicy::new(Assumption::TrueModel, bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("exploration"), "{e}");
        assert!(PlannerPolicy::new(Assumption::TrueModel, DpwConfig::default()).is_ok());
    }
}
