//! SIMD twins of the scalar kernels, over `wide::f64x4` with one scenario per lane (structure of
//! arrays across 4 scenarios): the IDM and C-IDM of spec 5 (twin of `cidm.rs`), the kinematics
//! of 2.2-2.3 (twin of `scenario.rs`), the collision broad phase of 1.4 and the observation of
//! 6.1-6.2 (twin of `observation.rs`).
//!
//! Bit-for-bit agreement with the scalar reference holds because both sides evaluate the same
//! expression trees with correctly rounded IEEE operations (no FMA, no reciprocal tricks) and
//! every branch of the scalar code is a `select` on the same comparison here. Absent cars are
//! stored at s = +inf, which no search, leader test or collision can pick.

use crate::cidm::{
    COMFORTABLE_DECELERATION, DYNAMIC_DENOMINATOR, MAX_ACCELERATION, MAX_DECELERATION, MERGE_GATE,
    MIN_GAP, TIME_HEADWAY,
};
use crate::config::NegativeGap;
use crate::geometry::{
    CAR_LENGTH, CIDM_MERGE_LANE_LENGTH, MAIN_LANE_LENGTH, MERGE_LANE_LENGTH, MERGE_LANE_START,
    RING_LENGTH, ROAD_END, WRAP_S,
};
use crate::observation::{ABSENT, NORMALISERS, OBS_DIM};
use crate::scenario::DT;
use wide::f64x4;

/// Scenarios per SIMD vector.
pub const LANES: usize = 4;
/// Four f64 lanes.
pub type F = f64x4;

const _: () = assert!(COMFORTABLE_DECELERATION == 2.0 && MAX_ACCELERATION == 2.0);

#[inline(always)]
fn sp(x: f64) -> F {
    F::splat(x)
}

/// Twin of `cidm::clamp_acceleration`.
#[inline(always)]
pub fn clamp_acceleration(a: F) -> F {
    let hi = a.simd_gt(sp(MAX_ACCELERATION));
    let ok = a.simd_ge(sp(-MAX_DECELERATION));
    hi.select(sp(MAX_ACCELERATION), ok.select(a, sp(-MAX_DECELERATION)))
}

