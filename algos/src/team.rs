//! A team of threads that work in lockstep through an update: PQN's minibatch gradient is two
//! shards of 64 rows, 15-20 µs of work per thread, done 256 times per rollout, and handing
//! each one to a rayon worker (a job on a deque, a worker woken from its yield loop, a latch
//! to wait on) left the two cores idle for a large part of every step (docs/benchmarks.md,
//! 2026-12-22, afternoon). The helpers here spin on one counter between the steps of an
//! update and sleep on a condition variable after a short while without work, so they do not
//! spin while the envs step.
//!
//! The helpers are started once, with the team, and kept: a thread started per update is
//! placed beside its parent by the scheduler and shares its core until it is moved.
//!
//! Work is split by index, item `i` to member `i % size`: which thread computes an item never
//! changes what it computes, so results do not depend on the team's size.

use std::any::Any;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

/// Looks at the job counter before a helper sleeps, or at a finish counter before a waiting
/// thread yields (about 20-50 µs on the project's Zen 3 VM): longer than the serial steps of
/// an update between two jobs, short beside the envs' step between two updates.
const SPINS_BEFORE_SLEEP: u32 = 1 << 12;

type Job<'a> = &'a (dyn Fn(usize) + Sync);

struct Shared {
    /// bumped by the leader to publish a job (or the stop)
    epoch: AtomicUsize,
    /// helpers that finished the current job
    done: AtomicUsize,
    stop: AtomicBool,
    /// helpers asleep or about to sleep on `wake`
    sleeping: AtomicUsize,
    lock: Mutex<()>,
    wake: Condvar,
    /// the current job: a `Job` with its lifetime erased, valid from the epoch's bump until
    /// `done` reaches the helpers' count (the leader does not return from `run` before)
    job: Mutex<Option<Job<'static>>>,
    /// the first panic of a helper, re-raised by the leader
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

impl Shared {
    fn publish(&self) {
        self.epoch.fetch_add(1, Ordering::SeqCst);
        // A helper that counted itself as sleeping before this load re-reads the epoch under
        // the lock before it waits; one that did after it sees the new epoch (SeqCst).
        if self.sleeping.load(Ordering::SeqCst) > 0 {
            let _g = self.lock.lock().unwrap_or_else(|e| e.into_inner());
            self.wake.notify_all();
        }
    }
}

/// The leader (the thread that calls `run`) and `size - 1` helper threads.
pub struct Team {
    shared: Arc<Shared>,
    size: usize,
    helpers: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Team {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Team").field("size", &self.size).finish()
    }
}

impl Team {
    /// A team of `size` members: the caller of `run` and `size - 1` helpers named
    /// `coopmerge-{name}-{k}`. `size` ≤ 1: no helpers, every job runs on the caller.
    pub fn new(size: usize, name: &str) -> Self {
        let size = size.max(1);
        let shared = Arc::new(Shared {
            epoch: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
            sleeping: AtomicUsize::new(0),
            lock: Mutex::new(()),
            wake: Condvar::new(),
            job: Mutex::new(None),
            panic: Mutex::new(None),
        });
        let helpers = (1..size)
            .map(|id| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("coopmerge-{name}-{id}"))
                    .spawn(move || helper(&shared, id))
                    .expect("cannot start a team thread")
            })
            .collect();
        Team {
            shared,
            size,
            helpers,
        }
    }

    /// Members in the team, the leader included.
    pub fn size(&self) -> usize {
        self.size
    }

    /// `f(member)` on every member at once; returns when all are done. A panic in any member
    /// is raised here once all have finished.
    pub fn run(&mut self, f: &(dyn Fn(usize) + Sync)) {
        if self.size == 1 {
            f(0);
            return;
        }
        let sh = &*self.shared;
        // SAFETY: the erased reference is used by the helpers only until each has added
        // itself to `done`, and this function does not return (nor unwind: the leader's own
        // panic is caught) before `done` counts every helper, so `f` outlives every use.
        let erased: Job<'static> = unsafe { std::mem::transmute::<Job<'_>, Job<'static>>(f) };
        *sh.job.lock().unwrap_or_else(|e| e.into_inner()) = Some(erased);
        sh.done.store(0, Ordering::SeqCst);
        sh.publish();
        let mine = catch_unwind(AssertUnwindSafe(|| f(0)));
        let helpers = self.size - 1;
        spin_until(|| sh.done.load(Ordering::Acquire) >= helpers);
        *sh.job.lock().unwrap_or_else(|e| e.into_inner()) = None;
        if let Err(p) = mine {
            resume_unwind(p);
        }
        if let Some(p) = sh.panic.lock().unwrap_or_else(|e| e.into_inner()).take() {
            resume_unwind(p);
        }
    }

    /// `f(i, &mut items[i])` for every item, item `i` on member `i % size`.
    pub fn for_each_mut<T: Send>(&mut self, items: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
        let n = items.len();
        let items = ItemPtr(items.as_mut_ptr());
        let size = self.size;
        self.run(&|member| {
            let mut i = member;
            while i < n {
                // SAFETY: i < n, and i ≡ member (mod size) gives each index to exactly one
                // member; `run` returns only after every member is done with its items.
                f(i, unsafe { items.get(i) });
                i += size;
            }
        });
    }

    /// `f(member, ranges)` on every member, where `ranges` are the member's range of each of
    /// `slices` (all of one length), cut at the same multiples of 8 for all: elementwise work
    /// split by range gets the bits it gets on the whole (an optimiser's step).
    pub fn for_each_range_mut<const K: usize>(
        &mut self,
        slices: [&mut [f32]; K],
        f: impl Fn(usize, [&mut [f32]; K]) + Sync,
    ) {
        let n = slices.first().map_or(0, |s| s.len());
        assert!(
            slices.iter().all(|s| s.len() == n),
            "for_each_range_mut: slices of different lengths"
        );
        struct Ptrs<const K: usize>([*mut f32; K]);
        // SAFETY: the members' ranges are disjoint (below), and f32 is Send.
        unsafe impl<const K: usize> Sync for Ptrs<K> {}
        let ptrs = Ptrs(slices.map(|s| s.as_mut_ptr()));
        let chunk = n.div_ceil(self.size).next_multiple_of(8);
        self.run(&|member| {
            let ptrs = &ptrs;
            let lo = (member * chunk).min(n);
            let hi = (lo + chunk).min(n);
            // SAFETY: lo..hi lies in every slice and no two members' ranges overlap; `run`
            // returns only after every member is done with its range.
            let ranges = ptrs
                .0
                .map(|p| unsafe { std::slice::from_raw_parts_mut(p.add(lo), hi - lo) });
            f(member, ranges);
        });
    }
}

