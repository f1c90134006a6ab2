//! The batch engine: structure-of-arrays state of many `merge-v0` scenarios, four per `f64x4`
//! chunk (one scenario per SIMD lane), stepped by the kernels of `simd.rs`. It agrees with the
//! scalar engine (`scenario.rs`) bit for bit in state, rewards, flags and observations; resets
//! and burn-in reuse the scalar sampler, and the rare collision narrow phase runs the scalar
//! separating-axis test on the lanes whose broad phase fired. `step_chunk` allocates nothing.

use crate::action::action_map;
use crate::collision::vehicles_collide;
use crate::config::{ScenarioConfig, MAX_CARS};
use crate::geometry::{global_pose, Lane, ROAD_END};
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
            let present = k < sc.n_cars;
            set_lane(
                &mut self.car_s[k],
                lane,
                if present { sc.car_s[k] } else { f64::INFINITY },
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
        let mut a = self.ego_a.to_array();
        for (l, &act) in actions.iter().enumerate() {
            a[l] = action_map(a[l], act);
        }
        self.ego_a = F::new(a);
        let ego = EgoX4 {
            s: self.ego_s,
            v: self.ego_v,
            main: self.ego_main,
        };
        let mut acc = [F::ZERO; MAX_CARS];
        simd::cidm_accelerations(
            ego,
            &self.car_s[..n_max],
            &self.car_v[..n_max],
            &self.cooperation[..n_max],
            &self.desired_speed[..n_max],
            cfg.idm_negative_gap,
            &mut acc[..n_max],
        );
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
            *o = StepOutcome {
                reward: if goal {
                    cfg.goal_reward
                } else if collision {
                    cfg.collision_reward
                } else {
                    0.0
                },
                terminated: goal || collision,
                truncated: self.t[l] >= cfg.time_limit,
                collision,
                goal,
            };
        }
        out
    }

    /// Write the normalised observations of lanes `0..rows.len()`.
    pub fn observe(&self, observe_cooperation: bool, n_max: usize, rows: &mut [&mut [f32]]) {
        simd::observe(
            self.ego_main,
            self.ego_s,
            self.ego_v,
            self.ego_a,
            &self.car_s[..n_max],
            &self.car_v[..n_max],
            &self.cooperation[..n_max],
            observe_cooperation,
            rows,
        );
    }
}