/// Twin of `cidm::idm_acceleration`.
#[inline(always)]
pub fn idm_acceleration(v: F, v_oth: F, g: F, desired_speed: F, negative_gap: NegativeGap) -> F {
    let dv = v_oth - v;
    let s_star = sp(MIN_GAP) + v * sp(TIME_HEADWAY) - v * dv / sp(DYNAMIC_DENOMINATOR);
    let ratio = desired_speed
        .simd_gt(sp(0.0))
        .select(v / desired_speed, sp(1.0));
    let r2 = ratio * ratio;
    let q = s_star / g;
    let a = clamp_acceleration(sp(MAX_ACCELERATION) * (sp(1.0) - r2 * r2 - q * q));
    match negative_gap {
        NegativeGap::Formula => a,
        NegativeGap::Brake => g.simd_lt(sp(0.0)).select(sp(-MAX_DECELERATION), a),
    }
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
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn cidm_accelerations(
    ego: EgoX4,
    s: &[F],
    v: &[F],
    cooperation: &[F],
    desired_speed: &[F],
    negative_gap: NegativeGap,
    out: &mut [F],
) {
    cidm_kernel::<false>(
        ego,
        s,
        v,
        cooperation,
        desired_speed,
        negative_gap,
        out,
        &mut [],
    );
}

/// `cidm_accelerations` that also writes each car's plain IDM acceleration to its leader
/// (what a c = 0 driver takes) into `idm_out`: one leader search serves both.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn cidm_accelerations_and_idm(
    ego: EgoX4,
    s: &[F],
    v: &[F],
    cooperation: &[F],
    desired_speed: &[F],
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
) {
    cidm_kernel::<true>(
        ego,
        s,
        v,
        cooperation,
        desired_speed,
        negative_gap,
        out,
        idm_out,
    );
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn cidm_kernel<const IDM: bool>(
    ego: EgoX4,
    s: &[F],
    v: &[F],
    cooperation: &[F],
    desired_speed: &[F],
    negative_gap: NegativeGap,
    out: &mut [F],
    idm_out: &mut [F],
) {
    let n = s.len();
    let inf = sp(f64::INFINITY);
    let zero = sp(0.0);
    let ego_cand_s = ego.main.select(ego.s, inf);
    let mut ring_s = ego_cand_s;
    let mut ring_v = ego.main.select(ego.v, zero);
    for k in 0..n {
        let lt = s[k].simd_lt(ring_s);
        ring_s = lt.select(s[k], ring_s);
        ring_v = lt.select(v[k], ring_v);
    }
    let gate = ego.main.simd_eq(zero) & ego.s.simd_ge(sp(MERGE_GATE));
    let ttm_b = (sp(CIDM_MERGE_LANE_LENGTH) - ego.s) / ego.v;
    let ttm_b_inf = ttm_b.simd_eq(inf);
    for i in 0..n {
        let s_i = s[i];
        let v_i = v[i];
        let mut best_d = inf;
        let mut best_v = zero;
        let d = ego_cand_s - s_i;
        let ok = d.simd_ge(zero) & d.simd_lt(best_d);
        best_d = ok.select(d, best_d);
        best_v = ok.select(ego.v, best_v);
        for j in 0..n {
            if j == i {
                continue;
            }
            let d = s[j] - s_i;
            let ok = d.simd_ge(zero) & d.simd_lt(best_d);
            best_d = ok.select(d, best_d);
            best_v = ok.select(v[j], best_v);
        }
        let found = best_d.simd_lt(inf);
        let g = found.select(best_d - sp(CAR_LENGTH), sp(RING_LENGTH) - s_i + ring_s);
        let v_oth = found.select(best_v, ring_v);
        let a_idm = idm_acceleration(v_i, v_oth, g, desired_speed[i], negative_gap);
        if IDM {
            idm_out[i] = a_idm;
        }
        out[i] = if gate.any() {
            let ttm_a = (sp(MAIN_LANE_LENGTH) - s_i) / v_i;
            let ignore = ttm_a.simd_lt(zero) | ttm_a.simd_lt(ttm_b) | ttm_b_inf;
            let yields = gate & ttm_b.simd_lt(cooperation[i] * ttm_a);
            let yields = ignore.select(zero, yields);
            if yields.any() {
                let g_m = sp(MAIN_LANE_LENGTH) + (ego.s - sp(CIDM_MERGE_LANE_LENGTH))
                    - s_i
                    - sp(CAR_LENGTH);
                let a_merge = idm_acceleration(v_i, ego.v, g_m, desired_speed[i], negative_gap);
                let take = yields & a_merge.simd_lt(a_idm);
                take.select(a_merge, a_idm)
            } else {
                a_idm
            }
        } else {
            a_idm
        };
    }
}

/// Twin of `scenario::kinematics`.
#[inline(always)]
pub fn kinematics(v: F, a: F) -> (F, F) {
    let zero = sp(0.0);
    let ds = v * sp(DT) + sp(0.5) * a * sp(DT) * sp(DT);
    let v_new = v + a * sp(DT);
    (
        ds.simd_gt(zero).select(ds, zero),
        v_new.simd_gt(zero).select(v_new, zero),
    )
}

/// Move, clamp and wrap cars `0..n` with accelerations `acc`; absent cars stay at +inf.
#[inline]
pub fn propagate_cars(s: &mut [F], v: &mut [F], a: &mut [F], acc: &[F]) {
    let inf = sp(f64::INFINITY);
    let zero = sp(0.0);
    for k in 0..s.len() {
        let present = s[k].simd_lt(inf);
        let (ds, v_new) = kinematics(v[k], acc[k]);
        let x = s[k] + ds;
        let x = x.simd_gt(sp(ROAD_END)).select(sp(ROAD_END), x);
        let x = x.simd_ge(sp(WRAP_S)).select(zero, x);
        s[k] = present.select(x, inf);
        v[k] = present.select(v_new, zero);
        a[k] = present.select(acc[k], zero);
    }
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

/// Global x of the ego on either lane (twin of `geometry::global_pose`).
#[inline(always)]
pub fn ego_x(main: F, s: F) -> (F, F) {
    let t = s / sp(MERGE_LANE_LENGTH);
    let x_ramp = sp(MERGE_LANE_START.0) + t * sp(-MERGE_LANE_START.0);
    let y_ramp = sp(MERGE_LANE_START.1) + t * sp(-MERGE_LANE_START.1);
    (
        main.select(s - sp(MAIN_LANE_LENGTH), x_ramp),
        main.select(sp(0.0), y_ramp),
    )
}

/// Bitmask (bit = lane) of the scenarios where car `s_car` passes the collision broad phase
/// against the ego at global (ex, ey); the narrow phase runs scalar on those lanes only.
#[inline(always)]
pub fn broad_phase_mask(ex: F, ey: F, s_car: F) -> u32 {
    let dx = (s_car - sp(MAIN_LANE_LENGTH)) - ex;
    let dy = sp(0.0) - ey;
    (dx * dx + dy * dy)
        .sqrt()
        .simd_le(sp(crate::collision::BROAD_PHASE_RADIUS))
        .to_bitmask()
}

/// Twin of `observation::features_raw`: the raw 15 features of 4 scenarios, one row per slot.
/// With `INDEX`, `roles` receives each role's car index per lane (-1 when absent).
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
    observe_cooperation: bool,
    roles: &mut [F; 4],
) -> [F; OBS_DIM] {
    let inf = sp(f64::INFINITY);
    let zero = sp(0.0);
    let (x_e, _) = ego_x(ego_main, ego_s);
    let near_base = ego_main.select(ego_s, sp(MAIN_LANE_LENGTH));
    let proj_base = ego_main.select(ego_s, sp(MAIN_LANE_LENGTH) + x_e);
    let mut rows = [zero; OBS_DIM];
    rows[0] = ego_main.select(ego_s - sp(MAIN_LANE_LENGTH), ego_s - sp(MERGE_LANE_LENGTH));
    rows[1] = ego_v;
    rows[2] = ego_a;
    // (base, fore?) per role in layout order: front, fore_main, rear_main, merge.
    let searches = [
        (near_base, true),
        (proj_base, true),
        (proj_base, false),
        (near_base, false),
    ];
    for (r, (base, fore)) in searches.into_iter().enumerate() {
        let mut best_d = inf;
        let mut best_v = zero;
        let mut best_c = zero;
        let mut best_k = sp(-1.0);
        for k in 0..s.len() {
            let d = if fore { s[k] - base } else { base - s[k] };
            let ok = d.simd_ge(zero) & d.simd_lt(best_d);
            best_d = ok.select(d, best_d);
            best_v = ok.select(v[k], best_v);
            if observe_cooperation {
                best_c = ok.select(cooperation[k], best_c);
            }
            if INDEX {
                best_k = ok.select(sp(k as f64), best_k);
            }
        }
        if INDEX {
            roles[r] = best_k;
        }
        let found = best_d.simd_lt(inf);
        rows[3 + 3 * r] = found.select(best_d, sp(ABSENT));
        rows[4 + 3 * r] = found.select(best_v, sp(ABSENT));
        rows[5 + 3 * r] = found.select(best_c, zero);
    }
    rows
}

/// Twin of `observation::normalise`: writes lane l of raw `rows` into `out[l]` (a row of 15)
/// for lanes `0..out.len()`.
#[inline]
pub fn normalise(rows: &[F; OBS_DIM], out: &mut [&mut [f32]]) {
    let mut lanes = [[0.0f64; LANES]; OBS_DIM];
    for k in 0..OBS_DIM {
        lanes[k] = (rows[k] / sp(NORMALISERS[k])).to_array();
    }
    for (l, row) in out.iter_mut().enumerate() {
        for k in 0..OBS_DIM {
            row[k] = lanes[k][l] as f32;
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
