//! The scalar reference engine: one `merge-v0` scenario in f64, written for clarity and used as
//! the oracle for the batch engine. It follows the transition order of spec 2.2 (accelerations
//! from the pre-step scene, clamped kinematics, lane transfer and end clamp of 2.3, wrap-around
//! of 1.6), the reward and termination of 4, and the initial state and burn-in of 8.1.
//!
//! A `Scenario` is `Copy` and holds no heap memory, so planners can clone it cheaply; it carries
//! the episode's hidden driver parameters (cooperation level, desired speed) with the state.

use crate::model::action::{action_map, is_valid};
use crate::model::cidm::{cidm_accelerations_sorted, sort_by_position, Cars, EgoView};
use crate::model::collision::vehicles_collide;
use crate::model::config::{Cooperation, NegativeGap, ScenarioConfig, MAX_CARS};
use crate::model::geometry::{global_pose, Lane, MERGE_LANE_LENGTH, ROAD_END, WRAP_S};
use crate::model::observation::{features_raw, neighbours_sorted, normalise, OBS_DIM};
use rand::RngExt;
use rand_distr::{Distribution, Normal};

/// Decision period, s.
pub const DT: f64 = 0.5;

/// The ego vehicle: lane, arc length along it (m), speed (m/s), current acceleration (m/s²).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ego {
    pub lane: Lane,
    pub s: f64,
    pub v: f64,
    pub a: f64,
}

/// The result of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutcome {
    pub reward: f64,
    /// MDP terminal: goal or collision
    pub terminated: bool,
    /// time limit reached (may coincide with `terminated`)
    pub truncated: bool,
    /// the ego overlaps a car and did not reach the goal in this step
    pub collision: bool,
    /// the ego reached s = 150 m on the main lane
    pub goal: bool,
}

impl StepOutcome {
    /// Reward and flags from the goal and collision tests after step `t` (spec 4): the goal is
    /// checked first, so `collision` must already exclude a goal step.
    #[inline]
    pub fn new(goal: bool, collision: bool, t: u32, cfg: &ScenarioConfig) -> Self {
        Self::from_flags(goal, collision, t >= cfg.time_limit, cfg)
    }

    /// `new` with the time-limit test already taken (`truncated`).
    #[inline]
    pub fn from_flags(goal: bool, collision: bool, truncated: bool, cfg: &ScenarioConfig) -> Self {
        StepOutcome {
            reward: if goal {
                cfg.goal_reward
            } else if collision {
                cfg.collision_reward
            } else {
                0.0
            },
            terminated: goal || collision,
            truncated,
            collision,
            goal,
        }
    }
}

/// One merge scenario: the ego, up to `MAX_CARS` main-lane cars in id order (car k has id k + 2)
/// with their hidden driver parameters, and the step counter.
///
/// It also caches the cars' order along the road (`order`), which makes the leader and
/// neighbour searches O(n). The cache never decides a result: every use re-sorts it first (in
/// linear time when it is current), so writing the public fields directly stays correct.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
#[serde(into = "ScenarioData", try_from = "ScenarioData")]
pub struct Scenario {
    pub ego: Ego,
    /// number of cars (read with `n_cars()`; cars are added with `push_car`)
    n_cars: usize,
    /// main-lane arc length, m (read with `car_s()`, written with `set_car_s`, which keeps the
    /// position order current)
    car_s: [f64; MAX_CARS],
    /// speed, m/s
    pub car_v: [f64; MAX_CARS],
    /// acceleration applied in the last step, m/s² (diagnostic: the C-IDM is memoryless)
    pub car_a: [f64; MAX_CARS],
    /// hidden cooperation level c in [0, 1]
    pub cooperation: [f64; MAX_CARS],
    /// hidden desired speed, m/s
    pub desired_speed: [f64; MAX_CARS],
    /// decision steps taken in this episode
    pub t: u32,
    /// car indices sorted by (s, index): a cache, see above
    order: [u8; MAX_CARS],
}

/// The serialised form of a `Scenario`: cars as lists, without the derived position order.
#[derive(serde::Serialize, serde::Deserialize)]
struct ScenarioData {
    ego: Ego,
    car_s: Vec<f64>,
    car_v: Vec<f64>,
    car_a: Vec<f64>,
    cooperation: Vec<f64>,
    desired_speed: Vec<f64>,
    t: u32,
}

impl From<Scenario> for ScenarioData {
    fn from(sc: Scenario) -> Self {
        let n = sc.n_cars;
        ScenarioData {
            ego: sc.ego,
            car_s: sc.car_s[..n].to_vec(),
            car_v: sc.car_v[..n].to_vec(),
            car_a: sc.car_a[..n].to_vec(),
            cooperation: sc.cooperation[..n].to_vec(),
            desired_speed: sc.desired_speed[..n].to_vec(),
            t: sc.t,
        }
    }
}

