//! The batch engine: structure-of-arrays state of many `merge-v0` scenarios, four per `f64x4` chunk
//! (one scenario per SIMD lane), stepped by the kernels of `engine/simd.rs`. It agrees with the
//! scalar engine (`model/scenario.rs`) bit for bit in state, rewards, flags and observations;
//! resets draw from the scalar sampler and burn in four scenarios at a time here
//! (`Chunk::burn_in_step`, spec 8.1), and the rare exact collision test runs the scalar broad phase
//! and separating-axis test on the lanes whose pre-filter fired. `step` allocates nothing.

use crate::belief::{likelihood_of, Evidence, GUESSED_DESIRED_SPEED};
use crate::engine::simd::{self, EgoX4, F, LANES};
use crate::model::action::{is_valid, KEEP};
use crate::model::cidm::Cars;
use crate::model::collision::vehicles_collide;
use crate::model::config::{ScenarioConfig, MAX_CARS};
use crate::model::geometry::{global_pose, Lane};
use crate::model::geometry::{CIDM_MERGE_LANE_LENGTH, MAIN_LANE_LENGTH};
use crate::model::observation::OBS_DIM;
use crate::model::scenario::{Ego, Scenario, StepOutcome};

/// Actions a chunk's public step refuses: more than its four lanes, or one outside 1..=7. (The
/// kernels index their tables with `action & 7`, so an unchecked 0 or 8 would silently mean
/// "keep" and 9 a hard brake.) `VecEnv::step` checks its actions itself and steps its chunks
/// through the crate's unchecked path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ChunkActionError {
    #[error("a chunk steps {LANES} scenarios, got {0} actions")]
    TooMany(usize),
    #[error("lane {lane}: action {action} is not in 1..=7")]
    Invalid { lane: usize, action: u8 },
}

/// Whether `actions` may step a chunk (at most four, each in 1..=7).
pub fn check_actions(actions: &[u8]) -> Result<(), ChunkActionError> {
    if actions.len() > LANES {
        return Err(ChunkActionError::TooMany(actions.len()));
    }
    match actions.iter().position(|&a| !is_valid(a)) {
        Some(lane) => Err(ChunkActionError::Invalid {
            lane,
            action: actions[lane],
        }),
        None => Ok(()),
    }
}

/// Four scenarios in SIMD layout, cars in *road order*: in each lane the present cars fill slots
/// `0..n`, and the car in slot k + 1 (slot 0 after the last one) is the next car ahead along the
/// ring, so a car's leader is its next slot (`simd::cidm_accelerations_road_order`) instead of
/// the result of an O(n²) scan. `car_id` keeps each slot's car index: outputs are in id order,
/// and ties go to the lowest index as in the scalar engine. A wrap keeps the ring order; a car
/// passing another breaks it, and `step` then sorts that lane again. Absent cars sit at
/// s = +inf with id +inf.
///
/// The car columns are read through accessors and written only by the chunk's own methods, so
/// that the road order and the cached `tie_free` lanes stay true.
#[derive(Debug, Clone, Copy)]
pub struct Chunk {
    pub ego_s: F,
    pub ego_v: F,
    pub ego_a: F,
    /// all-ones lanes where the ego is on the main lane
    pub ego_main: F,
    car_s: [F; MAX_CARS],
    car_v: [F; MAX_CARS],
    car_a: [F; MAX_CARS],
    cooperation: [F; MAX_CARS],
    desired_speed: [F; MAX_CARS],
    /// the car index (id) of each slot, as f64
    car_id: [F; MAX_CARS],
    pub t: [u32; LANES],
    /// cars in each lane (they fill slots `0..n_cars[l]`)
    n_cars: [u8; LANES],
    /// bitmask of the lanes known to be in road order with no two cars within 1e-9 m (then
    /// the neighbour searches need no tie-break; `simd::road_order_check`), set by a step
    tie_free: u32,
}

/// The outcomes of a step (spec 4) of a chunk's four scenarios as lane bitmasks (bit l for
/// lane l), so that the vectorized env writes its columns four lanes at a time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LaneOutcomes {
    /// the ego reached s = 150 m on the main lane
    pub goal: u32,
    /// the ego overlaps a car and did not reach the goal (the goal is checked first)
    pub collision: u32,
    /// the time limit was reached
    pub truncated: u32,
}

impl LaneOutcomes {
    /// MDP terminal: goal or collision.
    pub fn terminated(&self) -> u32 {
        self.goal | self.collision
    }

    /// The episode ends: terminal or truncated.
    pub fn ended(&self) -> u32 {
        self.terminated() | self.truncated
    }

    /// The outcome of lane `l`, with its reward.
    pub fn lane(&self, l: usize, cfg: &ScenarioConfig) -> StepOutcome {
        let bit = |m: u32| m >> l & 1 != 0;
        StepOutcome::from_flags(
            bit(self.goal),
            bit(self.collision),
            bit(self.truncated),
            cfg,
        )
    }

    /// Every lane's outcome.
    pub fn each(&self, cfg: &ScenarioConfig) -> [StepOutcome; LANES] {
        std::array::from_fn(|l| self.lane(l, cfg))
    }
}

/// Write one lane in place. (Through `to_array` and `F::new`, the one-lane store and the
/// vector reload of the same bytes stalled on store forwarding: half of the env's reset work.)
#[inline(always)]
fn set_lane(x: &mut F, lane: usize, value: f64) {
    x.as_mut_array()[lane] = value;
}

