//! Main-lane drivers: the IDM (spec 5.1), leader selection with the ring rule (5.2) and the
//! cooperative C-IDM yielding rule (5.3, 5.4). Scalar reference; `engine/simd.rs` holds the f64x4
//! twin, and the two agree bit for bit because both use the same IEEE operations in the same order.

use crate::model::config::{NegativeGap, MAX_CARS};
use crate::model::geometry::{CAR_LENGTH, CIDM_MERGE_LANE_LENGTH, MAIN_LANE_LENGTH, RING_LENGTH};

/// The main-lane cars' columns that the driver model reads, car k at index k of each: position
/// s along the main lane (m), speed v (m/s), cooperation level c in [0, 1], desired speed
/// (m/s). `T` is `f64` for the scalar engine and `simd::F` (one scenario per lane, absent cars
/// at s = +inf) for the batch engine, so a kernel and its scalar twin take the same view.
#[derive(Debug, Clone, Copy)]
pub struct Cars<'a, T> {
    pub s: &'a [T],
    pub v: &'a [T],
    pub cooperation: &'a [T],
    pub desired_speed: &'a [T],
}

impl<'a, T> Cars<'a, T> {
    /// The view of four columns of one length.
    #[inline]
    pub fn new(s: &'a [T], v: &'a [T], cooperation: &'a [T], desired_speed: &'a [T]) -> Self {
        debug_assert!(
            v.len() == s.len() && cooperation.len() == s.len() && desired_speed.len() == s.len(),
            "the car columns differ in length"
        );
        Cars {
            s,
            v,
            cooperation,
            desired_speed,
        }
    }
}

/// minimum gap s₀, m
pub const MIN_GAP: f64 = 2.0;
/// time headway T, s
pub const TIME_HEADWAY: f64 = 1.5;
/// maximum acceleration a_max, m/s²
pub const MAX_ACCELERATION: f64 = 2.0;
/// comfortable deceleration b, m/s²
pub const COMFORTABLE_DECELERATION: f64 = 2.0;
/// braking clamp d_max, m/s²
pub const MAX_DECELERATION: f64 = 2.0;
/// 2·√(a_max·b), the denominator of the dynamic term of s*; exactly 4 for these parameters
pub const DYNAMIC_DENOMINATOR: f64 = 4.0;
/// The merging vehicle is considered once its ramp s is at least this, m (`fov`, spec 5.3 step 2)
pub const MERGE_GATE: f64 = 20.0;

/// Clamp an IDM output to [-d_max, a_max]. NaN (s* = 0 with g = 0, where the reference asserts)
/// brakes at -d_max instead of poisoning the state.
#[inline]
pub fn clamp_acceleration(a: f64) -> f64 {
    // `f64::max` returns the non-NaN operand, so NaN lands on -d_max; max/min compile to
    // branch-free instructions (the clamp is hit often and unpredictably in dense traffic).
    a.max(-MAX_DECELERATION).min(MAX_ACCELERATION)
}

/// IDM acceleration of a car at speed `v` behind a leader at `v_oth` with bumper headway `g`
/// (exponent δ = 4), clamped (spec 5.1).
#[inline]
pub fn idm_acceleration(
    v: f64,
    v_oth: f64,
    g: f64,
    desired_speed: f64,
    negative_gap: NegativeGap,
) -> f64 {
    // Branch-free: the formula runs for every car and the `Brake` rule selects at the end, so
    // vectorised loops over cars load their inputs with plain loads (an early return made
    // LLVM mask the loads, and masked loads of freshly stored leaders stalled the pipeline).
    let dv = v_oth - v;
    let s_star = MIN_GAP + v * TIME_HEADWAY - v * dv / DYNAMIC_DENOMINATOR;
    let ratio = if desired_speed > 0.0 {
        v / desired_speed
    } else {
        1.0
    };
    let r2 = ratio * ratio;
    let q = s_star / g;
    let a = clamp_acceleration(MAX_ACCELERATION * (1.0 - r2 * r2 - q * q));
    if negative_gap == NegativeGap::Brake && g < 0.0 {
        -MAX_DECELERATION
    } else {
        a
    }
}

