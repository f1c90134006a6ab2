//! Monte Carlo tree search with double progressive widening, as MCTS.jl v0.3.0 runs it for the
//! paper's planning baselines (spec 10.2): UCB with the reference's treatment of unvisited
//! actions, state widening k·N^α, no action widening (every action at a new node), random
//! rollouts to the remaining depth, discounted back-ups, and the root action of highest Q. The
//! tree lives in arenas that are cleared, not freed, between decisions.
//!
//! Two extensions the paper names as future work (its Section V), both off in `Dpw::plan`:
//! - **root sampling** (POMCP, Silver and Veness 2010): every iteration draws the hidden part of
//!   the root state afresh from a `RootSampler` (the planner's belief), so that each new
//!   successor of the root is a transition of another sample;
//! - **a guide** (`Guide`, AlphaZero-style): a Q-function that replaces the random rollout by
//!   its greedy value at every new node, initialises unvisited actions' Q with its own, and
//!   gives the prior of a PUCT selection rule, softmax(Q / temperature).

use crate::argmax::argmax_first;
use rand::RngExt;
use rand_xoshiro::Xoshiro256PlusPlus;
use std::time::{Duration, Instant};

/// A generative model the planner can sample.
pub trait GenerativeModel {
    type State: Clone;
    fn n_actions(&self) -> usize;
    fn is_terminal(&self, s: &Self::State) -> bool;
    /// Sample a successor of `s` under action `a` (0-based) and its reward.
    fn step(&self, s: &Self::State, a: usize, rng: &mut Xoshiro256PlusPlus) -> (Self::State, f64);
    /// `step` in place (the rollouts' hot path); a model can override it to skip the copy.
    fn step_in_place(&self, s: &mut Self::State, a: usize, rng: &mut Xoshiro256PlusPlus) -> f64 {
        let (next, r) = self.step(s, a, rng);
        *s = next;
        r
    }
}

/// Draws a full state (the hidden part included) consistent with what the planner knows of the
/// root: the belief of a POMDP planner.
pub trait RootSampler<S> {
    fn sample(&mut self, root: &S, rng: &mut Xoshiro256PlusPlus) -> S;
    /// `true` when every sample is the root itself (then none is drawn).
    fn is_fixed(&self) -> bool {
        false
    }
}

/// A Q-function over the model's states that guides the search.
pub trait Guide<S> {
    /// The Q-value of every action at `s` into `q` (length `n_actions`), in the units of the
    /// model's reward and discount.
    fn q_values(&mut self, s: &S, q: &mut [f64]);
}

/// How a guide enters the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuideConfig {
    /// PUCT exploration constant c: score = Q + c·P(a)·√N / (1 + N(a))
    pub exploration: f64,
    /// softmax temperature of the prior P = softmax(Q / temperature), in reward units
    pub temperature: f64,
}

impl Default for GuideConfig {
    fn default() -> Self {
        GuideConfig {
            exploration: 1.0,
            temperature: 0.1,
        }
    }
}

impl GuideConfig {
    /// Both settings positive and finite, or the first one that is not, named.
    pub fn validate(&self) -> Result<(), DpwConfigError> {
        for (field, v) in [
            ("guide.exploration", self.exploration),
            ("guide.temperature", self.temperature),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(DpwConfigError {
                    field,
                    value: v.to_string(),
                    allowed: "must be a positive finite number",
                });
            }
        }
        Ok(())
    }
}

/// The PUCT score of an action with prior `p` (AlphaZero): Q + c·p·√max(N, 1) / (1 + n). The
/// √max(N, 1) lets the prior order the actions at a node's first visit, where N = 0.
#[inline]
pub fn puct(q: f64, p: f64, n: u32, total: u32, c: f64) -> f64 {
    q + c * p * (total.max(1) as f64).sqrt() / (1.0 + n as f64)
}

/// softmax(q / temperature) into `p`, shifted by the maximum so that it never overflows.
pub fn softmax_prior(q: &[f64], temperature: f64, p: &mut [f64]) {
    let m = q.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut z = 0.0;
    for (pi, &qi) in p.iter_mut().zip(q) {
        *pi = ((qi - m) / temperature).exp();
        z += *pi;
    }
    for pi in p.iter_mut() {
        *pi /= z;
    }
}

