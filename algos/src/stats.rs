//! Confidence intervals for evaluation metrics: Wilson score intervals for rates (collisions,
//! time-outs) and normal/Student-t intervals for means (steps), as reported beside the paper's
//! table (spec section 11.4); and the two-sample comparisons of an ablation grid's cells over
//! seeds (bootstrap interval, permutation test).

/// Two-sided 95 % standard-normal quantile.
pub const Z95: f64 = 1.959_963_984_540_054;

/// Wilson score interval for `successes` out of `n` trials at normal quantile `z`.
///
/// Returns `(low, high)` as fractions in [0, 1]. With `n == 0` the interval is the whole
/// [0, 1], since nothing is known.
pub fn wilson_interval(successes: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n_f = n as f64;
    let p = successes as f64 / n_f;
    let z2 = z * z;
    let denom = 1.0 + z2 / n_f;
    let centre = (p + z2 / (2.0 * n_f)) / denom;
    let half = z * ((p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt()) / denom;
    // The bounds are exactly 0 and 1 at the extremes; the formula leaves rounding dust there.
    let lo = if successes == 0 {
        0.0
    } else {
        (centre - half).max(0.0)
    };
    let hi = if successes == n {
        1.0
    } else {
        (centre + half).min(1.0)
    };
    (lo, hi)
}

/// Mean, sample standard deviation and 95 % interval half-width of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanInterval {
    pub mean: f64,
    pub std: f64,
    /// half-width of the 95 % interval of the mean (Student t with n - 1 degrees of freedom)
    pub half_width: f64,
    pub n: usize,
}

/// Two-sided 95 % Student-t quantile for `dof` degrees of freedom, exact (statrs' inverse CDF;
/// it replaced a 3-decimal table with an approximate tail, 2.0365 against 2.0395 at 31).
pub fn t95(dof: usize) -> f64 {
    t_quantile(0.975, dof)
}

/// The `p` quantile of Student's t with `dof` degrees of freedom (infinite for 0).
pub fn t_quantile(p: f64, dof: usize) -> f64 {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    if dof == 0 {
        return f64::INFINITY;
    }
    StudentsT::new(0.0, 1.0, dof as f64)
        .expect("a positive number of degrees of freedom")
        .inverse_cdf(p)
}

/// Upper tail P(X >= `x`) of the chi-squared distribution with `dof` degrees of freedom: the
/// p-value of a sum of `dof` squared independent z-scores.
pub fn chi_squared_sf(x: f64, dof: usize) -> f64 {
    use statrs::distribution::{ChiSquared, ContinuousCDF};
    if dof == 0 || x.is_nan() {
        return f64::NAN;
    }
    ChiSquared::new(dof as f64)
        .expect("a positive number of degrees of freedom")
        .sf(x.max(0.0))
}

/// Mean with a 95 % Student-t interval. An empty sample gives NaN mean and an infinite width;
/// one value gives a zero standard deviation and an infinite width.
pub fn mean_interval(values: &[f64]) -> MeanInterval {
    let n = values.len();
    if n == 0 {
        return MeanInterval {
            mean: f64::NAN,
            std: f64::NAN,
            half_width: f64::INFINITY,
            n,
        };
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return MeanInterval {
            mean,
            std: 0.0,
            half_width: f64::INFINITY,
            n,
        };
    }
    let var = values.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt();
    MeanInterval {
        mean,
        std,
        half_width: t95(n - 1) * std / (n as f64).sqrt(),
        n,
    }
}

/// The difference of two samples' means, `mean(a) - mean(b)`, with a percentile-bootstrap 95 %
/// interval and a two-sided permutation-test p-value: how two cells of an ablation grid (their
/// per-seed results) compare when a handful of seeds is all there is and nothing is assumed
/// about their distribution.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Difference {
    pub diff: f64,
    pub ci95: [f64; 2],
    pub p_value: f64,
    /// whether `p_value` enumerates every relabelling (else `resamples` random ones)
    pub exact: bool,
}

/// Relabellings enumerated exactly up to this many; beyond, a Monte Carlo test.
pub const EXACT_PERMUTATIONS: u64 = 1 << 20;

