//! Road geometry of the generative merge MDP (spec 1.1 to 1.3): a 150 m main lane along the
//! x axis, a 49.99999999999999 m ramp at angle pi/7 ending at the merge point, 4.0 x 1.8 m cars.

/// Length of the main lane before the merge point, m (main-lane s of the merge point).
pub const MAIN_LANE_LENGTH: f64 = 100.0;
/// Length of the main lane after the merge point, m.
pub const AFTER_MERGE_LENGTH: f64 = 50.0;
/// Total main-lane length, m: the goal and the end clamp.
pub const ROAD_END: f64 = MAIN_LANE_LENGTH + AFTER_MERGE_LENGTH;
/// Main-lane speed normaliser of the observation, m/s.
pub const MAIN_LANE_VMAX: f64 = 15.0;
/// Main-lane cars at s >= ROAD_END - WRAP_AROUND_TOL respawn at s = 0 (spec 1.6), m.
pub const WRAP_AROUND_TOL: f64 = 2.0;
/// Main-lane s at which a car is wrapped back to 0, m.
pub const WRAP_S: f64 = ROAD_END - WRAP_AROUND_TOL;
/// Ring length used by the C-IDM's front-most-car rule (150, not 148: spec 5.2), m.
pub const RING_LENGTH: f64 = ROAD_END;
/// Ramp angle of the generative MDP, rad.
pub const MERGE_LANE_ANGLE: f64 = std::f64::consts::PI / 7.0;

/// Ramp start A = merge_point + polar(50, pi + pi/7), m (spec 1.1). `merge_lane_start()` computes
/// it and a test checks these are its exact bits.
pub const MERGE_LANE_START: (f64, f64) = (-45.048443395120955, -21.6941869558779);
/// Ramp length |A| in IEEE doubles: one ulp below 50 (spec 1.1, 17). The ramp exit test is
/// strict against this value, which decides the step on which the ego transfers.
pub const MERGE_LANE_LENGTH: f64 = 49.99999999999999;
/// Ramp heading atan2(-A.y, -A.x), rad.
pub const MERGE_LANE_HEADING: f64 = 0.4487989505128275;
/// The C-IDM builds its own environment with a pi/6 ramp whose length is exactly 50 m; its
/// time-to-merge and merge headway use this length (spec 1.1, 5.3).
pub const CIDM_MERGE_LANE_LENGTH: f64 = 50.0;

/// Vehicle length, m (ADM `VehicleDef()`).
pub const CAR_LENGTH: f64 = 4.0;
/// Vehicle width, m.
pub const CAR_WIDTH: f64 = 1.8;

/// Build the ramp start point the way the reference does: polar coordinates around the merge
/// point (0, 0) with angle pi + `angle`.
pub fn merge_lane_start(length: f64, angle: f64) -> (f64, f64) {
    let theta = std::f64::consts::PI + angle;
    (length * theta.cos(), length * theta.sin())
}

/// Ramp arc length as ADM computes it: the Euclidean norm of the segment.
pub fn merge_lane_length(start: (f64, f64)) -> f64 {
    (start.0 * start.0 + start.1 * start.1).sqrt()
}

/// Which lane a vehicle is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Lane {
    /// the on-ramp (only the ego drives there)
    Merge,
    /// the main lane
    Main,
}

/// Global pose (x, y, heading) of a vehicle at arc length `s` on `lane` (spec 1.2).
#[inline]
pub fn global_pose(lane: Lane, s: f64) -> (f64, f64, f64) {
    match lane {
        Lane::Main => (s - MAIN_LANE_LENGTH, 0.0, 0.0),
        Lane::Merge => {
            let t = s / MERGE_LANE_LENGTH;
            (
                MERGE_LANE_START.0 + t * (-MERGE_LANE_START.0),
                MERGE_LANE_START.1 + t * (-MERGE_LANE_START.1),
                MERGE_LANE_HEADING,
            )
        }
    }
}

/// Signed distance to the merge point, negative before it (spec 1.2 `dist_to_merge`).
#[inline]
pub fn dist_to_merge(lane: Lane, s: f64) -> f64 {
    match lane {
        Lane::Main => s - MAIN_LANE_LENGTH,
        Lane::Merge => s - MERGE_LANE_LENGTH,
    }
}

/// Orthogonal projection of a vehicle onto the main lane, used by the observation (spec 1.2 (1)).
#[inline]
pub fn orthogonal_projection(lane: Lane, s: f64) -> f64 {
    match lane {
        Lane::Main => s,
        Lane::Merge => MAIN_LANE_LENGTH + global_pose(Lane::Merge, s).0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_constants_are_the_computed_bits() {
        let a = merge_lane_start(50.0, MERGE_LANE_ANGLE);
        assert_eq!(a, MERGE_LANE_START);
        assert_eq!(merge_lane_length(a), MERGE_LANE_LENGTH);
        assert_eq!((-a.1).atan2(-a.0), MERGE_LANE_HEADING);
        assert_eq!(MERGE_LANE_LENGTH.next_up(), 50.0);
    }

    #[test]
    fn ramp_end_is_the_merge_point() {
        let (x, y, h) = global_pose(Lane::Merge, MERGE_LANE_LENGTH);
        assert_eq!((x, y), (0.0, 0.0));
        assert_eq!(h, MERGE_LANE_HEADING);
    }

    #[test]
    fn orthogonal_projection_example() {
        // spec 1.2: an ego 12 m before the merge point projects to s = 89.188 m.
        let s_proj = orthogonal_projection(Lane::Merge, MERGE_LANE_LENGTH - 12.0);
        assert!((s_proj - 89.188).abs() < 1e-3, "{s_proj}");
    }
}