impl TryFrom<ScenarioData> for Scenario {
    type Error = String;
    fn try_from(d: ScenarioData) -> Result<Self, String> {
        let n = d.car_s.len();
        if n > MAX_CARS
            || [
                d.car_v.len(),
                d.car_a.len(),
                d.cooperation.len(),
                d.desired_speed.len(),
            ]
            .iter()
            .any(|&l| l != n)
        {
            return Err(format!(
                "a scenario holds at most {MAX_CARS} cars with one value of each column per car"
            ));
        }
        let mut sc = Scenario::empty();
        sc.ego = d.ego;
        for k in 0..n {
            sc.push_car(d.car_s[k], d.car_v[k], d.cooperation[k], d.desired_speed[k]);
            sc.car_a[k] = d.car_a[k];
        }
        sc.t = d.t;
        Ok(sc)
    }
}

impl PartialEq for Scenario {
    /// Equal states: the ego, the step counter and the cars in id order (the cache is derived).
    fn eq(&self, o: &Self) -> bool {
        let n = self.n_cars;
        self.ego == o.ego
            && self.t == o.t
            && n == o.n_cars
            && self.car_s[..n] == o.car_s[..n]
            && self.car_v[..n] == o.car_v[..n]
            && self.car_a[..n] == o.car_a[..n]
            && self.cooperation[..n] == o.cooperation[..n]
            && self.desired_speed[..n] == o.desired_speed[..n]
    }
}

const IDENTITY: [u8; MAX_CARS] = {
    let mut o = [0u8; MAX_CARS];
    let mut k = 0;
    while k < MAX_CARS {
        o[k] = k as u8;
        k += 1;
    }
    o
};

/// Δs and v' of one step under constant acceleration, both clamped at 0 (spec 2.2 step 5).
#[inline]
pub fn kinematics(v: f64, a: f64) -> (f64, f64) {
    let ds = v * DT + 0.5 * a * DT * DT;
    let v_new = v + a * DT;
    (
        if ds > 0.0 { ds } else { 0.0 },
        if v_new > 0.0 { v_new } else { 0.0 },
    )
}

/// Move a vehicle along its lane (spec 2.3): a ramp vehicle passing L_R (strictly) continues on
/// the main lane from s = 100; the main lane ends at 150.
#[inline]
pub fn advance(lane: Lane, s: f64, ds: f64) -> (Lane, f64) {
    match lane {
        Lane::Merge => {
            if s + ds > MERGE_LANE_LENGTH {
                (Lane::Main, 100.0 + (ds - (MERGE_LANE_LENGTH - s)))
            } else {
                (Lane::Merge, s + ds)
            }
        }
        Lane::Main => (Lane::Main, advance_main(s, ds)),
    }
}

/// Main-lane move with the end clamp.
#[inline]
pub fn advance_main(s: f64, ds: f64) -> f64 {
    let x = s + ds;
    if x > ROAD_END {
        ROAD_END
    } else {
        x
    }
}

/// Wrap-around of a non-ego main-lane car (spec 1.6).
#[inline]
pub fn wrap(s: f64) -> f64 {
    if s >= WRAP_S {
        0.0
    } else {
        s
    }
}

impl Scenario {
    /// An empty scenario: the ego at the ramp start at rest, no cars.
    pub fn empty() -> Self {
        Scenario {
            ego: Ego {
                lane: Lane::Merge,
                s: 0.0,
                v: 0.0,
                a: 0.0,
            },
            n_cars: 0,
            car_s: [0.0; MAX_CARS],
            car_v: [0.0; MAX_CARS],
            car_a: [0.0; MAX_CARS],
            cooperation: [0.0; MAX_CARS],
            desired_speed: [0.0; MAX_CARS],
            t: 0,
            order: IDENTITY,
        }
    }

    /// Make this scenario `empty()` in place: assigned whole, the empty scenario was built
    /// aside and copied over (`memset` and `memcpy`, 3 instructions per env step of the
    /// batch engine's resets).
    #[inline]
    fn clear(&mut self) {
        self.ego = Ego {
            lane: Lane::Merge,
            s: 0.0,
            v: 0.0,
            a: 0.0,
        };
        self.n_cars = 0;
        self.car_s = [0.0; MAX_CARS];
        self.car_v = [0.0; MAX_CARS];
        self.car_a = [0.0; MAX_CARS];
        self.cooperation = [0.0; MAX_CARS];
        self.desired_speed = [0.0; MAX_CARS];
        self.t = 0;
        self.order = IDENTITY;
    }

