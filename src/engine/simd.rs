//! SIMD twins of the scalar kernels, over `wide::f64x4` with one scenario per lane (structure of
//! arrays across 4 scenarios): the IDM and C-IDM of spec 5 (twin of `model/cidm.rs`), the
//! kinematics of 2.2-2.3 (twin of `model/scenario.rs`), the collision pre-filter of 1.4 and the
//! observation of 6.1-6.2 (twin of `model/observation.rs`).
//!
//! Bit-for-bit agreement with the scalar reference holds because both sides evaluate the same
//! expression trees with correctly rounded IEEE operations (no FMA, no reciprocal tricks) and
//! every branch of the scalar code is a `select` on the same comparison here (or a `vmaxpd` /
//! `vminpd` whose result is exactly that select's, `at_least` and `at_most`). Absent cars are
//! stored at s = +inf, which no search, leader test or collision can pick.

use crate::model::cidm::{
    Cars, COMFORTABLE_DECELERATION, DYNAMIC_DENOMINATOR, MAX_ACCELERATION, MAX_DECELERATION,
    MERGE_GATE, MIN_GAP, TIME_HEADWAY,
};
use crate::model::config::{NegativeGap, MAX_CARS};
use crate::model::geometry::{
    CAR_LENGTH, CIDM_MERGE_LANE_LENGTH, MAIN_LANE_LENGTH, MERGE_LANE_LENGTH, MERGE_LANE_START,
    RING_LENGTH, ROAD_END, WRAP_S,
};
use crate::model::observation::{ABSENT, NORMALISERS, OBS_DIM};
use crate::model::scenario::DT;
use std::mem::MaybeUninit;
use wide::{f32x4, f64x4, i64x4, u32x4};

/// Scenarios per SIMD vector.
pub const LANES: usize = 4;
/// Four f64 lanes.
pub type F = f64x4;
/// Four i64 lanes.
type I = i64x4;

const _: () = assert!(COMFORTABLE_DECELERATION == 2.0 && MAX_ACCELERATION == 2.0);

#[inline(always)]
fn sp(x: f64) -> F {
    F::splat(x)
}

/// `x > lo ? x : lo` per lane: NaN, an equal value and either zero against a zero give `lo`.
/// With AVX one `vmaxpd`, whose result is exactly that (its second operand unless the first
/// is greater); elsewhere a select, as a platform's max may treat NaN otherwise.
#[inline(always)]
fn at_least(x: F, lo: F) -> F {
    #[cfg(target_feature = "avx")]
    {
        x.fast_max(lo)
    }
    #[cfg(not(target_feature = "avx"))]
    {
        x.simd_gt(lo).select(x, lo)
    }
}

/// `x < hi ? x : hi` per lane (`vminpd` with AVX), the twin of `at_least`.
#[inline(always)]
fn at_most(x: F, hi: F) -> F {
    #[cfg(target_feature = "avx")]
    {
        x.fast_min(hi)
    }
    #[cfg(not(target_feature = "avx"))]
    {
        x.simd_lt(hi).select(x, hi)
    }
}

/// Twin of `cidm::clamp_acceleration`: NaN lands on -d_max as there. Two instructions where
/// two compares and two blends were (`a > 2 ? 2 : a >= -2 ? a : -2` gives the same bits:
/// the forms differ only where `a` is a bound, and give that bound).
#[inline(always)]
pub fn clamp_acceleration(a: F) -> F {
    at_most(at_least(a, sp(-MAX_DECELERATION)), sp(MAX_ACCELERATION))
}

/// Twin of `cidm::idm_acceleration`.
#[inline(always)]
pub fn idm_acceleration(v: F, v_oth: F, g: F, desired_speed: F, negative_gap: NegativeGap) -> F {
    idm_with_free_road(v, v_oth, g, free_road_term(v, desired_speed), negative_gap)
}

/// (v / v_des)⁴ of the IDM (1 where v_des is not positive), which depends on the car alone: a
/// car's two IDM evaluations (to its leader and to the merging vehicle) share it.
#[inline(always)]
fn free_road_term(v: F, desired_speed: F) -> F {
    let ratio = desired_speed
        .simd_gt(sp(0.0))
        .select(v / desired_speed, sp(1.0));
    let r2 = ratio * ratio;
    r2 * r2
}

/// `idm_acceleration` given its free-road term `r4` (`free_road_term`): the same operations in
/// the same order, so the same bits.
#[inline(always)]
fn idm_with_free_road(v: F, v_oth: F, g: F, r4: F, negative_gap: NegativeGap) -> F {
    let dv = v_oth - v;
    let s_star = sp(MIN_GAP) + v * sp(TIME_HEADWAY) - v * dv / sp(DYNAMIC_DENOMINATOR);
    let q = s_star / g;
    let a = clamp_acceleration(sp(MAX_ACCELERATION) * (sp(1.0) - r4 - q * q));
    match negative_gap {
        NegativeGap::Formula => a,
        NegativeGap::Brake => g.simd_lt(sp(0.0)).select(sp(-MAX_DECELERATION), a),
    }
}

/// `body` for each slot `k` in 0..n in order, with the last slot apart: there `slot_ahead`
/// knows that slot k + 1 does not exist, and in the loop that it does, so neither tests it
/// (the test, its branch and two register copies were five instructions per slot of the
/// C-IDM). A macro, so that the body is inlined in both places.
macro_rules! each_slot {
    ($n:expr, |$k:ident| $body:block) => {{
        let n: usize = $n;
        if n > 0 {
            for $k in 0..n - 1 $body
            let $k = n - 1;
            $body
        }
    }};
}

/// The ego of 4 scenarios as the C-IDM sees it.
#[derive(Debug, Clone, Copy)]
pub struct EgoX4 {
    pub s: F,
    pub v: F,
    /// all-ones lanes where the ego is on the main lane
    pub main: F,
}

/// Twin of `cidm::cidm_accelerations` for 4 scenarios; cars `0..n` (absent cars at s = +inf).
#[inline]
pub fn cidm_accelerations(ego: EgoX4, cars: Cars<'_, F>, negative_gap: NegativeGap, out: &mut [F]) {
    cidm_kernel::<false>(ego, cars, negative_gap, out, &mut []);
}

/// `cidm_accelerations` that also writes each car's plain IDM acceleration to its leader
/// (what a c = 0 driver takes) into `idm_out`: one leader search serves both.
#[inline]
pub fn cidm_accelerations_and_idm(
    ego: EgoX4,
    cars: Cars<'_, F>,
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
) {
    cidm_kernel::<true>(ego, cars, negative_gap, out, idm_out);
}

