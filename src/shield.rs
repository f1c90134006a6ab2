//! A safety shield for any policy (the paper's Section V: "the deployment of those policies
//! would require the addition of a safety mechanism"): before each decision, the actions whose
//! look-ahead can end in a collision are masked. Two look-aheads:
//!
//! - `WorstCase` (default): the ego takes the action, then keeps one of three fallbacks (hard
//!   brake, keep, jerk +1 at every step) for the rest of `horizon` steps; every main-lane car
//!   may take any acceleration its C-IDM can produce. An action is safe when some fallback
//!   stays clear of every car's reachable interval at every step. The assumptions, stated in
//!   docs/scenario.md ("The safety shield"): the C-IDM's clamp [-2, +2] m/s² (spec 5.1), speeds
//!   never negative (spec 2.2), and no car faster than max(its speed now, the largest desired
//!   speed of the scenario's distribution), which the IDM guarantees (its free-road term is at
//!   most a_max·(1 - (v/v_des)⁴) and every other term only lowers it; one step from below
//!   v_des ≥ 4 m/s cannot pass v_des).
//! - `Reference`: the reference's unused masking (spec 3.2) with its defect fixed: one step
//!   with the ego at its new acceleration and every car at constant velocity, tested with the
//!   real collision checker (the reference called `icollision_checker`, which does not exist),
//!   intersected with the speed-limit mask v + a'·dt in [0, 15].
//!
//! When no action is safe the least unsafe is taken (the latest first possible collision) and
//! counted; the reference raised an index error there.

use crate::belief::Belief;
use crate::model::action::{action_map, action_of_index, N_ACTIONS};
use crate::model::config::{ScenarioConfig, MAX_CARS};
use crate::model::geometry::{global_pose, Lane, MAIN_LANE_LENGTH, MERGE_LANE_HEADING, WRAP_S};
use crate::model::scenario::{advance, advance_main, kinematics, Scenario, DT};
use serde::{Deserialize, Serialize};

/// The main-lane cars' acceleration bounds, m/s² (the C-IDM's clamp, spec 5.1).
pub const CAR_ACCELERATION_BOUNDS: (f64, f64) = (-2.0, 2.0);
/// The speed limit of the reference's speed mask, m/s (`main_lane_vmax`, spec 3.2).
pub const REFERENCE_SPEED_LIMIT: f64 = 15.0;
/// Fallback actions of the look-aheads, each held to the horizon: hard brake, jerk -1, keep,
/// jerk +1, release.
pub const FALLBACKS: [u8; 5] = [1, 2, 4, 6, 7];
/// Extra clearance of the interval test, m: covers the rounding of the closed-form intervals,
/// always on the cautious side.
const MARGIN: f64 = 1e-6;

/// Which look-ahead the shield runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShieldKind {
    /// k steps of the exact dynamics under three joint hypotheses on the hidden parameters
    Hypotheses,
    /// k steps, cars at any acceleration their C-IDM allows, three ego fallbacks
    WorstCase,
    /// the reference's one-step constant-velocity look-ahead and speed mask (spec 3.2), fixed
    Reference,
}

/// Shield settings; `Default` is the hypotheses look-ahead over 6 steps (3 s), narrowed by the
/// ego's filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShieldConfig {
    pub kind: ShieldKind,
    /// look-ahead of the worst case, decisions (the action's step included)
    pub horizon: u32,
    /// `Hypotheses`: a car whose level the ego's filter holds with at least `confidence` is
    /// taken at that level (the binary filter's θ, or the grid filter's posterior mean, within
    /// 1 - confidence of an end); the shield runs the default filter when the policy has none
    pub use_belief: bool,
    /// the filter's certainty that `use_belief` trusts, in (0.5, 1]
    pub confidence: f64,
}

impl Default for ShieldConfig {
    fn default() -> Self {
        ShieldConfig {
            kind: ShieldKind::Hypotheses,
            horizon: 6,
            use_belief: true,
            confidence: 0.99,
        }
    }
}

impl ShieldConfig {
    /// The look-ahead reads the ego's filter (`hypotheses` with `use_belief`).
    pub fn reads_belief(&self) -> bool {
        self.use_belief && self.kind == ShieldKind::Hypotheses
    }

    /// The horizon in 1..=40, or an error naming it.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=40).contains(&self.horizon) {
            return Err(format!(
                "shield.horizon = {}: must be in 1..=40 decisions",
                self.horizon
            ));
        }
        if !(self.confidence > 0.5 && self.confidence <= 1.0) {
            return Err(format!(
                "shield.confidence = {}: must be in (0.5, 1]",
                self.confidence
            ));
        }
        Ok(())
    }
}