    /// The cars' indices sorted by (s, index).
    #[inline]
    pub fn order(&self) -> [u8; MAX_CARS] {
        self.order
    }

    /// Number of main-lane cars.
    #[inline]
    pub fn n_cars(&self) -> usize {
        self.n_cars
    }

    /// Main-lane positions of the cars in id order, m (entries past `n_cars()` are unused).
    #[inline]
    pub fn car_s(&self) -> &[f64; MAX_CARS] {
        &self.car_s
    }

    /// Move car `k` to main-lane position `s` (m).
    pub fn set_car_s(&mut self, k: usize, s: f64) {
        assert!(k < self.n_cars, "car {k} does not exist");
        self.car_s[k] = s;
        Self::refresh(&mut self.order, &self.car_s, self.n_cars);
    }

    #[inline]
    fn refresh(order: &mut [u8; MAX_CARS], s: &[f64; MAX_CARS], n: usize) {
        if order[..n].iter().any(|&k| k as usize >= n) {
            *order = IDENTITY;
        }
        sort_by_position(&s[..n], &mut order[..n]);
    }

    /// A scenario at step 0 with `ego` and cars given as (s, v, cooperation, desired_speed) in
    /// id order (s in m, speeds in m/s). Panics past `MAX_CARS` cars.
    pub fn with_cars(ego: Ego, cars: &[(f64, f64, f64, f64)]) -> Self {
        let mut sc = Scenario::empty();
        sc.ego = ego;
        for &(s, v, c, d) in cars {
            sc.push_car(s, v, c, d);
        }
        sc
    }

    /// Append a car (the next id). Panics past `MAX_CARS`; callers validate first.
    pub fn push_car(&mut self, s: f64, v: f64, cooperation: f64, desired_speed: f64) {
        let k = self.n_cars;
        assert!(k < MAX_CARS, "at most {MAX_CARS} cars");
        self.car_s[k] = s;
        self.car_v[k] = v;
        self.car_a[k] = 0.0;
        self.cooperation[k] = cooperation;
        self.desired_speed[k] = desired_speed;
        self.n_cars += 1;
        // order[..k] already holds 0..k sorted; the new car bubbles into place in O(k).
        self.order[k] = k as u8;
        Self::refresh(&mut self.order, &self.car_s, self.n_cars);
    }

    /// Sample an initial state (spec 8.1): car count, slots without replacement, speeds,
    /// drivers, then a burn-in of the cars alone; the ego starts at the ramp start.
    #[inline(never)] // once per episode: kept out of the env's step loop
    pub fn sample(cfg: &ScenarioConfig, rng: &mut crate::rng::Rng) -> Self {
        let (mut sc, burn_in) = Self::sample_before_burn_in(cfg, rng);
        sc.burn_in(burn_in, cfg);
        sc
    }

    /// `steps` traffic steps of the cars alone (the burn-in of spec 8.1): the ego neither leads
    /// nor merges, and stays where it is.
    pub fn burn_in(&mut self, steps: u32, cfg: &ScenarioConfig) {
        for _ in 0..steps {
            self.traffic_step(EgoView::Absent, cfg.idm_negative_gap);
        }
    }

    /// `sample` up to its burn-in: the state with every random draw made (the burn-in draws
    /// nothing) and the ego already at the ramp start, and the number of burn-in steps still to
    /// run. The ego is placed first because there it changes no car's acceleration: on the ramp
    /// below the 20 m gate (spec 5.3 step 2) it is neither a leader nor a merging vehicle, so
    /// the main-lane drivers see it as absent. The batch engine runs these burn-ins four at a
    /// time in SIMD (`batch::Chunk::burn_in_step`).
    pub fn sample_before_burn_in(
        cfg: &ScenarioConfig,
        stream: &mut crate::rng::Rng,
    ) -> (Self, u32) {
        let mut sc = Scenario::empty();
        let burn_in = Self::sample_before_burn_in_into(cfg, stream, &mut sc);
        (sc, burn_in)
    }

