//! The merge scenario as a generative model for the MCTS-DPW planner (coopmerge-algos), with
//! the reward of the paper's MCTS experiments (spec 10.3: +0.1 for every step that moves the
//! ego's global x forward, +1 at the goal, else -1 on a collision), and the planning baselines'
//! model assumptions (spec 10.4). Beyond the paper (its Section V): the belief planner's root
//! sampler (`BeliefSampler`, hidden drivers drawn from the ego's belief at every iteration) and
//! the Q-network guide of the RL-guided planner (`NetGuide`).

use crate::belief::Belief;
use crate::model::action::action_of_index;
use crate::model::config::{BeliefEncoding, DesiredSpeed, ScenarioConfig};
use crate::model::geometry::global_pose;
use crate::model::observation::OBS_DIM;
use crate::model::scenario::Scenario;
use coopmerge_algos::mcts::{GenerativeModel, Guide, RootSampler};
use coopmerge_algos::mlp::Mlp;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

/// Progress bonus per step of forward motion (spec 10.3).
pub const PROGRESS_REWARD: f64 = 0.1;

/// What the planner believes about the drivers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Assumption {
    /// the true cooperation levels and desired speeds (MCTS (FO))
    TrueModel,
    /// every car has this cooperation level (MCTS (c = x)) and, as in the reference, a desired
    /// speed of 15 m/s unless `true_desired_speed`
    Cooperation {
        level: f64,
        true_desired_speed: bool,
    },
    /// every iteration draws each car's cooperation level from the ego's belief and its desired
    /// speed from the scenario's distribution (belief MCTS, `BeliefSampler`)
    Belief,
}

/// The default C-IDM desired speed the reference's assumed-c planners used, m/s.
pub const DEFAULT_DESIRED_SPEED: f64 = 15.0;

impl Assumption {
    /// The scenario the planner plans on.
    pub fn model_of(&self, sc: &Scenario) -> Scenario {
        let mut m = *sc;
        if let Assumption::Cooperation {
            level,
            true_desired_speed,
        } = *self
        {
            for k in 0..m.n_cars() {
                m.cooperation[k] = level;
                if !true_desired_speed {
                    m.desired_speed[k] = DEFAULT_DESIRED_SPEED;
                }
            }
        }
        m
    }
}

/// Which reward the planner's tree backs up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlannerReward {
    /// the paper's MCTS experiments: +0.1 per step of forward motion, +1 at the goal, -1 on a
    /// collision (spec 10.3)
    #[default]
    Progress,
    /// merge-v0's own reward (+1 goal, -1 collision, nothing else; spec 4): the return a
    /// Q-network guide was trained to predict, so that tree and guide add values of one kind
    Env,
}

/// `merge-v0` for the planner: states are scenarios (hidden drivers included), actions 0..7.
pub struct MergeModel {
    pub cfg: ScenarioConfig,
    pub reward: PlannerReward,
}

impl MergeModel {
    /// The paper's planner model: the progress reward of spec 10.3.
    pub fn new(cfg: ScenarioConfig) -> Self {
        MergeModel {
            cfg,
            reward: PlannerReward::Progress,
        }
    }
}

impl GenerativeModel for MergeModel {
    type State = Scenario;

    fn n_actions(&self) -> usize {
        crate::model::action::N_ACTIONS
    }

    fn is_terminal(&self, s: &Scenario) -> bool {
        s.at_goal() || s.ego_collides()
    }

    fn step(&self, s: &Scenario, a: usize, rng: &mut Xoshiro256PlusPlus) -> (Scenario, f64) {
        let mut next = *s;
        let r = self.step_in_place(&mut next, a, rng);
        (next, r)
    }

    fn step_in_place(&self, next: &mut Scenario, a: usize, _rng: &mut Xoshiro256PlusPlus) -> f64 {
        if self.reward == PlannerReward::Env {
            return next.step(action_of_index(a), &self.cfg).reward;
        }
        let x0 = global_pose(next.ego.lane, next.ego.s).0;
        let o = next.step(action_of_index(a), &self.cfg);
        let x1 = global_pose(next.ego.lane, next.ego.s).0;
        let progress = if x1 > x0 { PROGRESS_REWARD } else { 0.0 };
        let terminal = if o.goal {
            1.0
        } else if o.collision {
            -1.0
        } else {
            0.0
        };
        progress + terminal
    }
}

/// Where belief MCTS draws the drivers' desired speeds from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DesiredSpeedBelief {
    /// the scenario's distribution, whatever the cars did
    Prior,
    /// a posterior per car from its observed accelerations (`DesiredSpeedFilter`)
    #[default]
    Filtered,
}

/// Standard deviation of the observed acceleration around the C-IDM's prediction, m/s²: the
/// model is exact, so this only keeps the likelihood finite; a prediction off by a tenth of
/// the smallest gap between the levels' accelerations counts as a mismatch.
pub const DESIRED_SPEED_SIGMA: f64 = 0.05;

/// A posterior over each car's desired speed, beyond the reference's filter (which tracks the
/// cooperation level only, spec 7): from the previous scene, the C-IDM predicts car i's
/// acceleration under each desired speed of the scenario's distribution and each cooperation
/// hypothesis c ∈ {0, 1} (weighted by the ego's estimate, θ or the grid's posterior mean); the
/// acceleration observed from the car's two speeds weighs the levels with a Gaussian of width
/// `DESIRED_SPEED_SIGMA`. A step that stops the car (its speed clamped at 0) says nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct DesiredSpeedFilter {
    levels: Vec<f64>,
    prior: Vec<f64>,
    /// car-major weights, `levels.len()` per car
    weights: Vec<f64>,
}