fn mask_bit(x: F, lane: usize) -> bool {
    x.to_bitmask() & (1 << lane) != 0
}

/// Four padding lanes: an empty road with the ego at rest on the ramp (`Scenario::empty`), which
/// never ends. Built field by field, it is what `write_lane` of four empty scenarios gives (a
/// unit test checks it), without the four writes: each task of the env builds one.
impl Default for Chunk {
    fn default() -> Self {
        Chunk {
            ego_s: F::ZERO,
            ego_v: F::ZERO,
            ego_a: F::ZERO,
            ego_main: F::ZERO,
            car_s: [F::splat(f64::INFINITY); MAX_CARS],
            car_v: [F::ZERO; MAX_CARS],
            car_a: [F::ZERO; MAX_CARS],
            cooperation: [F::ZERO; MAX_CARS],
            desired_speed: [F::ZERO; MAX_CARS],
            car_id: [F::splat(f64::INFINITY); MAX_CARS],
            t: [0; LANES],
            n_cars: [0; LANES],
            // An empty lane is in road order with no close cars.
            tie_free: (1 << LANES) - 1,
        }
    }
}

impl Chunk {
    /// Main-lane s of each slot's car per lane, m (+inf where absent).
    pub fn car_s(&self) -> &[F; MAX_CARS] {
        &self.car_s
    }

    /// Speed of each slot's car, m/s.
    pub fn car_v(&self) -> &[F; MAX_CARS] {
        &self.car_v
    }

    /// Acceleration each slot's car applied in the last step, m/s².
    pub fn car_a(&self) -> &[F; MAX_CARS] {
        &self.car_a
    }

    /// Cooperation level of each slot's car.
    pub fn cooperation(&self) -> &[F; MAX_CARS] {
        &self.cooperation
    }

    /// Desired speed of each slot's car, m/s.
    pub fn desired_speed(&self) -> &[F; MAX_CARS] {
        &self.desired_speed
    }

    /// Car index (id) of each slot, as f64 (+inf where absent).
    pub fn car_id(&self) -> &[F; MAX_CARS] {
        &self.car_id
    }

    /// Store `sc` in `lane`, its cars in road order from the rear-most.
    pub fn write_lane(&mut self, lane: usize, sc: &Scenario) {
        set_lane(&mut self.ego_s, lane, sc.ego.s);
        set_lane(&mut self.ego_v, lane, sc.ego.v);
        set_lane(&mut self.ego_a, lane, sc.ego.a);
        set_lane(
            &mut self.ego_main,
            lane,
            if sc.ego.lane == Lane::Main {
                f64::from_bits(u64::MAX)
            } else {
                0.0
            },
        );
        let order = sc.order();
        for p in 0..MAX_CARS {
            let car = (p < sc.n_cars()).then(|| order[p] as usize);
            let field = |x: &[f64; MAX_CARS], absent: f64| car.map_or(absent, |k| x[k]);
            set_lane(&mut self.car_s[p], lane, field(sc.car_s(), f64::INFINITY));
            set_lane(&mut self.car_v[p], lane, field(&sc.car_v, 0.0));
            set_lane(&mut self.car_a[p], lane, field(&sc.car_a, 0.0));
            set_lane(&mut self.cooperation[p], lane, field(&sc.cooperation, 0.0));
            set_lane(
                &mut self.desired_speed[p],
                lane,
                field(&sc.desired_speed, 0.0),
            );
            set_lane(
                &mut self.car_id[p],
                lane,
                car.map_or(f64::INFINITY, |k| k as f64),
            );
        }
        self.t[lane] = sc.t;
        self.n_cars[lane] = sc.n_cars() as u8;
        let (broken, close) = simd::road_order_check(&self.car_s);
        let free = !(broken | close) & (1 << lane);
        self.tie_free = (self.tie_free & !(1 << lane)) | free;
    }

    /// Sort the cars of `lane` by (s, id) again (after a pass broke the road order).
    fn sort_lane(&mut self, lane: usize) {
        self.write_lane(lane, &self.read_lane(lane));
    }

    /// The slots that hold a car in some lane, at most `n_max`: the slots past them are empty
    /// in every lane, so the passes skip them (a chunk of 10 to 14 cars per lane holds 13.4 on
    /// average, not 14).
    fn live_slots(&self, n_max: usize) -> usize {
        self.lane_cars().into_iter().max().unwrap_or(0).min(n_max)
    }

    /// Move, clamp and wrap the cars with accelerations `acc` (spec 2.2 steps 5-6, 1.6) and
    /// renew `tie_free`; returns the lanes whose slots left road order (`sort_lanes` mends them).
    fn move_cars(&mut self, acc: &[F; MAX_CARS], n_max: usize) -> u32 {
        let (broken, close) = simd::propagate_and_check(
            &mut self.car_s[..n_max],
            &mut self.car_v[..n_max],
            &mut self.car_a[..n_max],
            &acc[..n_max],
            self.n_cars,
        );
        self.tie_free = !(broken | close) & ((1 << LANES) - 1);
        broken
    }

    /// `sort_lane` for each lane of bitmask `lanes`.
    fn sort_lanes(&mut self, mut lanes: u32) {
        while lanes != 0 {
            self.sort_lane(lanes.trailing_zeros() as usize);
            lanes &= lanes - 1;
        }
    }