    /// `sample_before_burn_in` into `sc` (whatever it held), returning the burn-in's number of
    /// steps. The batch engine's resets sample into one scratch scenario: returned by value,
    /// the scenario was copied twice on its way out (`memcpy`, 5 instructions per env step).
    pub fn sample_before_burn_in_into(
        cfg: &ScenarioConfig,
        stream: &mut crate::rng::Rng,
        sc: &mut Scenario,
    ) -> u32 {
        const _: () = assert!(crate::model::cidm::MERGE_GATE > 0.0);
        // Drawn from a local copy, written back at the end: behind the `&mut`, the stream's
        // state went to memory and back at every draw.
        let mut local = stream.clone();
        let rng = &mut local;
        sc.clear();
        let n = rng.random_range(cfg.min_cars..=cfg.max_cars);
        // n distinct slots of LinRange(0, 150, max_cars): a partial Fisher-Yates shuffle.
        let slots = cfg.max_cars;
        let mut idx = [0usize; MAX_CARS];
        for (k, x) in idx.iter_mut().enumerate().take(slots) {
            *x = k;
        }
        for k in 0..n {
            let j = crate::rng::index_in(rng, k, slots);
            idx.swap(k, j);
        }
        let speed =
            Normal::new(cfg.initial_speed_mean, cfg.initial_speed_std).expect("validated std >= 0");
        for k in 0..n {
            // Julia's LinRange element j: (j / (len - 1)) * stop, with start 0.
            let s = (idx[k] as f64 / (slots - 1) as f64) * ROAD_END;
            sc.car_s[k] = s;
            sc.car_v[k] = speed.sample(rng);
        }
        sc.n_cars = n;
        // s grows with the slot index and no two cars share a slot, so the cars' (s, id) order
        // is their slots' order: read off the slots, not sorted (the sort was a third of the
        // sampler).
        let mut car_in = [u8::MAX; MAX_CARS];
        for (k, &slot) in idx[..n].iter().enumerate() {
            car_in[slot] = k as u8;
        }
        for (p, &k) in car_in[..slots]
            .iter()
            .filter(|&&k| k != u8::MAX)
            .enumerate()
        {
            sc.order[p] = k;
        }
        for k in 0..n {
            sc.desired_speed[k] = cfg.desired_speed.sample(rng);
            sc.cooperation[k] = match cfg.cooperation {
                Cooperation::BinaryUniform => {
                    if rng.random_bool(0.5) {
                        1.0
                    } else {
                        0.0
                    }
                }
                Cooperation::Uniform => rng.random::<f64>(),
                Cooperation::Grid => rng.random_range(0..=100u32) as f64 / 100.0,
                Cooperation::Binary => {
                    if rng.random_bool(0.1) {
                        1.0
                    } else {
                        0.0
                    }
                }
                Cooperation::Constant(c) => c,
            };
        }
        let burn_in = rng.random_range(cfg.burn_in_min..=cfg.burn_in_max);
        sc.ego = Ego {
            lane: Lane::Merge,
            s: 0.0,
            v: cfg.ego_initial_speed,
            a: 0.0,
        };
        sc.t = 0;
        *stream = local;
        burn_in
    }

    /// How the main-lane drivers see the ego.
    #[inline]
    pub fn ego_view(&self) -> EgoView {
        match self.ego.lane {
            Lane::Merge => EgoView::Merge {
                s: self.ego.s,
                v: self.ego.v,
            },
            Lane::Main => EgoView::Main {
                s: self.ego.s,
                v: self.ego.v,
            },
        }
    }

