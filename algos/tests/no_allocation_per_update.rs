//! A DQN or DRQN update allocates nothing once its buffers exist (the learner issues' requirement),
//! checked with a counting global allocator around a run of updates. The counter is global, so
//! the tests take turns (`ONE_AT_A_TIME`): libtest runs them on parallel threads, and one test's
//! warm-up allocations used to land in the other's measured window.

use coopmerge_algos::dqn::{Dqn, DqnConfig};
use coopmerge_algos::env::EnvBatch;
use coopmerge_algos::learner::Learner;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Held for the whole of each test, so that no other test allocates inside a measured window.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn alone() -> std::sync::MutexGuard<'static, ()> {
    // A test that failed while holding the lock poisons it; the others still measure exactly.
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn updates_and_greedy_actions_do_not_allocate() {
    let _alone = alone();
    let cfg = DqnConfig {
        buffer_size: 2000,
        train_start: 0,
        train_freq: 1,
        ..DqnConfig::default()
    };
    let mut dqn = Dqn::new(15, 7, cfg, 0).unwrap();
    let mut out = EnvBatch::new(1, 15);
    let obs = vec![0.1f32; 15];
    let mut a = [0u8];
    // Warm-up: the buffers grow to their sizes here.
    for k in 0..300 {
        out.obs
            .iter_mut()
            .enumerate()
            .for_each(|(i, x)| *x = ((i + k) % 7) as f32 / 7.0);
        out.reward[0] = (k % 3) as f32 - 1.0;
        dqn.observe(&obs, &[(k % 7) as u8], &out);
        dqn.update().unwrap();
        dqn.act(&obs, 1, true, &mut a);
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    assert!(
        before > 0,
        "the counting allocator sees the warm-up allocations"
    );
    for k in 0..200 {
        out.reward[0] = (k % 3) as f32 - 1.0;
        dqn.observe(&obs, &[(k % 7) as u8], &out);
        assert!(dqn.update().unwrap().is_some());
        dqn.act(&obs, 1, true, &mut a);
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert_eq!(
        after - before,
        0,
        "{} allocations in 200 updates",
        after - before
    );
}

#[test]
fn drqn_updates_and_actions_do_not_allocate() {
    let _alone = alone();
    use coopmerge_algos::drqn::{Drqn, DrqnConfig};
    let cfg = DrqnConfig {
        buffer_size: 500,
        train_start: 0,
        train_freq: 1,
        replay_ratio: 0.0,
        trace_length: 8,
        batch_size: 8,
        burn_in: 4,
        start_state: coopmerge_algos::seqreplay::StartState::Stored,
        ..DrqnConfig::default()
    };
    let mut drqn = Drqn::new(15, 7, cfg, 0).unwrap();
    let mut out = EnvBatch::new(1, 15);
    let obs = vec![0.1f32; 15];
    let mut a = [0u8];
    let mut step = |drqn: &mut Drqn, k: usize| {
        out.obs
            .iter_mut()
            .enumerate()
            .for_each(|(i, x)| *x = ((i + k) % 7) as f32 / 7.0);
        let end = k % 25 == 24;
        out.reward[0] = if end { 1.0 } else { 0.0 };
        out.terminated[0] = end;
        out.has_final_obs[0] = end;
        drqn.act(&obs, 1, true, &mut a);
        drqn.observe(&obs, &a, &out);
        let loss = drqn.update().unwrap();
        if end {
            drqn.episode_start(0);
        }
        loss
    };
    // Warm-up: more than the ring holds, so every buffer has reached its size.
    for k in 0..700 {
        step(&mut drqn, k);
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for k in 700..800 {
        assert!(step(&mut drqn, k).is_some());
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert_eq!(
        after - before,
        0,
        "{} allocations in 100 DRQN steps with updates",
        after - before
    );
}
