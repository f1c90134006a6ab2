//! Confidence intervals for evaluation metrics: Wilson score intervals for rates (collisions,
//! time-outs) and normal/Student-t intervals for means (steps), as reported beside the paper's
//! table (spec section 11.4).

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
    fn chi_squared_tail_of_known_values() {
        // R: pchisq(c(3.841459, 32.67057, 0), c(1, 21, 5), lower.tail = FALSE)
        assert!((chi_squared_sf(3.841_459, 1) - 0.05).abs() < 1e-7);
        assert!((chi_squared_sf(32.670_57, 21) - 0.05).abs() < 1e-6);
        assert_eq!(chi_squared_sf(0.0, 5), 1.0);
        assert!(chi_squared_sf(1.0, 0).is_nan());
    }
}
