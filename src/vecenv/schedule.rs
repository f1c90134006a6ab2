//! The vectorized env's thread scheduler: a step's envs split into runs, one share per thread
//! sized to that thread's measured speed (`Balance`), the caller working beside a private
//! pool's helpers (`run_pooled`), and how busy the threads were (`ThreadTimes`). Which thread
//! steps an env never changes a result: each env owns its outputs and its RNG stream.

use super::OutView;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// A run of units with its envs' outputs, waiting for a thread to take it.
type Run<'a, U> = (&'a mut [U], OutView<'a>);

/// Most runs `run_pooled` splits a step into.
pub(super) const MAX_RUNS: usize = 64;

/// When each run of a step ran (`run_pooled`).
#[derive(Debug, Clone, Copy)]
pub(super) struct RunTimes {
    /// runs the step was split into
    runs: usize,
    /// threads that shared them, the caller's included
    threads: usize,
    /// from a thread taking the run to its end, ns
    busy: [u64; MAX_RUNS],
    /// from the step's start, before the helpers are woken, to the run's end, ns
    done: [u64; MAX_RUNS],
}

/// Run `leaf` over consecutive runs of `sizes[r]` units each (one env each for the scalar
/// engine, one chunk of 4 for the batch engine, `per` envs of `view` each; past `MAX_RUNS`
/// runs the last takes the rest) with their slice of the outputs: on the calling thread alone
/// without `helpers` or with a single run, else on the calling thread and the helpers' threads
/// together. Each env's results are its own whichever thread steps it. Returns how long each
/// run took when they ran on several threads, `None` on one.
///
/// Thread j of the T (the caller is 0, helper worker w is 1 + w) first takes runs j, j + T,
/// j + 2T, ..., the same runs at every step, and then any run no thread has started: the envs
/// stay with one core while no thread lags. On the project's VM the two vCPUs share no cache
/// (a cache line takes 85-490 ns there and back between them, `scripts/core_probe.rs`), so an
/// env stepped by the other core than in the last step had its 1 kB of state pulled across:
/// with runs handed out first come, first served, 4096 envs in eight runs ran at 8.3 M
/// env-steps/s on two threads, in two runs, one per thread, at 10.4 M.
///
/// The calling thread works instead of waiting: handed to `ThreadPool::install`, a step put it
/// to sleep on a condition variable until the pool's last task ended, and waking it took about
/// 10 µs per step on the 2-core VM, 4 % of a two-thread step of 4096 envs. At the end it
/// spins until the helpers' runs are done, which is at most one run's time (then yields).
pub(super) fn run_pooled<U: Send, L: Fn(&mut [U], OutView<'_>) + Sync>(
    helpers: Option<&rayon::ThreadPool>,
    units: &mut [U],
    per: usize,
    view: OutView<'_>,
    sizes: &[usize],
    leaf: &L,
) -> Option<RunTimes> {
    let pool = match helpers {
        Some(pool) if sizes.len() > 1 => pool,
        _ => {
            leaf(units, view);
            return None;
        }
    };
    // The runs, split off in order; the last one takes what is left past MAX_RUNS - 1.
    let mut runs: [Mutex<Option<Run<'_, U>>>; MAX_RUNS] = std::array::from_fn(|_| Mutex::new(None));
    let (mut units, mut view) = (units, view);
    let mut n_runs = 0;
    while !units.is_empty() {
        let take = if n_runs + 1 == MAX_RUNS {
            units.len()
        } else {
            sizes
                .get(n_runs)
                .map_or(units.len(), |&n| n.min(units.len()))
        };
        let (u, rest) = units.split_at_mut(take);
        let cut = (take * per).min(view.len());
        let (v, rest_view) = view.split_at(cut);
        runs[n_runs] = Mutex::new(Some((u, v)));
        (units, view) = (rest, rest_view);
        n_runs += 1;
    }
    let runs = &runs[..n_runs];
    let threads = pool.current_num_threads() + 1;
    let finished = AtomicUsize::new(0);
    let busy: [AtomicU64; MAX_RUNS] = std::array::from_fn(|_| AtomicU64::new(0));
    let done: [AtomicU64; MAX_RUNS] = std::array::from_fn(|_| AtomicU64::new(0));
    let t0 = Instant::now();
    // Each run is taken once, by whichever thread locks it first.
    let step = |i: usize| {
        let taken = runs[i].lock().map(|mut r| r.take()).unwrap_or(None);
        if let Some((u, v)) = taken {
            // Counted even when `leaf` panics, so that the calling thread stops spinning and
            // the scope passes the panic on.
            let _done = Finished(&finished);
            let start = Instant::now();
            leaf(u, v);
            let end = Instant::now();
            busy[i].store((end - start).as_nanos() as u64, Ordering::Relaxed);
            done[i].store((end - t0).as_nanos() as u64, Ordering::Relaxed);
        }
    };
    let work = |j: usize| {
        (j..n_runs).step_by(threads).for_each(step);
        (0..n_runs).for_each(step);
    };
    pool.in_place_scope(|scope| {
        for _ in 1..threads {
            scope.spawn(|_| work(1 + rayon::current_thread_index().unwrap_or(0)));
        }
        work(0);
        // Spin for about the length of a run, then yield: with more threads than cores the
        // helper being waited for may need this thread's core.
        let mut spins = 0u32;
        while finished.load(Ordering::Acquire) < n_runs {
            if spins < SPINS_BEFORE_YIELDING {
                std::hint::spin_loop();
                spins += 1;
            } else {
                std::thread::yield_now();
            }
        }
    });
    Some(RunTimes {
        runs: n_runs,
        threads,
        busy: busy.map(AtomicU64::into_inner),
        done: done.map(AtomicU64::into_inner),
    })
}

/// How a step's units are split among its threads: one run per thread, each thread's share
/// moved towards its measured speed. The two vCPUs of the project's VM seldom run at one
/// speed for long (alone, `cpu_probe` gave 32-45 G lane-ops/s on one and 33 G on the other in
/// the same minutes), and with even shares a two-thread step ended when the slower thread
/// did: each thread waited for 6.8 % of the parallel part of a step of 4096 envs and 10.6 %
/// at 16384 (means of ten runs), against 3.9 % and 3.2 % with these shares. Which thread steps
/// an env never changes its results, so the split may follow the clock; it moves a share's
/// edge by a few chunks a step, and the envs away from the edges stay with their core.
#[derive(Debug, Clone)]
pub(super) struct Balance {
    /// each thread's fraction of the units, summing to 1
    pub(super) share: Vec<f64>,
}

impl Balance {
    /// Weight of the latest step's speeds in the shares: it smooths one step's noise (its
    /// resets are random) and a preempted thread's outlier.
    const RATE: f64 = 0.25;

    pub(super) fn new(threads: usize) -> Self {
        let t = threads.clamp(1, MAX_RUNS);
        Balance {
            share: vec![1.0 / t as f64; t],
        }
    }

    /// The run sizes for `n_units` units into `out`, and how many runs: one per thread, or a
    /// single run for no more than `min_run` units. No run is smaller than `min_run` or, with
    /// fewer units than that per thread, an even share.
    pub(super) fn sizes(
        &self,
        n_units: usize,
        min_run: usize,
        out: &mut [usize; MAX_RUNS],
    ) -> usize {
        let t = self.share.len();
        if t == 1 || n_units <= min_run {
            out[0] = n_units;
            return 1;
        }
        let min_run = min_run.min(n_units / t).max(1);
        let (mut cum, mut edge) = (0.0, 0);
        for (r, share) in self.share.iter().enumerate() {
            cum += share;
            let next = if r + 1 == t {
                n_units
            } else {
                // Leave each later run its least.
                let most = n_units - (t - 1 - r) * min_run;
                ((cum * n_units as f64).round() as usize).clamp(edge + min_run, most)
            };
            out[r] = next - edge;
            edge = next;
        }
        t
    }

    /// Move the shares towards the speeds of the runs of `sizes` (a step of another run count,
    /// or with an untimed run, leaves them). A run's speed counts from the step's start, so
    /// that a thread that starts later (a helper, woken about 3.5 µs after the caller starts)
    /// gets the less to do: the shares tend to where the runs end together.
    pub(super) fn update(&mut self, sizes: &[usize], times: &RunTimes) {
        let t = sizes.len();
        if t != self.share.len() || t != times.runs {
            return;
        }
        let done = &times.done[..t];
        if done.contains(&0) {
            return;
        }
        let speed = |r: usize| sizes[r] as f64 / done[r] as f64;
        let total: f64 = (0..t).map(speed).sum();
        // A share stays between half and one and a half of the even one, so that one bad
        // measurement cannot send most envs to the other core.
        let even = 1.0 / t as f64;
        for r in 0..t {
            let target = (speed(r) / total).clamp(0.5 * even, 1.5 * even);
            self.share[r] += Self::RATE * (target - self.share[r]);
        }
        let sum: f64 = self.share.iter().sum();
        self.share.iter_mut().for_each(|s| *s /= sum);
    }
}

/// How busy the threads of the steps that ran on several threads were, summed over those
/// steps (`VecEnv::thread_times`): a diagnostic of the split, which never changes a result.
/// A step's parallel part lasts from its start, before the helpers are woken, to the end of
/// its last run; `utilisation` is the share of the threads' time within it spent stepping
/// envs, the rest being the helpers' start-up and the wait of the threads that finish first
/// for the last. The serial parts of a step are outside it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ThreadTimes {
    /// steps that ran on more than one thread
    pub parallel_steps: u64,
    /// time the threads spent in runs, summed over threads, ns
    pub busy_ns: u64,
    /// each step's parallel part (to the end of its last run) times its threads, summed, ns
    pub capacity_ns: u64,
}

