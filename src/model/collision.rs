//! Ego-versus-car collision test (spec 1.4): a broad phase on the centre distance, then the
//! separating-axis test of two 4.0 x 1.8 m oriented rectangles with strict inequalities, so that
//! touching counts as a collision. Main-lane cars are never tested against each other.

use crate::model::geometry::{CAR_LENGTH, CAR_WIDTH, MERGE_LANE_HEADING};

const HALF_LENGTH: f64 = CAR_LENGTH / 2.0;
const HALF_WIDTH: f64 = CAR_WIDTH / 2.0;
/// Centres farther apart than 2·√(L²/4 + W²/4) = 4.38634 m cannot overlap.
pub const BROAD_PHASE_RADIUS: f64 = 4.386342439892262;

/// A pose: centre x, centre y (m) and heading (rad).
pub type Pose = (f64, f64, f64);

/// (cos h, sin h). Every vehicle's heading is 0 (main lane) or the ramp's, so those two come
/// from a cache: the same bits as computing them, without the trigonometry that dominated the
/// planner's collision tests.
#[inline]
pub fn cos_sin(h: f64) -> (f64, f64) {
    static RAMP: std::sync::OnceLock<(f64, f64)> = std::sync::OnceLock::new();
    if h.to_bits() == 0 {
        (1.0, 0.0)
    } else if h.to_bits() == MERGE_LANE_HEADING.to_bits() {
        *RAMP.get_or_init(|| (MERGE_LANE_HEADING.cos(), MERGE_LANE_HEADING.sin()))
    } else {
        (h.cos(), h.sin())
    }
}

#[inline]
fn corners(p: Pose, (c, s): (f64, f64)) -> [(f64, f64); 4] {
    let (lx, ly) = (HALF_LENGTH * c, HALF_LENGTH * s);
    let (wx, wy) = (-HALF_WIDTH * s, HALF_WIDTH * c);
    [
        (p.0 + lx + wx, p.1 + ly + wy),
        (p.0 + lx - wx, p.1 + ly - wy),
        (p.0 - lx - wx, p.1 - ly - wy),
        (p.0 - lx + wx, p.1 - ly + wy),
    ]
}

#[inline]
fn project(pts: &[(f64, f64); 4], ax: f64, ay: f64) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for &(x, y) in pts {
        let p = x * ax + y * ay;
        lo = lo.min(p);
        hi = hi.max(p);
    }
    (lo, hi)
}

/// `true` when the centre distance passes the broad phase (the narrow test is needed).
#[inline]
pub fn broad_phase(dx: f64, dy: f64) -> bool {
    (dx * dx + dy * dy).sqrt() <= BROAD_PHASE_RADIUS
}

/// Cheap pre-filter, implied by the broad phase: sqrt(fl(dx² + dy²)) >= |dx|·(1 - 2⁻⁵²), so
/// |dx| beyond the radius plus a margin can never pass it.
pub const PREFILTER_DX: f64 = BROAD_PHASE_RADIUS + 1e-9;

/// Separating-axis test of two vehicles; touching rectangles collide.
pub fn vehicles_collide(a: Pose, b: Pose) -> bool {
    if (b.0 - a.0).abs() > PREFILTER_DX {
        return false;
    }
    if !broad_phase(b.0 - a.0, b.1 - a.1) {
        return false;
    }
    let (ta, tb) = (cos_sin(a.2), cos_sin(b.2));
    let (pa, pb) = (corners(a, ta), corners(b, tb));
    for (c, s) in [ta, tb] {
        for (ax, ay) in [(c, s), (-s, c)] {
            let (lo_a, hi_a) = project(&pa, ax, ay);
            let (lo_b, hi_b) = project(&pb, ax, ay);
            if hi_a < lo_b || hi_b < lo_a {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cached_headings_are_the_computed_trigonometry() {
        assert_eq!(cos_sin(0.0), (0.0f64.cos(), 0.0f64.sin()));
        let h = MERGE_LANE_HEADING;
        let (c, s) = cos_sin(h);
        assert_eq!(
            (c.to_bits(), s.to_bits()),
            (h.cos().to_bits(), h.sin().to_bits())
        );
        assert_eq!(cos_sin(0.3), (0.3f64.cos(), 0.3f64.sin()));
        // -0.0 is not the cached +0.0: sin(-0) = -0.
        assert_eq!(cos_sin(-0.0).1.to_bits(), (-0.0f64).sin().to_bits());
    }

    #[test]
    fn broad_radius_is_the_half_diagonal_sum() {
        assert_eq!(
            BROAD_PHASE_RADIUS,
            2.0 * (CAR_LENGTH * CAR_LENGTH / 4.0 + CAR_WIDTH * CAR_WIDTH / 4.0).sqrt()
        );
    }
}