    /// One burn-in step (spec 8.1) of every lane: the cars move as in `step`, with the same
    /// C-IDM kernel and kinematics, and must see no ego (the ego on the ramp below the 20 m
    /// gate, as `Scenario::sample_before_burn_in` leaves it, which is neither a leader nor a
    /// merging vehicle). Bit for bit a step of the scalar engine's burn-in
    /// (`Scenario::burn_in`); the lanes are independent, so a lane may join or leave between
    /// steps.
    pub fn burn_in_step(&mut self, cfg: &ScenarioConfig, n_max: usize) {
        self.burn_in_step_with(cfg, n_max, &mut [F::ZERO; MAX_CARS]);
    }

    /// `burn_in_step` with the caller's scratch for the accelerations (what it holds does not
    /// matter): a caller that steps many chunks zeroes one buffer, not one per chunk step.
    pub fn burn_in_step_with(
        &mut self,
        cfg: &ScenarioConfig,
        n_max: usize,
        acc: &mut [F; MAX_CARS],
    ) {
        let n_max = self.live_slots(n_max);
        self.accelerations_with::<false, false>(cfg, n_max, acc, &mut []);
        let broken = self.move_cars(acc, n_max);
        self.sort_lanes(broken);
    }

    /// Put lane `from` of `src` into `lane` (both chunks hold their cars in road order).
    pub fn copy_lane(&mut self, lane: usize, src: &Chunk, from: usize) {
        let (l, f) = (lane, from);
        set_lane(&mut self.ego_s, l, src.ego_s.as_array()[f]);
        set_lane(&mut self.ego_v, l, src.ego_v.as_array()[f]);
        set_lane(&mut self.ego_a, l, src.ego_a.as_array()[f]);
        set_lane(&mut self.ego_main, l, src.ego_main.as_array()[f]);
        for p in 0..MAX_CARS {
            set_lane(&mut self.car_s[p], l, src.car_s[p].as_array()[f]);
            set_lane(&mut self.car_v[p], l, src.car_v[p].as_array()[f]);
            set_lane(&mut self.car_a[p], l, src.car_a[p].as_array()[f]);
            set_lane(
                &mut self.cooperation[p],
                l,
                src.cooperation[p].as_array()[f],
            );
            set_lane(
                &mut self.desired_speed[p],
                l,
                src.desired_speed[p].as_array()[f],
            );
            set_lane(&mut self.car_id[p], l, src.car_id[p].as_array()[f]);
        }
        self.t[l] = src.t[f];
        self.n_cars[l] = src.n_cars[f];
        self.tie_free = (self.tie_free & !(1 << l)) | ((src.tie_free >> f & 1) << l);
    }

    /// Copy the scenario of `lane` out (with its hidden driver parameters).
    pub fn read_lane(&self, lane: usize) -> Scenario {
        let mut sc = Scenario::empty();
        sc.ego = Ego {
            lane: if mask_bit(self.ego_main, lane) {
                Lane::Main
            } else {
                Lane::Merge
            },
            s: self.ego_s.as_array()[lane],
            v: self.ego_v.as_array()[lane],
            a: self.ego_a.as_array()[lane],
        };
        // Slots hold the cars in road order; the scenario holds them in id order.
        let mut cars = [(0.0, 0.0, 0.0, 0.0, 0.0); MAX_CARS];
        let mut n = 0;
        for p in 0..MAX_CARS {
            let s = self.car_s[p].as_array()[lane];
            if s == f64::INFINITY {
                break;
            }
            let k = self.car_id[p].as_array()[lane] as usize;
            cars[k] = (
                s,
                self.car_v[p].as_array()[lane],
                self.cooperation[p].as_array()[lane],
                self.desired_speed[p].as_array()[lane],
                self.car_a[p].as_array()[lane],
            );
            n += 1;
        }
        for (k, &(s, v, c, d, a)) in cars[..n].iter().enumerate() {
            sc.push_car(s, v, c, d);
            sc.car_a[k] = a;
        }
        sc.t = self.t[lane];
        sc
    }

