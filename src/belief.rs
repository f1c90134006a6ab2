//! The ego's belief over each main-lane driver's cooperation level (spec 7): the reference
//! binary filter (θ = Pr(c = 1) per car id, prior 0.5, lock near 1, Gaussian likelihood with
//! identity covariance on the raw 15 features, reset on underflow), a grid filter over
//! continuous levels (the paper's future work), and the belief encodings of the observation
//! (the paper's probability, and the reference code's permuted indicator of spec 7.5).
//!
//! Prediction model (spec 7.2-7.3, steady state): from the previous scene and the taken action,
//! every car is predicted with c = 1 and desired speed 5 m/s, except that car i takes the
//! hypothesis c = h. The reference updater's first update of its life still has the default
//! c = 0, v_des = 15 models for the cars after i; that transient is not reproduced.
//!
//! `update_binary_literal` re-simulates the scene twice per car, as the spec states it; the
//! filters actually used (`Belief::update`) share one common prediction: only car i's own
//! acceleration differs between hypotheses, and only when it yields under c = 1 (c = 0 never
//! yields), so the alternative scene is the common one with car i moved differently. The two
//! agree bit for bit (tests/belief_filter.rs).

use crate::model::config::{BeliefConfig, BeliefEncoding, FilterKind, ScenarioConfig, MAX_CARS};
use crate::model::geometry::{CIDM_MERGE_LANE_LENGTH, MAIN_LANE_LENGTH};
use crate::model::observation::{neighbours_sorted, OBS_DIM};
use crate::model::scenario::{advance_main, kinematics, wrap, Scenario};
use serde::{Deserialize, Serialize};

/// Prior Pr(c = 1) of every car (spec 7.1).
pub const PRIOR: f64 = 0.5;
/// Desired speed the updater assumes for every car, m/s (spec 7.3 step 3).
pub const GUESSED_DESIRED_SPEED: f64 = 5.0;
/// Julia's `isapprox` default relative tolerance, √eps: θ this close to 1 is locked (spec 7.3).
pub const LOCK_RTOL: f64 = 1.4901161193847656e-8;
/// −(15/2)·ln 2π: log normaliser of a 15-dimensional unit Gaussian.
const LOG_NORMALISER: f64 = -0.5 * 15.0 * 1.8378770664093453;

/// N(y; μ, I₁₅) on raw features (spec 7.3 step 4).
#[inline]
pub fn likelihood(y: &[f64; OBS_DIM], mu: &[f64; OBS_DIM]) -> f64 {
    let mut sq = 0.0;
    for k in 0..OBS_DIM {
        let d = y[k] - mu[k];
        sq += d * d;
    }
    likelihood_of(sq)
}

/// The unit-Gaussian density at squared distance `sq`; exactly 0 beyond about 1462.
#[inline]
pub fn likelihood_of(sq: f64) -> f64 {
    (LOG_NORMALISER - 0.5 * sq).exp()
}

/// θ ≈ 1 in Julia's `isapprox` sense: the reference stops updating such a car.
#[inline]
pub fn is_locked(theta: f64) -> bool {
    (theta - 1.0).abs() <= LOCK_RTOL * theta.abs().max(1.0)
}

/// Bayes' rule for θ = Pr(c = 1), with the reset to the prior when both terms underflow.
#[inline]
pub fn bayes(theta: f64, l0: f64, l1: f64) -> f64 {
    let p1 = l1 * theta;
    let p0 = l0 * (1.0 - theta);
    let z = p0 + p1;
    if z == 0.0 {
        PRIOR
    } else {
        p1 / z
    }
}

/// Bayes' rule for each car of `theta[..n]` that is not locked: the binary filter's update,
/// literally (the scalar twin of `engine::simd::bayes_unlocked`, which the filter runs).
pub fn bayes_unlocked_scalar(
    theta: &mut [f64; MAX_CARS],
    l_no: &[f64; MAX_CARS],
    l_yield: f64,
    n: usize,
) {
    for i in 0..n.min(MAX_CARS) {
        if !is_locked(theta[i]) {
            theta[i] = bayes(theta[i], l_no[i], l_yield);
        }
    }
}

