//! How well a reproduction fits the paper's table (spec 11.1; issue 35): one z-score per
//! published number (collisions %, steps and time-outs % of each row, 21 numbers for the seven
//! rows), the difference between the measured value and the paper's over the standard error of
//! that difference, and their sum of squares.
//!
//! The paper's numbers are treated as means of 1000 episodes (spec 11.1: "each policy is
//! evaluated on 1000 scenarios"); it gives no spread, so its sampling error is estimated from the
//! measured episodes: a rate's from the rate pooled over both samples (the two-proportion z-test),
//! the steps' from the measured episodes' standard deviation. The measured value's own error is
//! over episodes for a row of one run, and over the training seeds (their values' standard error)
//! for a learned row of several seeds, which also holds the seed-to-seed spread; never below the
//! error of its pooled episodes (three seeds that all time out 0 % of the time do not make a
//! rate known exactly).
//!
//! If the paper's numbers and the measured ones came from the same distributions, each z would be
//! about standard normal and the sum about chi-squared with as many degrees of freedom as terms;
//! the p-value is that approximation's (a row's steps and time-outs are correlated, so it is a
//! guide, not an exact test). Settings are compared by their sums over the same terms.

use super::eval::EpisodeStats;
use coopmerge_algos::stats::chi_squared_sf;
use serde::Serialize;

/// The paper's evaluation size (spec 11.1).
pub const PAPER_EPISODES: f64 = 1000.0;

/// The three published metrics of a row, in the table's order.
pub const METRICS: [&str; 3] = ["collision_pct", "avg_steps", "timeout_pct"];

/// Which part of the table a row belongs to: the fit is also summed per group, since the
/// planners and the learned policies may fit different settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Group {
    Planners,
    /// the policies trained by the reproduction
    Learned,
    /// the reference's pretrained networks, beside the paper's rows but not among them: summed
    /// apart and left out of the total
    Reference,
    /// rows beyond the paper (`reproduce --extended`): no published number, not in the fit
    Extended,
}

/// One row's measurements: the episodes of each run (one run for a planner, one per training
/// seed for a learned policy) and the paper's (collisions %, steps, time-outs %).
pub struct RowSample<'a> {
    pub policy: &'a str,
    pub group: Group,
    pub paper: [f64; 3],
    pub runs: Vec<&'a [EpisodeStats]>,
}

/// One published number against its measurement.
#[derive(Debug, Clone, Serialize)]
pub struct Term {
    pub policy: String,
    pub group: Group,
    pub metric: &'static str,
    pub ours: f64,
    /// standard error of `ours` (over episodes, or over seeds for several training seeds, at
    /// least the pooled episodes')
    pub ours_se: f64,
    pub paper: f64,
    /// the paper's sampling error estimated for its 1000 episodes
    pub paper_se: f64,
    /// (ours - paper) / sqrt(ours_se² + paper_se²); 0 where both are exactly the same value
    /// with no spread (a rate of 0 % on both sides)
    pub z: f64,
}

/// A sum of squared z-scores with its chi-squared p-value.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sum {
    pub sum_z2: f64,
    pub terms: usize,
    pub p_value: f64,
}

impl Sum {
    fn of<'a>(terms: impl Iterator<Item = &'a Term>) -> Sum {
        let (mut sum_z2, mut n) = (0.0, 0);
        for t in terms {
            sum_z2 += t.z * t.z;
            n += 1;
        }
        Sum {
            sum_z2,
            terms: n,
            p_value: chi_squared_sf(sum_z2, n),
        }
    }
}

/// The fit of a whole table.
#[derive(Debug, Clone, Serialize)]
pub struct Fit {
    /// the paper's rows: planners and learned policies (21 numbers for the whole table)
    pub total: Sum,
    pub planners: Sum,
    pub learned: Sum,
    /// the reference networks, against the rows of their kind
    pub reference: Sum,
    pub terms: Vec<Term>,
}