#[inline(always)]
fn cidm_kernel<const IDM: bool>(
    ego: EgoX4,
    cars: Cars<'_, F>,
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
) {
    let Cars { s, v, .. } = cars;
    let n = s.len();
    let inf = sp(f64::INFINITY);
    let zero = sp(0.0);
    let ego_cand_s = ego.main.select(ego.s, inf);
    let (ring_s, ring_v) = ring_vehicle(ego, s, v);
    let merging = MergingX4::new(ego);
    let mut gap = [zero; MAX_CARS];
    let mut lead_v = [zero; MAX_CARS];
    // The scans of four cars at a time side by side: each car's scan is a chain of dependent
    // compare-and-blends over j (its running minimum), so one scan alone leaves the core idle
    // between links; four independent chains fill it. Each chain still visits j in order with
    // the strict `<`, so ties go where the one-car scan sends them.
    const W: usize = 4;
    for i0 in (0..n).step_by(W) {
        // Past the last car, repeat it: those chains are computed and dropped.
        let idx: [usize; W] = std::array::from_fn(|c| (i0 + c).min(n - 1));
        let s_i = idx.map(|i| s[i]);
        let mut best_d = [inf; W];
        let mut best_v = [zero; W];
        for c in 0..W {
            let d = ego_cand_s - s_i[c];
            let ok = d.simd_ge(zero) & d.simd_lt(best_d[c]);
            best_d[c] = ok.select(d, best_d[c]);
            best_v[c] = ok.select(ego.v, best_v[c]);
        }
        for j in 0..n {
            let (s_j, v_j) = (s[j], v[j]);
            for c in 0..W {
                if j == idx[c] {
                    continue;
                }
                let d = s_j - s_i[c];
                let ok = d.simd_ge(zero) & d.simd_lt(best_d[c]);
                best_d[c] = ok.select(d, best_d[c]);
                best_v[c] = ok.select(v_j, best_v[c]);
            }
        }
        for c in 0..W.min(n - i0) {
            let found = best_d[c].simd_lt(inf);
            gap[i0 + c] = found.select(
                best_d[c] - sp(CAR_LENGTH),
                sp(RING_LENGTH) - s_i[c] + ring_s,
            );
            lead_v[i0 + c] = found.select(best_v[c], ring_v);
        }
    }
    idm_pass::<IDM, false>(
        cars,
        |k| (lead_v[k], gap[k]),
        &merging,
        negative_gap,
        out,
        idm_out,
        &mut ModelOut::none(),
    );
}

/// The ring rule's vehicle (spec 5.2): the main-lane vehicle with the smallest s, the ego first
/// in scene order, so it wins ties; its (s, v), s = +inf when there is none.
#[inline(always)]
fn ring_vehicle(ego: EgoX4, s: &[F], v: &[F]) -> (F, F) {
    let mut ring_s = ego.main.select(ego.s, sp(f64::INFINITY));
    let mut ring_v = ego.main.select(ego.v, sp(0.0));
    for k in 0..s.len() {
        let lt = s[k].simd_lt(ring_s);
        ring_s = lt.select(s[k], ring_s);
        ring_v = lt.select(v[k], ring_v);
    }
    (ring_s, ring_v)
}

/// The merging vehicle of 4 scenarios as the C-IDM sees it (spec 5.3 steps 1-2).
struct MergingX4 {
    ego: EgoX4,
    /// lanes where the ego is on the ramp at s >= 20 m
    gate: F,
    /// the ego's time to merge
    ttm_b: F,
    ttm_b_inf: F,
}

impl MergingX4 {
    #[inline(always)]
    fn new(ego: EgoX4) -> Self {
        let ttm_b = (sp(CIDM_MERGE_LANE_LENGTH) - ego.s) / ego.v;
        MergingX4 {
            ego,
            gate: ego.main.simd_eq(sp(0.0)) & ego.s.simd_ge(sp(MERGE_GATE)),
            ttm_b,
            ttm_b_inf: ttm_b.simd_eq(sp(f64::INFINITY)),
        }
    }

    /// Lanes in the gate where ttm_b is not +inf: elsewhere no car yields.
    #[inline(always)]
    fn yielding_possible(&self) -> F {
        self.gate & !self.ttm_b_inf
    }
}

/// Every car's IDM acceleration to its leader (`lead` = the leaders' speeds and the gaps), then
/// the yielding rule of spec 5.3 steps 3-5, into `out` (and the plain IDM into `idm_out` with
/// `IDM`). Where no lane has a merging vehicle in the gate that can be yielded to (one at rest
/// has ttm_b = +inf, which every car ignores), the IDM alone. Otherwise every car
/// also gets its time to merge and its yielding test, and only the slots where some lane
/// yields get the IDM to the merging vehicle, in a second pass over those slots: in dense
/// traffic 18 % of the gated slots (5 % of the cars), so the second IDM's division and its
/// twenty-odd instructions run on one slot in five. The second pass blends with the first
/// pass's acceleration kept beside the slot, not with a reload of `out[k]`: `out[k] =
/// take.select(a, out[k])` compiles to a masked store, `vmaskmovpd`, microcoded on AMD cores.
/// The two IDMs of a car share their free-road term (v / v_des)⁴, one division.
#[inline(always)]
fn idm_pass<const IDM: bool, const MODEL: bool>(
    cars: Cars<'_, F>,
    leader: impl Fn(usize) -> (F, F),
    m: &MergingX4,
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
    model: &mut ModelOut<'_>,
) {
    // One loop per option, each with the option a constant: matched inside the loop, it cost
    // a test and a branch per IDM.
    match negative_gap {
        NegativeGap::Formula => {
            idm_pass_with::<IDM, MODEL>(cars, leader, m, NegativeGap::Formula, out, idm_out, model)
        }
        NegativeGap::Brake => {
            idm_pass_with::<IDM, MODEL>(cars, leader, m, NegativeGap::Brake, out, idm_out, model)
        }
    }
}

/// The belief updater's model of the same cars (`cidm_accelerations_road_order_tie_free_and_model`):
/// every car at cooperation level 1 with one desired speed, m/s. Its C-IDM accelerations go
/// into `yes` and its plain IDM ones (what a c = 0 driver takes, who never yields) into `no`,
/// slots `0..n` as the true cars' `out`.
pub struct ModelOut<'a> {
    pub desired_speed: F,
    pub yes: &'a mut [F],
    pub no: &'a mut [F],
}