/// What the look-ahead says of each action (index 0..7): `None` when it is safe, else the
/// earliest step (1-based) at which a collision is possible under its best fallback.
pub type Verdict = [Option<u32>; N_ACTIONS];

/// The look-ahead of every action from `sc`.
pub fn assess(
    sc: &Scenario,
    cfg: &ScenarioConfig,
    shield: &ShieldConfig,
    belief: Option<&Belief>,
) -> Verdict {
    match shield.kind {
        ShieldKind::Hypotheses => hypotheses(
            sc,
            cfg,
            shield.horizon,
            belief.filter(|_| shield.reads_belief()),
            shield.confidence,
        ),
        ShieldKind::WorstCase => worst_case(sc, cfg, shield.horizon),
        ShieldKind::Reference => reference(sc, cfg),
    }
}

/// The main-lane interval [lo, hi] of car centres that touch or overlap the ego at (`lane`,
/// `s`), widened by `MARGIN`; None when no car position can (the ego far up the ramp).
pub fn colliding_interval(lane: Lane, s: f64) -> Option<(f64, f64)> {
    const L: f64 = crate::model::geometry::CAR_LENGTH / 2.0;
    const W: f64 = crate::model::geometry::CAR_WIDTH / 2.0;
    match lane {
        // Two cars on one line touch at |s1 - s2| <= 4 (spec 1.4).
        Lane::Main => Some((s - 2.0 * L - MARGIN, s + 2.0 * L + MARGIN)),
        Lane::Merge => {
            // The separating-axis test with the car's centre at (x, 0) as the unknown: on each
            // of the four axes the projections overlap for x in an interval (or for all x or
            // none), and the rectangles touch where all four do.
            let (px, py, _) = global_pose(lane, s);
            let (c, sn) = crate::model::collision::cos_sin(MERGE_LANE_HEADING);
            // Projection radii: the car (heading 0) and the ego (heading θ) on each axis.
            let r_x = L + (L * c + W * sn); // axis (1, 0)
            let r_y = W + (L * sn + W * c); // axis (0, 1): independent of x
            if py.abs() > r_y + MARGIN {
                return None;
            }
            let mut lo = px - r_x;
            let mut hi = px + r_x;
            // axis (c, s): car c·x ± (L c + W s), ego (c px + s py) ± L
            let r_u = L + (L * c + W * sn);
            let u0 = c * px + sn * py;
            lo = lo.max((u0 - r_u) / c);
            hi = hi.min((u0 + r_u) / c);
            // axis (-s, c): car -s·x ± (L s + W c), ego (-s px + c py) ± W
            let r_v = W + (L * sn + W * c);
            let v0 = -sn * px + c * py;
            // |-s x - v0| <= r_v  <=>  x in [(-v0 - r_v) / s, (-v0 + r_v) / s]
            lo = lo.max((-v0 - r_v) / sn);
            hi = hi.min((-v0 + r_v) / sn);
            (lo <= hi).then_some((
                lo + MAIN_LANE_LENGTH - MARGIN,
                hi + MAIN_LANE_LENGTH + MARGIN,
            ))
        }
    }
}

/// Reachable main-lane interval of one car: its extreme positions and the speeds that got
/// there.
#[derive(Debug, Clone, Copy)]
struct Reach {
    lo_s: f64,
    lo_v: f64,
    hi_s: f64,
    hi_v: f64,
    /// the highest speed the car can have, m/s
    v_cap: f64,
    /// the car has certainly wrapped to the road start (far behind anything the ego reaches)
    gone: bool,
}

impl Reach {
    fn step(&mut self) {
        let (d_lo, v_lo) = kinematics(self.lo_v, CAR_ACCELERATION_BOUNDS.0);
        self.lo_s = advance_main(self.lo_s, d_lo);
        self.lo_v = v_lo;
        // The fastest the car can go without passing its speed cap.
        let a_hi = CAR_ACCELERATION_BOUNDS
            .1
            .min((self.v_cap - self.hi_v) / DT)
            .max(CAR_ACCELERATION_BOUNDS.0);
        let (d_hi, v_hi) = kinematics(self.hi_v, a_hi);
        self.hi_s = advance_main(self.hi_s, d_hi);
        self.hi_v = v_hi;
        // A car at s >= 148 respawns at s = 0 (spec 1.6), where the ego cannot be.
        if self.lo_s >= WRAP_S {
            self.gone = true;
        }
    }

    /// The part of the interval still on the road before the respawn line.
    fn interval(&self) -> Option<(f64, f64)> {
        (!self.gone).then_some((self.lo_s, self.hi_s.min(WRAP_S)))
    }
}