fn metric_of(e: &EpisodeStats, m: usize) -> f64 {
    match m {
        0 => 100.0 * e.collision as u8 as f64,
        1 => e.steps as f64,
        _ => 100.0 * e.timeout as u8 as f64,
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Sample standard deviation (0 for fewer than two values).
fn sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// The terms of one row. Rows without episodes give no terms.
pub fn row_terms(row: &RowSample) -> Vec<Term> {
    let all: Vec<&EpisodeStats> = row.runs.iter().flat_map(|r| r.iter()).collect();
    if all.is_empty() || row.runs.iter().any(|r| r.is_empty()) {
        return Vec::new();
    }
    let n = all.len() as f64;
    (0..3)
        .map(|m| {
            let per_run: Vec<f64> = row
                .runs
                .iter()
                .map(|r| mean(&r.iter().map(|e| metric_of(e, m)).collect::<Vec<_>>()))
                .collect();
            let ours = mean(&per_run);
            let paper = row.paper[m];
            // The per-episode spread behind one 1000-episode mean.
            let episode_sd = if m == 1 {
                sd(&all.iter().map(|e| e.steps as f64).collect::<Vec<_>>())
            } else {
                // A rate under the hypothesis that both samples share it: pooled.
                let p = (ours / 100.0 * n + paper / 100.0 * PAPER_EPISODES) / (n + PAPER_EPISODES);
                100.0 * (p * (1.0 - p)).sqrt()
            };
            let paper_se = episode_sd / PAPER_EPISODES.sqrt();
            let over_episodes = episode_sd / n.sqrt();
            let ours_se = if per_run.len() >= 2 {
                (sd(&per_run) / (per_run.len() as f64).sqrt()).max(over_episodes)
            } else {
                over_episodes
            };
            let se = ours_se.hypot(paper_se);
            let diff = ours - paper;
            let z = if diff == 0.0 { 0.0 } else { diff / se };
            Term {
                policy: row.policy.to_string(),
                group: row.group,
                metric: METRICS[m],
                ours,
                ours_se,
                paper,
                paper_se,
                z,
            }
        })
        .collect()
}

/// The fit of the rows given.
pub fn fit(rows: &[RowSample]) -> Fit {
    let terms: Vec<Term> = rows.iter().flat_map(row_terms).collect();
    let of = |g: Group| Sum::of(terms.iter().filter(move |t| t.group == g));
    Fit {
        total: Sum::of(terms.iter().filter(|t| t.group != Group::Reference)),
        planners: of(Group::Planners),
        learned: of(Group::Learned),
        reference: of(Group::Reference),
        terms,
    }
}

/// The fit as a Markdown section: the sums, then each row's three z-scores.
pub fn markdown(f: &Fit) -> String {
    let sum = |s: &Sum| {
        format!(
            "{:.1} over {} numbers (p = {:.3})",
            s.sum_z2, s.terms, s.p_value
        )
    };
    let parts: Vec<String> = [
        ("planners", &f.planners),
        ("learned policies", &f.learned),
        ("reference networks (not in the total)", &f.reference),
    ]
    .into_iter()
    .filter(|(_, s)| s.terms > 0)
    .map(|(name, s)| format!("{name} {}", sum(s)))
    .collect();
    let mut md = String::from(
        "Fit to the paper (sum of squared z-scores; docs/results.md, \"Which start speeds\"): ",
    );
    if f.total.terms > 0 {
        md += &format!("**{}**; ", sum(&f.total));
    }
    md += &parts.join("; ");
    md += ".\n\n| policy | z collisions | z steps | z time-outs |\n|---|---|---|---|\n";
    for row in f.terms.chunks(3) {
        md += &format!(
            "| {} | {:+.2} | {:+.2} | {:+.2} |\n",
            row[0].policy, row[0].z, row[1].z, row[2].z
        );
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::eval::FilterStats;

    fn episodes(collisions: usize, timeouts: usize, n: usize, steps: u32) -> Vec<EpisodeStats> {
        (0..n)
            .map(|i| EpisodeStats {
                steps: if i < timeouts { 100 } else { steps },
                collision: i >= timeouts && i < timeouts + collisions,
                goal: i >= timeouts + collisions,
                timeout: i < timeouts,
                ret: 0.0,
                filter: FilterStats::default(),
                shield: None,
            })
            .collect()
    }

    #[test]
    fn one_run_gives_the_two_proportion_z_test() {
        // 100 collisions in 1000 episodes against the paper's 5 %: pooled p = 7.5 %,
        // z = (10 - 5) / (100 sqrt(0.075 * 0.925 * 2 / 1000)) = 4.2448.
        let eps = episodes(100, 0, 1000, 40);
        let row = RowSample {
            policy: "x",
            group: Group::Planners,
            paper: [5.0, 40.0, 0.0],
            runs: vec![&eps],
        };
        let t = row_terms(&row);
        assert!((t[0].z - 4.244_764).abs() < 1e-5, "{}", t[0].z);
        // Every episode takes 40 steps, as the paper's mean: no difference, z = 0.
        assert_eq!(t[1].z, 0.0);
        // 0 % time-outs on both sides: no spread and no difference.
        assert_eq!((t[2].z, t[2].ours_se, t[2].paper_se), (0.0, 0.0, 0.0));
    }

    #[test]
    fn several_seeds_use_the_spread_over_seeds() {
        let (a, b) = (episodes(10, 0, 1000, 40), episodes(30, 0, 1000, 40));
        let row = RowSample {
            policy: "x",
            group: Group::Learned,
            paper: [1.0, 40.0, 0.0],
            runs: vec![&a, &b],
        };
        let t = &row_terms(&row)[0];
        // seeds 1 % and 3 %: mean 2, standard error sd / sqrt(2) = 1.4142 / 1.4142 = 1
        assert!((t.ours - 2.0).abs() < 1e-12 && (t.ours_se - 1.0).abs() < 1e-12);
        let p: f64 = (0.02 * 2000.0 + 0.01 * 1000.0) / 3000.0;
        let paper_se = 100.0 * (p * (1.0 - p) / 1000.0).sqrt();
        assert!((t.paper_se - paper_se).abs() < 1e-12);
        assert!((t.z - 1.0 / (1.0 + paper_se * paper_se).sqrt()).abs() < 1e-12);
        // Seeds that agree exactly fall back on the error of their pooled episodes.
        let same = RowSample {
            runs: vec![&a, &a],
            ..row
        };
        let t = &row_terms(&same)[0];
        let p: f64 = (0.01 * 2000.0 + 0.01 * 1000.0) / 3000.0;
        let over_episodes = 100.0 * (p * (1.0 - p) / 2000.0).sqrt();
        assert!((t.ours_se - over_episodes).abs() < 1e-12, "{}", t.ours_se);
    }

    #[test]
    fn sums_split_by_group_and_carry_a_p_value() {
        let eps = episodes(100, 50, 1000, 40);
        let rows = [
            RowSample {
                policy: "a",
                group: Group::Planners,
                paper: [10.0, 43.0, 5.0],
                runs: vec![&eps],
            },
            RowSample {
                policy: "b",
                group: Group::Learned,
                paper: [5.0, 40.0, 5.0],
                runs: vec![&eps],
            },
        ];
        let f = fit(&rows);
        assert_eq!(
            (f.total.terms, f.planners.terms, f.learned.terms),
            (6, 3, 3)
        );
        let z2: f64 = f.terms.iter().map(|t| t.z * t.z).sum();
        assert!((f.total.sum_z2 - z2).abs() < 1e-9);
        assert!((f.planners.sum_z2 + f.learned.sum_z2 - z2).abs() < 1e-9);
        // Row a measures its paper values exactly: a perfect fit, p = 1.
        assert_eq!(f.planners.sum_z2, 0.0);
        assert_eq!(f.planners.p_value, 1.0);
        assert!(f.learned.p_value < 1e-3, "{}", f.learned.p_value);
        assert!(markdown(&f).contains("| b | +4.24 |"), "{}", markdown(&f));
    }
}