    /// The main-lane cars' columns as the driver model reads them (car k at index k).
    pub fn cars(&self) -> Cars<'_, f64> {
        let n = self.n_cars;
        Cars::new(
            &self.car_s[..n],
            &self.car_v[..n],
            &self.cooperation[..n],
            &self.desired_speed[..n],
        )
    }

    /// The C-IDM accelerations every car would take from the current scene (spec 5), with the
    /// ego as it is now.
    pub fn accelerations(&self, negative_gap: NegativeGap) -> [f64; MAX_CARS] {
        let n = self.n_cars;
        let order = self.order();
        let mut acc = [0.0; MAX_CARS];
        cidm_accelerations_sorted(
            self.ego_view(),
            self.cars(),
            &order[..n],
            negative_gap,
            &mut acc[..n],
        );
        acc
    }

    /// Accelerate, move and wrap every main-lane car from the current scene (spec 2.2 steps 4-6).
    fn traffic_step(&mut self, ego: EgoView, negative_gap: NegativeGap) {
        let n = self.n_cars;
        let mut acc = [0.0; MAX_CARS];
        cidm_accelerations_sorted(
            ego,
            self.cars(),
            &self.order[..n],
            negative_gap,
            &mut acc[..n],
        );
        for k in 0..n {
            let (ds, v_new) = kinematics(self.car_v[k], acc[k]);
            self.car_s[k] = wrap(advance_main(self.car_s[k], ds));
            self.car_v[k] = v_new;
            self.car_a[k] = acc[k];
        }
        Self::refresh(&mut self.order, &self.car_s, n);
    }

    /// One decision step with `action` in 1..=7 (spec 2.2, 4). Panics on an invalid action;
    /// the env and CLI layers validate actions first.
    pub fn step(&mut self, action: u8, cfg: &ScenarioConfig) -> StepOutcome {
        assert!(is_valid(action), "action {action} is not in 1..=7");
        self.ego.a = action_map(self.ego.a, action);
        // Cars read the pre-step ego; the ego moves after their accelerations are fixed.
        let view = self.ego_view();
        let (ds, v_new) = kinematics(self.ego.v, self.ego.a);
        self.traffic_step(view, cfg.idm_negative_gap);
        let (lane, s) = advance(self.ego.lane, self.ego.s, ds);
        self.ego.lane = lane;
        self.ego.s = s;
        self.ego.v = v_new;
        self.t += 1;
        self.outcome(cfg)
    }

    /// Reward and flags of the current state, as after a step (spec 4, 2.1).
    pub fn outcome(&self, cfg: &ScenarioConfig) -> StepOutcome {
        let goal = self.at_goal();
        StepOutcome::new(goal, !goal && self.ego_collides(), self.t, cfg)
    }

    /// The ego is on the main lane at the road end.
    #[inline]
    pub fn at_goal(&self) -> bool {
        self.ego.lane == Lane::Main && self.ego.s >= ROAD_END
    }

    /// The ego overlaps some car (spec 1.4).
    pub fn ego_collides(&self) -> bool {
        let ego = global_pose(self.ego.lane, self.ego.s);
        // Every car is on y = 0, so |dy| = |ego y| for all of them, and the pre-filter's bound
        // holds for |dy| as for |dx| (the broad phase is symmetric): on most of the ramp no
        // car can be hit at all.
        if ego.1.abs() > crate::model::collision::PREFILTER_DX {
            return false;
        }
        // The |dx| pre-filter of `vehicles_collide`, inlined here and taken over every car
        // without branches (most cars fail it); only the survivors get the exact test.
        let mut near: u32 = 0;
        for k in 0..self.n_cars {
            let dx = global_pose(Lane::Main, self.car_s[k]).0 - ego.0;
            near |= ((dx.abs() <= crate::model::collision::PREFILTER_DX) as u32) << k;
        }
        while near != 0 {
            let k = near.trailing_zeros() as usize;
            if vehicles_collide(ego, global_pose(Lane::Main, self.car_s[k])) {
                return true;
            }
            near &= near - 1;
        }
        false
    }

    /// Raw 15-value features (spec 6.2).
    pub fn features_raw(&self, observe_cooperation: bool) -> [f64; OBS_DIM] {
        let n = self.n_cars;
        let order = self.order();
        features_raw(
            self.ego.lane,
            self.ego.s,
            self.ego.v,
            self.ego.a,
            neighbours_sorted(self.ego.lane, self.ego.s, &self.car_s[..n], &order[..n]),
            &self.car_v[..n],
            &self.cooperation[..n],
            observe_cooperation,
        )
    }

    /// Write the normalised observation into `out[..15]`.
    pub fn observe(&self, observe_cooperation: bool, out: &mut [f32]) {
        normalise(&self.features_raw(observe_cooperation), out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// `clear` must leave every field as `empty` has it (the sampler relies on it for the
    /// entries past its cars). Compared through `Debug`, which prints every field.
    #[test]
    fn clear_gives_the_empty_scenario() {
        let cfg = ScenarioConfig::default();
        let mut rng = crate::rng::Rng::seed_from_u64(7);
        let mut sc = Scenario::sample(&cfg, &mut rng);
        sc.ego.lane = Lane::Main;
        sc.t = 17;
        sc.clear();
        assert_eq!(format!("{sc:?}"), format!("{:?}", Scenario::empty()));
    }

    /// The sampler reads the road order off the slots; it must be the order `refresh` sorts.
    #[test]
    fn sampled_road_order_is_the_sorted_order() {
        for (min_cars, max_cars) in [(10, 14), (5, 12), (1, 3), (14, 14), (2, 2)] {
            let cfg = ScenarioConfig {
                min_cars,
                max_cars,
                ..ScenarioConfig::default()
            };
            let mut rng = crate::rng::Rng::seed_from_u64(7);
            for _ in 0..300 {
                let (sc, _) = Scenario::sample_before_burn_in(&cfg, &mut rng);
                let mut sorted = IDENTITY;
                Scenario::refresh(&mut sorted, &sc.car_s, sc.n_cars);
                assert_eq!(
                    sc.order()[..sc.n_cars],
                    sorted[..sc.n_cars],
                    "{:?}",
                    sc.car_s
                );
            }
        }
    }
}
