//! Ego-versus-car collision test (spec 1.4): a broad phase on the centre distance, then the
//! separating-axis test of two 4.0 x 1.8 m oriented rectangles with strict inequalities, so that
//! touching counts as a collision. Main-lane cars are never tested against each other.

use crate::geometry::{CAR_LENGTH, CAR_WIDTH};

const HALF_LENGTH: f64 = CAR_LENGTH / 2.0;
const HALF_WIDTH: f64 = CAR_WIDTH / 2.0;
/// Centres farther apart than 2·√(L²/4 + W²/4) = 4.38634 m cannot overlap.
pub const BROAD_PHASE_RADIUS: f64 = 4.386342439892262;

/// A pose: centre x, centre y (m) and heading (rad).
pub type Pose = (f64, f64, f64);

#[inline]
fn corners(p: Pose) -> [(f64, f64); 4] {
    let (c, s) = (p.2.cos(), p.2.sin());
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

/// Separating-axis test of two vehicles; touching rectangles collide.
pub fn vehicles_collide(a: Pose, b: Pose) -> bool {
    // Cheap pre-filter, implied by the broad phase: sqrt(fl(dx² + dy²)) >= |dx|·(1 - 2⁻⁵²), so
    // |dx| beyond the radius plus a margin can never pass it.
    if (b.0 - a.0).abs() > BROAD_PHASE_RADIUS + 1e-9 {
        return false;
    }
    if !broad_phase(b.0 - a.0, b.1 - a.1) {
        return false;
    }
    let (pa, pb) = (corners(a), corners(b));
    for h in [a.2, b.2] {
        let (c, s) = (h.cos(), h.sin());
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
    fn broad_radius_is_the_half_diagonal_sum() {
        assert_eq!(
            BROAD_PHASE_RADIUS,
            2.0 * (CAR_LENGTH * CAR_LENGTH / 4.0 + CAR_WIDTH * CAR_WIDTH / 4.0).sqrt()
        );
    }
}
