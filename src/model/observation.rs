//! The 15-value observation (spec 6.1, 6.2): the ego's distance to the merge point, speed and
//! acceleration, then distance, speed and cooperation level of four main-lane neighbours (front,
//! fore_main, rear_main, merge) found with centre distances and the orthogonal projection;
//! absent neighbours read -3 (cooperation 0). Also the ego part of the inverse mapping (6.3).

use crate::model::geometry::{
    dist_to_merge, orthogonal_projection, Lane, MAIN_LANE_LENGTH, MAIN_LANE_VMAX, MERGE_LANE_LENGTH,
};

/// Length of the observation vector.
pub const OBS_DIM: usize = 15;
/// Raw value of an absent neighbour's distance and speed.
pub const ABSENT: f64 = -3.0;
/// Divisors of the normalisation (spec 6.2): the ego acceleration is divided by -4, so its sign flips.
pub const NORMALISERS: [f64; OBS_DIM] = [
    MAIN_LANE_LENGTH,
    MAIN_LANE_VMAX,
    -4.0, //
    MAIN_LANE_LENGTH,
    MAIN_LANE_VMAX,
    1.0, //
    MAIN_LANE_LENGTH,
    MAIN_LANE_VMAX,
    1.0, //
    MAIN_LANE_LENGTH,
    MAIN_LANE_VMAX,
    1.0, //
    MAIN_LANE_LENGTH,
    MAIN_LANE_VMAX,
    1.0,
];

/// Names of the 15 observation slots, in order (the per-env observation description).
pub const OBS_NAMES: [&str; OBS_DIM] = [
    "ego_dist_to_merge",
    "ego_speed",
    "ego_acceleration",
    "front_distance",
    "front_speed",
    "front_cooperation",
    "fore_main_distance",
    "fore_main_speed",
    "fore_main_cooperation",
    "rear_main_distance",
    "rear_main_speed",
    "rear_main_cooperation",
    "merge_distance",
    "merge_speed",
    "merge_cooperation",
];

/// A box that holds every observation a config can produce (the Gymnasium space's bounds), per
/// normalised slot (spec 6.2):
/// - ego distance to the merge point / 100 m: the ramp is 50 m, the main lane ends 50 m after
///   the merge point: [-0.5, 0.5];
/// - ego speed / 15 m/s: at most sqrt(v0² + 2 · 3.5 m/s² · 100 m) (the whole route at the
///   largest acceleration) plus one step of it;
/// - ego acceleration / -4 m/s²: the clamp [-4, 3.5] m/s² gives [-0.875, 1];
/// - neighbour distances / 100 m: |d| <= 150 m on the 150 m road, absent -0.03: [-2, 2];
/// - neighbour speeds / 15 m/s: absent -0.2; a C-IDM driver never exceeds the larger of its
///   desired speed and its initial speed (taken at mean + 10 standard deviations), plus 0.01;
/// - cooperation slots (true levels, beliefs or 0): [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObsBounds {
    pub low: [f32; OBS_DIM],
    pub high: [f32; OBS_DIM],
}

impl ObsBounds {
    pub fn of(cfg: &crate::model::config::ScenarioConfig) -> Self {
        use crate::model::action::EGO_MAX_ACCELERATION;
        let v0 = cfg.ego_initial_speed;
        let ego_v = (v0 * v0 + 2.0 * EGO_MAX_ACCELERATION * MAIN_LANE_LENGTH).sqrt()
            + EGO_MAX_ACCELERATION * crate::model::scenario::DT;
        let car_v = cfg
            .desired_speed
            .max()
            .max(cfg.initial_speed_mean + 10.0 * cfg.initial_speed_std);
        let (mut low, mut high) = ([0.0f32; OBS_DIM], [0.0f32; OBS_DIM]);
        low[..3].copy_from_slice(&[-0.5, 0.0, -0.875]);
        high[..3].copy_from_slice(&[0.5, (ego_v / MAIN_LANE_VMAX) as f32, 1.0]);
        for r in 0..4 {
            let b = 3 + 3 * r;
            low[b..b + 3].copy_from_slice(&[-2.0, -0.2, 0.0]);
            high[b..b + 3].copy_from_slice(&[
                2.0,
                ((car_v / MAIN_LANE_VMAX).max(0.0) + 0.01) as f32,
                1.0,
            ]);
        }
        ObsBounds { low, high }
    }
}

/// Neighbour roles in layout order; role r occupies raw slots 3 + 3r .. 3 + 3r + 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Front = 0,
    ForeMain = 1,
    RearMain = 2,
    Merge = 3,
}

/// Nearest car with s >= base (centre distance); ties go to the lowest index.
#[inline]
pub fn nearest_fore(base: f64, s: &[f64]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    let mut best_d = f64::INFINITY;
    for (k, &sk) in s.iter().enumerate() {
        let d = sk - base;
        if d >= 0.0 && d < best_d {
            best_d = d;
            best = Some((k, d));
        }
    }
    best
}

/// Nearest car with s <= base (centre distance); ties go to the lowest index.
#[inline]
pub fn nearest_rear(base: f64, s: &[f64]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    let mut best_d = f64::INFINITY;
    for (k, &sk) in s.iter().enumerate() {
        let d = base - sk;
        if d >= 0.0 && d < best_d {
            best_d = d;
            best = Some((k, d));
        }
    }
    best
}