impl ThreadTimes {
    /// Busy time over capacity between `earlier` and these times (1 when no thread waited),
    /// `None` without a parallel step in between.
    pub fn utilisation_since(&self, earlier: &ThreadTimes) -> Option<f64> {
        let capacity = self.capacity_ns - earlier.capacity_ns;
        (self.parallel_steps > earlier.parallel_steps && capacity > 0)
            .then(|| (self.busy_ns - earlier.busy_ns) as f64 / capacity as f64)
    }

    /// Count one step.
    pub(super) fn add(&mut self, times: &RunTimes) {
        let runs = times.runs;
        let last = times.done[..runs].iter().max().unwrap_or(&0);
        self.parallel_steps += 1;
        self.busy_ns += times.busy[..runs].iter().sum::<u64>();
        self.capacity_ns += last * times.threads.min(runs) as u64;
    }
}

/// Spins of the calling thread at the end of a step before it yields instead: about 50 µs
/// (a `pause` takes tens of cycles), the order of one run of a two-thread step of 4096 envs.
const SPINS_BEFORE_YIELDING: u32 = 4096;

/// Counts one finished run when dropped.
struct Finished<'a>(&'a AtomicUsize);

impl Drop for Finished<'_> {
    fn drop(&mut self) {
        self.0.fetch_add(1, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::simd::LANES;
    use crate::par::Par;
    use crate::vecenv::StepBatch;

    /// Runs `run_pooled` over `n_units` units of `per` envs each and returns, per env, the
    /// unit that wrote it (u32::MAX where none did) and how many times each unit was visited.
    fn visit(n_units: usize, per: usize, grain: usize, threads: usize) -> (Vec<u32>, Vec<u32>) {
        let sizes: Vec<usize> = (0..n_units)
            .step_by(grain)
            .map(|s| grain.min(n_units - s))
            .collect();
        let n_envs = n_units * per - per / 2; // a short last unit, as in a partial chunk
        let mut out = StepBatch::new(n_envs);
        out.episode_length.fill(u32::MAX);
        let actions = vec![1u8; n_envs];
        let mut units: Vec<(usize, u32)> = (0..n_units).map(|u| (u, 0)).collect();
        let pool = Par::threads(threads).helpers();
        run_pooled(
            pool.as_ref(),
            &mut units,
            per,
            out.view(&actions),
            &sizes,
            &|run: &mut [(usize, u32)], v: OutView<'_>| {
                for (k, (u, visits)) in run.iter_mut().enumerate() {
                    *visits += 1;
                    for e in k * per..((k + 1) * per).min(v.episode_length.len()) {
                        v.episode_length[e] = *u as u32;
                    }
                }
            },
        );
        (out.episode_length, units.iter().map(|u| u.1).collect())
    }

    #[test]
    fn run_pooled_gives_every_unit_its_own_rows_once() {
        // Fewer runs than threads, many, and more than MAX_RUNS (the last run takes the rest).
        for (n_units, grain) in [(5, 2), (37, 3), (300, 2), (8, 8), (9, 8)] {
            for threads in [1, 2, 3, 5] {
                for per in [1, LANES] {
                    let (writer, visits) = visit(n_units, per, grain, threads);
                    assert!(
                        visits.iter().all(|&v| v == 1),
                        "{n_units} {grain} {threads}"
                    );
                    let expected: Vec<u32> = (0..writer.len()).map(|e| (e / per) as u32).collect();
                    assert_eq!(
                        writer, expected,
                        "{n_units} units, grain {grain}, {threads} threads"
                    );
                }
            }
        }
    }

    #[test]
    fn balance_sizes_cover_the_units_and_give_each_run_its_least() {
        let mut sizes = [0; MAX_RUNS];
        for shares in [
            vec![1.0],
            vec![0.5, 0.5],
            vec![0.25, 0.75],
            vec![0.9, 0.1],
            vec![0.2; 5],
        ] {
            let b = Balance { share: shares };
            let t = b.share.len();
            for n_units in [1, 31, 32, 33, 64, 100, 257, 1024, 4099] {
                let runs = b.sizes(n_units, 32, &mut sizes);
                let sizes = &sizes[..runs];
                assert_eq!(sizes.iter().sum::<usize>(), n_units, "{t} runs, {n_units}");
                if n_units <= 32 || t == 1 {
                    assert_eq!(runs, 1);
                } else {
                    assert_eq!(runs, t);
                    let least = 32.min(n_units / t);
                    assert!(sizes.iter().all(|&s| s >= least), "{sizes:?}");
                }
            }
        }
        // Even shares split evenly.
        let b = Balance::new(2);
        assert_eq!(b.sizes(1024, 32, &mut sizes), 2);
        assert_eq!(&sizes[..2], &[512, 512]);
    }

    #[test]
    fn balance_moves_the_shares_towards_the_faster_thread_within_bounds() {
        let mut b = Balance::new(2);
        let mut ns = RunTimes {
            runs: 2,
            threads: 2,
            busy: [1; MAX_RUNS],
            done: [0; MAX_RUNS],
        };
        // Thread 0 steps its envs three times as fast: its share tends to 3/4.
        ns.done[..2].copy_from_slice(&[100, 300]);
        b.update(&[100, 100], &ns);
        assert!(b.share[0] > 0.5 && b.share[0] < 0.75, "{:?}", b.share);
        for _ in 0..200 {
            b.update(&[100, 100], &ns);
        }
        assert!((b.share[0] - 0.75).abs() < 1e-9, "{:?}", b.share);
        // A thread a hundred times slower loses no more than half its even share.
        ns.done[..2].copy_from_slice(&[10_000, 100]);
        for _ in 0..200 {
            b.update(&[100, 100], &ns);
        }
        assert!((b.share[0] - 0.25).abs() < 1e-9, "{:?}", b.share);
        // An untimed run or another run count leaves the shares.
        let before = b.share.clone();
        ns.done[0] = 0;
        b.update(&[100, 100], &ns);
        b.update(&[200], &ns);
        assert_eq!(b.share, before);
    }

    #[test]
    fn utilisation_is_busy_time_over_capacity_between_two_readings() {
        let earlier = ThreadTimes {
            parallel_steps: 2,
            busy_ns: 100,
            capacity_ns: 120,
        };
        let later = ThreadTimes {
            parallel_steps: 4,
            busy_ns: 250,
            capacity_ns: 320,
        };
        assert_eq!(later.utilisation_since(&earlier), Some(0.75));
        assert_eq!(later.utilisation_since(&later), None);
    }

    #[test]
    fn a_panicking_run_reaches_the_caller_instead_of_hanging_it() {
        let pool = Par::threads(2).helpers();
        let mut out = StepBatch::new(64);
        let actions = vec![1u8; 64];
        let mut units: Vec<usize> = (0..64).collect();
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run_pooled(
                pool.as_ref(),
                &mut units,
                1,
                out.view(&actions),
                &[16; 4],
                &|run: &mut [usize], _: OutView<'_>| assert!(!run.contains(&41), "run 41"),
            )
        }));
        assert!(caught.is_err());
    }
}
