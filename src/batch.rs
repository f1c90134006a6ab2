//! The batch engine: structure-of-arrays state of many `merge-v0` scenarios, four per `f64x4`
//! chunk (one scenario per SIMD lane), stepped by the kernels of `simd.rs`. It agrees with the
//! scalar engine (`scenario.rs`) bit for bit in state, rewards, flags and observations; resets
//! and burn-in reuse the scalar sampler, and the rare collision narrow phase runs the scalar
//! separating-axis test on the lanes whose broad phase fired. `step_chunk` allocates nothing.

use crate::action::action_map;
use crate::belief::{likelihood_of, Evidence, GUESSED_DESIRED_SPEED};
use crate::collision::vehicles_collide;
use crate::config::{ScenarioConfig, MAX_CARS};
use crate::geometry::{global_pose, Lane, ROAD_END};
use crate::geometry::{CIDM_MERGE_LANE_LENGTH, MAIN_LANE_LENGTH};
use crate::observation::OBS_DIM;
use crate::scenario::{Ego, Scenario, StepOutcome};
use crate::simd::{self, EgoX4, F, LANES};

/// Four scenarios in SIMD layout. Absent cars sit at s = +inf.
#[derive(Debug, Clone, Copy)]
pub struct Chunk {
    pub ego_s: F,
    pub ego_v: F,
    pub ego_a: F,
    /// all-ones lanes where the ego is on the main lane
    pub ego_main: F,
    pub car_s: [F; MAX_CARS],
    pub car_v: [F; MAX_CARS],
    pub car_a: [F; MAX_CARS],
    pub cooperation: [F; MAX_CARS],
    pub desired_speed: [F; MAX_CARS],
    pub t: [u32; LANES],
}

fn set_lane(x: &mut F, lane: usize, value: f64) {
    let mut a = x.to_array();
    a[lane] = value;
    *x = F::new(a);
}

fn mask_bit(x: F, lane: usize) -> bool {
    x.to_bitmask() & (1 << lane) != 0
}

impl Default for Chunk {
    fn default() -> Self {
        let mut c = Chunk {
            ego_s: F::ZERO,
            ego_v: F::ZERO,
            ego_a: F::ZERO,
            ego_main: F::ZERO,
            car_s: [F::splat(f64::INFINITY); MAX_CARS],
            car_v: [F::ZERO; MAX_CARS],
            car_a: [F::ZERO; MAX_CARS],
            cooperation: [F::ZERO; MAX_CARS],
            desired_speed: [F::ZERO; MAX_CARS],
            t: [0; LANES],
        };
        // Padding lanes hold an empty road with the ego at rest: they never end.
        for l in 0..LANES {
            c.write_lane(l, &Scenario::empty());
        }
        c
    }
}