impl ModelOut<'_> {
    /// No model: the kernels that compute the true cars alone.
    #[inline(always)]
    fn none() -> ModelOut<'static> {
        ModelOut {
            desired_speed: sp(0.0),
            yes: &mut [],
            no: &mut [],
        }
    }
}

/// `idm_pass` for one value of `negative_gap`. With `MODEL` the model's cars (`ModelOut`) are
/// computed beside the true ones from the same leaders, times to merge and yielding gate: the
/// same operations in the same order as a pass of their own over a chunk with those levels and
/// desired speeds (c = 1 multiplies the time to merge by 1, which is exact), so the same bits.
#[inline(always)]
fn idm_pass_with<const IDM: bool, const MODEL: bool>(
    Cars {
        s,
        v,
        cooperation,
        desired_speed,
    }: Cars<'_, F>,
    leader: impl Fn(usize) -> (F, F),
    m: &MergingX4,
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
    model: &mut ModelOut<'_>,
) {
    let n = s.len();
    // An ego at rest on the ramp (ttm_b = +inf) is ignored by every car (spec 5.3 step 3), and
    // in random play it often waits there: such lanes need no yielding tests either.
    if !m.yielding_possible().any() {
        each_slot!(n, |k| {
            let (lead_v, gap) = leader(k);
            let a_idm = idm_acceleration(v[k], lead_v, gap, desired_speed[k], negative_gap);
            if IDM {
                idm_out[k] = a_idm;
            }
            out[k] = a_idm;
            if MODEL {
                let a_model =
                    idm_acceleration(v[k], lead_v, gap, model.desired_speed, negative_gap);
                model.yes[k] = a_model;
                model.no[k] = a_model;
            }
        });
        return;
    }
    let zero = sp(0.0);
    // The slots where some lane yields, with what their second IDM needs: the slot, the
    // yielding lanes, the free-road term and the IDM to the leader. Every slot writes its
    // entry and only a yielding one moves the count on, so the list is built without a
    // branch (a branch on `yields.any()` would mispredict about one slot in five). The list
    // is left uninitialised: zeroing its 1.8 kB cost more than the second pass saved. The
    // model's entries (its yielding lanes, free-road term and IDM) have a list of their own,
    // which the pass without a model never touches.
    let mut pending = [const { MaybeUninit::<(usize, F, F, F)>::uninit() }; MAX_CARS];
    let mut pending_model = [const { MaybeUninit::<(F, F, F)>::uninit() }; MAX_CARS];
    let mut n_pending = 0;
    each_slot!(n, |k| {
        let (lead_v, gap) = leader(k);
        let r4 = free_road_term(v[k], desired_speed[k]);
        let a_idm = idm_with_free_road(v[k], lead_v, gap, r4, negative_gap);
        if IDM {
            idm_out[k] = a_idm;
        }
        out[k] = a_idm;
        let ttm_a = (sp(MAIN_LANE_LENGTH) - s[k]) / v[k];
        let ignore = ttm_a.simd_lt(zero) | ttm_a.simd_lt(m.ttm_b) | m.ttm_b_inf;
        let yields = ignore.select(zero, m.gate & m.ttm_b.simd_lt(cooperation[k] * ttm_a));
        pending[n_pending].write((k, yields, r4, a_idm));
        // The slot needs the second pass where the true cars or the model's yield.
        let mut second_pass = yields;
        if MODEL {
            let r4_model = free_road_term(v[k], model.desired_speed);
            let a_model = idm_with_free_road(v[k], lead_v, gap, r4_model, negative_gap);
            model.yes[k] = a_model;
            model.no[k] = a_model;
            let yields_model = ignore.select(zero, m.gate & m.ttm_b.simd_lt(ttm_a));
            pending_model[n_pending].write((yields_model, r4_model, a_model));
            second_pass |= yields_model;
        }
        n_pending += second_pass.any() as usize;
    });
    // SAFETY: every iteration writes a whole entry at `n_pending` (and with `MODEL` one in
    // `pending_model`) before it may move the count on, so each of entries 0..n_pending was
    // written (in the iteration that moved the count past it) and is an initialised tuple of
    // types with no drop glue.
    let pending = unsafe {
        &*(&pending[..n_pending] as *const [MaybeUninit<_>] as *const [(usize, F, F, F)])
    };
    // The merging vehicle's headway is measured from the merge point (spec 5.3 step 5).
    let g_base = sp(MAIN_LANE_LENGTH) + (m.ego.s - sp(CIDM_MERGE_LANE_LENGTH));
    for (i, &(k, yields, r4, a_idm)) in pending.iter().enumerate() {
        let g_m = g_base - s[k] - sp(CAR_LENGTH);
        let a_merge = idm_with_free_road(v[k], m.ego.v, g_m, r4, negative_gap);
        let take = yields & a_merge.simd_lt(a_idm);
        out[k] = take.select(a_merge, a_idm);
        if MODEL {
            // SAFETY: as above, entry i < n_pending of `pending_model` was written.
            let (yields, r4, a_idm) = unsafe { pending_model[i].assume_init() };
            let a_merge = idm_with_free_road(v[k], m.ego.v, g_m, r4, negative_gap);
            let take = yields & a_merge.simd_lt(a_idm);
            model.yes[k] = take.select(a_merge, a_idm);
        }
    }
}

/// Column `x` of the car ahead of slot `k` in road order (the cars' positions in `s`): slot
/// k + 1, or slot 0 past the lane's last car (where slot k + 1 is empty). Meaningful in the
/// lanes where slot k holds a car.
#[inline(always)]
fn slot_ahead(x: &[F], s: &[F], k: usize) -> F {
    match s.get(k + 1) {
        Some(next) => next.simd_eq(sp(f64::INFINITY)).select(x[0], x[k + 1]),
        None => x[0],
    }
}