impl DesiredSpeedFilter {
    pub fn new(d: DesiredSpeed) -> Self {
        let (levels, prior) = d.distribution();
        let weights = prior.repeat(crate::model::config::MAX_CARS);
        DesiredSpeedFilter {
            levels,
            prior,
            weights,
        }
    }

    /// The posterior of car `k` over `levels()`.
    pub fn posterior(&self, k: usize) -> &[f64] {
        let g = self.levels.len();
        &self.weights[k * g..(k + 1) * g]
    }

    pub fn levels(&self) -> &[f64] {
        &self.levels
    }

    /// Weigh the levels with the transition prev -> next (the ego's belief after it gives the
    /// cooperation hypotheses' weights).
    pub fn update(&mut self, prev: &Scenario, next: &Scenario, cfg: &ScenarioConfig, b: &Belief) {
        let g = self.levels.len();
        if g == 1 {
            return;
        }
        let n = prev.n_cars();
        // Car i's acceleration depends on its own parameters only: one prediction of the whole
        // scene per (level, c) gives every car's.
        let mut pred = [[[0.0; crate::model::config::MAX_CARS]; 2]; 3];
        for (j, &d) in self.levels.iter().enumerate() {
            for (c, p) in pred[j].iter_mut().enumerate() {
                let mut m = *prev;
                m.desired_speed[..n].fill(d);
                m.cooperation[..n].fill(c as f64);
                *p = m.accelerations(cfg.idm_negative_gap);
            }
        }
        let dt = crate::model::scenario::DT;
        for i in 0..n {
            if next.car_v[i] <= 0.0 {
                continue;
            }
            let a_obs = (next.car_v[i] - prev.car_v[i]) / dt;
            let theta = b.estimate(i);
            let phi = |x: f64| (-0.5 * (x / DESIRED_SPEED_SIGMA).powi(2)).exp();
            let w = &mut self.weights[i * g..(i + 1) * g];
            let mut z = 0.0;
            for (j, wj) in w.iter_mut().enumerate() {
                let l =
                    (1.0 - theta) * phi(a_obs - pred[j][0][i]) + theta * phi(a_obs - pred[j][1][i]);
                *wj *= l;
                z += *wj;
            }
            if z > 0.0 && z.is_finite() {
                for wj in w.iter_mut() {
                    *wj /= z;
                }
            } else {
                // No level explains the step (a respawn, or the cooperation hypotheses' limits):
                // back to the prior rather than a posterior of zeros.
                w.copy_from_slice(&self.prior);
            }
        }
    }

    /// A desired speed of car `k` drawn from its posterior (one uniform draw).
    pub fn sample(&self, k: usize, rng: &mut Xoshiro256PlusPlus) -> f64 {
        use rand::RngExt;
        crate::rng::inverse_cdf(&self.levels, self.posterior(k), rng.random())
    }
}

/// Belief MCTS's root sampler: the observed scene with every car's hidden cooperation level
/// drawn from the ego's belief (binary filter: c = 1 with probability θ, else 0; grid filter:
/// a level from its posterior) and its desired speed from the desired-speed filter's posterior
/// or, without one, from the scenario's distribution.
pub struct BeliefSampler<'a> {
    pub belief: &'a Belief,
    pub desired_speed: DesiredSpeed,
    pub speeds: Option<&'a DesiredSpeedFilter>,
}

impl RootSampler<Scenario> for BeliefSampler<'_> {
    fn sample(&mut self, root: &Scenario, rng: &mut Xoshiro256PlusPlus) -> Scenario {
        let mut s = *root;
        for k in 0..s.n_cars() {
            s.cooperation[k] = self.belief.sample_level(k, rng);
            s.desired_speed[k] = match self.speeds {
                Some(f) => f.sample(k, rng),
                None => self.desired_speed.sample(rng),
            };
        }
        s
    }
}

/// A feed-forward Q-network as the guide of the search, fed the observation it was trained on
/// at every tree state: plain (cooperation slots 0), FO (`observe_cooperation`: the tree
/// state's levels, true or sampled) or belief (`belief`: the ego's belief at the root, written
/// for the tree state's neighbours; the filter is not run inside the tree).
pub struct NetGuide<'a> {
    pub net: &'a Mlp,
    pub observe_cooperation: bool,
    /// the root's belief and its encoding (a belief observation only)
    pub belief: Option<(&'a Belief, BeliefEncoding)>,
}

impl Guide<Scenario> for NetGuide<'_> {
    fn q_values(&mut self, s: &Scenario, q: &mut [f64]) {
        let mut obs = [0.0f32; OBS_DIM];
        s.observe(self.observe_cooperation, &mut obs);
        if let Some((b, encoding)) = self.belief {
            b.encode(s, encoding, &mut obs);
        }
        let x = obs.map(f64::from);
        let out = self
            .net
            .forward(&x)
            .expect("MergeNet::new checked the network's 15 inputs");
        q.copy_from_slice(&out);
    }
}