impl Chunk {
    /// Store `sc` in `lane`.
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
        for k in 0..MAX_CARS {
            let present = k < sc.n_cars();
            set_lane(
                &mut self.car_s[k],
                lane,
                if present {
                    sc.car_s()[k]
                } else {
                    f64::INFINITY
                },
            );
            set_lane(
                &mut self.car_v[k],
                lane,
                if present { sc.car_v[k] } else { 0.0 },
            );
            set_lane(
                &mut self.car_a[k],
                lane,
                if present { sc.car_a[k] } else { 0.0 },
            );
            set_lane(
                &mut self.cooperation[k],
                lane,
                if present { sc.cooperation[k] } else { 0.0 },
            );
            set_lane(
                &mut self.desired_speed[k],
                lane,
                if present { sc.desired_speed[k] } else { 0.0 },
            );
        }
        self.t[lane] = sc.t;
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
            s: self.ego_s.to_array()[lane],
            v: self.ego_v.to_array()[lane],
            a: self.ego_a.to_array()[lane],
        };
        for k in 0..MAX_CARS {
            let s = self.car_s[k].to_array()[lane];
            if s == f64::INFINITY {
                break;
            }
            sc.push_car(
                s,
                self.car_v[k].to_array()[lane],
                self.cooperation[k].to_array()[lane],
                self.desired_speed[k].to_array()[lane],
            );
            sc.car_a[k] = self.car_a[k].to_array()[lane];
        }
        sc.t = self.t[lane];
        sc
    }

    /// One step of the four scenarios with `actions[l]` (1..=7) for lane l; lanes past
    /// `actions.len()` are padding and keep the "keep" action. Cars `0..n_max` are simulated.
    pub fn step(
        &mut self,
        actions: &[u8],
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> [StepOutcome; LANES] {
        let acc = self.accelerations(cfg, n_max);
        self.step_with(actions, &acc, cfg, n_max)
    }

    /// `step` with the cars' accelerations already computed from the current scenes (the C-IDM
    /// reads only positions and speeds, never the ego's new acceleration).
    pub fn step_with(
        &mut self,
        actions: &[u8],
        acc: &[F; MAX_CARS],
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> [StepOutcome; LANES] {
        let mut a = self.ego_a.to_array();
        for (l, &act) in actions.iter().enumerate() {
            a[l] = action_map(a[l], act);
        }
        self.ego_a = F::new(a);
        let (ds, v_new) = simd::kinematics(self.ego_v, self.ego_a);
        simd::propagate_cars(
            &mut self.car_s[..n_max],
            &mut self.car_v[..n_max],
            &mut self.car_a[..n_max],
            &acc[..n_max],
        );
        let (s_new, main_new) = simd::advance_ego(self.ego_main, self.ego_s, ds);
        self.ego_s = s_new;
        self.ego_v = v_new;
        self.ego_main = main_new;
        for t in self.t.iter_mut() {
            *t += 1;
        }
        // Collisions: SIMD broad phase, scalar narrow phase on the lanes that need it.
        let (ex, ey) = simd::ego_x(self.ego_main, self.ego_s);
        let mut hits = [0u32; MAX_CARS];
        let mut any = 0u32;
        for k in 0..n_max {
            hits[k] = simd::broad_phase_mask(ex, ey, self.car_s[k]);
            any |= hits[k];
        }
        let s_arr = self.ego_s.to_array();
        let main = self.ego_main.to_bitmask();
        let mut out = [StepOutcome::default(); LANES];
        for (l, o) in out.iter_mut().enumerate() {
            let lane = if main & (1 << l) != 0 {
                Lane::Main
            } else {
                Lane::Merge
            };
            let goal = lane == Lane::Main && s_arr[l] >= ROAD_END;
            let mut collision = false;
            if !goal && any & (1 << l) != 0 {
                let ego_pose = global_pose(lane, s_arr[l]);
                collision = (0..n_max).any(|k| {
                    hits[k] & (1 << l) != 0
                        && vehicles_collide(
                            ego_pose,
                            global_pose(Lane::Main, self.car_s[k].to_array()[l]),
                        )
                });
            }
            *o = StepOutcome::new(goal, collision, self.t[l], cfg);
        }
        out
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
        let mut roles = [F::splat(-1.0); 4];
        let rows = simd::features_raw::<INDEX>(
            self.ego_main,
            self.ego_s,
            self.ego_v,
            self.ego_a,
            &self.car_s[..n_max],
            &self.car_v[..n_max],
            &self.cooperation[..n_max],
            observe_cooperation,
            &mut roles,
        );
        (rows, roles)
    }

    /// Write the normalised observations of lanes `0..rows.len()`.
    pub fn observe(&self, observe_cooperation: bool, n_max: usize, rows: &mut [&mut [f32]]) {
        simd::normalise(&self.features_raw(observe_cooperation, n_max), rows);
    }

    /// `observe`, also returning each lane's neighbour car per role (layout order).
    pub fn observe_with_roles(
        &self,
        observe_cooperation: bool,
        n_max: usize,
        rows: &mut [&mut [f32]],
    ) -> [[Option<usize>; 4]; LANES] {
        let (raw, roles) = self.features_and_roles::<true>(observe_cooperation, n_max);
        simd::normalise(&raw, rows);
        let r: [[f64; LANES]; 4] = std::array::from_fn(|j| roles[j].to_array());
        std::array::from_fn(|l| {
            std::array::from_fn(|j| (r[j][l] >= 0.0).then_some(r[j][l] as usize))
        })
    }

    /// The C-IDM accelerations every car would take from the current scenes.
    pub fn accelerations(&self, cfg: &ScenarioConfig, n_max: usize) -> [F; MAX_CARS] {
        self.accelerations_and_idm(cfg, n_max).0
    }

    /// Number of cars in each lane.
    pub fn lane_cars(&self, n_max: usize) -> [usize; LANES] {
        let mut n = [0; LANES];
        for k in 0..n_max {
            let present = self.car_s[k].simd_lt(F::splat(f64::INFINITY)).to_bitmask();
            for (l, c) in n.iter_mut().enumerate() {
                *c += (present >> l & 1) as usize;
            }
        }
        n
    }

    /// The accelerations of `accelerations` and each car's plain IDM acceleration to its leader.
    pub fn accelerations_and_idm(
        &self,
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> ([F; MAX_CARS], [F; MAX_CARS]) {
        let (mut acc, mut idm) = ([F::ZERO; MAX_CARS], [F::ZERO; MAX_CARS]);
        simd::cidm_accelerations_and_idm(
            EgoX4 {
                s: self.ego_s,
                v: self.ego_v,
                main: self.ego_main,
            },
            &self.car_s[..n_max],
            &self.car_v[..n_max],
            &self.cooperation[..n_max],
            &self.desired_speed[..n_max],
            cfg.idm_negative_gap,
            &mut acc[..n_max],
            &mut idm[..n_max],
        );
        (acc, idm)
    }

    /// All four lanes copied out at once (one transposition per field).
    pub fn read_lanes(&self) -> [Scenario; LANES] {
        let tr = |x: &[F; MAX_CARS]| -> [[f64; LANES]; MAX_CARS] {
            std::array::from_fn(|k| x[k].to_array())
        };
        let (s, v, a, c, d) = (
            tr(&self.car_s),
            tr(&self.car_v),
            tr(&self.car_a),
            tr(&self.cooperation),
            tr(&self.desired_speed),
        );
        let (es, ev, ea) = (
            self.ego_s.to_array(),
            self.ego_v.to_array(),
            self.ego_a.to_array(),
        );
        std::array::from_fn(|l| {
            let mut sc = Scenario::empty();
            sc.ego = Ego {
                lane: if mask_bit(self.ego_main, l) {
                    Lane::Main
                } else {
                    Lane::Merge
                },
                s: es[l],
                v: ev[l],
                a: ea[l],
            };
            for k in 0..MAX_CARS {
                if s[k][l] == f64::INFINITY {
                    break;
                }
                sc.push_car(s[k][l], v[k][l], c[k][l], d[k][l]);
                sc.car_a[k] = a[k][l];
            }
            sc.t = self.t[l];
            sc
        })
    }

    /// The belief updater's evidence for the transition of each lane from `self` (the
    /// pre-step chunk) with `actions` to `next` (the chunk after the true step): the batched
    /// twin of `belief::Evidence::from_transition`. The common prediction (every car c = 1,
    /// desired speed 5) and the no-yield accelerations run in SIMD; the rare cars whose
    /// acceleration depends on their level get their alternative scene scalar.
    pub fn belief_evidence(
        &self,
        actions: &[u8],
        next: &Chunk,
        cfg: &ScenarioConfig,
        n_max: usize,
    ) -> [Evidence; LANES] {
        let mut model = *self;
        for k in 0..n_max {
            model.cooperation[k] = F::splat(1.0);
            model.desired_speed[k] = F::splat(GUESSED_DESIRED_SPEED);
        }
        // c = 0 never yields (spec 5.3 notes): the plain IDM is every car's no-yield acceleration.
        let (a_yes, a_no) = model.accelerations_and_idm(cfg, n_max);
        let mut common = model;
        common.step_with(actions, &a_yes, cfg, n_max);
        let y = next.features_raw(false, n_max);
        let sq = simd::squared_distance(&y, &common.features_raw(false, n_max)).to_array();
        let ttm_b = ((F::splat(CIDM_MERGE_LANE_LENGTH) - model.ego_s) / model.ego_v).to_array();
        let mut out: [Evidence; LANES] =
            std::array::from_fn(|l| Evidence::new(likelihood_of(sq[l]), ttm_b[l]));
        let m = actions.len();
        for k in 0..n_max {
            let (s_prev, v_prev) = (self.car_s[k].to_array(), self.car_v[k].to_array());
            let (a_n, a_y) = (a_no[k].to_array(), common.car_a[k].to_array());
            let mut differs = [false; LANES];
            for l in 0..m {
                if s_prev[l] != f64::INFINITY {
                    out[l].ttm_a[k] = (MAIN_LANE_LENGTH - s_prev[l]) / v_prev[l];
                    differs[l] = a_n[l].to_bits() != a_y[l].to_bits();
                }
            }
            if !differs.contains(&true) {
                continue;
            }
            // The alternative scenes of car k in every lane where it matters, in one SIMD pass:
            // the common prediction with car k moved under its no-yield acceleration.
            let mask = F::new(differs.map(|d| if d { f64::from_bits(u64::MAX) } else { 0.0 }));
            let mut alt = common;
            let (mut s_k, mut v_k, mut a_k) = ([self.car_s[k]], [self.car_v[k]], [F::ZERO]);
            simd::propagate_cars(&mut s_k, &mut v_k, &mut a_k, &[a_no[k]]);
            alt.car_s[k] = mask.select(s_k[0], common.car_s[k]);
            alt.car_v[k] = mask.select(v_k[0], common.car_v[k]);
            alt.car_a[k] = mask.select(a_k[0], common.car_a[k]);
            let sq_alt = simd::squared_distance(&y, &alt.features_raw(false, n_max)).to_array();
            for l in (0..m).filter(|&l| differs[l]) {
                out[l].l_no[k] = likelihood_of(sq_alt[l]);
                out[l].differs[k] = true;
            }
        }
        out
    }
}
