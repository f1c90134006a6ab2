//! The invariants of a vectorized env after every step (issue 34's soak): what `merge-v0`
//! guarantees by construction (spec 1.6, 2.2-2.4, 4, 6.2), checked on the engine's own state
//! and on the step's columns, so that a long run of either engine can show it never broke
//! them. Nothing here changes the env; a check reads the state the env holds after a step and
//! the state it held after the step before.
//!
//! Per env and step:
//! - the observation row is finite and inside `ObsBounds` (the Gymnasium space's box);
//! - the flags agree: `terminated` is `goal | collision` (never both), `timeout` is `truncated`,
//!   the episode length is at most the time limit and `truncated` is set exactly when it equals
//!   it (so `terminated` and `truncated` are both set only in a limit step that also ends in a
//!   collision or at the goal, as Gymnasium's `TimeLimit` sets them), the reward is the one the
//!   flags give, the return is finite;
//! - the state: the episode clock counts 1, 2, ... from a fresh episode (t = 0, the car count in
//!   `min_cars..=max_cars`, the ego at the ramp's start at its initial speed, acceleration 0); in an
//!   episode the car count never changes; speeds are finite and never negative; a car's speed
//!   changes by at most `MAX_DECELERATION · dt` down and its acceleration, `MAX_ACCELERATION ·
//!   dt` up, and never rises above its desired speed plus one step of acceleration unless it
//!   was above it already (the IDM pushes it back, spec 2.2); accelerations within the clamps
//!   (cars [-2, 2], ego [-4, 3.5] m/s², spec 2.4); cars move forward along the ring by at most
//!   one step's distance plus the wrap tolerance (spec 1.6); the ego never leaves the main lane
//!   for the ramp, never moves backwards, and stays on its lane's span;
//! - the batch engine's layout: slots `0..n` hold a permutation of the car ids in road order
//!   (one descent at most, the ring's seam), the other slots are absent (s = id = +inf).

use super::{State, StepBatch, VecEnv};
use crate::engine::batch::Chunk;
use crate::engine::simd::{F, LANES};
use crate::model::action::{EGO_MAX_ACCELERATION, EGO_MAX_DECELERATION};
use crate::model::cidm::{MAX_ACCELERATION, MAX_DECELERATION};
use crate::model::config::{ScenarioConfig, MAX_CARS};
use crate::model::geometry::{MERGE_LANE_LENGTH, RING_LENGTH, ROAD_END, WRAP_AROUND_TOL};
use crate::model::observation::{ObsBounds, OBS_DIM};
use crate::model::scenario::{Scenario, StepOutcome, DT};

/// Slack of the comparisons of recomputed bounds, m or m/s (the bounds are sums of a few
/// products, the states exact model values).
const EPS: f64 = 1e-9;

/// A broken invariant: which env, at which vector step since the audit began, and what.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("env {env}, step {step}: {what}")]
pub struct Violation {
    pub env: usize,
    pub step: u64,
    pub what: String,
}

/// One env's state as the checks read it: the ego, and the cars by slot (the batch engine's
/// road order; the scalar engine's id order), with each slot's car id.
trait Lane {
    fn t(&self) -> u32;
    fn n(&self) -> usize;
    fn ego(&self) -> (bool, f64, f64, f64);
    /// (s, v, a, desired speed, id) of the car in slot `k < n()`
    fn car(&self, k: usize) -> (f64, f64, f64, f64, usize);
    /// The slot layout's own invariants (the batch engine's); `Err` names the broken one.
    fn layout(&self) -> Result<(), String> {
        Ok(())
    }
}

struct ChunkLane<'a>(&'a Chunk, usize);