/// No root sampling: the root is the state given.
pub struct FixedRoot;

impl<S: Clone> RootSampler<S> for FixedRoot {
    fn sample(&mut self, root: &S, _rng: &mut Xoshiro256PlusPlus) -> S {
        root.clone()
    }
    fn is_fixed(&self) -> bool {
        true
    }
}

/// No guide: random rollouts and UCB.
pub struct NoGuide;

impl<S> Guide<S> for NoGuide {
    fn q_values(&mut self, _s: &S, _q: &mut [f64]) {
        unreachable!("an unguided search never asks for Q-values")
    }
}

/// Solver settings; `Default` is the paper's experiments (spec 10.2).
#[derive(Debug, Clone, PartialEq)]
pub struct DpwConfig {
    /// search depth, decisions
    pub depth: usize,
    /// iterations per decision
    pub iterations: usize,
    /// optional wall-clock budget per decision (stops early when reached)
    pub max_time: Option<Duration>,
    /// UCB exploration constant c
    pub exploration: f64,
    /// state widening: a new successor is sampled while children <= k·N^α
    pub k_state: f64,
    pub alpha_state: f64,
    /// discount of the back-ups and rollouts
    pub gamma: f64,
}

impl Default for DpwConfig {
    fn default() -> Self {
        DpwConfig {
            depth: 40,
            iterations: 100,
            max_time: None,
            exploration: 1.0,
            k_state: 2.0,
            alpha_state: 0.2,
            gamma: 0.95,
        }
    }
}

/// A planner setting outside its range, named.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("planner setting `{field}` = {value}: {allowed}")]
pub struct DpwConfigError {
    pub field: &'static str,
    pub value: String,
    pub allowed: &'static str,
}

impl DpwConfig {
    /// Check every setting. An exploration constant of 0 is refused: the UCB of an unvisited
    /// action is then 0 x inf = NaN, which never wins a comparison, so such actions were never
    /// tried.
    pub fn validate(&self) -> Result<(), DpwConfigError> {
        let bad = |field, value: String, allowed| {
            Err(DpwConfigError {
                field,
                value,
                allowed,
            })
        };
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if self.depth == 0 {
            return bad("depth", "0".into(), "must be at least 1");
        }
        if self.iterations == 0 {
            return bad("iterations", "0".into(), "must be at least 1");
        }
        if !positive(self.exploration) {
            return bad(
                "exploration",
                self.exploration.to_string(),
                "must be a positive finite number (0 makes an unvisited action's UCB NaN)",
            );
        }
        if !positive(self.k_state) {
            return bad(
                "k_state",
                self.k_state.to_string(),
                "must be a positive finite number",
            );
        }
        if !(self.alpha_state.is_finite() && (0.0..=1.0).contains(&self.alpha_state)) {
            return bad(
                "alpha_state",
                self.alpha_state.to_string(),
                "must be in [0, 1]",
            );
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", self.gamma.to_string(), "must be in [0, 1]");
        }
        if self.max_time.is_some_and(|t| t.is_zero()) {
            return bad("max_time", "0".into(), "must be positive when set");
        }
        Ok(())
    }
}

/// Whether an (s, a) node with `children` sampled successors and `n` visits samples a new one.
#[inline]
pub fn widen(children: usize, n: u32, k: f64, alpha: f64) -> bool {
    children as f64 <= k * (n as f64).powf(alpha)
}

/// UCB score of an action (MCTS.jl v0.3.0): Q alone while log Ntot <= 0 and the action is
/// unvisited, else Q + c·√(log Ntot / N), which is +inf for an unvisited action.
#[inline]
pub fn ucb(q: f64, n: u32, total: u32, c: f64) -> f64 {
    let ltn = (total as f64).ln();
    if ltn <= 0.0 && n == 0 {
        q
    } else {
        q + c * (ltn / n as f64).sqrt()
    }
}

