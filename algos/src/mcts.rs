//! Monte Carlo tree search with double progressive widening, as MCTS.jl v0.3.0 runs it for the
//! paper's planning baselines (spec 10.2): UCB with the reference's treatment of unvisited
//! actions, state widening k·N^α, no action widening (every action at a new node), random
//! rollouts to the remaining depth, discounted back-ups, and the root action of highest Q. The
//! tree lives in arenas that are cleared, not freed, between decisions.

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
}

#[derive(Debug, Clone, Copy)]
struct ActionNode {
    n: u32,
    q: f64,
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
        })
    }

    fn add_state(&mut self, s: M::State) -> u32 {
        self.states.push(s);
        self.snodes.push(StateNode {
            total: 0,
            first_action: NONE,
        });
        (self.snodes.len() - 1) as u32
    }

    /// Plan from `root` (not terminal) and return the action of highest Q (the first on ties)
    /// with the root's action values.
    pub fn plan(
        &mut self,
        root: &M::State,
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
        let r = self.add_state(root.clone());
        let start = Instant::now();
        for _ in 0..self.cfg.iterations {
            self.simulate(r, self.cfg.depth, rng);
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

    fn simulate(&mut self, s: u32, depth: usize, rng: &mut Xoshiro256PlusPlus) -> f64 {
        if depth == 0 || self.model.is_terminal(&self.states[s as usize]) {
            return 0.0;
        }
        let na = self.model.n_actions();
        if self.snodes[s as usize].first_action == NONE {
            self.snodes[s as usize].first_action = self.anodes.len() as u32;
            self.anodes.extend((0..na).map(|_| ActionNode {
                n: 0,
                q: 0.0,
                first_child: NONE,
                children: 0,
            }));
        }
        let sn = self.snodes[s as usize];
        let first = sn.first_action as usize;
        // UCB, first maximum by strict > over a running best from -inf. Unlike `argmax_first`,
        // a NaN score in the first place does not stand; kept so, bit for bit.
        let mut best = 0;
        let mut best_score = f64::NEG_INFINITY;
        for a in 0..na {
            let an = self.anodes[first + a];
            let score = ucb(an.q, an.n, sn.total, self.cfg.exploration);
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
            let (next, reward) = self.model.step(&self.states[s as usize], best, rng);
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
                    self.cfg.gamma * self.rollout(sp, depth - 1, rng)
                }
        } else {
            // A stored transition, uniformly.
            let k = rng.random_range(0..an.children);
            let mut c = an.first_child;
            for _ in 0..k {
                c = self.children[c as usize].next;
            }
            let ch = self.children[c as usize];
            ch.reward + self.cfg.gamma * self.simulate(ch.state, depth - 1, rng)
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
}