/// Twin of `cidm::cidm_accelerations_sorted` for 4 scenarios whose cars sit in *road order*:
/// in each lane the present cars fill slots `0..n_l`, and the car in slot k + 1 (slot 0 after
/// the last present slot) is the next car ahead along the ring. The leader search is then one
/// comparison per car instead of the literal O(n²) scan: a car's leader is the next slot,
/// except for the front-most car (the one slot where s falls), which takes the ring rule; the
/// ego leads a car when it is at or ahead of it and no farther than that next car. The
/// argument is `cidm_accelerations_sorted`'s: d = s_j - s_i is monotone in s_j.
///
/// Returns the bitmask of lanes where that shortcut is not the literal answer and the caller
/// must recompute: two cars at one s, two candidates at one rounded distance, a single car, or
/// slots that are not in road order (not exactly one fall of s around the ring). `out` and
/// `idm_out` hold garbage in those lanes.
#[inline(always)]
pub fn cidm_accelerations_road_order<const IDM: bool>(
    ego: EgoX4,
    cars: Cars<'_, F>,
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
) -> u32 {
    let Cars { s, v, .. } = cars;
    let n = s.len();
    if n == 0 {
        return 0;
    }
    let inf = sp(f64::INFINITY);
    let zero = sp(0.0);
    let one = sp(1.0);
    let ego_cand_s = ego.main.select(ego.s, inf);
    let (ring_s, ring_v) = ring_vehicle(ego, s, v);
    let merging = MergingX4::new(ego);
    let mut next_s = [inf; MAX_CARS];
    let mut next_v = [zero; MAX_CARS];
    for k in 0..n {
        next_s[k] = slot_ahead(s, s, k);
        next_v[k] = slot_ahead(v, s, k);
    }
    let mut falls = zero;
    let mut ties = zero;
    let mut gap = [zero; MAX_CARS];
    let mut lead_v = [zero; MAX_CARS];
    for k in 0..n {
        let s_i = s[k];
        let present = s_i.simd_lt(inf);
        let d = next_s[k] - s_i;
        let front = present & d.simd_lt(zero);
        falls += front & one;
        // The candidate after the next one: its rounded distance may tie with d.
        let after = slot_ahead(&next_s[..n], s, k);
        ties |= present & (d.simd_eq(zero) | (after - s_i).simd_eq(d));
        let g = front.select(sp(RING_LENGTH) - s_i + ring_s, d - sp(CAR_LENGTH));
        let v_oth = front.select(ring_v, next_v[k]);
        let d_e = ego_cand_s - s_i;
        let ego_leads = ego.main & d_e.simd_ge(zero) & (front | d_e.simd_le(d));
        gap[k] = ego_leads.select(d_e - sp(CAR_LENGTH), g);
        lead_v[k] = ego_leads.select(ego.v, v_oth);
    }
    // The IDM in a pass of its own: straight-line arithmetic with few live values, so its
    // divisions overlap across slots without the leader search's registers spilling.
    idm_pass::<IDM, false>(
        cars,
        |k| (lead_v[k], gap[k]),
        &merging,
        negative_gap,
        out,
        idm_out,
        &mut ModelOut::none(),
    );
    let has_cars = s[0].simd_lt(inf);
    ((has_cars & falls.simd_ne(one)) | ties).to_bitmask()
}

/// `cidm_accelerations_road_order` for 4 scenarios whose every lane `road_order_check` found in
/// road order with no two cars within 1e-9 m (a chunk's `tie_free` lanes): then no lane needs
/// the fallback, and the kernel drops what only detects one. There is exactly one fall of s
/// around each ring of two or more cars, so the rear-most car is the front-most car's next
/// slot, and the ring rule (spec 5.2: the smallest-s main-lane vehicle, the ego first in scene
/// order, so it wins ties) needs no scan of its own; no two candidates are at one rounded
/// distance (`road_order_check`), so the tie tests go too. What is left is one comparison and
/// two blends per car for its leader: a third of the checked kernel's leader search.
///
/// Lanes with fewer than two cars must be empty (a lone car is never tie-free); slots of
/// absent cars get garbage, as in the checked kernel. Without `EGO` no lane's ego may be on the
/// main lane (in the burn-in of spec 8.1 it is on the ramp below the 20 m gate, and the cars
/// cannot see it at all), and the kernel skips the ego's leader tests, as it does with `EGO`
/// when no lane's ego is on the main lane.
#[inline(always)]
pub fn cidm_accelerations_road_order_tie_free<const IDM: bool, const EGO: bool>(
    ego: EgoX4,
    cars: Cars<'_, F>,
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
) {
    tie_free_kernel::<IDM, EGO, false>(
        ego,
        cars,
        negative_gap,
        out,
        idm_out,
        &mut ModelOut::none(),
    );
}

/// `cidm_accelerations_road_order_tie_free` (with the ego) that also computes the belief
/// updater's model of the same scenes (`ModelOut`: every car at level 1 with one desired
/// speed) from the same leader search, the same times to merge and the same gate: the model's
/// accelerations are the tie-free kernel's on a chunk holding those levels and speeds, bit for
/// bit, and the true ones are unchanged. The updater computed them in a second pass over a
/// copy of the chunk, whose leader search was a third of that pass.
#[inline]
pub fn cidm_accelerations_road_order_tie_free_and_model(
    ego: EgoX4,
    cars: Cars<'_, F>,
    negative_gap: NegativeGap,
    out: &mut [F],
    model: &mut ModelOut<'_>,
) {
    tie_free_kernel::<false, true, true>(ego, cars, negative_gap, out, &mut [], model);
}

/// The tie-free kernel, with the model's cars beside the true ones with `MODEL`.
#[inline(always)]
fn tie_free_kernel<const IDM: bool, const EGO: bool, const MODEL: bool>(
    ego: EgoX4,
    cars: Cars<'_, F>,
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
    model: &mut ModelOut<'_>,
) {
    let Cars { s, v, .. } = cars;
    let n = s.len();
    if n == 0 {
        return;
    }
    let inf = sp(f64::INFINITY);
    let zero = sp(0.0);
    let ego_cand_s = ego.main.select(ego.s, inf);
    let merging = MergingX4::new(ego);
    debug_assert!(EGO || !ego.main.any(), "an ego the cars can see");
    // Where no lane's ego is on the main lane, no ego leads a car or takes the ring rule: the
    // leaders without the ego's tests are the same, and most gated chunks (the ego on the
    // ramp in every lane) take them.
    let sees_ego = EGO && ego.main.any();
    // The leader of each car computed inside the IDM loop: few values, and its compares and
    // blends fill the issue slots the loop's divisions leave idle.
    let leader = |k: usize, sees_ego: bool| {
        let s_i = s[k];
        let (next_s, next_v) = (slot_ahead(s, s, k), slot_ahead(v, s, k));
        let d = next_s - s_i;
        let front = d.simd_lt(zero);
        if !sees_ego {
            // The cars see no ego: the ring vehicle is the rear-most car.
            let g = front.select(sp(RING_LENGTH) - s_i + next_s, d - sp(CAR_LENGTH));
            return (next_v, g);
        }
        // For the front-most car the next slot holds the rear-most car: the ring vehicle
        // unless the ego, on the main lane at or behind it, comes first.
        let ego_first = ego_cand_s.simd_le(next_s);
        let ring_s = ego_first.select(ego_cand_s, next_s);
        let ring_v = ego_first.select(ego.v, next_v);
        let g = front.select(sp(RING_LENGTH) - s_i + ring_s, d - sp(CAR_LENGTH));
        let v_oth = front.select(ring_v, next_v);
        let d_e = ego_cand_s - s_i;
        let ego_leads = ego.main & d_e.simd_ge(zero) & (front | d_e.simd_le(d));
        (
            ego_leads.select(ego.v, v_oth),
            ego_leads.select(d_e - sp(CAR_LENGTH), g),
        )
    };
    // One pass per case, each with its leader a constant closure.
    if sees_ego {
        idm_pass::<IDM, MODEL>(
            cars,
            |k| leader(k, true),
            &merging,
            negative_gap,
            out,
            idm_out,
            model,
        );
    } else {
        idm_pass::<IDM, MODEL>(
            cars,
            |k| leader(k, false),
            &merging,
            negative_gap,
            out,
            idm_out,
            model,
        );
    }
}