#[derive(Debug, Clone, Copy)]
struct StateNode {
    total: u32,
    /// first of its `n_actions` action nodes, or u32::MAX before expansion
    first_action: u32,
    /// first of its `n_actions` guide Q-values in `Dpw::guide_q`, or u32::MAX (unguided, or
    /// not evaluated yet)
    guide_q: u32,
}

#[derive(Debug, Clone, Copy)]
struct ActionNode {
    n: u32,
    q: f64,
    /// PUCT prior (guided search only)
    prior: f64,
    /// head of its list of sampled transitions (u32::MAX: none)
    first_child: u32,
    children: u32,
}

#[derive(Debug, Clone, Copy)]
struct Child {
    state: u32,
    reward: f64,
    next: u32,
}

/// The planner, reusable across decisions.
pub struct Dpw<M: GenerativeModel> {
    pub cfg: DpwConfig,
    pub model: M,
    states: Vec<M::State>,
    snodes: Vec<StateNode>,
    anodes: Vec<ActionNode>,
    children: Vec<Child>,
    guide_q: Vec<f64>,
}

const NONE: u32 = u32::MAX;

impl<M: GenerativeModel> Dpw<M> {
    /// A planner over `model`, its settings checked (`DpwConfig::validate`).
    pub fn new(model: M, cfg: DpwConfig) -> Result<Self, DpwConfigError> {
        cfg.validate()?;
        Ok(Dpw {
            cfg,
            model,
            states: Vec::new(),
            snodes: Vec::new(),
            anodes: Vec::new(),
            children: Vec::new(),
            guide_q: Vec::new(),
        })
    }

    fn add_state(&mut self, s: M::State) -> u32 {
        self.states.push(s);
        self.snodes.push(StateNode {
            total: 0,
            first_action: NONE,
            guide_q: NONE,
        });
        (self.snodes.len() - 1) as u32
    }

    /// Plan from `root` (not terminal) and return the action of highest Q (the first on ties)
    /// with the root's action values: the paper's planner.
    pub fn plan(
        &mut self,
        root: &M::State,
        rng: &mut Xoshiro256PlusPlus,
    ) -> (usize, Vec<(u32, f64)>) {
        self.plan_with(
            root,
            &mut FixedRoot,
            None::<(&mut NoGuide, GuideConfig)>,
            rng,
        )
    }

    /// `plan` with the root's hidden part drawn from `sampler` at every iteration, and with an
    /// optional guide (its settings checked by `GuideConfig::validate` beforehand). With
    /// `FixedRoot` and no guide this is `plan`, draw for draw.
    pub fn plan_with<R: RootSampler<M::State>, G: Guide<M::State>>(
        &mut self,
        root: &M::State,
        sampler: &mut R,
        mut guide: Option<(&mut G, GuideConfig)>,
        rng: &mut Xoshiro256PlusPlus,
    ) -> (usize, Vec<(u32, f64)>) {
        assert!(
            !self.model.is_terminal(root),
            "planning from a terminal state"
        );
        self.states.clear();
        self.snodes.clear();
        self.anodes.clear();
        self.children.clear();
        self.guide_q.clear();
        let r = self.add_state(root.clone());
        let fixed = sampler.is_fixed();
        let start = Instant::now();
        for _ in 0..self.cfg.iterations {
            // The fixed root is not copied at every iteration (the paper's planner).
            let particle = (!fixed).then(|| sampler.sample(root, rng));
            self.simulate(
                r,
                self.cfg.depth,
                particle.as_ref(),
                guide.as_mut().map(|(g, c)| (&mut **g, *c)),
                rng,
            );
            if self.cfg.max_time.is_some_and(|t| start.elapsed() >= t) {
                break;
            }
        }
        let first = self.snodes[r as usize].first_action as usize;
        let na = self.model.n_actions();
        let stats: Vec<(u32, f64)> = self.anodes[first..first + na]
            .iter()
            .map(|a| (a.n, a.q))
            .collect();
        let best = argmax_first(stats.iter().map(|s| s.1));
        (best, stats)
    }