/// The updater's model of the previous scene: every car c = 1, desired speed 5.
fn updater_model(prev: &Scenario) -> Scenario {
    let mut p = *prev;
    for k in 0..p.n_cars() {
        p.cooperation[k] = 1.0;
        p.desired_speed[k] = GUESSED_DESIRED_SPEED;
    }
    p
}

/// The reference update written as the spec states it: for each car in id order, re-simulate
/// the previous scene under c_i = 0 and c_i = 1 and compare the predicted raw features with
/// the observed ones. The oracle of `Belief::update`.
pub fn update_binary_literal(
    prev: &Scenario,
    action: u8,
    next: &Scenario,
    cfg: &ScenarioConfig,
    theta: &mut [f64],
) {
    let y = next.features_raw(false);
    let model = updater_model(prev);
    for i in 0..prev.n_cars() {
        if is_locked(theta[i]) {
            continue;
        }
        let mut l = [0.0; 2];
        for (h, lh) in l.iter_mut().enumerate() {
            let mut p = model;
            p.cooperation[i] = h as f64;
            p.step(action, cfg);
            *lh = likelihood(&y, &p.features_raw(false));
        }
        theta[i] = bayes(theta[i], l[0], l[1]);
    }
}

/// What one observed transition tells about each car: the likelihood of the observation if
/// the car does not yield (`l_no`) and if it yields as a c = 1 driver would (`l_yield`, the
/// common prediction), plus its times to merge, which decide the yielding levels.
#[derive(Debug, Clone, PartialEq)]
pub struct Evidence {
    pub l_yield: f64,
    pub l_no: [f64; MAX_CARS],
    /// car k's acceleration differs between yielding and not
    pub differs: [bool; MAX_CARS],
    pub ttm_a: [f64; MAX_CARS],
    pub ttm_b: f64,
}

impl Evidence {
    /// Evidence where no car's level matters yet (every `l_no` equals `l_yield`).
    pub fn new(l_yield: f64, ttm_b: f64) -> Self {
        Evidence {
            l_yield,
            l_no: [l_yield; MAX_CARS],
            differs: [false; MAX_CARS],
            ttm_a: [0.0; MAX_CARS],
            ttm_b,
        }
    }

    /// Car `i` does not yield with acceleration `a_no` (its c = 1 twin yields in `common`):
    /// its alternative scene is `common` with car i moved from `prev` under `a_no`.
    pub fn set_alternative(
        &mut self,
        i: usize,
        prev: &Scenario,
        common: &Scenario,
        a_no: f64,
        y: &[f64; OBS_DIM],
    ) {
        let mut alt = *common;
        let (ds, v_new) = kinematics(prev.car_v[i], a_no);
        alt.set_car_s(i, wrap(advance_main(prev.car_s()[i], ds)));
        alt.car_v[i] = v_new;
        alt.car_a[i] = a_no;
        self.l_no[i] = likelihood(y, &alt.features_raw(false));
        self.differs[i] = true;
    }

    /// The evidence of the transition prev --action--> next, computed scalar.
    pub fn from_transition(
        prev: &Scenario,
        action: u8,
        next: &Scenario,
        cfg: &ScenarioConfig,
    ) -> Self {
        let y = next.features_raw(false);
        let model = updater_model(prev);
        let mut common = model;
        common.step(action, cfg);
        let mut e = Evidence::new(
            likelihood(&y, &common.features_raw(false)),
            (CIDM_MERGE_LANE_LENGTH - prev.ego.s) / prev.ego.v,
        );
        // c = 0 never yields (spec 5.3 notes), so all-zero levels give every car its plain IDM.
        let mut never = model;
        let n = never.n_cars();
        never.cooperation[..n].fill(0.0);
        let a_no = never.accelerations(cfg.idm_negative_gap);
        for i in 0..prev.n_cars() {
            e.ttm_a[i] = (MAIN_LANE_LENGTH - prev.car_s()[i]) / prev.car_v[i];
            if a_no[i].to_bits() != common.car_a[i].to_bits() {
                e.set_alternative(i, prev, &common, a_no[i], &y);
            }
        }
        e
    }
}

/// Per-car belief of one env.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Belief {
    kind: FilterKind,
    /// Pr(c = 1) per car (binary), or the posterior mean (grid)
    theta: [f64; MAX_CARS],
    /// grid levels (empty for the binary filter)
    levels: Vec<f64>,
    /// grid weights, car-major: weights[k * levels.len() + g]
    weights: Vec<f64>,
}