/// `f(i, &mut items[i])` for every item, on the calling thread and on `pool`'s workers (none:
/// the caller alone), each item claimed once from a shared counter by whichever thread comes
/// first. The caller starts at once and spins at the end rather than sleeping on the pool's
/// latch: a worker woken late (about 10 µs on the project's VM) then takes fewer items, and
/// the caller is not woken at all. For PQN's acting, four 64-row forwards between two env
/// steps.
pub fn claim_each_mut<T: Send>(
    pool: Option<&rayon::ThreadPool>,
    items: &mut [T],
    f: impl Fn(usize, &mut T) + Sync,
) {
    let pool = match pool {
        Some(pool) if items.len() > 1 => pool,
        _ => {
            for (i, it) in items.iter_mut().enumerate() {
                f(i, it);
            }
            return;
        }
    };
    let n = items.len();
    let items = ItemPtr(items.as_mut_ptr());
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let work = || {
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                return;
            }
            // Counted even when `f` panics, so that the caller stops spinning and the scope
            // passes the panic on.
            struct Count<'a>(&'a AtomicUsize);
            impl Drop for Count<'_> {
                fn drop(&mut self) {
                    self.0.fetch_add(1, Ordering::Release);
                }
            }
            let _count = Count(&finished);
            // SAFETY: i < n, claimed by this thread alone; the scope below outlives the use.
            f(i, unsafe { items.get(i) });
        }
    };
    pool.in_place_scope(|scope| {
        for _ in 0..pool.current_num_threads().min(n - 1) {
            scope.spawn(|_| work());
        }
        work();
        spin_until(|| finished.load(Ordering::Acquire) >= n);
    });
}

/// The items of a slice that threads share out, each index to exactly one of them.
struct ItemPtr<T>(*mut T);

// SAFETY: callers hand each index to one thread only (`get`), and `T: Send` lets an item move
// to the thread that has it.
unsafe impl<T: Send> Sync for ItemPtr<T> {}

impl<T> ItemPtr<T> {
    /// Item `i`.
    ///
    /// # Safety
    /// `i` is within the slice, no other thread holds item `i`, and the slice outlives the
    /// reference.
    #[allow(clippy::mut_from_ref)]
    unsafe fn get(&self, i: usize) -> &mut T {
        unsafe { &mut *self.0.add(i) }
    }
}