    /// The guide's Q-values at state node `s`, evaluated once and kept.
    fn guide_values<G: Guide<M::State>>(&mut self, s: u32, guide: &mut G) -> usize {
        let na = self.model.n_actions();
        if self.snodes[s as usize].guide_q == NONE {
            let at = self.guide_q.len();
            self.guide_q.resize(at + na, 0.0);
            guide.q_values(&self.states[s as usize], &mut self.guide_q[at..at + na]);
            self.snodes[s as usize].guide_q = at as u32;
        }
        self.snodes[s as usize].guide_q as usize
    }

    /// The guide's greedy value of state node `s`: max over actions of its Q.
    fn guide_value<G: Guide<M::State>>(&mut self, s: u32, guide: &mut G) -> f64 {
        let at = self.guide_values(s, guide);
        let na = self.model.n_actions();
        self.guide_q[at..at + na]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    }

    fn simulate<G: Guide<M::State>>(
        &mut self,
        s: u32,
        depth: usize,
        particle: Option<&M::State>,
        mut guide: Option<(&mut G, GuideConfig)>,
        rng: &mut Xoshiro256PlusPlus,
    ) -> f64 {
        if self.model.is_terminal(&self.states[s as usize]) {
            return 0.0;
        }
        if depth == 0 {
            // The search's horizon: a guide's value, or nothing (the rollout has no steps left).
            return match guide {
                Some((g, _)) => self.guide_value(s, g),
                None => 0.0,
            };
        }
        let na = self.model.n_actions();
        if self.snodes[s as usize].first_action == NONE {
            let first = self.anodes.len();
            self.snodes[s as usize].first_action = first as u32;
            self.anodes.extend((0..na).map(|_| ActionNode {
                n: 0,
                q: 0.0,
                prior: 0.0,
                first_child: NONE,
                children: 0,
            }));
            if let Some((g, gc)) = guide.as_mut() {
                // Unvisited actions start at the guide's Q; the prior is its softmax.
                let at = self.guide_values(s, &mut **g);
                let mut p = vec![0.0; na];
                softmax_prior(&self.guide_q[at..at + na], gc.temperature, &mut p);
                for a in 0..na {
                    self.anodes[first + a].q = self.guide_q[at + a];
                    self.anodes[first + a].prior = p[a];
                }
            }
        }
        let sn = self.snodes[s as usize];
        let first = sn.first_action as usize;
        // UCB (or PUCT), first maximum by strict > over a running best from -inf. Unlike
        // `argmax_first`, a NaN score in the first place does not stand; kept so, bit for bit.
        let mut best = 0;
        let mut best_score = f64::NEG_INFINITY;
        for a in 0..na {
            let an = self.anodes[first + a];
            let score = match &guide {
                Some((_, gc)) => puct(an.q, an.prior, an.n, sn.total, gc.exploration),
                None => ucb(an.q, an.n, sn.total, self.cfg.exploration),
            };
            if score > best_score {
                best_score = score;
                best = a;
            }
        }
        let ai = first + best;
        let an = self.anodes[ai];
        let q = if widen(
            an.children as usize,
            an.n,
            self.cfg.k_state,
            self.cfg.alpha_state,
        ) {
            // At the root with a sampler, the new successor is a transition of this
            // iteration's sample.
            let from = particle.unwrap_or(&self.states[s as usize]);
            let (next, reward) = self.model.step(from, best, rng);
            let terminal = self.model.is_terminal(&next);
            let sp = self.add_state(next);
            self.children.push(Child {
                state: sp,
                reward,
                next: an.first_child,
            });
            self.anodes[ai].first_child = (self.children.len() - 1) as u32;
            self.anodes[ai].children += 1;
            reward
                + if terminal {
                    0.0
                } else {
                    match guide.as_mut() {
                        // The new node's value is the guide's, at any depth left (the horizon
                        // of the rollout it replaces).
                        Some((g, _)) => self.cfg.gamma * self.guide_value(sp, &mut **g),
                        None => self.cfg.gamma * self.rollout(sp, depth - 1, rng),
                    }
                }
        } else {
            // A stored transition, uniformly.
            let k = rng.random_range(0..an.children);
            let mut c = an.first_child;
            for _ in 0..k {
                c = self.children[c as usize].next;
            }
            let ch = self.children[c as usize];
            ch.reward + self.cfg.gamma * self.simulate(ch.state, depth - 1, None, guide, rng)
        };
        let a = &mut self.anodes[ai];
        a.n += 1;
        a.q += (q - a.q) / a.n as f64;
        self.snodes[s as usize].total += 1;
        q
    }