/// The ego as the main-lane drivers see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EgoView {
    /// no ego in the scene (burn-in)
    Absent,
    /// on the ramp at ramp arc length `s` with speed `v`: a merging vehicle, never a leader
    Merge { s: f64, v: f64 },
    /// on the main lane: an ordinary leader candidate, first in scene order
    Main { s: f64, v: f64 },
}

/// Accelerations of every main-lane car from the pre-step scene (spec 2.2 step 4, 5.2, 5.3),
/// computed literally as the spec states them: an O(n²) leader search. This is the oracle of
/// `cidm_accelerations_sorted` (the scalar engine's fast path) and of the SIMD twin.
///
/// `s`, `v`, `cooperation` and `desired_speed` hold the cars in id order; `out[k]` receives
/// car k's acceleration.
pub fn cidm_accelerations(
    ego: EgoView,
    cars: Cars<'_, f64>,
    negative_gap: NegativeGap,
    out: &mut [f64],
) {
    let Cars {
        s,
        v,
        cooperation,
        desired_speed,
    } = cars;
    let n = s.len();
    debug_assert!(
        v.len() == n && cooperation.len() == n && desired_speed.len() == n && out.len() >= n
    );
    // Ring rule (spec 5.2): the main-lane vehicle with the smallest s, first in scene order.
    let (mut ring_s, mut ring_v) = match ego {
        EgoView::Main { s, v } => (s, v),
        _ => (f64::INFINITY, 0.0),
    };
    for k in 0..n {
        if s[k] < ring_s {
            ring_s = s[k];
            ring_v = v[k];
        }
    }
    // The merging vehicle, considered only from ramp s >= 20 m (spec 5.3 steps 1-2).
    let merging = match ego {
        EgoView::Merge { s, v } if s >= MERGE_GATE => {
            Some((s, v, (CIDM_MERGE_LANE_LENGTH - s) / v))
        }
        _ => None,
    };
    for i in 0..n {
        let s_i = s[i];
        // Leader: nearest main-lane vehicle with s_j >= s_i; ties go to the first in scene order.
        let mut best_d = f64::INFINITY;
        let mut best_v = 0.0;
        if let EgoView::Main { s: s_e, v: v_e } = ego {
            let d = s_e - s_i;
            if d >= 0.0 && d < best_d {
                best_d = d;
                best_v = v_e;
            }
        }
        for j in 0..n {
            if j == i {
                continue;
            }
            let d = s[j] - s_i;
            if d >= 0.0 && d < best_d {
                best_d = d;
                best_v = v[j];
            }
        }
        let (g, v_oth) = if best_d < f64::INFINITY {
            (best_d - CAR_LENGTH, best_v)
        } else {
            // Front-most car: centre-to-centre headway over the 150 m ring.
            (RING_LENGTH - s_i + ring_s, ring_v)
        };
        out[i] = car_acceleration(
            g,
            v_oth,
            s_i,
            v[i],
            cooperation[i],
            desired_speed[i],
            merging,
            negative_gap,
        );
    }
}

/// Sort car indices by (s, index) in place: an insertion sort, linear when `order` is already
/// nearly sorted (cars rarely pass each other; a wrap moves one car from the back to the front).
/// `order` must be a permutation of `0..s.len()`.
///
/// The keys are gathered into road order first, and the same pass checks that they are
/// already strictly increasing: most steps change nothing and stop there. Otherwise the sort
/// compares the gathered keys instead of loading each through `order`.
#[inline]
pub fn sort_by_position(s: &[f64], order: &mut [u8]) {
    let n = order.len();
    let mut key = [0.0; MAX_CARS];
    let (mut descents, mut cut) = (0, 0);
    let mut prev = f64::NEG_INFINITY;
    for p in 0..n {
        // Checked in the same pass, in registers: reading the keys back as vectors right
        // after storing them one by one stalls on store forwarding.
        let x = s[order[p] as usize];
        key[p] = x;
        if !(prev < x) {
            descents += 1;
            cut = p;
        }
        prev = x;
    }
    if descents == 0 {
        return;
    }
    // A wrap moves the front-most cars to s = 0: the keys are then two increasing runs, and
    // when the last key is below the first, the rotation that puts the second run first is
    // strictly increasing, hence the sorted order (no equal keys, so no index tie-break).
    if descents == 1 && key[n - 1] < key[0] {
        order.rotate_left(cut);
        return;
    }
    for a in 1..n {
        let (x, sx) = (order[a], key[a]);
        let mut b = a;
        while b > 0 {
            let (y, sy) = (order[b - 1], key[b - 1]);
            if sy > sx || (sy == sx && y > x) {
                order[b] = y;
                key[b] = sy;
                b -= 1;
            } else {
                break;
            }
        }
        order[b] = x;
        key[b] = sx;
    }
}