/// Two bitmasks over the lanes of cars in slots `0..n`: those not in road order (with two or
/// more cars, s must fall exactly once around the ring, at the front-most car; a wrap keeps
/// the ring order, only a pass breaks it), and those where two cars in neighbouring slots are
/// within 1e-9 m. A lane in neither has no two cars within 1e-9 m of each other, while
/// s - base rounds by at most 2⁻⁴⁴ m (|s - base| < 512 m): no two cars are ever at one
/// rounded distance from a base, so the neighbour searches need no tie-break
/// (`features_raw`'s `ties_possible`).
#[inline]
pub fn road_order_check(s: &[F]) -> (u32, u32) {
    let inf = sp(f64::INFINITY);
    let (mut falls, mut close) = (sp(0.0), sp(0.0));
    for k in 0..s.len() {
        // The pair of slot k with the car ahead of it (no pair where the slot is empty).
        let present = s[k].simd_lt(inf);
        let d = slot_ahead(s, s, k) - s[k];
        falls += (present & d.simd_lt(sp(0.0))) & sp(1.0);
        close |= present & d.abs().simd_le(sp(1e-9));
    }
    (
        (several_cars(s) & falls.simd_ne(sp(1.0))).to_bitmask(),
        close.to_bitmask(),
    )
}

/// Lanes with two or more cars in `s` (cars fill a lane's first slots): only their road order
/// can be broken.
#[inline(always)]
fn several_cars(s: &[F]) -> F {
    match s.get(1) {
        Some(second) => second.simd_lt(sp(f64::INFINITY)),
        None => sp(0.0),
    }
}

/// Twin of `scenario::kinematics`.
#[inline(always)]
pub fn kinematics(v: F, a: F) -> (F, F) {
    let zero = sp(0.0);
    let ds = v * sp(DT) + sp(0.5) * a * sp(DT) * sp(DT);
    let v_new = v + a * sp(DT);
    // `x > 0 ? x : +0`, one `vmaxpd` each (a compare and an `and` before).
    (at_least(ds, zero), at_least(v_new, zero))
}

/// Move, clamp and wrap cars `0..n` with accelerations `acc`; absent cars stay at +inf.
///
/// The scalar engine's `wrap(advance_main(s, ds))` without its end clamp: a car clamped to
/// ROAD_END (150 m) is at or past WRAP_S (148 m) and wraps to 0 either way, a car below the
/// clamp keeps its x, and NaN passes both tests unchanged, so the clamp never shows in the
/// result (`propagate_cars_is_the_scalar_move_at_the_edges`). Two instructions per slot.
#[inline]
pub fn propagate_cars(s: &mut [F], v: &mut [F], a: &mut [F], acc: &[F]) {
    const _: () = assert!(WRAP_S <= ROAD_END);
    let inf = sp(f64::INFINITY);
    for k in 0..s.len() {
        let present = s[k].simd_lt(inf);
        let (ds, v_new) = kinematics(v[k], acc[k]);
        let x = s[k] + ds;
        let x = !x.simd_ge(sp(WRAP_S)) & x;
        s[k] = present.select(x, inf);
        v[k] = present & v_new;
        a[k] = present & acc[k];
    }
}

/// `propagate_cars` and then `road_order_check` of the moved cars, in one pass: each slot's
/// pair with the slot ahead is checked as soon as both have moved, with no second pass over
/// the positions. `lane_cars` is the number of cars of each lane (they fill its first slots;
/// at most `s.len()`). Returns `road_order_check`'s two bitmasks.
///
/// The pairs are checked without `road_order_check`'s test that the slot holds a car: an
/// empty slot (+inf) of a lane with cars pairs with slot 0 at d = -inf, which counts as one
/// more fall and is never close, so the lane is in road order when its falls number one plus
/// its empty slots; a lane without cars pairs at d = NaN, which counts as nothing. Four
/// instructions per slot less, and the falls are counted as integers.
#[inline]
pub fn propagate_and_check(
    s: &mut [F],
    v: &mut [F],
    a: &mut [F],
    acc: &[F],
    lane_cars: [u8; LANES],
) -> (u32, u32) {
    let n = s.len();
    let mut falls = I::ZERO;
    let mut close = sp(0.0);
    let mut pair = |x: F, ahead: F| {
        let d = ahead - x;
        // A comparison's lanes are -1 as integers.
        falls -= wide::bytemuck::cast::<F, I>(d.simd_lt(sp(0.0)));
        close |= d.abs().simd_le(sp(1e-9));
    };
    for k in 0..n {
        propagate_cars(
            &mut s[k..k + 1],
            &mut v[k..k + 1],
            &mut a[k..k + 1],
            &acc[k..k + 1],
        );
        // Slot k - 1 and the car ahead of it (slot k, or slot 0) have both moved.
        if k > 0 {
            pair(s[k - 1], slot_ahead(s, s, k - 1));
        }
    }
    if n == 0 {
        return (0, 0);
    }
    pair(s[n - 1], slot_ahead(s, s, n - 1));
    let in_order = I::new(lane_cars.map(|c| 1 + n as i64 - i64::from(c)));
    let several: I = wide::bytemuck::cast(several_cars(s));
    (
        (several & !falls.simd_eq(in_order)).to_bitmask(),
        close.to_bitmask(),
    )
}

/// Twin of `scenario::advance` for the ego: returns the new (s, main-lane mask).
#[inline(always)]
pub fn advance_ego(main: F, s: F, ds: F) -> (F, F) {
    let x = s + ds;
    let to_main = x.simd_gt(sp(MERGE_LANE_LENGTH));
    let from_ramp = sp(MAIN_LANE_LENGTH) + (ds - (sp(MERGE_LANE_LENGTH) - s));
    let on_main = x.simd_gt(sp(ROAD_END)).select(sp(ROAD_END), x);
    let s_new = main.select(on_main, to_main.select(from_ramp, x));
    (s_new, main | to_main)
}