    /// Discounted return of uniformly random actions for up to `steps` steps.
    fn rollout(&self, s: u32, steps: usize, rng: &mut Xoshiro256PlusPlus) -> f64 {
        let mut state = self.states[s as usize].clone();
        let (mut ret, mut disc) = (0.0, 1.0);
        for _ in 0..steps {
            if self.model.is_terminal(&state) {
                break;
            }
            let a = rng.random_range(0..self.model.n_actions());
            let r = self.model.step_in_place(&mut state, a, rng);
            ret += disc * r;
            disc *= self.cfg.gamma;
        }
        ret
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn widening_counts_spec_10_2() {
        // Visit an (s, a) node 100 times: N is the count before each visit's increment.
        let mut children = 0;
        let mut added_at = Vec::new();
        for n in 0..100u32 {
            if widen(children, n, 2.0, 0.2) {
                children += 1;
                added_at.push(n);
            }
        }
        // Children at N = 0, 1, 2; the 4th at N = 8, the 5th at N = 32, the 6th at N = 98.
        assert_eq!(added_at, vec![0, 1, 2, 8, 32, 98]);
    }

    #[test]
    fn zero_exploration_and_other_bad_settings_are_refused_by_name() {
        for (cfg, field) in [
            (
                DpwConfig {
                    exploration: 0.0,
                    ..DpwConfig::default()
                },
                "exploration",
            ),
            (
                DpwConfig {
                    exploration: f64::NAN,
                    ..DpwConfig::default()
                },
                "exploration",
            ),
            (
                DpwConfig {
                    depth: 0,
                    ..DpwConfig::default()
                },
                "depth",
            ),
            (
                DpwConfig {
                    iterations: 0,
                    ..DpwConfig::default()
                },
                "iterations",
            ),
            (
                DpwConfig {
                    k_state: -1.0,
                    ..DpwConfig::default()
                },
                "k_state",
            ),
            (
                DpwConfig {
                    alpha_state: 1.5,
                    ..DpwConfig::default()
                },
                "alpha_state",
            ),
            (
                DpwConfig {
                    gamma: 1.01,
                    ..DpwConfig::default()
                },
                "gamma",
            ),
            (
                DpwConfig {
                    max_time: Some(Duration::ZERO),
                    ..DpwConfig::default()
                },
                "max_time",
            ),
        ] {
            let e = Dpw::new(Line, cfg).err().expect("refused");
            assert_eq!(e.field, field, "{e}");
            assert!(e.to_string().contains(field), "{e}");
        }
        // What the refusal prevents: with c = 0 an unvisited action scores NaN, never a max.
        assert!(ucb(0.0, 0, 2, 0.0).is_nan());
        DpwConfig::default().validate().unwrap();
    }

    #[test]
    fn ucb_treatment_of_unvisited_actions() {
        assert_eq!(ucb(0.0, 0, 0, 1.0), 0.0);
        assert_eq!(ucb(0.3, 0, 1, 1.0), 0.3);
        assert_eq!(ucb(0.3, 1, 1, 1.0), 0.3);
        assert_eq!(ucb(0.0, 0, 2, 1.0), f64::INFINITY);
        assert!((ucb(0.5, 4, 10, 1.0) - (0.5 + (10f64.ln() / 4.0).sqrt())).abs() < 1e-12);
    }

    /// A line of cells 0..=4: action 1 moves right, 0 left, 2 stays; reaching 4 pays 1 and
    /// ends the episode, reaching 0 pays 0.05 and ends it. Moving right is optimal everywhere.
    struct Line;

    impl GenerativeModel for Line {
        type State = i32;
        fn n_actions(&self) -> usize {
            3
        }
        fn is_terminal(&self, s: &i32) -> bool {
            *s == 0 || *s == 4
        }
        fn step(&self, s: &i32, a: usize, _rng: &mut Xoshiro256PlusPlus) -> (i32, f64) {
            let next = s + [-1, 1, 0][a];
            (
                next,
                if next == 4 {
                    1.0
                } else if next == 0 {
                    0.05
                } else {
                    0.0
                },
            )
        }
    }

    #[test]
    fn finds_the_optimal_action_of_a_small_deterministic_model() {
        let mut p = Dpw::new(
            Line,
            DpwConfig {
                iterations: 400,
                depth: 10,
                ..DpwConfig::default()
            },
        )
        .unwrap();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        for start in 1..4 {
            let (a, stats) = p.plan(&start, &mut rng);
            assert_eq!(a, 1, "from {start}: {stats:?}");
        }
    }

    #[test]
    fn planning_is_deterministic_given_the_rng() {
        let mut p = Dpw::new(Line, DpwConfig::default()).unwrap();
        let a = p.plan(&3, &mut Xoshiro256PlusPlus::seed_from_u64(9));
        let b = p.plan(&3, &mut Xoshiro256PlusPlus::seed_from_u64(9));
        assert_eq!(a, b);
        let total: u32 = a.1.iter().map(|s| s.0).sum();
        assert_eq!(total, 100, "one root visit per iteration");
    }
    /// A one-decision bet on a hidden coin: action 0 pays +1 if the coin is heads and -1
    /// otherwise, action 1 pays 0.2 whatever the coin. States: (finished, heads).
    struct Bet;

    impl GenerativeModel for Bet {
        type State = (bool, bool);
        fn n_actions(&self) -> usize {
            2
        }
        fn is_terminal(&self, s: &(bool, bool)) -> bool {
            s.0
        }
        fn step(
            &self,
            s: &(bool, bool),
            a: usize,
            _rng: &mut Xoshiro256PlusPlus,
        ) -> ((bool, bool), f64) {
            let r = match (a, s.1) {
                (0, true) => 1.0,
                (0, false) => -1.0,
                _ => 0.2,
            };
            ((true, s.1), r)
        }
    }

    /// Heads with probability `p`.
    struct Coin(f64);

    impl RootSampler<(bool, bool)> for Coin {
        fn sample(&mut self, root: &(bool, bool), rng: &mut Xoshiro256PlusPlus) -> (bool, bool) {
            (root.0, rng.random_bool(self.0))
        }
    }

    #[test]
    fn root_sampling_values_actions_by_their_expectation_under_the_belief() {
        // Widening at every visit (k = 1, alpha = 1), so every visit draws a new sample.
        let cfg = DpwConfig {
            iterations: 2000,
            depth: 1,
            k_state: 1.0,
            alpha_state: 1.0,
            ..DpwConfig::default()
        };
        let mut p = Dpw::new(Bet, cfg).unwrap();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        for (heads, best) in [(0.8, 0), (0.3, 1)] {
            let root = (false, true);
            let (a, stats) =
                p.plan_with(&root, &mut Coin(heads), None::<(&mut NoGuide, _)>, &mut rng);
            assert_eq!(a, best, "p = {heads}: {stats:?}");
            // Q(bet) is the mean of +-1 over its visits' samples: 2p - 1 within 4 standard errors.
            let (n, q) = stats[0];
            let se = 2.0 * (heads * (1.0 - heads) / n as f64).sqrt();
            assert!(
                (q - (2.0 * heads - 1.0)).abs() < 4.0 * se + 1e-12,
                "{q} vs {heads} ({n})"
            );
            if best == 0 {
                assert!(n >= 1000, "the better action takes the visits: {stats:?}");
            }
        }
        // Without the sampler the root's coin is heads: the bet always pays.
        let (a, stats) = p.plan(&(false, true), &mut rng);
        assert_eq!((a, stats[0].1), (0, 1.0));
    }

    /// A guide that returns the same Q-value for every action of every state.
    struct Constant(f64);

    impl<S> Guide<S> for Constant {
        fn q_values(&mut self, _s: &S, q: &mut [f64]) {
            q.fill(self.0);
        }
    }

    #[test]
    fn a_constant_guide_gives_a_uniform_prior_and_the_rollouts_values_at_their_horizon() {
        let mut p = [0.0; 3];
        softmax_prior(&[0.4, 0.4, 0.4], 0.1, &mut p);
        assert!(p.iter().all(|&x| (x - 1.0 / 3.0).abs() < 1e-15), "{p:?}");
        // At depth 1 a rollout has no steps left (value 0), as a zero guide's value: the two
        // searches back up the same values for every root action, whatever their visit counts.
        let cfg = DpwConfig {
            depth: 1,
            iterations: 50,
            ..DpwConfig::default()
        };
        let mut unguided = Dpw::new(Line, cfg.clone()).unwrap();
        let mut guided = Dpw::new(Line, cfg).unwrap();
        for start in 1..4 {
            let (a, u) = unguided.plan(&start, &mut Xoshiro256PlusPlus::seed_from_u64(1));
            let (b, g) = guided.plan_with(
                &start,
                &mut FixedRoot,
                Some((&mut Constant(0.0), GuideConfig::default())),
                &mut Xoshiro256PlusPlus::seed_from_u64(1),
            );
            assert_eq!(a, b, "from {start}");
            for (x, y) in u.iter().zip(&g) {
                assert!(x.0 > 0 && y.0 > 0, "every action tried: {u:?} {g:?}");
                assert_eq!(x.1, y.1, "from {start}: {u:?} {g:?}");
            }
        }
        // A constant guide of value v adds gamma * v to every non-terminal successor.
        let cfg = DpwConfig {
            depth: 1,
            iterations: 30,
            ..DpwConfig::default()
        };
        let mut guided = Dpw::new(Line, cfg).unwrap();
        let (_, g) = guided.plan_with(
            &2,
            &mut FixedRoot,
            Some((&mut Constant(0.5), GuideConfig::default())),
            &mut Xoshiro256PlusPlus::seed_from_u64(0),
        );
        for (a, &(n, q)) in g.iter().enumerate() {
            assert!(n > 0);
            assert!((q - 0.95 * 0.5).abs() < 1e-12, "action {a}: {q}");
        }
    }

    /// The optimal Q of `Line` (gamma = 0.95): reaching 4 from x takes 4 - x steps right.
    struct LineOptimal;

    impl Guide<i32> for LineOptimal {
        fn q_values(&mut self, s: &i32, q: &mut [f64]) {
            let v = |x: i32| match x {
                4 | 0 => 0.0,
                x => 0.95f64.powi(4 - x - 1),
            };
            let r = |x: i32| {
                if x == 4 {
                    1.0
                } else if x == 0 {
                    0.05
                } else {
                    0.0
                }
            };
            for (a, qa) in q.iter_mut().enumerate() {
                let next = s + [-1, 1, 0][a];
                *qa = r(next) + 0.95 * v(next);
            }
        }
    }

    #[test]
    fn a_good_guide_plans_well_with_few_iterations_and_puct_follows_its_prior() {
        let cfg = DpwConfig {
            iterations: 3,
            depth: 10,
            ..DpwConfig::default()
        };
        let mut p = Dpw::new(Line, cfg).unwrap();
        for start in 1..4 {
            let (a, stats) = p.plan_with(
                &start,
                &mut FixedRoot,
                Some((&mut LineOptimal, GuideConfig::default())),
                &mut Xoshiro256PlusPlus::seed_from_u64(5),
            );
            assert_eq!(a, 1, "from {start}: {stats:?}");
            // The best action takes the most visits; an unvisited one keeps the guide's Q.
            assert!(
                stats.iter().all(|s| s.0 <= stats[1].0),
                "from {start}: {stats:?}"
            );
            let mut q = [0.0; 3];
            LineOptimal.q_values(&start, &mut q);
            assert_eq!(stats[0], (0, q[0]), "from {start}: {stats:?}");
        }
        // PUCT at a node's first visit ranks by the prior.
        assert!(puct(0.0, 0.7, 0, 0, 1.0) > puct(0.0, 0.2, 0, 0, 1.0));
        assert!(GuideConfig {
            temperature: 0.0,
            ..GuideConfig::default()
        }
        .validate()
        .is_err());
    }
}