impl Belief {
    pub fn new(cfg: &BeliefConfig) -> Self {
        let levels = match cfg.filter {
            FilterKind::Binary => Vec::new(),
            FilterKind::Grid => {
                let g = cfg.grid_points;
                (0..g).map(|j| j as f64 / (g - 1) as f64).collect()
            }
        };
        let mut b = Belief {
            kind: cfg.filter,
            theta: [PRIOR; MAX_CARS],
            weights: vec![0.0; levels.len() * MAX_CARS],
            levels,
        };
        b.reset();
        b
    }

    /// Back to the prior (a new episode).
    pub fn reset(&mut self) {
        self.theta = [PRIOR; MAX_CARS];
        let g = self.levels.len();
        if g > 0 {
            self.weights.fill(1.0 / g as f64);
            for k in 0..MAX_CARS {
                self.theta[k] = self.mean_of(k);
            }
        }
    }

    fn mean_of(&self, k: usize) -> f64 {
        let g = self.levels.len();
        self.levels
            .iter()
            .zip(&self.weights[k * g..(k + 1) * g])
            .map(|(c, w)| c * w)
            .sum()
    }

    /// The estimate written into the observation: θ (binary) or the posterior mean (grid).
    #[inline]
    pub fn estimate(&self, car: usize) -> f64 {
        self.theta[car]
    }

    /// Estimates of all car slots (ids 2..=17).
    pub fn estimates(&self) -> &[f64; MAX_CARS] {
        &self.theta
    }

    /// Grid posterior of car `k` over `levels()` (empty for the binary filter).
    pub fn posterior(&self, k: usize) -> &[f64] {
        let g = self.levels.len();
        &self.weights[k * g..(k + 1) * g]
    }

    pub fn levels(&self) -> &[f64] {
        &self.levels
    }

    /// Probability that car `k` yields to a merging vehicle with times to merge `ttm_a` (car)
    /// and `ttm_b` (merging vehicle), if it considers it: Pr(TTM_b < c·TTM_a).
    pub fn probability_of_yielding(&self, k: usize, ttm_a: f64, ttm_b: f64) -> f64 {
        match self.kind {
            FilterKind::Binary => {
                if ttm_b < ttm_a {
                    self.theta[k]
                } else {
                    0.0
                }
            }
            FilterKind::Grid => self
                .levels
                .iter()
                .zip(self.posterior(k))
                .filter(|(c, _)| ttm_b < *c * ttm_a)
                .map(|(_, w)| w)
                .sum(),
        }
    }

    /// A cooperation level of car `k` drawn from the belief (one uniform draw): 1 with
    /// probability θ, else 0 (binary filter), or a grid level with its posterior weight.
    pub fn sample_level(&self, k: usize, rng: &mut crate::rng::Rng) -> f64 {
        use rand::RngExt;
        let u: f64 = rng.random();
        match self.kind {
            FilterKind::Binary => {
                if u < self.theta[k] {
                    1.0
                } else {
                    0.0
                }
            }
            FilterKind::Grid => crate::rng::inverse_cdf(&self.levels, self.posterior(k), u),
        }
    }

    /// Update from the transition prev --action--> next (spec 7.3).
    pub fn update(&mut self, prev: &Scenario, action: u8, next: &Scenario, cfg: &ScenarioConfig) {
        self.apply(
            &Evidence::from_transition(prev, action, next, cfg),
            prev.n_cars(),
        );
    }