/// The same accelerations as `cidm_accelerations`, bit for bit, in O(n) given `order`, the car
/// indices sorted by (s, index) (`sort_by_position`).
///
/// Why it is exact: for fixed s_i, d = s_j - s_i is a non-decreasing function of s_j in IEEE
/// arithmetic, so the smallest d over the candidates (s_j >= s_i, j != i) is the d of the first
/// candidate in sorted order, and every candidate with that same rounded d follows it
/// contiguously; among those the lowest scene index wins, as with the literal strict `<` scan.
/// The ego (scene index 0) wins every tie.
pub fn cidm_accelerations_sorted(
    ego: EgoView,
    cars: Cars<'_, f64>,
    order: &[u8],
    negative_gap: NegativeGap,
    out: &mut [f64],
) {
    let Cars {
        s,
        v,
        cooperation,
        desired_speed,
    } = cars;
    let n = s.len();
    debug_assert_eq!(order.len(), n);
    let (ring_s, ring_v) = match (ego, order.first()) {
        (EgoView::Main { s: s_e, .. }, Some(&m)) if s_e > s[m as usize] => {
            (s[m as usize], v[m as usize])
        }
        (EgoView::Main { s: s_e, v: v_e }, _) => (s_e, v_e),
        (_, Some(&m)) => (s[m as usize], v[m as usize]),
        (_, None) => return,
    };
    let merging = match ego {
        EgoView::Merge { s, v } if s >= MERGE_GATE => {
            Some((s, v, (CIDM_MERGE_LANE_LENGTH - s) / v))
        }
        _ => None,
    };
    // Three passes instead of one loop: the leader search branches on the data, and when the
    // IDM's divisions sat behind those branches each car waited for the previous car's
    // quotients (perf put half of this function on the instructions after `vdivsd`). Apart,
    // the arithmetic pass is straight-line code whose divisions overlap across cars.
    let mut gap = [0.0; MAX_CARS];
    let mut v_oth = [0.0; MAX_CARS];
    leaders_sorted(ego, s, v, order, (ring_s, ring_v), &mut gap, &mut v_oth);
    for i in 0..n {
        out[i] = idm_acceleration(v[i], v_oth[i], gap[i], desired_speed[i], negative_gap);
    }
    if let Some((s_b, v_b, ttm_b)) = merging {
        // Most cars ignore the merging vehicle or do not yield to it: decide that for all cars
        // first (one division each, in SIMD), then run the second IDM only where it is needed.
        let mut yields: u32 = 0;
        for i in 0..n {
            yields |= (considers_merging(s[i], v[i], cooperation[i], ttm_b) as u32) << i;
        }
        while yields != 0 {
            let i = yields.trailing_zeros() as usize;
            out[i] = yield_to_merging(out[i], s[i], v[i], desired_speed[i], s_b, v_b, negative_gap);
            yields &= yields - 1;
        }
    }
}

