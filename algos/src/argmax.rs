//! The greedy choice's tie rule, in one place for every learner, policy and planner: the index
//! of the first maximum (strict `>`), as Julia's `argmax` and so the reference choose; and the
//! ε-greedy choice over a batch of Q-value rows that every learner acts with.

use rand::RngExt;

/// Index of the first maximum of `values` (0 for none; a NaN is never greater, so it is
/// chosen only where it stands first and nothing beats it).
#[inline]
pub fn argmax_first<T: PartialOrd>(values: impl IntoIterator<Item = T>) -> usize {
    let mut it = values.into_iter().enumerate();
    let Some((_, mut best_value)) = it.next() else {
        return 0;
    };
    let mut best = 0;
    for (i, v) in it {
        if v > best_value {
            best = i;
            best_value = v;
        }
    }
    best
}

/// ε-greedy actions for the `actions.len()` rows of `q` ([rows x n_actions]): a uniform
/// action with probability `eps`, else `argmax_first` of the row. With `eps` = 0 nothing is
/// drawn from `rng`, so greedy acting leaves the learner's stream where it was.
pub fn epsilon_greedy(
    q: &[f32],
    n_actions: usize,
    eps: f64,
    rng: &mut rand_xoshiro::Xoshiro256PlusPlus,
    actions: &mut [u8],
) {
    for (i, a) in actions.iter_mut().enumerate() {
        *a = if eps > 0.0 && rng.random::<f64>() < eps {
            rng.random_range(0..n_actions) as u8
        } else {
            argmax_first(&q[i * n_actions..(i + 1) * n_actions]) as u8
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_go_to_the_first_maximum() {
        assert_eq!(argmax_first([0.0, 2.0, 2.0, 1.0]), 1);
        assert_eq!(argmax_first([3.0f32, 3.0]), 0);
        assert_eq!(
            argmax_first([f64::NEG_INFINITY, f64::NEG_INFINITY, -1e300]),
            2
        );
        assert_eq!(argmax_first(Vec::<f64>::new()), 0);
        // As the loops it replaced: a NaN never wins, and one that stands first stays.
        assert_eq!(argmax_first([1.0, f64::NAN, 2.0]), 2);
        assert_eq!(argmax_first([f64::NAN, 5.0]), 0);
    }
}