    /// One step of the four scenarios with `actions[l]` (1..=7) for lane l; lanes past
    /// `actions.len()` are padding and keep the "keep" action. Cars `0..n_max` are simulated.
    /// More than four actions, or one outside 1..=7, are refused and nothing moves.
    pub fn step(
        &mut self,
        actions: &[u8],
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> Result<[StepOutcome; LANES], ChunkActionError> {
        Ok(self.step_lanes(actions, cfg, n_max)?.each(cfg))
    }

    /// `step`, its outcomes as lane bitmasks (the vectorized env writes them four at a time).
    pub fn step_lanes(
        &mut self,
        actions: &[u8],
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> Result<LaneOutcomes, ChunkActionError> {
        self.step_lanes_with(actions, cfg, n_max, &mut [F::ZERO; MAX_CARS])
    }

    /// `step_lanes` with the caller's scratch for the accelerations (what it holds does not
    /// matter: slots `0..n_max` are written before they are read). Zeroed per chunk step, a
    /// buffer of its own was 16 stores (4 instructions per env step).
    pub fn step_lanes_with(
        &mut self,
        actions: &[u8],
        cfg: &ScenarioConfig,
        n_max: usize,
        acc: &mut [F; MAX_CARS],
    ) -> Result<LaneOutcomes, ChunkActionError> {
        check_actions(actions)?;
        Ok(self.step_lanes_unchecked(actions, cfg, n_max, acc))
    }

    /// `step_lanes_with` for actions the caller has checked (`VecEnv::step` checks every env's
    /// action before any chunk moves).
    pub(crate) fn step_lanes_unchecked(
        &mut self,
        actions: &[u8],
        cfg: &ScenarioConfig,
        n_max: usize,
        acc: &mut [F; MAX_CARS],
    ) -> LaneOutcomes {
        debug_assert!(check_actions(actions).is_ok(), "{actions:?}");
        let n_max = self.live_slots(n_max);
        self.accelerations_into(cfg, n_max, acc);
        let (outcomes, broken) = self.advance(actions, acc, cfg, n_max);
        self.sort_lanes(broken);
        outcomes
    }

    /// `step` with the cars' accelerations already computed from the current scenes (the C-IDM
    /// reads only positions and speeds, never the ego's new acceleration). The slots stay where
    /// they are, in road order or not. The outcomes come as lane bitmasks, as `step_lanes`'s.
    pub fn step_with(
        &mut self,
        actions: &[u8],
        acc: &[F; MAX_CARS],
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> Result<LaneOutcomes, ChunkActionError> {
        check_actions(actions)?;
        let n_max = self.live_slots(n_max);
        Ok(self.advance(actions, acc, cfg, n_max).0)
    }

    /// `step_with`, also returning the lanes whose slots left road order.
    fn advance(
        &mut self,
        actions: &[u8],
        acc: &[F; MAX_CARS],
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> (LaneOutcomes, u32) {
        // A full chunk's actions as one 4-byte load; copied into a padded array, they were a
        // call to `memcpy` per chunk step (4 instructions per env step).
        let lane_actions: [u8; LANES] = actions.try_into().unwrap_or_else(|_| {
            let mut padded = [KEEP; LANES];
            padded[..actions.len()].copy_from_slice(actions);
            padded
        });
        self.ego_a = simd::action_map(self.ego_a, lane_actions);
        let (ds, v_new) = simd::kinematics(self.ego_v, self.ego_a);
        let broken = self.move_cars(acc, n_max);
        let (s_new, main_new) = simd::advance_ego(self.ego_main, self.ego_s, ds);
        self.ego_s = s_new;
        self.ego_v = v_new;
        self.ego_main = main_new;
        for t in self.t.iter_mut() {
            *t += 1;
        }
        // Spec 4: the goal first, then the collision test on the lanes that did not reach it.
        let goal = simd::goal_reached(self.ego_main, self.ego_s).to_bitmask() as u32;
        // Collisions: SIMD pre-filter, exact scalar test on the lanes that need it.
        let (ex, ey) = simd::ego_x(self.ego_main, self.ego_s);
        let mut hits = [0u32; MAX_CARS];
        let mut any = 0u32;
        // An ego beyond the pre-filter's reach of the main lane (on the ramp below about 40 m)
        // meets no car; in dense random play every lane's ego is there in about half the
        // chunks (the per-car pass cost 30 instructions per env step, now 15).
        let reach = simd::main_lane_reach(ey);
        if reach.any() {
            for k in 0..n_max {
                hits[k] = simd::collision_candidates(ex, reach, self.car_s[k]);
                any |= hits[k];
            }
        }
        let mut collision = 0u32;
        let mut check = any & !goal;
        while check != 0 {
            let l = check.trailing_zeros() as usize;
            let lane = if mask_bit(self.ego_main, l) {
                Lane::Main
            } else {
                Lane::Merge
            };
            let ego_pose = global_pose(lane, self.ego_s.as_array()[l]);
            let hit = (0..n_max).any(|k| {
                hits[k] & (1 << l) != 0
                    && vehicles_collide(
                        ego_pose,
                        global_pose(Lane::Main, self.car_s[k].as_array()[l]),
                    )
            });
            collision |= (hit as u32) << l;
            check &= check - 1;
        }
        let outcomes = LaneOutcomes {
            goal,
            collision,
            truncated: simd::time_limit_reached(self.t, cfg.time_limit),
        };
        (outcomes, broken)
    }

    /// Raw features of the four scenarios (rows of 15 slots).
    pub fn features_raw(&self, observe_cooperation: bool, n_max: usize) -> [F; OBS_DIM] {
        self.features_and_roles::<false>(observe_cooperation, n_max)
            .0
    }

    /// Raw features and, with `INDEX`, the car index of each neighbour role per lane
    /// (-1 when absent) in layout order.
    pub fn features_and_roles<const INDEX: bool>(
        &self,
        observe_cooperation: bool,
        n_max: usize,
    ) -> ([F; OBS_DIM], [F; 4]) {
        let n_max = self.live_slots(n_max);
        let mut roles = [F::splat(-1.0); 4];
        let rows = simd::features_raw::<INDEX>(
            self.ego_main,
            self.ego_s,
            self.ego_v,
            self.ego_a,
            &self.car_s[..n_max],
            &self.car_v[..n_max],
            &self.cooperation[..n_max],
            &self.car_id[..n_max],
            self.tie_free != (1 << LANES) - 1,
            observe_cooperation,
            &mut roles,
        );
        (rows, roles)
    }

    /// Write the normalised observations of the lanes `obs` holds rows of 15 for, one after
    /// another (at most 4).
    pub fn observe(&self, observe_cooperation: bool, n_max: usize, obs: &mut [f32]) {
        simd::normalise(&self.features_raw(observe_cooperation, n_max), obs);
    }

    /// `observe`, also returning each lane's neighbour car per role (layout order).
    pub fn observe_with_roles(
        &self,
        observe_cooperation: bool,
        n_max: usize,
        obs: &mut [f32],
    ) -> [[Option<usize>; 4]; LANES] {
        self.observe_raw_with_roles(observe_cooperation, n_max, obs)
            .1
    }

    /// `observe_with_roles`, also returning the raw features it normalised (the belief
    /// updater's observation when the levels are not observed).
    pub fn observe_raw_with_roles(
        &self,
        observe_cooperation: bool,
        n_max: usize,
        obs: &mut [f32],
    ) -> ([F; OBS_DIM], [[Option<usize>; 4]; LANES]) {
        let (raw, roles) = self.features_and_roles::<true>(observe_cooperation, n_max);
        simd::normalise(&raw, obs);
        let r: [[f64; LANES]; 4] = std::array::from_fn(|j| roles[j].to_array());
        let roles = std::array::from_fn(|l| {
            std::array::from_fn(|j| (r[j][l] >= 0.0).then_some(r[j][l] as usize))
        });
        (raw, roles)
    }

    /// The C-IDM accelerations every car would take from the current scenes.
    pub fn accelerations(&self, cfg: &ScenarioConfig, n_max: usize) -> [F; MAX_CARS] {
        let mut acc = [F::ZERO; MAX_CARS];
        self.accelerations_into(cfg, n_max, &mut acc);
        acc
    }

    /// `accelerations` into the caller's buffer (slots `0..n_max`). Returned by value, the
    /// array was copied out through `memcpy` on every step: 4 % of a batch step.
    pub fn accelerations_into(&self, cfg: &ScenarioConfig, n_max: usize, acc: &mut [F]) {
        self.accelerations_with::<false, true>(cfg, n_max, acc, &mut []);
    }

    /// Number of cars in each lane.
    pub fn lane_cars(&self) -> [usize; LANES] {
        self.n_cars.map(usize::from)
    }

    /// The accelerations of `accelerations` and each car's plain IDM acceleration to its leader.
    pub fn accelerations_and_idm(
        &self,
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> ([F; MAX_CARS], [F; MAX_CARS]) {
        let (mut acc, mut idm) = ([F::ZERO; MAX_CARS], [F::ZERO; MAX_CARS]);
        self.accelerations_with::<true, true>(cfg, n_max, &mut acc, &mut idm);
        (acc, idm)
    }

    /// The accelerations into `acc[..n_max]`, and with `IDM` each car's plain IDM acceleration
    /// into `idm[..n_max]` (untouched without; it may be empty). Without `EGO` no lane's cars
    /// can see their ego (the burn-in), and the tie-free kernel skips the ego's tests.
    #[inline]
    fn accelerations_with<const IDM: bool, const EGO: bool>(
        &self,
        cfg: &ScenarioConfig,
        n_max: usize,
        acc: &mut [F],
        idm: &mut [F],
    ) {
        let n = self.live_slots(n_max);
        let cars = Cars::new(
            &self.car_s[..n],
            &self.car_v[..n],
            &self.cooperation[..n],
            &self.desired_speed[..n],
        );
        let (ego, gap) = (self.ego_x4(), cfg.idm_negative_gap);
        let idm_out = if IDM { &mut idm[..n] } else { &mut [] };
        if self.tie_free == (1 << LANES) - 1 {
            simd::cidm_accelerations_road_order_tie_free::<IDM, EGO>(
                ego,
                cars,
                gap,
                &mut acc[..n],
                idm_out,
            );
            return;
        }
        let irregular =
            simd::cidm_accelerations_road_order::<IDM>(ego, cars, gap, &mut acc[..n], idm_out);
        if irregular != 0 {
            self.literal_accelerations::<IDM>(irregular, cfg, n, acc, idm);
        }
    }

    fn ego_x4(&self) -> EgoX4 {
        EgoX4 {
            s: self.ego_s,
            v: self.ego_v,
            main: self.ego_main,
        }
    }

    /// The lanes of bitmask `lanes` by the literal O(n²) search (`simd::cidm_accelerations`):
    /// their cars gathered into id order, the literal's tie order, and the results put back
    /// into their slots (the plain IDMs too with `IDM`). For the rare scenes the road-order
    /// shortcut cannot take (ties, or a pass in this step).
    fn literal_accelerations<const IDM: bool>(
        &self,
        lanes: u32,
        cfg: &ScenarioConfig,
        n_max: usize,
        acc: &mut [F],
        idm: &mut [F],
    ) {
        let mut by_id = *self;
        let slots_of = |l: usize| {
            (0..n_max)
                .take_while(move |&p| self.car_s[p].as_array()[l] != f64::INFINITY)
                .map(move |p| (p, self.car_id[p].as_array()[l] as usize))
        };
        let lane_of = |x: &F, l: usize| x.as_array()[l];
        for l in (0..LANES).filter(|l| lanes >> l & 1 != 0) {
            for (p, k) in slots_of(l) {
                set_lane(&mut by_id.car_s[k], l, lane_of(&self.car_s[p], l));
                set_lane(&mut by_id.car_v[k], l, lane_of(&self.car_v[p], l));
                set_lane(
                    &mut by_id.cooperation[k],
                    l,
                    lane_of(&self.cooperation[p], l),
                );
                set_lane(
                    &mut by_id.desired_speed[k],
                    l,
                    lane_of(&self.desired_speed[p], l),
                );
            }
        }
        let (mut acc_id, mut idm_id) = ([F::ZERO; MAX_CARS], [F::ZERO; MAX_CARS]);
        simd::cidm_accelerations_and_idm(
            self.ego_x4(),
            Cars::new(
                &by_id.car_s[..n_max],
                &by_id.car_v[..n_max],
                &by_id.cooperation[..n_max],
                &by_id.desired_speed[..n_max],
            ),
            cfg.idm_negative_gap,
            &mut acc_id[..n_max],
            &mut idm_id[..n_max],
        );
        for l in (0..LANES).filter(|l| lanes >> l & 1 != 0) {
            for (p, k) in slots_of(l) {
                set_lane(&mut acc[p], l, lane_of(&acc_id[k], l));
                if IDM {
                    set_lane(&mut idm[p], l, lane_of(&idm_id[k], l));
                }
            }
        }
    }

    /// All four lanes copied out.
    pub fn read_lanes(&self) -> [Scenario; LANES] {
        std::array::from_fn(|l| self.read_lane(l))
    }

    /// `step_lanes` that also keeps, in `model`, what the belief updater needs of the
    /// scenes before the step: its prediction of every car (c = 1, desired speed 5 m/s), the
    /// alternative of each car whose acceleration depends on its level, and each car's time to
    /// merge. `BeliefModel::evidence` then compares them with the scenes after the step. The
    /// common case (every lane tie-free) computes the model's accelerations beside the true
    /// ones from one leader search (`simd::cidm_accelerations_road_order_tie_free_and_model`),
    /// and no copy of the chunk is made: copying the 3.2 kB chunk to run the model on it was
    /// 11 % of a belief-on step and its second C-IDM pass 10 % (docs/benchmarks.md).
    pub fn step_observed(
        &mut self,
        actions: &[u8],
        cfg: &ScenarioConfig,
        n_max: usize,
        model: &mut BeliefModel,
    ) -> Result<LaneOutcomes, ChunkActionError> {
        check_actions(actions)?;
        Ok(self.step_lanes_observed(actions, cfg, n_max, &mut [F::ZERO; MAX_CARS], model))
    }

    /// `step_observed` for actions the caller has checked, with the caller's scratch for the
    /// accelerations (`step_lanes_with`'s).
    pub(crate) fn step_lanes_observed(
        &mut self,
        actions: &[u8],
        cfg: &ScenarioConfig,
        n_max: usize,
        acc: &mut [F; MAX_CARS],
        model: &mut BeliefModel,
    ) -> LaneOutcomes {
        debug_assert!(check_actions(actions).is_ok(), "{actions:?}");
        let n = self.live_slots(n_max);
        self.accelerations_and_model(cfg, n, acc, model);
        model.keep(self, actions.len(), n);
        let (outcomes, broken) = self.advance(actions, acc, cfg, n);
        self.sort_lanes(broken);
        outcomes
    }

    /// The true accelerations into `acc[..n]`, and the model's (`BeliefModel::a_yes`, `a_no`).
    fn accelerations_and_model(
        &self,
        cfg: &ScenarioConfig,
        n: usize,
        acc: &mut [F; MAX_CARS],
        model: &mut BeliefModel,
    ) {
        if self.tie_free == (1 << LANES) - 1 {
            let cars = Cars::new(
                &self.car_s[..n],
                &self.car_v[..n],
                &self.cooperation[..n],
                &self.desired_speed[..n],
            );
            simd::cidm_accelerations_road_order_tie_free_and_model(
                self.ego_x4(),
                cars,
                cfg.idm_negative_gap,
                &mut acc[..n],
                &mut simd::ModelOut {
                    desired_speed: F::splat(GUESSED_DESIRED_SPEED),
                    yes: &mut model.a_yes[..n],
                    no: &mut model.a_no[..n],
                },
            );
            return;
        }
        // The rare chunk with a tie or a pass: the model on a copy with its levels and speeds,
        // through the same checked kernel and literal fallback as the true cars.
        self.accelerations_with::<false, true>(cfg, n, acc, &mut []);
        let mut copy = *self;
        for k in 0..n {
            copy.cooperation[k] = F::splat(1.0);
            copy.desired_speed[k] = F::splat(GUESSED_DESIRED_SPEED);
        }
        (model.a_yes, model.a_no) = copy.accelerations_and_idm(cfg, n);
    }
}

/// The belief updater's side of a chunk step (`Chunk::step_lanes_observed`): what it keeps of
/// the scenes before the step, then the evidence of each lane's transition
/// (`BeliefModel::evidence`), the batched twin of `belief::Evidence::from_transition`. The
/// common prediction (every car c = 1, desired speed 5) and the no-yield accelerations run in
/// SIMD; the rare cars whose acceleration depends on their level get their alternative scene
/// in one pass. A scratch that a task reuses for all its chunks: what it holds between steps
/// does not matter.
///
/// The model's ego is the true one after the step: the ego's motion depends on its action
/// alone, so the model moves only the cars.
#[derive(Debug, Clone)]
pub struct BeliefModel {
    /// the model's accelerations: every car at c = 1 (`a_yes`), and its plain IDM (`a_no`, what
    /// it takes if it does not yield: c = 0 never yields, spec 5.3 notes)
    a_yes: [F; MAX_CARS],
    a_no: [F; MAX_CARS],
    /// the cars of the common prediction, moved under `a_yes`, in the slots they had before the
    /// step, with their ids (the neighbour searches' tie-break)
    car_s: [F; MAX_CARS],
    car_v: [F; MAX_CARS],
    car_a: [F; MAX_CARS],
    car_id: [F; MAX_CARS],
    /// `Chunk::tie_free` of the common prediction
    tie_free: u32,
    /// live slots and the lanes that hold envs (the rest are padding)
    n: usize,
    m: usize,
    /// cars per lane before the step
    n_cars: [usize; LANES],
    /// the lanes where slot k's acceleration depends on its level, its car's position and
    /// speed moved under the no-yield acceleration, and the car id of each slot per lane
    differs: [u8; MAX_CARS],
    s_alt: [F; MAX_CARS],
    v_alt: [F; MAX_CARS],
    ids: [[u8; LANES]; MAX_CARS],
    evidence: [Evidence; LANES],
}

impl Default for BeliefModel {
    fn default() -> Self {
        BeliefModel {
            a_yes: [F::ZERO; MAX_CARS],
            a_no: [F::ZERO; MAX_CARS],
            car_s: [F::ZERO; MAX_CARS],
            car_v: [F::ZERO; MAX_CARS],
            car_a: [F::ZERO; MAX_CARS],
            car_id: [F::ZERO; MAX_CARS],
            tie_free: 0,
            n: 0,
            m: 0,
            n_cars: [0; LANES],
            differs: [0; MAX_CARS],
            s_alt: [F::ZERO; MAX_CARS],
            v_alt: [F::ZERO; MAX_CARS],
            ids: [[0; LANES]; MAX_CARS],
            evidence: std::array::from_fn(|_| Evidence::new(0.0, 0.0)),
        }
    }
}

impl BeliefModel {
    /// Cars per lane before the step (the cars the evidence is about).
    pub fn lane_cars(&self) -> [usize; LANES] {
        self.n_cars
    }

    /// Keep what the evidence needs of `pre`, the chunk before its step (`m` lanes of envs, `n`
    /// live slots), once `a_yes` and `a_no` hold the model's accelerations.
    fn keep(&mut self, pre: &Chunk, m: usize, n: usize) {
        (self.n, self.m, self.n_cars) = (n, m, pre.lane_cars());
        let ttm_b = ((F::splat(CIDM_MERGE_LANE_LENGTH) - pre.ego_s) / pre.ego_v).to_array();
        // The likelihoods come once the scenes after the step are known (`evidence`).
        for (l, e) in self.evidence.iter_mut().enumerate() {
            e.ttm_b = ttm_b[l];
            e.ttm_a = [0.0; MAX_CARS];
            e.differs = [false; MAX_CARS];
        }
        let lanes = (1u32 << m) - 1;
        let bits = |x: F| wide::bytemuck::cast::<F, wide::i64x4>(x);
        // The times to the merge point by slot, put in car-id order below.
        let mut ttm = [F::ZERO; MAX_CARS];
        for k in 0..n {
            // Slot k holds a different car in each lane: the evidence is indexed by car id.
            // A present car's id is an integer below 16, which 2⁵² + id holds in the low bits
            // of its mantissa: four ids in one addition, where each `as u8` conversion of an
            // f64 was a conversion, two clamps and a NaN test (absent slots give 0, unread).
            let id = bits(pre.car_id[k] + F::splat(4503599627370496.0)).to_array();
            self.ids[k] = id.map(|i| i as u8);
            // The four lanes' times to the merge point in one division (an empty slot's
            // quotient is never read).
            ttm[k] = (F::splat(MAIN_LANE_LENGTH) - pre.car_s[k]) / pre.car_v[k];
            // The lanes where the two accelerations differ in their bits, in one comparison.
            let same = bits(self.a_no[k]).simd_eq(bits(self.a_yes[k])).to_bitmask();
            let present = pre.car_s[k].simd_lt(F::splat(f64::INFINITY)).to_bitmask();
            let differs = (!same & present & lanes) as u8;
            self.differs[k] = differs;
            if differs != 0 {
                let (mut s_k, mut v_k, mut a_k) = ([pre.car_s[k]], [pre.car_v[k]], [F::ZERO]);
                simd::propagate_cars(&mut s_k, &mut v_k, &mut a_k, &[self.a_no[k]]);
                (self.s_alt[k], self.v_alt[k]) = (s_k[0], v_k[0]);
            }
        }
        // Each lane's cars fill its first slots: a loop per lane, without a test per slot.
        for (l, e) in self.evidence.iter_mut().enumerate().take(m) {
            for k in 0..self.n_cars[l].min(n) {
                e.ttm_a[usize::from(self.ids[k][l])] = ttm[k].as_array()[l];
            }
        }
        // The common prediction: every car under its c = 1 acceleration.
        self.car_s[..n].copy_from_slice(&pre.car_s[..n]);
        self.car_v[..n].copy_from_slice(&pre.car_v[..n]);
        self.car_id[..n].copy_from_slice(&pre.car_id[..n]);
        let (broken, close) = simd::propagate_and_check(
            &mut self.car_s[..n],
            &mut self.car_v[..n],
            &mut self.car_a[..n],
            &self.a_yes[..n],
            pre.n_cars,
        );
        self.tie_free = !(broken | close) & ((1 << LANES) - 1);
    }

    /// The raw features (levels not observed) of the common prediction with the ego of `next`.
    fn features(&self, next: &Chunk, ties_possible: bool) -> [F; OBS_DIM] {
        let n = self.n;
        simd::features_raw::<false>(
            next.ego_main,
            next.ego_s,
            next.ego_v,
            next.ego_a,
            &self.car_s[..n],
            &self.car_v[..n],
            // not read: the levels are not observed
            &self.car_id[..n],
            &self.car_id[..n],
            ties_possible,
            false,
            &mut [F::ZERO; 4],
        )
    }

    /// The evidence of each lane's transition to `next` (the chunk after the step that
    /// `Chunk::step_lanes_observed` kept this from), whose raw features without cooperation
    /// levels are `y`.
    pub fn evidence(&mut self, next: &Chunk, y: &[F; OBS_DIM]) -> &[Evidence; LANES] {
        let sq = simd::squared_distance(y, &self.features(next, self.tie_free != (1 << LANES) - 1))
            .to_array();
        for (l, e) in self.evidence.iter_mut().enumerate() {
            e.l_yield = likelihood_of(sq[l]);
            e.l_no = [e.l_yield; MAX_CARS];
        }
        for k in (0..self.n).filter(|&k| self.differs[k] != 0) {
            // The alternative scenes of car k in every lane where it matters, in one SIMD pass:
            // the common prediction with car k moved under its no-yield acceleration (any tie
            // possible).
            let differs = self.differs[k];
            let mask = F::new(std::array::from_fn(|l| {
                f64::from_bits(if differs >> l & 1 != 0 { u64::MAX } else { 0 })
            }));
            let kept = (self.car_s[k], self.car_v[k]);
            self.car_s[k] = mask.select(self.s_alt[k], kept.0);
            self.car_v[k] = mask.select(self.v_alt[k], kept.1);
            let sq_alt = simd::squared_distance(y, &self.features(next, true)).to_array();
            (self.car_s[k], self.car_v[k]) = kept;
            for l in (0..self.m).filter(|&l| differs >> l & 1 != 0) {
                let i = usize::from(self.ids[k][l]);
                self.evidence[l].l_no[i] = likelihood_of(sq_alt[l]);
                self.evidence[l].differs[i] = true;
            }
        }
        &self.evidence
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_chunk_is_four_written_empty_lanes() {
        let mut written = Chunk {
            tie_free: 0,
            ego_s: F::splat(1.0),
            ..Chunk::default()
        };
        for l in 0..LANES {
            written.write_lane(l, &Scenario::empty());
        }
        // Debug shows every field, the sign of zero and infinities included.
        assert_eq!(format!("{:?}", Chunk::default()), format!("{written:?}"));
    }

    #[test]
    fn a_chunk_refuses_actions_outside_1_to_7_and_more_than_four() {
        // Before the check, the tables' `& 7` made 0 and 8 "keep" and 9 a hard brake.
        let cfg = ScenarioConfig::default();
        let mut chunk = Chunk::default();
        for l in 0..LANES {
            chunk.write_lane(
                l,
                &Scenario::sample(
                    &cfg,
                    &mut crate::rng::stream(1, l as u64, crate::rng::Domain::Scenario),
                ),
            );
        }
        let before = format!("{chunk:?}");
        for (actions, want) in [
            (
                &[4u8, 0, 4, 4][..],
                ChunkActionError::Invalid { lane: 1, action: 0 },
            ),
            (&[8], ChunkActionError::Invalid { lane: 0, action: 8 }),
            (&[4, 4, 9], ChunkActionError::Invalid { lane: 2, action: 9 }),
            (&[4; 5], ChunkActionError::TooMany(5)),
        ] {
            assert_eq!(chunk.step(actions, &cfg, MAX_CARS).unwrap_err(), want);
            assert_eq!(
                chunk
                    .step_with(actions, &[F::ZERO; MAX_CARS], &cfg, MAX_CARS)
                    .unwrap_err(),
                want
            );
            assert!(want.to_string().contains(&format!(
                "{}",
                match want {
                    ChunkActionError::Invalid { action, .. } => action as usize,
                    ChunkActionError::TooMany(n) => n,
                }
            )));
        }
        assert_eq!(
            format!("{chunk:?}"),
            before,
            "a refused step moved the chunk"
        );
        assert!(chunk.step(&[1, 7], &cfg, MAX_CARS).is_ok());
    }

    /// The scratch of `step_lanes_with` and `burn_in_step_with` may hold anything (the env
    /// passes one buffer from chunk to chunk): a scratch of NaNs gives the zeroed one's bits.
    #[test]
    fn the_steps_ignore_what_their_scratch_holds() {
        use rand::SeedableRng;
        let cfg = ScenarioConfig::default();
        let mut rng = crate::rng::Rng::seed_from_u64(3);
        let mut chunk = Chunk::default();
        for l in 0..LANES {
            chunk.write_lane(l, &Scenario::sample(&cfg, &mut rng));
        }
        let nan = [F::splat(f64::NAN); MAX_CARS];
        for step in 0..40u8 {
            let actions = [1 + step % 7, 1 + (step + 3) % 7, 4, 7];
            let (mut zeroed, mut dirty) = (chunk, chunk);
            let want = zeroed
                .step_lanes_with(&actions, &cfg, MAX_CARS, &mut [F::ZERO; MAX_CARS])
                .unwrap();
            let got = dirty
                .step_lanes_with(&actions, &cfg, MAX_CARS, &mut nan.clone())
                .unwrap();
            assert_eq!(got, want);
            assert_eq!(format!("{dirty:?}"), format!("{zeroed:?}"), "step {step}");
            let (mut zeroed, mut dirty) = (chunk, chunk);
            zeroed.burn_in_step_with(&cfg, MAX_CARS, &mut [F::ZERO; MAX_CARS]);
            dirty.burn_in_step_with(&cfg, MAX_CARS, &mut nan.clone());
            assert_eq!(
                format!("{dirty:?}"),
                format!("{zeroed:?}"),
                "burn-in {step}"
            );
            chunk = zeroed;
        }
    }
}