/// Bumper headway (m) and speed (m/s) of every car's leader (spec 5.2), written in id order,
/// given `order` (car indices sorted by (s, index)) and the ring rule's (s, v).
///
/// Without ties, car `order[p]` follows `order[p + 1]` and the front-most car the ring
/// vehicle, which is straight-line code over the positions in road order. Ties (two cars at one
/// s, or two candidates whose rounded distances d = s_j - s_i agree) take `leaders_general`,
/// which resolves them as the literal strict-`<` scan does.
#[inline]
fn leaders_sorted(
    ego: EgoView,
    s: &[f64],
    v: &[f64],
    order: &[u8],
    (ring_s, ring_v): (f64, f64),
    gap: &mut [f64; MAX_CARS],
    v_oth: &mut [f64; MAX_CARS],
) {
    let n = order.len();
    if n == 0 {
        return;
    }
    let mut key = [0.0; MAX_CARS];
    let mut ties = false;
    let (mut k1, mut k2) = (f64::NAN, f64::NAN);
    for p in 0..n {
        // The tie test runs in this pass, in registers: reading the keys back as vectors
        // right after storing them one by one stalls on store forwarding.
        let x = s[order[p] as usize];
        key[p] = x;
        ties |= (x == k1) | (x - k2 == k1 - k2);
        (k2, k1) = (k1, x);
    }
    if ties {
        return leaders_general(ego, s, v, order, (ring_s, ring_v), gap, v_oth);
    }
    for p in 0..n - 1 {
        let i = order[p] as usize;
        gap[i] = key[p + 1] - key[p] - CAR_LENGTH;
        v_oth[i] = v[order[p + 1] as usize];
    }
    let last = order[n - 1] as usize;
    gap[last] = RING_LENGTH - key[n - 1] + ring_s;
    v_oth[last] = ring_v;
    if let EgoView::Main { s: s_e, v: v_e } = ego {
        // The ego is a candidate too, and wins ties (scene index 0): it leads a car when it is
        // at or ahead of it and no farther than the car's own leader. A pass of its own, which
        // recomputes d: folded into the loop above it cost 4 % of a scalar env step.
        for p in 0..n {
            let i = order[p] as usize;
            let d_e = s_e - key[p];
            let d = if p + 1 < n {
                key[p + 1] - key[p]
            } else {
                f64::INFINITY
            };
            if d_e >= 0.0 && d_e <= d {
                gap[i] = d_e - CAR_LENGTH;
                v_oth[i] = v_e;
            }
        }
    }
}

/// `leaders_sorted` for scenes with ties: the group of cars at the same s and the run of
/// candidates at the same rounded distance are walked explicitly.
fn leaders_general(
    ego: EgoView,
    s: &[f64],
    v: &[f64],
    order: &[u8],
    (ring_s, ring_v): (f64, f64),
    gap: &mut [f64; MAX_CARS],
    v_oth: &mut [f64; MAX_CARS],
) {
    let n = order.len();
    for p in 0..n {
        let i = order[p] as usize;
        let s_i = s[i];
        // Start of the group of cars at exactly s_i (they precede i when their index is lower).
        let mut q = p;
        while q > 0 && s[order[q - 1] as usize] == s_i {
            q -= 1;
        }
        let mut r = if q == p { p + 1 } else { q };
        let mut best: Option<(f64, usize)> = None;
        if r < n {
            let j = order[r] as usize;
            let d = s[j] - s_i;
            let mut bj = j;
            r += 1;
            loop {
                if r == p {
                    r += 1;
                }
                if r >= n {
                    break;
                }
                let j2 = order[r] as usize;
                if s[j2] - s_i != d {
                    break;
                }
                bj = bj.min(j2);
                r += 1;
            }
            best = Some((d, bj));
        }
        (gap[i], v_oth[i]) = match (ego, best) {
            (EgoView::Main { s: s_e, v: v_e }, b)
                if s_e - s_i >= 0.0 && b.is_none_or(|(d, _)| s_e - s_i <= d) =>
            {
                (s_e - s_i - CAR_LENGTH, v_e)
            }
            (_, Some((d, j))) => (d - CAR_LENGTH, v[j]),
            (_, None) => (RING_LENGTH - s_i + ring_s, ring_v),
        };
    }
}

/// The merging vehicle as the C-IDM sees it: ramp s, speed, time to merge (None outside the gate).
type Merging = Option<(f64, f64, f64)>;

/// IDM to the leader (headway `g`, speed `v_oth`), then the yielding rule.
#[inline]
#[allow(clippy::too_many_arguments)]
fn car_acceleration(
    g: f64,
    v_oth: f64,
    s_i: f64,
    v_i: f64,
    cooperation: f64,
    desired_speed: f64,
    merging: Merging,
    negative_gap: NegativeGap,
) -> f64 {
    let a_idm = idm_acceleration(v_i, v_oth, g, desired_speed, negative_gap);
    match merging {
        Some((s_b, v_b, ttm_b)) => cidm_merge(
            a_idm,
            s_i,
            v_i,
            cooperation,
            desired_speed,
            s_b,
            v_b,
            ttm_b,
            negative_gap,
        ),
        None => a_idm,
    }
}