impl Lane for ChunkLane<'_> {
    fn t(&self) -> u32 {
        self.0.t[self.1]
    }
    fn n(&self) -> usize {
        self.0.lane_cars()[self.1]
    }
    fn ego(&self) -> (bool, f64, f64, f64) {
        let (c, l) = (self.0, self.1);
        (
            c.ego_main.to_bitmask() >> l & 1 != 0,
            c.ego_s.as_array()[l],
            c.ego_v.as_array()[l],
            c.ego_a.as_array()[l],
        )
    }
    #[inline(always)]
    fn car(&self, k: usize) -> (f64, f64, f64, f64, usize) {
        let (c, l) = (self.0, self.1);
        (
            c.car_s()[k].as_array()[l],
            c.car_v()[k].as_array()[l],
            c.car_a()[k].as_array()[l],
            c.desired_speed()[k].as_array()[l],
            c.car_id()[k].as_array()[l] as usize,
        )
    }
    /// Slots `0..n` hold a permutation of the ids in road order (one descent at most, the
    /// ring's seam); the others are absent (s = id = +inf).
    fn layout(&self) -> Result<(), String> {
        let (c, l, n) = (self.0, self.1, self.n());
        if n > MAX_CARS {
            return Err(format!("{n} cars in a lane of {MAX_CARS} slots"));
        }
        let (mut seen, mut descents) = (0u32, 0);
        for k in 0..MAX_CARS {
            let (s, id) = (c.car_s()[k].as_array()[l], c.car_id()[k].as_array()[l]);
            if k >= n {
                if s != f64::INFINITY || id != f64::INFINITY {
                    return Err(format!(
                        "slot {k} past the {n} cars holds s = {s}, id = {id}"
                    ));
                }
                continue;
            }
            if !(id >= 0.0 && id < n as f64 && id.fract() == 0.0) || seen >> id as u32 & 1 != 0 {
                return Err(format!(
                    "slot {k} holds id {id}: the {n} ids are not a permutation"
                ));
            }
            seen |= 1 << id as u32;
            let next = c.car_s()[if k + 1 == n { 0 } else { k + 1 }].as_array()[l];
            descents += (next < s) as u32;
        }
        if descents > 1 {
            return Err(format!(
                "the cars' slots are not in road order ({descents} descents)"
            ));
        }
        Ok(())
    }
}

impl Lane for Scenario {
    fn t(&self) -> u32 {
        self.t
    }
    fn n(&self) -> usize {
        self.n_cars()
    }
    fn ego(&self) -> (bool, f64, f64, f64) {
        (
            self.ego.lane == crate::model::geometry::Lane::Main,
            self.ego.s,
            self.ego.v,
            self.ego.a,
        )
    }
    #[inline(always)]
    fn car(&self, k: usize) -> (f64, f64, f64, f64, usize) {
        (
            self.car_s()[k],
            self.car_v[k],
            self.car_a[k],
            self.desired_speed[k],
            k,
        )
    }
}

/// What the checks keep of an env's state for the next step: the ego, and each car's position
/// and speed by slot, with the slots' ids packed four bits each (a car passing another reorders
/// the batch engine's slots, rarely; then the cars are matched by id).
#[derive(Debug, Clone, Copy)]
struct Kept {
    t: u32,
    n: usize,
    ids: u64,
    ego_main: bool,
    ego_s: f64,
    ego_v: f64,
    car_s: [f64; MAX_CARS],
    car_v: [f64; MAX_CARS],
}

impl Kept {
    const EMPTY: Kept = Kept {
        t: 0,
        n: 0,
        ids: 0,
        ego_main: false,
        ego_s: 0.0,
        ego_v: 0.0,
        car_s: [0.0; MAX_CARS],
        car_v: [0.0; MAX_CARS],
    };

    fn keep(&mut self, x: &impl Lane) {
        let (main, s, v, _) = x.ego();
        self.t = x.t();
        self.n = x.n();
        self.ego_main = main;
        self.ego_s = s;
        self.ego_v = v;
        let mut ids = 0u64;
        for k in 0..self.n {
            let (s, v, _, _, id) = x.car(k);
            self.car_s[k] = s;
            self.car_v[k] = v;
            ids |= (id as u64 & 15) << (4 * k);
        }
        self.ids = ids;
    }