/// Earliest step (1-based) at which the ego, taking `first` then `fallback`, can touch a car,
/// or None within `horizon`.
fn first_contact(
    sc: &Scenario,
    reach0: &[Reach; MAX_CARS],
    first: u8,
    fallback: u8,
    horizon: u32,
) -> Option<u32> {
    let mut reach = *reach0;
    let reach = &mut reach[..sc.n_cars()];
    let (mut lane, mut s, mut v, mut a) = (sc.ego.lane, sc.ego.s, sc.ego.v, sc.ego.a);
    for t in 1..=horizon {
        a = action_map(a, if t == 1 { first } else { fallback });
        let (ds, v_new) = kinematics(v, a);
        (lane, s) = advance(lane, s, ds);
        v = v_new;
        for r in reach.iter_mut() {
            r.step();
        }
        if lane == Lane::Main && s >= crate::model::geometry::ROAD_END {
            // The goal ends the episode before any later step (and is checked first, spec 4).
            return None;
        }
        if let Some((c_lo, c_hi)) = colliding_interval(lane, s) {
            if reach
                .iter()
                .filter_map(Reach::interval)
                .any(|(lo, hi)| lo <= c_hi && c_lo <= hi)
            {
                return Some(t);
            }
        }
    }
    None
}

fn worst_case(sc: &Scenario, cfg: &ScenarioConfig, horizon: u32) -> Verdict {
    let n = sc.n_cars();
    let v_des_max = cfg.desired_speed.max();
    let mut reach = [Reach {
        lo_s: 0.0,
        lo_v: 0.0,
        hi_s: 0.0,
        hi_v: 0.0,
        v_cap: 0.0,
        gone: false,
    }; MAX_CARS];
    for k in 0..n {
        let (s, v) = (sc.car_s()[k], sc.car_v[k]);
        reach[k] = Reach {
            lo_s: s,
            lo_v: v,
            hi_s: s,
            hi_v: v,
            v_cap: v.max(v_des_max),
            gone: false,
        };
    }
    verdict_over_fallbacks(|first, f| first_contact(sc, &reach, first, f, horizon))
}

/// The verdict from `contact(action, fallback)`, the earliest possible collision of the action
/// then the fallback: an action is safe when some fallback never collides, else its first
/// possible collision is the latest over the fallbacks.
fn verdict_over_fallbacks(mut contact: impl FnMut(u8, u8) -> Option<u32>) -> Verdict {
    let mut out: Verdict = [None; N_ACTIONS];
    for (i, o) in out.iter_mut().enumerate() {
        let mut latest = Some(0);
        for &f in &FALLBACKS {
            match contact(action_of_index(i), f) {
                None => {
                    latest = None;
                    break;
                }
                Some(t) => latest = latest.map(|l: u32| l.max(t)),
            }
        }
        *o = latest;
    }
    out
}

/// The three joint hypotheses of `ShieldKind::Hypotheses`: `sc` with every car's hidden
/// cooperation level and desired speed set to (aggressive, timid, split worst for the ego).
pub fn hypotheses_of(
    sc: &Scenario,
    cfg: &ScenarioConfig,
    belief: Option<&Belief>,
    confidence: f64,
) -> [Scenario; 3] {
    let (c_lo, c_hi) = cfg.cooperation.range();
    let (v_lo, v_hi) = (cfg.desired_speed.min(), cfg.desired_speed.max());
    // The ego's position on the main lane's axis, as the C-IDM projects it (spec 1.2 (2)).
    let ego_s = match sc.ego.lane {
        Lane::Main => sc.ego.s,
        Lane::Merge => MAIN_LANE_LENGTH - (crate::model::geometry::MERGE_LANE_LENGTH - sc.ego.s),
    };
    let mut out = [*sc; 3];
    for k in 0..sc.n_cars() {
        // A level the filter is sure of is taken as known; otherwise the range's ends.
        let known = belief.and_then(|b| {
            let p = b.estimate(k);
            if p >= confidence {
                Some(c_hi)
            } else if p <= 1.0 - confidence {
                Some(c_lo)
            } else {
                None
            }
        });
        let (lo, hi) = known.map_or((c_lo, c_hi), |c| (c, c));
        out[0].cooperation[k] = lo;
        out[0].desired_speed[k] = v_hi;
        out[1].cooperation[k] = hi;
        out[1].desired_speed[k] = v_lo;
        let behind = sc.car_s()[k] < ego_s;
        out[2].cooperation[k] = if behind { lo } else { hi };
        out[2].desired_speed[k] = if behind { v_hi } else { v_lo };
    }
    out
}

fn hypotheses(
    sc: &Scenario,
    cfg: &ScenarioConfig,
    horizon: u32,
    belief: Option<&Belief>,
    confidence: f64,
) -> Verdict {
    let hyps = hypotheses_of(sc, cfg, belief, confidence);
    verdict_over_fallbacks(|first, f| {
        // The earliest contact over the hypotheses.
        let mut contact: Option<u32> = None;
        for h in &hyps {
            let mut s = *h;
            for t in 1..=horizon {
                let o = s.step(if t == 1 { first } else { f }, cfg);
                if o.collision {
                    contact = Some(contact.map_or(t, |c| c.min(t)));
                    break;
                }
                if o.goal {
                    break;
                }
            }
        }
        contact
    })
}

