//! The merge scenario as a generative model for the MCTS-DPW planner (coopmerge-algos), with
//! the reward of the paper's MCTS experiments (spec 10.3: +0.1 for every step that moves the
//! ego's global x forward, +1 at the goal, else -1 on a collision), and the planning baselines'
//! model assumptions (spec 10.4).

use crate::model::action::action_of_index;
use crate::model::config::ScenarioConfig;
use crate::model::geometry::global_pose;
use crate::model::scenario::Scenario;
use coopmerge_algos::mcts::GenerativeModel;
use rand_xoshiro::Xoshiro256PlusPlus;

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

/// `merge-v0` for the planner: states are scenarios (hidden drivers included), actions 0..7.
pub struct MergeModel {
    pub cfg: ScenarioConfig,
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