    /// The slot that held car `id`.
    fn slot_of(&self, id: usize) -> usize {
        (0..self.n)
            .find(|&k| (self.ids >> (4 * k) & 15) as usize == id)
            .unwrap_or(0)
    }
}

/// What the audit keeps of a chunk after a step: the vector path's previous state.
#[derive(Debug, Clone, Copy)]
struct KeptChunk {
    t: [u32; LANES],
    ego_main: F,
    ego_s: F,
    ego_v: F,
    car_s: [F; MAX_CARS],
    car_v: [F; MAX_CARS],
    car_id: [F; MAX_CARS],
}

impl KeptChunk {
    fn of(c: &Chunk) -> Self {
        KeptChunk {
            t: c.t,
            ego_main: c.ego_main,
            ego_s: c.ego_s,
            ego_v: c.ego_v,
            car_s: *c.car_s(),
            car_v: *c.car_v(),
            car_id: *c.car_id(),
        }
    }

    /// Lane `l` as the per-lane checks keep it.
    fn lane(&self, l: usize) -> Kept {
        let mut k = Kept::EMPTY;
        k.t = self.t[l];
        k.ego_main = self.ego_main.to_bitmask() >> l & 1 != 0;
        k.ego_s = self.ego_s.as_array()[l];
        k.ego_v = self.ego_v.as_array()[l];
        while k.n < MAX_CARS && self.car_s[k.n].as_array()[l] < f64::INFINITY {
            let j = k.n;
            k.car_s[j] = self.car_s[j].as_array()[l];
            k.car_v[j] = self.car_v[j].as_array()[l];
            k.ids |= (self.car_id[j].as_array()[l] as u64 & 15) << (4 * j);
            k.n += 1;
        }
        k
    }
}

/// The lanes (bitmask) of chunk `c` whose step from `q` passes every state check of a step in
/// an episode, tested four lanes at a time: lanes whose clock moved by one and whose slots hold
/// the ids they held (fresh episodes and reordered slots take the per-lane path, as does any
/// lane that fails here; that path is the twin, and names what broke).
fn chunk_moved_ok(c: &Chunk, q: &KeptChunk) -> u32 {
    let sp = F::splat;
    let (zero, inf) = (sp(0.0), sp(f64::INFINITY));
    let mut moved = 0;
    for l in 0..LANES {
        moved |= ((c.t[l] != 0 && c.t[l] == q.t[l].wrapping_add(1)) as u32) << l;
    }
    if moved == 0 {
        return 0;
    }
    let (s, v, a, vd, id) = (
        c.car_s(),
        c.car_v(),
        c.car_a(),
        c.desired_speed(),
        c.car_id(),
    );
    let mut ok = zero.simd_eq(zero);
    let mut falls = zero;
    for k in 0..MAX_CARS {
        let present = s[k].simd_lt(inf);
        let (s0, v0) = (q.car_s[k], q.car_v[k]);
        let low = (v0 - sp(MAX_DECELERATION * DT)).max(zero) - sp(EPS);
        let high = v0.max(vd[k] + sp(MAX_ACCELERATION * DT)) + sp(EPS);
        let d = s[k] - s0;
        let ds = d.simd_lt(zero).select(d + sp(RING_LENGTH), d);
        let most = v0 * sp(DT) + sp(0.5 * MAX_ACCELERATION * DT * DT + WRAP_AROUND_TOL + EPS);
        let car_ok = s[k].simd_ge(zero)
            & s[k].simd_le(sp(ROAD_END))
            & v[k].simd_ge(low)
            & v[k].simd_le(high)
            & a[k].simd_ge(sp(-MAX_DECELERATION))
            & a[k].simd_le(sp(MAX_ACCELERATION))
            & ds.simd_le(most);
        let absent_ok = s[k].simd_eq(inf) & id[k].simd_eq(inf);
        ok &= id[k].simd_eq(q.car_id[k]) & present.select(car_ok, absent_ok);
        let next = match s.get(k + 1) {
            Some(n) => n.simd_eq(inf).select(s[0], *n),
            None => s[0],
        };
        falls += (present & next.simd_lt(s[k])) & sp(1.0);
    }
    ok &= falls.simd_le(sp(1.0));
    let (main, es, ev, ea) = (c.ego_main, c.ego_s, c.ego_v, c.ego_a);
    let low = (q.ego_v + sp(EGO_MAX_DECELERATION * DT)).max(zero) - sp(EPS);
    let high = q.ego_v + sp(EGO_MAX_ACCELERATION * DT + EPS);
    let on_span = main.select(
        es.simd_ge(sp(100.0)) & es.simd_le(sp(ROAD_END)),
        es.simd_ge(zero) & es.simd_le(sp(MERGE_LANE_LENGTH)),
    );
    ok &= ea.simd_ge(sp(EGO_MAX_DECELERATION))
        & ea.simd_le(sp(EGO_MAX_ACCELERATION))
        & ev.simd_ge(low)
        & ev.simd_le(high)
        & on_span;
    let mut lanes = ok.to_bitmask() & moved;
    // The ego never leaves the main lane, and on one lane never moves back.
    lanes &= !(q.ego_main.to_bitmask() & !main.to_bitmask());
    let back = es.simd_lt(q.ego_s).to_bitmask() & !(main.to_bitmask() ^ q.ego_main.to_bitmask());
    lanes & !back
}