/// The yielding decision of spec 5.3 steps 3-5 for one car, given its IDM acceleration and the
/// merging vehicle's ramp s, speed and time to merge.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn cidm_merge(
    a_idm: f64,
    s_i: f64,
    v_i: f64,
    cooperation: f64,
    desired_speed: f64,
    s_b: f64,
    v_b: f64,
    ttm_b: f64,
    negative_gap: NegativeGap,
) -> f64 {
    if considers_merging(s_i, v_i, cooperation, ttm_b) {
        yield_to_merging(a_idm, s_i, v_i, desired_speed, s_b, v_b, negative_gap)
    } else {
        a_idm
    }
}

/// Spec 5.3 steps 3-4: the car does not ignore the merging vehicle (time to merge `ttm_b`) and
/// its cooperation level makes it consider it.
#[inline]
pub fn considers_merging(s_i: f64, v_i: f64, cooperation: f64, ttm_b: f64) -> bool {
    let ttm_a = (MAIN_LANE_LENGTH - s_i) / v_i;
    // IEEE semantics: NaN compares false everywhere; d/0 is +inf (spec 5.3 notes).
    // `|` and `&`, not `||` and `&&`: with short circuits the vectorised loop over cars
    // loaded `cooperation` through masked loads.
    let ignore = (ttm_a < 0.0) | (ttm_a < ttm_b) | (ttm_b == f64::INFINITY);
    !ignore & (ttm_b < cooperation * ttm_a)
}

/// Spec 5.3 step 5: the lower of the car's IDM acceleration and the IDM towards the merging
/// vehicle (ramp s `s_b`, speed `v_b`), whose headway is measured from the merge point.
#[inline]
pub fn yield_to_merging(
    a_idm: f64,
    s_i: f64,
    v_i: f64,
    desired_speed: f64,
    s_b: f64,
    v_b: f64,
    negative_gap: NegativeGap,
) -> f64 {
    let g_m = MAIN_LANE_LENGTH + (s_b - CIDM_MERGE_LANE_LENGTH) - s_i - CAR_LENGTH;
    let a_merge = idm_acceleration(v_i, v_b, g_m, desired_speed, negative_gap);
    if a_merge < a_idm {
        a_merge
    } else {
        a_idm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn idm_table_spec_5_1() {
        let f = NegativeGap::Formula;
        let b = NegativeGap::Brake;
        assert!(close(
            idm_acceleration(5.0, 5.0, 10.0, 5.0, f),
            -1.805,
            1e-12
        ));
        assert!(close(
            idm_acceleration(5.0, 5.0, 20.0, 5.0, f),
            -0.45125,
            1e-12
        ));
        assert!(close(
            idm_acceleration(4.9, 4.9, 150.0, 5.0, f),
            0.147493,
            1e-6
        ));
        assert_eq!(idm_acceleration(5.0, 0.0, 5.0, 5.0, f), -2.0);
        assert_eq!(idm_acceleration(5.0, 5.0, -1.0, 5.0, f), -2.0);
        assert_eq!(idm_acceleration(5.0, 5.0, -1.0, 5.0, b), -2.0);
        assert_eq!(idm_acceleration(0.0, 0.0, -4.0, 5.0, f), 1.5);
        assert_eq!(idm_acceleration(0.0, 0.0, -4.0, 5.0, b), -2.0);
        assert_eq!(idm_acceleration(0.0, 5.0, -2.0, 5.0, f), 0.0);
        assert_eq!(idm_acceleration(0.0, 5.0, -2.0, 5.0, b), -2.0);
    }

    #[test]
    fn zero_headway_brakes_at_the_clamp() {
        assert_eq!(
            idm_acceleration(3.0, 3.0, 0.0, 5.0, NegativeGap::Formula),
            -2.0
        );
        // v = 1, v_oth = 15 gives s* = 2 + 1.5 - 14/4 = 0 exactly; with g = 0 the ratio is NaN,
        // where the reference asserts. We brake at the clamp instead.
        assert_eq!(
            idm_acceleration(1.0, 15.0, 0.0, 5.0, NegativeGap::Formula),
            -2.0
        );
    }

    #[test]
    fn zero_desired_speed_uses_ratio_one() {
        // ratio 1: a = 2(1 - 1 - (s*/g)²)
        let a = idm_acceleration(3.0, 3.0, 100.0, 0.0, NegativeGap::Formula);
        let s_star: f64 = 2.0 + 4.5;
        assert!(close(a, 2.0 * (-(s_star / 100.0).powi(2)), 1e-12));
    }
}