/// Wait until `done()`: spinning for `SPINS_BEFORE_SLEEP` looks, then yielding, since a
/// thread being waited for that another process has descheduled may need this core.
fn spin_until(done: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !done() {
        spins = spins.saturating_add(1);
        if spins < SPINS_BEFORE_SLEEP {
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.publish();
        for h in self.helpers.drain(..) {
            // A helper's panics are caught inside its loop; nothing is left to report.
            let _ = h.join();
        }
    }
}

fn helper(shared: &Shared, id: usize) {
    let mut seen = 0;
    loop {
        let mut spins = 0u32;
        loop {
            if shared.epoch.load(Ordering::Acquire) != seen {
                break;
            }
            spins += 1;
            if spins < SPINS_BEFORE_SLEEP {
                std::hint::spin_loop();
                continue;
            }
            shared.sleeping.fetch_add(1, Ordering::SeqCst);
            let mut g = shared.lock.lock().unwrap_or_else(|e| e.into_inner());
            while shared.epoch.load(Ordering::SeqCst) == seen {
                g = shared.wake.wait(g).unwrap_or_else(|e| e.into_inner());
            }
            drop(g);
            shared.sleeping.fetch_sub(1, Ordering::SeqCst);
            break;
        }
        seen = shared.epoch.load(Ordering::Acquire);
        if shared.stop.load(Ordering::Acquire) {
            return;
        }
        let job = *shared.job.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(job) = job {
            if let Err(p) = catch_unwind(AssertUnwindSafe(|| job(id))) {
                let mut first = shared.panic.lock().unwrap_or_else(|e| e.into_inner());
                first.get_or_insert(p);
            }
        }
        shared.done.fetch_add(1, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_item_is_visited_once_whatever_the_team_size() {
        for size in 1..=4 {
            let mut team = Team::new(size, "test");
            assert_eq!(team.size(), size);
            for n in [0usize, 1, 2, 3, 7, 64] {
                let mut items: Vec<(usize, u32)> = (0..n).map(|i| (i, 0)).collect();
                for round in 0..50 {
                    team.for_each_mut(&mut items, |i, it| {
                        assert_eq!(it.0, i);
                        it.1 += 1;
                    });
                    if round == 25 {
                        // Long enough for the helpers to fall asleep: they are woken.
                        std::thread::sleep(std::time::Duration::from_millis(5));
                    }
                }
                assert!(items.iter().all(|it| it.1 == 50), "size {size}, {n} items");
            }
        }
    }

    #[test]
    fn claim_each_mut_visits_every_item_once_with_or_without_a_pool() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        for pool in [None, Some(&pool)] {
            for n in [0usize, 1, 2, 5, 64] {
                let mut items: Vec<(usize, u32)> = (0..n).map(|i| (i, 0)).collect();
                for _ in 0..30 {
                    claim_each_mut(pool, &mut items, |i, it| {
                        assert_eq!(it.0, i);
                        it.1 += 1;
                    });
                }
                assert!(items.iter().all(|it| it.1 == 30), "{n} items");
            }
        }
    }

    #[test]
    fn ranges_cover_every_element_once_at_the_same_cuts() {
        for size in 1..=3 {
            let mut team = Team::new(size, "test");
            for n in [0usize, 1, 8, 9, 100, 3335] {
                let (mut a, mut b) = (vec![0.0f32; n], vec![0.0f32; n]);
                team.for_each_range_mut([&mut a, &mut b], |m, [ra, rb]| {
                    assert_eq!(ra.len(), rb.len());
                    for (x, y) in ra.iter_mut().zip(rb.iter_mut()) {
                        *x += 1.0;
                        *y += m as f32;
                    }
                });
                assert!(a.iter().all(|&x| x == 1.0), "size {size}, {n} elements");
                // Member m's range starts at a multiple of 8 and ranges come in member order.
                for w in b.windows(2) {
                    assert!(w[1] == w[0] || w[1] == w[0] + 1.0);
                }
                for (i, w) in b.windows(2).enumerate() {
                    if w[1] != w[0] {
                        assert_eq!((i + 1) % 8, 0, "a cut at {}", i + 1);
                    }
                }
            }
        }
    }

    #[test]
    fn run_reaches_every_member_and_returns_after_all_of_them() {
        let hits: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        let mut team = Team::new(3, "test");
        for round in 1..=100 {
            team.run(&|m| {
                hits[m].fetch_add(1, Ordering::Relaxed);
            });
            // Every member's work of this round is visible once run returns.
            assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == round));
        }
    }

    #[test]
    fn a_panic_in_a_helper_reaches_the_leader_and_the_team_works_on() {
        let mut team = Team::new(2, "test");
        let r = catch_unwind(AssertUnwindSafe(|| {
            team.run(&|m| {
                if m == 1 {
                    panic!("helper failed");
                }
            })
        }));
        let msg = r.expect_err("the helper's panic is raised");
        assert_eq!(msg.downcast_ref::<&str>(), Some(&"helper failed"));
        let count = AtomicUsize::new(0);
        team.run(&|_| {
            count.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(count.load(Ordering::Relaxed), 2);
    }
}