/// The audit of one `VecEnv`: what it keeps of each env's state after the last checked step,
/// and the count of steps.
#[derive(Debug, Clone)]
pub struct Audit {
    /// the scalar engine's envs
    prev: Vec<Kept>,
    /// the batch engine's chunks
    chunks: Vec<KeptChunk>,
    bounds: ObsBounds,
    steps: u64,
}

impl Audit {
    /// Start auditing `env` from its current state (after a reset). The state itself is checked
    /// as every later fresh episode is, and the observations of `out` (the reset's) against the
    /// bounds.
    pub fn new(env: &VecEnv, out: &StepBatch) -> Result<Self, Violation> {
        let mut a = Audit {
            prev: Vec::new(),
            chunks: Vec::new(),
            bounds: ObsBounds::of(env.config()),
            steps: 0,
        };
        match &env.state {
            State::Scalar(slots) => a.prev = vec![Kept::EMPTY; slots.len()],
            State::Batch(chunks) => {
                a.chunks = chunks.iter().map(|c| KeptChunk::of(&c.chunk)).collect()
            }
        }
        a.each(env, out, true)?;
        Ok(a)
    }

    /// Vector steps checked so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Check the step that `env` just took, whose columns are `out`.
    pub fn check_step(&mut self, env: &VecEnv, out: &StepBatch) -> Result<(), Violation> {
        self.steps += 1;
        self.each(env, out, false)
    }

    fn each(&mut self, env: &VecEnv, out: &StepBatch, reset: bool) -> Result<(), Violation> {
        let n = env.n_envs();
        match &env.state {
            State::Scalar(slots) => {
                for (i, slot) in slots.iter().enumerate() {
                    let q = self.prev[i];
                    self.env(env, out, i, &slot.sc, &q, reset)?;
                    self.prev[i].keep(&slot.sc);
                }
            }
            State::Batch(chunks) => {
                for (u, bc) in chunks.iter().enumerate() {
                    let c = &bc.chunk;
                    let q = self.chunks[u];
                    let fast = if reset { 0 } else { chunk_moved_ok(c, &q) };
                    for l in 0..LANES.min(n - u * LANES) {
                        let i = u * LANES + l;
                        if fast >> l & 1 != 0 {
                            self.obs(i, out.obs_row(i))?;
                            self.columns(i, out, env.config())?;
                        } else {
                            self.env(env, out, i, &ChunkLane(c, l), &q.lane(l), reset)?;
                        }
                    }
                    self.chunks[u] = KeptChunk::of(c);
                }
            }
        }
        Ok(())
    }