/// Twin of `action::action_map` for four lanes: lane l's new ego acceleration from
/// `previous` and its action `actions[l]` (1..=7). The jerk step is clamped by `at_most` /
/// `at_least`, whose results are exactly the scalar `min` / `max` (NaN included), and the
/// scalar's bit mask becomes a select. Lane by lane, the map was a fifth of `advance`'s own
/// instructions outside its loops.
#[inline(always)]
pub fn action_map(previous: F, actions: [u8; LANES]) -> F {
    use crate::model::action::{EGO_MAX_ACCELERATION, EGO_MAX_DECELERATION, FIXED, JERKS, STEPS};
    let index = actions.map(|a| a as usize & 7);
    let jerk = F::new(index.map(|i| JERKS[i]));
    let step = F::new(index.map(|i| f64::from_bits(STEPS[i])));
    let fixed = F::new(index.map(|i| FIXED[i]));
    let x = at_most(previous + jerk, sp(EGO_MAX_ACCELERATION));
    step.select(at_least(x, sp(EGO_MAX_DECELERATION)), fixed)
}

/// Lanes whose episode clock `t` has reached `time_limit` (spec 2.1), as a bitmask.
#[inline(always)]
pub fn time_limit_reached(t: [u32; LANES], time_limit: u32) -> u32 {
    (!u32x4::splat(time_limit).simd_gt(u32x4::new(t))).to_bitmask()
}

/// Lanes whose ego has reached the goal: on the main lane at s >= 150 m (spec 4; twin of the
/// test of `Scenario::at_goal`).
#[inline(always)]
pub fn goal_reached(main: F, s: F) -> F {
    main & s.simd_ge(sp(ROAD_END))
}

/// Global x of the ego on either lane (twin of `geometry::global_pose`).
#[inline(always)]
pub fn ego_x(main: F, s: F) -> (F, F) {
    let t = s / sp(MERGE_LANE_LENGTH);
    let x_ramp = sp(MERGE_LANE_START.0) + t * sp(-MERGE_LANE_START.0);
    let y_ramp = sp(MERGE_LANE_START.1) + t * sp(-MERGE_LANE_START.1);
    (
        main.select(s - sp(MAIN_LANE_LENGTH), x_ramp),
        !main & y_ramp,
    )
}

/// Lanes whose ego, at global y `ey`, is within the collision pre-filter's reach of the main
/// lane (y = 0): |dy| within `collision::PREFILTER_DX` for every main-lane car. Where no lane
/// is, `collision_candidates` finds no car and need not run.
#[inline(always)]
pub fn main_lane_reach(ey: F) -> F {
    (sp(0.0) - ey)
        .abs()
        .simd_le(sp(crate::model::collision::PREFILTER_DX))
}

/// Bitmask (bit = lane) of the scenarios where car `s_car` passes the collision pre-filter
/// against the ego at global x `ex` in the lanes `reach` (`main_lane_reach`, the |dy| half of
/// the test, the same for every car): |dx| and |dy| within `collision::PREFILTER_DX`, which
/// the broad phase implies (see there). The exact broad phase and the narrow phase then run
/// scalar in `collision::vehicles_collide` on those lanes only, so collisions are the scalar
/// engine's. The square root of the broad phase itself was 17 % of the batch step's
/// kinematics-and-collision pass (`vsqrtpd` on every car of every lane).
#[inline(always)]
pub fn collision_candidates(ex: F, reach: F, s_car: F) -> u32 {
    let dx = (s_car - sp(MAIN_LANE_LENGTH)) - ex;
    (dx.abs().simd_le(sp(crate::model::collision::PREFILTER_DX)) & reach).to_bitmask()
}

/// Twin of `observation::features_raw`: the raw 15 features of 4 scenarios, one row per slot.
/// `ids` holds each slot's car index: with `ties_possible`, ties of distance go to the lowest
/// index, as in the scalar searches over id order, whatever order the slots are in; without
/// (the caller knows from `road_order_check` that no two cars are close), the searches skip
/// that comparison. With `INDEX`, `roles` receives each role's car index per lane (-1 when
/// absent).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn features_raw<const INDEX: bool>(
    ego_main: F,
    ego_s: F,
    ego_v: F,
    ego_a: F,
    s: &[F],
    v: &[F],
    cooperation: &[F],
    ids: &[F],
    ties_possible: bool,
    observe_cooperation: bool,
    roles: &mut [F; 4],
) -> [F; OBS_DIM] {
    let zero = sp(0.0);
    let (x_e, _) = ego_x(ego_main, ego_s);
    let near_base = ego_main.select(ego_s, sp(MAIN_LANE_LENGTH));
    let proj_base = ego_main.select(ego_s, sp(MAIN_LANE_LENGTH) + x_e);
    let mut rows = [zero; OBS_DIM];
    rows[0] = ego_main.select(ego_s - sp(MAIN_LANE_LENGTH), ego_s - sp(MERGE_LANE_LENGTH));
    rows[1] = ego_v;
    rows[2] = ego_a;
    let bases = [near_base, proj_base];
    let found = if ties_possible {
        neighbour_search::<true>(s, v, cooperation, ids, bases, observe_cooperation)
    } else {
        neighbour_search::<false>(s, v, cooperation, ids, bases, observe_cooperation)
    };
    for (r, (d, v, c, k)) in found.into_iter().enumerate() {
        let found = d.simd_lt(sp(f64::INFINITY));
        if INDEX {
            roles[r] = found.select(k, sp(-1.0));
        }
        rows[3 + 3 * r] = found.select(d, sp(ABSENT));
        rows[4 + 3 * r] = found.select(v, sp(ABSENT));
        rows[5 + 3 * r] = found & c;
    }
    rows
}