fn reference(sc: &Scenario, _cfg: &ScenarioConfig) -> Verdict {
    let mut out: Verdict = [None; N_ACTIONS];
    for (i, o) in out.iter_mut().enumerate() {
        let a = action_map(sc.ego.a, action_of_index(i));
        let v_next = sc.ego.v + a * DT;
        let speed_ok = (0.0..=REFERENCE_SPEED_LIMIT).contains(&v_next);
        // ADM's propagation: constant acceleration for the ego with no clamp of the
        // displacement, constant velocity for every car.
        let mut next = *sc;
        let (lane, s) = advance(sc.ego.lane, sc.ego.s, sc.ego.v * DT + 0.5 * a * DT * DT);
        next.ego.lane = lane;
        next.ego.s = s;
        for k in 0..sc.n_cars() {
            let s_k = advance_main(sc.car_s()[k], sc.car_v[k] * DT);
            next.set_car_s(k, s_k);
        }
        if !speed_ok || next.ego_collides() {
            *o = Some(1);
        }
    }
    out
}

/// What the shield did at one decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// the policy's action was safe
    Kept,
    /// the policy's action was unsafe and a safe one replaced it
    Replaced,
    /// no action was safe: the least unsafe was taken
    NoneSafe,
}

/// The action to take (index 0..7) given the policy's `proposed` one, its Q-values when it has
/// them, and the verdict: the proposal when safe; else the safe action of highest Q (a
/// network), or the safe action whose new acceleration is nearest the proposal's (any other
/// policy), first on ties; else the action whose first possible contact is latest, ties broken
/// the same way.
pub fn choose(
    proposed: usize,
    q: Option<&[f64]>,
    previous_acceleration: f64,
    verdict: &Verdict,
) -> (usize, Decision) {
    if verdict[proposed].is_none() {
        return (proposed, Decision::Kept);
    }
    let target = action_map(previous_acceleration, action_of_index(proposed));
    // Higher is better: (safety rank, preference).
    let rank = |i: usize| -> (u32, f64) {
        let safety = verdict[i].map_or(u32::MAX, |t| t);
        let preference = match q {
            Some(q) => q[i],
            None => -(action_map(previous_acceleration, action_of_index(i)) - target).abs(),
        };
        (safety, preference)
    };
    let mut best = 0;
    let mut best_rank = rank(0);
    for i in 1..N_ACTIONS {
        let r = rank(i);
        if r.0 > best_rank.0 || (r.0 == best_rank.0 && r.1 > best_rank.1) {
            best = i;
            best_rank = r;
        }
    }
    let decision = if verdict[best].is_none() {
        Decision::Replaced
    } else {
        Decision::NoneSafe
    };
    (best, decision)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::collision::vehicles_collide;

    #[test]
    fn the_colliding_interval_is_the_collision_checker() {
        // On a grid of ego positions near the merge point, a car just inside the interval
        // collides and one just outside does not (the margin aside).
        for lane in [Lane::Merge, Lane::Main] {
            for i in 0..=400 {
                let s = match lane {
                    Lane::Merge => 30.0 + i as f64 * 0.05,
                    Lane::Main => 100.0 + i as f64 * 0.1,
                };
                let ego = global_pose(lane, s);
                let hit = |c: f64| vehicles_collide(ego, global_pose(Lane::Main, c));
                match colliding_interval(lane, s) {
                    None => {
                        for j in 0..=300 {
                            assert!(!hit(80.0 + j as f64 * 0.1), "{lane:?} {s}");
                        }
                    }
                    Some((lo, hi)) => {
                        assert!(hi - lo > 2.0 * MARGIN, "{lane:?} {s}");
                        for c in [lo + 2.0 * MARGIN, (lo + hi) / 2.0, hi - 2.0 * MARGIN] {
                            assert!(hit(c), "{lane:?} {s}: car at {c} in [{lo}, {hi}]");
                        }
                        for c in [lo - 1e-3, hi + 1e-3] {
                            assert!(!hit(c), "{lane:?} {s}: car at {c} outside [{lo}, {hi}]");
                        }
                    }
                }
            }
        }
        // Spec 1.4's table: an ego 5 m before the merge point touches a car at s = 96.
        let s = crate::model::geometry::MERGE_LANE_LENGTH - 5.0;
        let (lo, hi) = colliding_interval(Lane::Merge, s).unwrap();
        assert!(lo < 96.0 && 96.0 < hi, "[{lo}, {hi}]");
    }
}