    /// Every check of env `i`, one lane at a time, from the kept state `q`.
    fn env(
        &self,
        env: &VecEnv,
        out: &StepBatch,
        i: usize,
        x: &impl Lane,
        q: &Kept,
        reset: bool,
    ) -> Result<(), Violation> {
        self.obs(i, out.obs_row(i))?;
        if !reset {
            self.columns(i, out, env.config())?;
        }
        self.state(env, i, x, q, reset)
    }

    /// The state checks of env `i` (the twin of `chunk_moved_ok` for the batch engine).
    fn state(
        &self,
        env: &VecEnv,
        i: usize,
        x: &impl Lane,
        q: &Kept,
        reset: bool,
    ) -> Result<(), Violation> {
        let cfg = env.config();
        x.layout().map_err(|what| self.violation(i, what))?;
        let t = x.t();
        if reset || t == 0 {
            self.fresh(i, x, cfg)?;
        } else if t == q.t + 1 {
            self.moved(i, q, x)?;
        } else if !(t == q.t && env.is_done(i)) {
            return Err(self.violation(i, format!("episode clock went from {} to {t}", q.t)));
        }
        Ok(())
    }

    fn violation(&self, env: usize, what: String) -> Violation {
        Violation {
            env,
            step: self.steps,
            what,
        }
    }

    #[inline(always)]
    fn fail(&self, env: usize, ok: bool, what: impl FnOnce() -> String) -> Result<(), Violation> {
        if ok {
            Ok(())
        } else {
            Err(self.violation(env, what()))
        }
    }

    fn obs(&self, i: usize, row: &[f32]) -> Result<(), Violation> {
        // One branch-free pass; the search for the slot only on failure.
        let ok = row
            .iter()
            .zip(self.bounds.low.iter().zip(&self.bounds.high))
            .fold(true, |ok, (&x, (&lo, &hi))| ok & (lo <= x) & (x <= hi));
        if ok {
            return Ok(());
        }
        for (j, &x) in row.iter().enumerate().take(OBS_DIM) {
            let (lo, hi) = (self.bounds.low[j], self.bounds.high[j]);
            self.fail(i, lo <= x && x <= hi, || {
                format!("observation {j} = {x} outside [{lo}, {hi}]")
            })?;
        }
        Ok(())
    }

    fn columns(&self, i: usize, out: &StepBatch, cfg: &ScenarioConfig) -> Result<(), Violation> {
        let (te, tr) = (out.terminated[i], out.truncated[i]);
        let (col, goal) = (out.collision[i], out.goal[i]);
        let len = out.episode_length[i];
        self.fail(i, !(col && goal), || "collision and goal both set".into())?;
        self.fail(i, te == (col || goal), || {
            format!("terminated = {te} but collision = {col}, goal = {goal}")
        })?;
        self.fail(i, out.timeout[i] == tr, || {
            "timeout differs from truncated".into()
        })?;
        self.fail(i, len <= cfg.time_limit, || {
            format!(
                "episode length {len} above the time limit {}",
                cfg.time_limit
            )
        })?;
        // Truncated exactly at the time limit, and so both flags only there: a collision or the
        // goal in the limit's step is terminated and truncated at once (Gymnasium's TimeLimit;
        // the conventions: "both can be true in one step"; the paper's metrics count such an
        // episode a time-out too, spec 11.4).
        self.fail(i, tr == (len == cfg.time_limit), || {
            format!(
                "truncated = {tr} at step {len}, the time limit is {}",
                cfg.time_limit
            )
        })?;
        let want = StepOutcome::from_flags(goal, col, tr, cfg).reward as f32;
        self.fail(i, out.reward[i] == want, || {
            format!("reward {} where the flags give {want}", out.reward[i])
        })?;
        self.fail(i, out.episode_return[i].is_finite(), || {
            format!("episode return {}", out.episode_return[i])
        })
    }