    /// Bayes' rule for cars `0..n_cars` with the evidence of one transition.
    pub fn apply(&mut self, e: &Evidence, n_cars: usize) {
        let prev_n = n_cars;
        match self.kind {
            FilterKind::Binary => {
                crate::engine::simd::bayes_unlocked(&mut self.theta, &e.l_no, e.l_yield, prev_n)
            }
            FilterKind::Grid => {
                let g = self.levels.len();
                for i in 0..prev_n {
                    let w = &mut self.weights[i * g..(i + 1) * g];
                    // The reference's lock, on the weight of c = 1.
                    if is_locked(w[g - 1]) {
                        continue;
                    }
                    if !e.differs[i] && e.l_yield != 0.0 {
                        // Every level predicts the same scene: the posterior is the prior
                        // exactly (the binary filter keeps the reference's rounding instead).
                        continue;
                    }
                    let mut z = 0.0;
                    for (wj, &c) in w.iter_mut().zip(&self.levels) {
                        // Level c yields exactly when a c = 1 driver yields and TTM_b < c·TTM_a.
                        let yields = e.differs[i] && e.ttm_b < c * e.ttm_a[i];
                        *wj *= if yields || !e.differs[i] {
                            e.l_yield
                        } else {
                            e.l_no[i]
                        };
                        z += *wj;
                    }
                    if z == 0.0 {
                        w.fill(1.0 / g as f64);
                    } else {
                        for wj in w.iter_mut() {
                            *wj /= z;
                        }
                    }
                    self.theta[i] = self.mean_of(i);
                }
            }
        }
    }

    /// Write the belief into a normalised observation of `sc` (spec 7.5 for `Reference`).
    pub fn encode(&self, sc: &Scenario, encoding: BeliefEncoding, obs: &mut [f32]) {
        if encoding == BeliefEncoding::None {
            return;
        }
        let n = sc.n_cars();
        let order = sc.order();
        let nb = neighbours_sorted(sc.ego.lane, sc.ego.s, &sc.car_s()[..n], &order[..n]);
        self.encode_roles(nb.map(|r| r.map(|(k, _)| k)), encoding, obs);
    }

    /// `encode` given the car holding each neighbour role (front, fore_main, rear_main, merge).
    pub fn encode_roles(
        &self,
        roles: [Option<usize>; 4],
        encoding: BeliefEncoding,
        obs: &mut [f32],
    ) {
        match encoding {
            BeliefEncoding::Probability => {
                for (r, role) in roles.iter().enumerate() {
                    obs[5 + 3 * r] = role.map_or(0.0, |k| self.theta[k] as f32);
                }
            }
            BeliefEncoding::Reference => {
                // (role in layout order, 0-based slot the reference writes)
                for (r, slot) in [(0, 5), (3, 8), (1, 11), (2, 14)] {
                    if let Some(k) = roles[r] {
                        obs[slot] = if self.theta[k] > 0.5 { 1.0 } else { 0.0 };
                    }
                }
            }
            BeliefEncoding::None => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn sampled_levels_follow_the_filters_probabilities() {
        let mut rng = crate::rng::Rng::seed_from_u64(11);
        const N: usize = 40_000;
        // Binary filter: c = 1 with probability θ, for θ at, between and near its ends.
        let mut b = Belief::new(&BeliefConfig::default());
        let thetas = [0.5, 0.8, 0.05, 0.0, 1.0];
        b.theta[..thetas.len()].copy_from_slice(&thetas);
        for (k, &theta) in thetas.iter().enumerate() {
            let ones = (0..N)
                .filter(|_| b.sample_level(k, &mut rng) == 1.0)
                .count();
            let p = ones as f64 / N as f64;
            let se = (theta * (1.0 - theta) / N as f64).sqrt();
            assert!((p - theta).abs() <= 4.0 * se, "θ = {theta}: {p}");
        }
        // Grid filter: every level with its posterior weight (Pearson's χ² over the four levels of
        // positive weight, 3 degrees of freedom, below its 0.999 quantile 16.27).
        let mut g = Belief::new(&BeliefConfig {
            filter: FilterKind::Grid,
            grid_points: 5,
            ..BeliefConfig::default()
        });
        let w = [0.1, 0.0, 0.2, 0.3, 0.4];
        g.weights[..5].copy_from_slice(&w);
        let mut counts = [0usize; 5];
        for _ in 0..N {
            let c = g.sample_level(0, &mut rng);
            let j = g
                .levels()
                .iter()
                .position(|&l| l == c)
                .expect("a grid level");
            counts[j] += 1;
        }
        assert_eq!(counts[1], 0, "a level of weight 0 is never drawn");
        let chi2: f64 = counts
            .iter()
            .zip(&w)
            .filter(|(_, &w)| w > 0.0)
            .map(|(&n, &w)| {
                let e = w * N as f64;
                (n as f64 - e).powi(2) / e
            })
            .sum();
        assert!(chi2 < 16.27, "χ² = {chi2}: {counts:?}");
    }
}