fn mean_of(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Percentile-bootstrap 95 % interval of `mean(a) - mean(b)`: `resamples` times, each sample is
/// resampled with replacement on its own (the samples are independent: two cells' training
/// seeds share nothing but their numbers), and the 2.5 % and 97.5 % quantiles of the
/// differences are taken (linear interpolation between order statistics). Deterministic in
/// `seed`. Empty samples give NaN.
pub fn bootstrap_diff_ci(a: &[f64], b: &[f64], resamples: usize, seed: u64) -> [f64; 2] {
    use rand::{RngExt, SeedableRng};
    if a.is_empty() || b.is_empty() || resamples == 0 {
        return [f64::NAN; 2];
    }
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
    let resample = |v: &[f64], rng: &mut rand_xoshiro::Xoshiro256PlusPlus| {
        (0..v.len())
            .map(|_| v[rng.random_range(0..v.len())])
            .sum::<f64>()
            / v.len() as f64
    };
    let mut diffs: Vec<f64> = (0..resamples)
        .map(|_| resample(a, &mut rng) - resample(b, &mut rng))
        .collect();
    diffs.sort_by(f64::total_cmp);
    [
        quantile_sorted(&diffs, 0.025),
        quantile_sorted(&diffs, 0.975),
    ]
}

/// The `q` quantile of sorted values, interpolating linearly (R's type 7).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Two-sided permutation test of equal means: the share of relabellings of the pooled values
/// into groups of |a| and |b| whose |mean difference| is at least the observed one. Every
/// relabelling is enumerated when there are at most [`EXACT_PERMUTATIONS`] (10 seeds against
/// 10: 184 756); otherwise `resamples` random ones, with the observed labelling counted in
/// (p = (k + 1) / (resamples + 1), never 0). Returns (p, exact).
pub fn permutation_p_value(a: &[f64], b: &[f64], resamples: usize, seed: u64) -> (f64, bool) {
    use rand::{seq::SliceRandom, SeedableRng};
    let (n, m) = (a.len(), b.len());
    if n == 0 || m == 0 {
        return (f64::NAN, true);
    }
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    let total: f64 = pooled.iter().sum();
    let observed = (mean_of(a) - mean_of(b)).abs();
    // A relabelling is as extreme when its difference reaches the observed one up to rounding.
    let tol = 1e-9 * (1.0 + observed);
    let diff_of = |sum_a: f64| (sum_a / n as f64 - (total - sum_a) / m as f64).abs();
    let combinations = binomial(n + m, n);
    if combinations <= EXACT_PERMUTATIONS {
        let (mut extreme, mut count) = (0u64, 0u64);
        // Every n-subset of the pooled indices, in lexicographic order.
        let mut idx: Vec<usize> = (0..n).collect();
        loop {
            let sum_a: f64 = idx.iter().map(|&i| pooled[i]).sum();
            count += 1;
            if diff_of(sum_a) >= observed - tol {
                extreme += 1;
            }
            let Some(k) = (0..n).rev().find(|&k| idx[k] < n + m - n + k) else {
                break;
            };
            idx[k] += 1;
            for j in k + 1..n {
                idx[j] = idx[j - 1] + 1;
            }
        }
        (extreme as f64 / count as f64, true)
    } else {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut v = pooled.clone();
        let mut extreme = 0usize;
        for _ in 0..resamples {
            v.shuffle(&mut rng);
            if diff_of(v[..n].iter().sum()) >= observed - tol {
                extreme += 1;
            }
        }
        ((extreme + 1) as f64 / (resamples + 1) as f64, false)
    }
}

/// C(n, k), saturating at u64::MAX.
fn binomial(n: usize, k: usize) -> u64 {
    let k = k.min(n - k);
    let mut c: u128 = 1;
    for i in 0..k {
        c = c * (n - i) as u128 / (i + 1) as u128;
        if c > u64::MAX as u128 {
            return u64::MAX;
        }
    }
    c as u64
}

/// [`Difference`] of `a` and `b`: bootstrap interval and permutation p-value with `resamples`
/// draws each, deterministic in `seed`.
pub fn difference(a: &[f64], b: &[f64], resamples: usize, seed: u64) -> Difference {
    let (p_value, exact) = permutation_p_value(a, b, resamples, seed ^ 0x9e37_79b9_7f4a_7c15);
    Difference {
        diff: if a.is_empty() || b.is_empty() {
            f64::NAN
        } else {
            mean_of(a) - mean_of(b)
        },
        ci95: bootstrap_diff_ci(a, b, resamples, seed),
        p_value,
        exact,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_textbook_example() {
        // 20 successes in 100 trials: Wilson 95 % interval is [0.1333, 0.2888].
        let (lo, hi) = wilson_interval(20, 100, Z95);
        assert!((lo - 0.1333).abs() < 1e-4, "{lo}");
        assert!((hi - 0.2888).abs() < 1e-4, "{hi}");
    }

    #[test]
    fn wilson_zero_successes_has_positive_upper_bound() {
        let (lo, hi) = wilson_interval(0, 1000, Z95);
        assert_eq!(lo, 0.0);
        assert!(hi > 0.003 && hi < 0.004, "{hi}");
        assert_eq!(wilson_interval(0, 0, Z95), (0.0, 1.0));
    }

    #[test]
    fn mean_interval_of_known_sample() {
        let m = mean_interval(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.mean, 2.5);
        assert!((m.std - 1.290_994_448_7).abs() < 1e-9);
        assert!((m.half_width - 3.182_446_305_3 * m.std / 2.0).abs() < 1e-9);
        assert!(mean_interval(&[]).mean.is_nan());
        assert!(mean_interval(&[7.0]).half_width.is_infinite());
    }

    #[test]
    fn t_quantiles_are_exact() {
        // R: qt(0.975, c(1, 2, 30, 31, 1000))
        for (dof, q) in [
            (1, 12.706_204_736_2),
            (2, 4.302_652_729_7),
            (30, 2.042_272_456_3),
            (31, 2.039_513_446_0),
            (1000, 1.962_339_081_4),
        ] {
            assert!(
                (t95(dof) - q).abs() < 1e-8,
                "dof {dof}: {} against {q}",
                t95(dof)
            );
        }
        assert!(t95(0).is_infinite());
    }

    #[test]
    fn permutation_test_of_hand_counted_cases() {
        // {1, 2, 3} against {4, 5, 6}: of the C(6, 3) = 20 relabellings only this one and its
        // mirror reach |difference| 3, so p = 2 / 20.
        let (p, exact) = permutation_p_value(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0], 0, 0);
        assert!(exact && (p - 0.1).abs() < 1e-12, "{p}");
        // {0, 0} against {0, 1}: the 6 relabellings put the 1 in the first group 3 times
        // (|d| = 0.5) and in the second 3 times (|d| = 0.5): every one is as extreme.
        let (p, _) = permutation_p_value(&[0.0, 0.0], &[0.0, 1.0], 0, 0);
        assert_eq!(p, 1.0);
        // {1, 2, 3, 4} against {5}: |d| >= 2.5 only for 5 alone and 1 alone out of 5.
        let (p, _) = permutation_p_value(&[1.0, 2.0, 3.0, 4.0], &[5.0], 0, 0);
        assert!((p - 0.4).abs() < 1e-12, "{p}");
        assert!(permutation_p_value(&[], &[1.0], 10, 0).0.is_nan());
    }

    #[test]
    fn monte_carlo_permutations_approach_the_exact_p() {
        // 12 against 12 is 2 704 156 relabellings: past the exact limit, so sampled.
        let a: Vec<f64> = (0..12).map(|i| i as f64).collect();
        let b: Vec<f64> = (0..12).map(|i| i as f64 + 3.0).collect();
        let (p, exact) = permutation_p_value(&a, &b, 20_000, 1);
        assert!(!exact);
        // The exact p, counted by subset sums (the values are integers): 167 684 of the
        // 2 704 156 relabellings reach |difference| 3, p = 0.062 01.
        assert!((p - 0.062_01).abs() < 0.005, "{p}");
    }

    #[test]
    fn bootstrap_interval_of_known_cases() {
        // No spread: every resample gives the same difference.
        assert_eq!(bootstrap_diff_ci(&[2.0; 5], &[0.5; 3], 500, 7), [1.5, 1.5]);
        // Large samples: close to the normal interval d ± 1.96 se.
        let a: Vec<f64> = (0..400).map(|i| (i % 20) as f64).collect();
        let b: Vec<f64> = (0..400).map(|i| (i % 10) as f64).collect();
        let se =
            (mean_interval(&a).std.powi(2) / 400.0 + mean_interval(&b).std.powi(2) / 400.0).sqrt();
        let d = difference(&a, &b, 4000, 3);
        assert!((d.diff - 5.0).abs() < 1e-12);
        for (got, want) in d.ci95.iter().zip([5.0 - Z95 * se, 5.0 + Z95 * se]) {
            assert!(
                (got - want).abs() < 0.08 * se * Z95,
                "{:?} against ±{}",
                d.ci95,
                Z95 * se
            );
        }
        // Deterministic in the seed.
        assert_eq!(difference(&a, &b, 500, 9), difference(&a, &b, 500, 9));
        assert!(bootstrap_diff_ci(&[], &[1.0], 10, 0)[0].is_nan());
    }

    #[test]
    fn type_7_quantiles() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_sorted(&v, 0.0), 1.0);
        assert_eq!(quantile_sorted(&v, 0.5), 2.5);
        assert!((quantile_sorted(&v, 0.025) - 1.075).abs() < 1e-12);
    }

    #[test]
    fn chi_squared_tail_of_known_values() {
        // R: pchisq(c(3.841459, 32.67057, 0), c(1, 21, 5), lower.tail = FALSE)
        assert!((chi_squared_sf(3.841_459, 1) - 0.05).abs() < 1e-7);
        assert!((chi_squared_sf(32.670_57, 21) - 0.05).abs() < 1e-6);
        assert_eq!(chi_squared_sf(0.0, 5), 1.0);
        assert!(chi_squared_sf(1.0, 0).is_nan());
    }
}