/// The four neighbour searches of spec 6.1 in layout order (front, fore_main, rear_main,
/// merge: fore of `bases[0]`, fore and rear of `bases[1]`, rear of `bases[0]`), interleaved
/// so that their four dependency chains overlap. Each gives (distance, speed, cooperation,
/// car index), distance +inf when no car qualifies. With `TIES`, equal distances go to the
/// lowest car index; without, to the first slot (exact when no two distances tie).
#[inline(always)]
fn neighbour_search<const TIES: bool>(
    s: &[F],
    v: &[F],
    cooperation: &[F],
    ids: &[F],
    bases: [F; 2],
    observe_cooperation: bool,
) -> [(F, F, F, F); 4] {
    let inf = sp(f64::INFINITY);
    let zero = sp(0.0);
    // The rear searches run on f = s - base too: their distance base - s is -f exactly (IEEE
    // subtraction is antisymmetric), so they keep -best, look for f <= 0 with f > -best, and
    // negate at the end, one subtraction per car and base less.
    const REAR: [bool; 4] = [false, false, true, true];
    let mut best = [
        (inf, zero, zero, inf),
        (inf, zero, zero, inf),
        (-inf, zero, zero, inf),
        (-inf, zero, zero, inf),
    ];
    for k in 0..s.len() {
        let (f0, f1) = (s[k] - bases[0], s[k] - bases[1]);
        for (r, (b, f)) in best.iter_mut().zip([f0, f1, f1, f0]).enumerate() {
            let beats = if REAR[r] {
                f.simd_gt(b.0)
            } else {
                f.simd_lt(b.0)
            };
            let closer = if TIES {
                beats | (f.simd_eq(b.0) & ids[k].simd_lt(b.3))
            } else {
                beats
            };
            let side = if REAR[r] {
                f.simd_le(zero)
            } else {
                f.simd_ge(zero)
            };
            let ok = side & closer;
            b.0 = ok.select(f, b.0);
            b.1 = ok.select(v[k], b.1);
            if observe_cooperation {
                b.2 = ok.select(cooperation[k], b.2);
            }
            b.3 = ok.select(ids[k], b.3);
        }
    }
    // 0 - x, not -x: a car at the base is at distance +0 (base - s), where -x gives -0.
    for b in &mut best[2..] {
        b.0 = zero - b.0;
    }
    best
}

/// Twin of `observation::normalise`: writes lane l of raw `rows` into row l of `out` (rows of
/// 15, one after another) for the lanes `out` holds (at most 4).
#[inline]
pub fn normalise(rows: &[F; OBS_DIM], out: &mut [f32]) {
    // Each quotient (in f64, as the scalar twin takes it) rounded to f32 four lanes at a time,
    // then 4 x 4 f32 transposes: a lane's row is four stores. Lane by lane, each value was an
    // extract, a conversion and a store.
    const BLOCKS: usize = OBS_DIM.div_ceil(4);
    let mut q = [f32x4::ZERO; 4 * BLOCKS];
    for k in 0..OBS_DIM {
        let x = (rows[k] / sp(NORMALISERS[k])).to_array();
        q[k] = f32x4::new(x.map(|x| x as f32));
    }
    let mut by_lane = [[f32x4::ZERO; LANES]; BLOCKS];
    for (b, t) in by_lane.iter_mut().enumerate() {
        *t = f32x4::transpose([q[4 * b], q[4 * b + 1], q[4 * b + 2], q[4 * b + 3]]);
    }
    for (l, row) in out.chunks_exact_mut(OBS_DIM).take(LANES).enumerate() {
        for (b, part) in row.chunks_mut(4).enumerate() {
            part.copy_from_slice(&by_lane[b][l].to_array()[..part.len()]);
        }
    }
}

/// Squared distance between two raw feature sets, per lane, summed in slot order (the scalar
/// likelihood's order).
#[inline]
pub fn squared_distance(a: &[F; OBS_DIM], b: &[F; OBS_DIM]) -> F {
    let mut sq = sp(0.0);
    for k in 0..OBS_DIM {
        let d = a[k] - b[k];
        sq += d * d;
    }
    sq
}

