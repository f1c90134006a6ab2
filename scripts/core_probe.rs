//! Do the machine's cores share a cache? The round trip of one cache line between two threads,
//! each pinned by the OS where it runs (pin them with `taskset -c 0,1` on a larger machine):
//! some 50 ns within one Zen 3 core complex (shared L3), more across complexes or sockets. On
//! the project's 2-vCPU VM it was 85-490 ns from run to run on 2026-12-17, as the host moved
//! the vCPUs (docs/benchmarks.md, "2026-12-17, night"): they share no cache, which is why
//! `vecenv::run_pooled` keeps each env on one thread.
//!
//! Build and run (no dependencies):
//!     rustc -O scripts/core_probe.rs -o target/core_probe && target/core_probe

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// One counter alone on its cache line (and the adjacent-line prefetcher's pair).
#[repr(align(128))]
struct Line(AtomicU64);

fn main() {
    const ROUND_TRIPS: u64 = 2_000_000;
    let ping = Arc::new(Line(AtomicU64::new(0)));
    let pong = ping.clone();
    // The other thread answers each odd value with the next even one.
    let other = std::thread::spawn(move || {
        for i in 0..ROUND_TRIPS {
            while pong.0.load(Ordering::Acquire) != 2 * i + 1 {
                std::hint::spin_loop();
            }
            pong.0.store(2 * i + 2, Ordering::Release);
        }
    });
    let start = Instant::now();
    for i in 0..ROUND_TRIPS {
        ping.0.store(2 * i + 1, Ordering::Release);
        while ping.0.load(Ordering::Acquire) != 2 * i + 2 {
            std::hint::spin_loop();
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    other.join().expect("the answering thread");
    println!(
        "round trip of a cache line between two threads: {:.0} ns",
        seconds / ROUND_TRIPS as f64 * 1e9
    );
}