    /// A fresh episode after its burn-in.
    fn fresh(&self, i: usize, x: &impl Lane, cfg: &ScenarioConfig) -> Result<(), Violation> {
        let n = x.n();
        self.fail(i, (cfg.min_cars..=cfg.max_cars).contains(&n), || {
            format!(
                "{n} cars, the config draws {}..={}",
                cfg.min_cars, cfg.max_cars
            )
        })?;
        let (main, s, v, a) = x.ego();
        self.fail(
            i,
            !main && s == 0.0 && a == 0.0 && v == cfg.ego_initial_speed,
            || format!("a fresh episode's ego is at s = {s} (main lane: {main}), v = {v}, a = {a}"),
        )?;
        for k in 0..n {
            self.car(i, x, k)?;
        }
        Ok(())
    }

    /// The car in slot `k`'s own bounds.
    #[inline(always)]
    fn car(&self, i: usize, x: &impl Lane, k: usize) -> Result<(), Violation> {
        let (s, v, a, _, id) = x.car(k);
        let ok = (0.0..=ROAD_END).contains(&s)
            & (0.0..f64::INFINITY).contains(&v)
            & (-MAX_DECELERATION..=MAX_ACCELERATION).contains(&a);
        self.fail(i, ok, || format!("car {id} at s = {s}, v = {v}, a = {a}"))
    }

    /// One step of an episode from `q` to `x`.
    fn moved(&self, i: usize, q: &Kept, x: &impl Lane) -> Result<(), Violation> {
        let n = x.n();
        self.fail(i, n == q.n, || {
            format!("car count went from {} to {n}", q.n)
        })?;
        let mut ids = 0u64;
        for k in 0..n {
            ids |= (x.car(k).4 as u64 & 15) << (4 * k);
        }
        for k in 0..n {
            self.car(i, x, k)?;
            let (s1, v1, _, v_des, id) = x.car(k);
            let p = if ids == q.ids { k } else { q.slot_of(id) };
            let (s0, v0) = (q.car_s[p], q.car_v[p]);
            let low = (v0 - MAX_DECELERATION * DT).max(0.0) - EPS;
            let high = v0.max(v_des + MAX_ACCELERATION * DT) + EPS;
            self.fail(i, low <= v1 && v1 <= high, || {
                format!("car {id} speed went from {v0} to {v1} (desired {v_des}): outside [{low}, {high}]")
            })?;
            let ds = if s1 >= s0 {
                s1 - s0
            } else {
                s1 - s0 + RING_LENGTH
            };
            let most = v0 * DT + 0.5 * MAX_ACCELERATION * DT * DT + WRAP_AROUND_TOL + EPS;
            self.fail(i, ds <= most, || {
                format!("car {id} moved {ds} m along the ring from s = {s0} (at most {most})")
            })?;
        }
        let (main, s, v1, a) = x.ego();
        let v0 = q.ego_v;
        self.fail(
            i,
            (EGO_MAX_DECELERATION..=EGO_MAX_ACCELERATION).contains(&a),
            || format!("ego acceleration {a}"),
        )?;
        let low = (v0 + EGO_MAX_DECELERATION * DT).max(0.0) - EPS;
        let high = v0 + EGO_MAX_ACCELERATION * DT + EPS;
        self.fail(i, low <= v1 && v1 <= high, || {
            format!("ego speed went from {v0} to {v1}: outside [{low}, {high}]")
        })?;
        self.fail(i, q.ego_main <= main, || {
            "the ego went back to the ramp".into()
        })?;
        self.fail(i, q.ego_main != main || s >= q.ego_s, || {
            format!("the ego moved back from s = {} to {s}", q.ego_s)
        })?;
        let span = if main {
            100.0..=ROAD_END
        } else {
            0.0..=MERGE_LANE_LENGTH
        };
        self.fail(i, span.contains(&s), || {
            format!("ego at s = {s} (main lane: {main})")
        })
    }
}