/// The four neighbours (car index and centre distance) in layout order (spec 6.1).
pub fn neighbours(ego_lane: Lane, ego_s: f64, s: &[f64]) -> [Option<(usize, f64)>; 4] {
    let (near_base, proj_base) = bases(ego_lane, ego_s);
    [
        nearest_fore(near_base, s),
        nearest_fore(proj_base, s),
        nearest_rear(proj_base, s),
        nearest_rear(near_base, s),
    ]
}

/// `neighbours` over `order`, the car indices sorted by (s, index); exact for the same reason
/// as `cidm::cidm_accelerations_sorted`.
///
/// d = s - base is monotone in s, so each search's answer sits at a partition point of the
/// sorted positions: the first car with d >= 0 (fore) or the last with base - s >= 0 (rear).
/// The partition points are counts, and a count does not depend on the order it is taken in:
/// they run branch-free over the positions in id order, and only the answer and a tie of rounded
/// distances after it are read through `order`.
pub fn neighbours_sorted(
    ego_lane: Lane,
    ego_s: f64,
    s: &[f64],
    order: &[u8],
) -> [Option<(usize, f64)>; 4] {
    let n = order.len();
    let s = &s[..n];
    let (near_base, proj_base) = bases(ego_lane, ego_s);
    let (mut below_near, mut below_proj, mut upto_near, mut upto_proj) = (0, 0, 0, 0);
    for &x in s {
        below_near += !(x - near_base >= 0.0) as usize;
        below_proj += !(x - proj_base >= 0.0) as usize;
        upto_near += (near_base - x >= 0.0) as usize;
        upto_proj += (proj_base - x >= 0.0) as usize;
    }
    let at = |p: usize| s[order[p] as usize];
    let fore = |q: usize, base: f64| -> Option<(usize, f64)> {
        if q >= n {
            return None;
        }
        let d = at(q) - base;
        let mut best = order[q] as usize;
        for r in q + 1..n {
            if at(r) - base != d {
                break;
            }
            best = best.min(order[r] as usize);
        }
        Some((best, d))
    };
    let rear = |q: usize, base: f64| -> Option<(usize, f64)> {
        if q == 0 {
            return None;
        }
        let d = base - at(q - 1);
        let mut best = order[q - 1] as usize;
        for r in (0..q - 1).rev() {
            if base - at(r) != d {
                break;
            }
            best = best.min(order[r] as usize);
        }
        Some((best, d))
    };
    [
        fore(below_near, near_base),
        fore(below_proj, proj_base),
        rear(upto_proj, proj_base),
        rear(upto_near, near_base),
    ]
}

/// Search bases: the merge point (front, merge) and the ego's orthogonal projection
/// (fore_main, rear_main) on the ramp; the ego itself on the main lane.
#[inline]
fn bases(ego_lane: Lane, ego_s: f64) -> (f64, f64) {
    match ego_lane {
        Lane::Merge => (MAIN_LANE_LENGTH, orthogonal_projection(Lane::Merge, ego_s)),
        Lane::Main => (ego_s, ego_s),
    }
}

/// Raw (un-normalised) features from the ego and its `neighbours` (layout order). Cooperation
/// slots hold the true level when `observe_cooperation`, 0 otherwise.
#[allow(clippy::too_many_arguments)]
pub fn features_raw(
    ego_lane: Lane,
    ego_s: f64,
    ego_v: f64,
    ego_a: f64,
    neighbours: [Option<(usize, f64)>; 4],
    v: &[f64],
    cooperation: &[f64],
    observe_cooperation: bool,
) -> [f64; OBS_DIM] {
    let mut f = [ABSENT; OBS_DIM];
    f[0] = dist_to_merge(ego_lane, ego_s);
    f[1] = ego_v;
    f[2] = ego_a;
    for (r, nb) in neighbours.into_iter().enumerate() {
        let base = 3 + 3 * r;
        match nb {
            Some((k, d)) => {
                f[base] = d;
                f[base + 1] = v[k];
                f[base + 2] = if observe_cooperation {
                    cooperation[k]
                } else {
                    0.0
                };
            }
            None => f[base + 2] = 0.0,
        }
    }
    f
}

/// Normalise raw features into the network input (spec 6.2).
#[inline]
pub fn normalise(raw: &[f64; OBS_DIM], out: &mut [f32]) {
    for k in 0..OBS_DIM {
        out[k] = (raw[k] / NORMALISERS[k]) as f32;
    }
}

/// The ego part of the inverse mapping (spec 6.3): lane and arc length from a normalised
/// observation. d < 0 decodes to the ramp at s = L_R + d, else to the main lane at 100 + d.
pub fn decode_ego(obs: &[f64]) -> (Lane, f64, f64) {
    let d = obs[0] * NORMALISERS[0];
    let v = obs[1] * NORMALISERS[1];
    if d < 0.0 {
        (Lane::Merge, MERGE_LANE_LENGTH + d, v)
    } else {
        (Lane::Main, MAIN_LANE_LENGTH + d, v)
    }
}
