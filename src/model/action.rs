//! The ego's 7 actions (spec 3.1): jerk steps on the previous acceleration, a hard brake and a
//! release, clamped to the ego's limits [-4, 3.5] m/s² (spec 2.4).

/// Number of discrete actions.
pub const N_ACTIONS: usize = 7;
/// Ego acceleration floor, m/s² (`max_deceleration`); also the observation's normaliser.
pub const EGO_MAX_DECELERATION: f64 = -4.0;
/// Ego acceleration ceiling, m/s².
pub const EGO_MAX_ACCELERATION: f64 = 3.5;

/// Actions are numbered 1..=7 as in the reference; index = action - 1.
pub const ACTION_NAMES: [&str; N_ACTIONS] = [
    "hard-brake",
    "jerk-1.0",
    "jerk-0.5",
    "keep",
    "jerk+0.5",
    "jerk+1.0",
    "release",
];

/// Change of acceleration per decision of actions 2..=6, m/s² (indexed by action; 0 for the
/// others).
pub(crate) const JERKS: [f64; 8] = [0.0, 0.0, -1.0, -0.5, 0.0, 0.5, 1.0, 0.0];
/// Per action: all ones where the new acceleration is the jerk step, zero where it is fixed.
pub(crate) const STEPS: [u64; 8] = [0, 0, !0, !0, !0, !0, !0, 0];
/// The fixed new acceleration of actions 1 (hard brake) and 7 (release), m/s².
pub(crate) const FIXED: [f64; 8] = [0.0, EGO_MAX_DECELERATION, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];

/// The "keep acceleration" action.
pub const KEEP: u8 = 4;

/// The action number (1..=7, the reference's and the env's numbering) of a 0-based index (the
/// numbering of `coopmerge-algos`' learners and planners, and of Q-value columns): the one
/// place where the two numberings meet.
#[inline]
pub const fn action_of_index(index: usize) -> u8 {
    debug_assert!(index < N_ACTIONS);
    index as u8 + 1
}

/// The 0-based index of action number `action` (1..=7); `action_of_index`'s inverse.
#[inline]
pub const fn index_of_action(action: u8) -> usize {
    debug_assert!(action >= 1 && action as usize <= N_ACTIONS);
    action as usize - 1
}

/// `true` for an action number in 1..=7.
#[inline]
pub fn is_valid(action: u8) -> bool {
    (1..=N_ACTIONS as u8).contains(&action)
}

/// New ego acceleration from the previous one (spec 3.1). `action` must be in 1..=7.
#[inline]
pub fn action_map(previous: f64, action: u8) -> f64 {
    // Branch-free: with random or learned actions the branches of a `match` mispredicted
    // (action_map was an eighth of the batch engine's kinematics pass). The jerk step and its
    // clamp run for every action, and a mask picks it or the fixed value.
    let a = action as usize & 7;
    let x = previous + JERKS[a];
    // min/max are the spec's clamp for every non-NaN x (the acceleration is never NaN).
    let x = x.min(EGO_MAX_ACCELERATION).max(EGO_MAX_DECELERATION);
    f64::from_bits((x.to_bits() & STEPS[a]) | (FIXED[a].to_bits() & !STEPS[a]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_two_numberings_meet_in_one_place() {
        for i in 0..N_ACTIONS {
            let a = action_of_index(i);
            assert!(is_valid(a));
            assert_eq!(index_of_action(a), i);
            assert_eq!(ACTION_NAMES[index_of_action(a)], ACTION_NAMES[i]);
        }
        assert_eq!(action_of_index(3), KEEP);
    }

    /// Spec 3.1 as first written here, with branches: the oracle of the branch-free map.
    fn action_map_by_cases(previous: f64, action: u8) -> f64 {
        match action {
            1 => EGO_MAX_DECELERATION,
            7 => 0.0,
            a => {
                let x = previous + [-1.0, -0.5, 0.0, 0.5, 1.0][(a - 2) as usize];
                if x > EGO_MAX_ACCELERATION {
                    EGO_MAX_ACCELERATION
                } else if x < EGO_MAX_DECELERATION {
                    EGO_MAX_DECELERATION
                } else {
                    x
                }
            }
        }
    }

    #[test]
    fn the_branch_free_map_gives_the_bits_of_the_cases() {
        let mut previous = vec![0.0, -0.0, 3.5, -4.0, 3.0, 2.5, -3.0, -3.5, 1e-300, -1e-300];
        previous.extend((0..2000).map(|k| -4.5 + k as f64 * 0.004_123_7));
        for &p in &previous {
            for a in 1..=7 {
                assert_eq!(
                    action_map(p, a).to_bits(),
                    action_map_by_cases(p, a).to_bits(),
                    "previous {p}, action {a}"
                );
            }
        }
    }

    #[test]
    fn keep_and_small_jerks_are_exact() {
        // The spec 12.4.1 cases live in tests/spec_conformance.rs.
        assert_eq!(action_map(1.25, KEEP), 1.25);
        assert!(is_valid(7) && !is_valid(0) && !is_valid(8));
        assert_eq!(action_map(0.0, 3), -0.5);
    }
}