/// How two scenarios differ, bit for bit (the first difference found), or `None`.
pub fn same_state(a: &Scenario, b: &Scenario) -> Option<String> {
    if a.ego != b.ego {
        return Some(format!("ego {:?} against {:?}", a.ego, b.ego));
    }
    if (a.t, a.n_cars()) != (b.t, b.n_cars()) {
        return Some(format!(
            "(t, cars) ({}, {}) against ({}, {})",
            a.t,
            a.n_cars(),
            b.t,
            b.n_cars()
        ));
    }
    let cols = |x: &Scenario| [*x.car_s(), x.car_v, x.car_a, x.cooperation, x.desired_speed];
    const NAMES: [&str; 5] = ["s", "v", "a", "cooperation", "desired speed"];
    for (c, (x, y)) in cols(a).iter().zip(cols(b).iter()).enumerate() {
        for k in 0..a.n_cars() {
            if x[k].to_bits() != y[k].to_bits() {
                return Some(format!("car {k} {} {} against {}", NAMES[c], x[k], y[k]));
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::par::Par;
    use crate::rng::{stream, Domain};
    use crate::vecenv::{Autoreset, Engine};
    use rand::RngExt;

    /// The vector path (`chunk_moved_ok`) and its per-lane twin agree: a lane the vector path
    /// passes passes the per-lane checks, and a lane in an episode with unchanged slots that
    /// passes the per-lane checks passes the vector path, over real steps and over random
    /// breaks of them (speeds, positions, the ego).
    #[test]
    fn the_vector_checks_agree_with_the_per_lane_checks() {
        let n = 16;
        let mut env = VecEnv::new(
            ScenarioConfig::default(),
            n,
            Engine::Batch,
            Autoreset::NextStep,
            Par::Seq,
        )
        .unwrap();
        let mut out = StepBatch::new(n);
        env.reset(1, &mut out).unwrap();
        let mut audit = Audit::new(&env, &out).unwrap();
        let mut rng = stream(1, 0, Domain::Policy);
        let (mut compared, mut failed) = (0, 0);
        for _ in 0..600 {
            let actions: Vec<u8> = (0..n).map(|_| rng.random_range(1..=7u8)).collect();
            env.step(&actions, &mut out).unwrap();
            let broken: Vec<usize> = (0..n).filter(|_| rng.random_bool(0.25)).collect();
            for i in broken {
                let mut sc = env.scenario(i);
                if sc.t > 0 && sc.n_cars() > 0 {
                    let k = rng.random_range(0..sc.n_cars());
                    let d: f64 = rng.random_range(-3.0..3.0);
                    match rng.random_range(0..5) {
                        0 => sc.car_v[k] = (sc.car_v[k] + d).max(0.0),
                        1 => sc.set_car_s(k, (sc.car_s()[k] + 2.0 * d).clamp(0.0, 147.0)),
                        2 => sc.ego.v = (sc.ego.v + 2.0 * d).max(0.0),
                        3 => sc.ego.a = (sc.ego.a + 3.0 * d).clamp(-4.5, 4.0),
                        _ => sc.ego.s += 3.0 * d,
                    }
                    env.set_scenario(i, &sc);
                }
            }
            let State::Batch(chunks) = &env.state else {
                unreachable!()
            };
            for (u, bc) in chunks.iter().enumerate() {
                let q = audit.chunks[u];
                let fast = chunk_moved_ok(&bc.chunk, &q);
                for l in 0..LANES {
                    let i = u * LANES + l;
                    let x = ChunkLane(&bc.chunk, l);
                    let res = audit.state(&env, i, &x, &q.lane(l), false);
                    let slow = res.is_ok();
                    let ids = (0..MAX_CARS)
                        .all(|k| bc.chunk.car_id()[k].as_array()[l] == q.car_id[k].as_array()[l]);
                    let eligible = x.t() != 0 && x.t() == q.t[l] + 1 && ids;
                    let f = fast >> l & 1 != 0;
                    assert!(
                        !f || slow,
                        "env {i}: the vector path passed what the twin refused: {res:?}"
                    );
                    if eligible {
                        assert_eq!(f, slow, "env {i}: the paths disagree");
                        compared += 1;
                        failed += !slow as u32;
                    }
                }
                audit.chunks[u] = KeptChunk::of(&bc.chunk);
            }
        }
        assert!(
            compared > 5000 && failed > 20,
            "{compared} lanes compared, {failed} broken"
        );
    }
}