/// Twin of `belief::bayes_unlocked_scalar`, four cars per step: Bayes' rule (`belief::bayes`)
/// for each car of `theta[..n]` that is not locked (`belief::is_locked`), with the likelihoods
/// `l_no[i]` (the car does not yield) and `l_yield` (it yields as a c = 1 driver would). The
/// same operations in the same order as the scalar loop, and each of its branches a select
/// on the same comparison, so the same bits; a quarter of the divisions. Cars from `n` on keep
/// their values.
#[inline]
pub fn bayes_unlocked(theta: &mut [f64; MAX_CARS], l_no: &[f64; MAX_CARS], l_yield: f64, n: usize) {
    use crate::belief::{LOCK_RTOL, PRIOR};
    const _: () = assert!(MAX_CARS % LANES == 0);
    let (one, zero, l1) = (sp(1.0), sp(0.0), sp(l_yield));
    for i in (0..n.min(MAX_CARS)).step_by(LANES) {
        let t = F::new(std::array::from_fn(|j| theta[i + j]));
        let l0 = F::new(std::array::from_fn(|j| l_no[i + j]));
        // `|t - 1| <= rtol * max(|t|, 1)`: the select is `f64::max`'s answer for every t,
        // NaN included (it gives 1).
        let at = t.abs();
        let scale = at.simd_gt(one).select(at, one);
        let locked = (t - one).abs().simd_le(sp(LOCK_RTOL) * scale);
        let p1 = l1 * t;
        let p0 = l0 * (one - t);
        let z = p0 + p1;
        let post = z.simd_eq(zero).select(sp(PRIOR), p1 / z);
        let past_n = F::new(std::array::from_fn(|j| {
            f64::from_bits(if i + j >= n { u64::MAX } else { 0 })
        }));
        let out = (locked | past_n).select(t, post).to_array();
        theta[i..i + LANES].copy_from_slice(&out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::geometry::Lane;

    #[test]
    fn bayes_unlocked_is_the_scalar_loop() {
        use crate::belief::{bayes_unlocked_scalar, likelihood_of, LOCK_RTOL, PRIOR};
        use rand::{RngExt, SeedableRng};
        let mut rng = crate::rng::Rng::seed_from_u64(7);
        // Beliefs at the prior, at and beside the lock, at 0 and 1, and random; likelihoods
        // that underflow (z = 0 resets to the prior), tiny, equal and random.
        let thetas = [
            PRIOR,
            1.0,
            1.0 - LOCK_RTOL,
            1.0 - 2.0 * LOCK_RTOL,
            1.0 + LOCK_RTOL,
            // locked only through the max(|θ|, 1) scale
            1.0 + LOCK_RTOL + f64::EPSILON,
            0.0,
            1e-300,
            f64::NAN,
        ];
        let likelihoods = [0.0, 1e-320, likelihood_of(0.0), likelihood_of(1461.0), 1.0];
        for case in 0..4000 {
            let pick = |rng: &mut crate::rng::Rng, edge: &[f64]| {
                if rng.random_bool(0.4) {
                    edge[rng.random_range(0..edge.len())]
                } else {
                    rng.random::<f64>()
                }
            };
            let theta: [f64; MAX_CARS] = std::array::from_fn(|_| pick(&mut rng, &thetas));
            let l_no: [f64; MAX_CARS] = std::array::from_fn(|_| pick(&mut rng, &likelihoods));
            let l_yield = pick(&mut rng, &likelihoods);
            let n = case % (MAX_CARS + 1);
            let (mut simd, mut scalar) = (theta, theta);
            bayes_unlocked(&mut simd, &l_no, l_yield, n);
            bayes_unlocked_scalar(&mut scalar, &l_no, l_yield, n);
            assert_eq!(
                simd.map(f64::to_bits),
                scalar.map(f64::to_bits),
                "case {case}: n = {n}, theta {theta:?}, l_no {l_no:?}, l_yield {l_yield}"
            );
        }
    }

    /// Edge values of the bounds' neighbourhoods: NaN, both zeros, both infinities, the bounds
    /// and their neighbours.
    const EDGES: [f64; 14] = [
        f64::NAN,
        -0.0,
        0.0,
        f64::INFINITY,
        f64::NEG_INFINITY,
        2.0,
        -2.0,
        1.999_999_999_999_999_8,
        2.000_000_000_000_000_4,
        -1.999_999_999_999_999_8,
        -2.000_000_000_000_000_4,
        5e-324,
        -5e-324,
        0.75,
    ];

    #[test]
    fn clamp_acceleration_gives_the_scalar_clamps_bits_at_the_edges() {
        for x in EDGES {
            let got = clamp_acceleration(sp(x)).to_array();
            let want = crate::model::cidm::clamp_acceleration(x);
            for lane in got {
                assert_eq!(lane.to_bits(), want.to_bits(), "clamp of {x:e}");
            }
        }
    }

    #[test]
    fn at_least_and_at_most_are_the_strict_selects() {
        for x in EDGES {
            for bound in EDGES {
                let (xs, bs) = (sp(x), sp(bound));
                let lo = at_least(xs, bs).to_array()[0];
                let hi = at_most(xs, bs).to_array()[0];
                let want_lo = if x > bound { x } else { bound };
                let want_hi = if x < bound { x } else { bound };
                assert_eq!(
                    lo.to_bits(),
                    want_lo.to_bits(),
                    "at_least({x:e}, {bound:e})"
                );
                assert_eq!(hi.to_bits(), want_hi.to_bits(), "at_most({x:e}, {bound:e})");
            }
        }
    }

    #[test]
    fn kinematics_gives_the_scalar_bits_at_the_edges() {
        for v in EDGES {
            for a in EDGES {
                let (ds, v_new) = kinematics(sp(v), sp(a));
                let (want_ds, want_v) = crate::model::scenario::kinematics(v, a);
                assert_eq!(
                    ds.to_array()[0].to_bits(),
                    want_ds.to_bits(),
                    "ds of {v:e}, {a:e}"
                );
                assert_eq!(
                    v_new.to_array()[0].to_bits(),
                    want_v.to_bits(),
                    "v of {v:e}, {a:e}"
                );
            }
        }
    }

    #[test]
    fn propagate_cars_is_the_scalar_move_at_the_edges() {
        let below = |x: f64| f64::from_bits(x.to_bits() - 1);
        let above = |x: f64| f64::from_bits(x.to_bits() + 1);
        let positions = [
            0.0,
            -0.0,
            100.0,
            below(WRAP_S),
            WRAP_S,
            above(WRAP_S),
            below(ROAD_END),
            ROAD_END,
            above(ROAD_END),
            1e300,
            f64::NAN,
        ];
        let steps = [0.0, -0.0, 1e-12, 0.5, 2.0, 5e-324, f64::INFINITY, f64::NAN];
        for s in positions {
            for ds in steps {
                // At a = 0 the move is v * dt = ds (dt = 0.5 s), so the moves reach the edges.
                let (v, acc) = (2.0 * ds, 0.0);
                let (want_ds, want_v) = crate::model::scenario::kinematics(v, acc);
                let want_s =
                    crate::model::scenario::wrap(crate::model::scenario::advance_main(s, want_ds));
                let (mut sv, mut vv, mut av) = ([sp(s)], [sp(v)], [sp(0.0)]);
                propagate_cars(&mut sv, &mut vv, &mut av, &[sp(acc)]);
                let present = s < f64::INFINITY;
                let want_s = if present { want_s } else { f64::INFINITY };
                let got = sv[0].to_array()[0];
                assert_eq!(got.to_bits(), want_s.to_bits(), "s = {s:e}, v = {v:e}");
                let want_v = if present { want_v } else { 0.0 };
                assert_eq!(vv[0].to_array()[0].to_bits(), want_v.to_bits());
            }
        }
    }

    #[test]
    fn goal_reached_is_the_scalar_goal_test() {
        let below = f64::from_bits(ROAD_END.to_bits() - 1);
        for s in [
            0.0,
            below,
            ROAD_END,
            ROAD_END + 1e-9,
            f64::INFINITY,
            f64::NAN,
        ] {
            for lane in [Lane::Main, Lane::Merge] {
                let mut sc = crate::model::scenario::Scenario::empty();
                sc.ego.lane = lane;
                sc.ego.s = s;
                let main = if lane == Lane::Main {
                    sp(f64::from_bits(u64::MAX))
                } else {
                    sp(0.0)
                };
                let got = goal_reached(main, sp(s)).to_bitmask() == 0b1111;
                assert_eq!(got, sc.at_goal(), "{lane:?} at s = {s:e}");
            }
        }
    }

    #[test]
    fn action_map_is_the_scalar_map_in_every_lane() {
        for previous in EDGES.into_iter().chain([-4.0, 3.5, -3.75, 3.25, 1.0]) {
            for first in 1..=7u8 {
                let actions = [
                    first,
                    first % 7 + 1,
                    (first + 2) % 7 + 1,
                    (first + 4) % 7 + 1,
                ];
                let got = action_map(sp(previous), actions).to_array();
                for (l, &a) in actions.iter().enumerate() {
                    let want = crate::model::action::action_map(previous, a);
                    assert_eq!(got[l].to_bits(), want.to_bits(), "{previous:e}, action {a}");
                }
            }
        }
    }

    #[test]
    fn time_limit_reached_compares_unsigned() {
        let t = [0, 99, 100, u32::MAX];
        assert_eq!(time_limit_reached(t, 100), 0b1100);
        assert_eq!(time_limit_reached(t, 0), 0b1111);
        assert_eq!(time_limit_reached(t, u32::MAX), 0b1000);
    }
}
