//! Parallelism as an explicit parameter (as faer's `Par`): results never depend on it.

/// The most threads any setting may ask for: a pool is real threads, and a typo of a thread
/// count (1000000 for 1000) must be an error naming the setting, not a machine brought down by
/// a million spawned threads.
pub const MAX_THREADS: usize = 1024;

/// Whether `n` threads may be asked for (1..=`MAX_THREADS`).
pub fn threads_ok(n: usize) -> bool {
    (1..=MAX_THREADS).contains(&n)
}

/// How many threads a batched operation may use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Par {
    /// the calling thread only
    Seq,
    /// a private rayon pool of this many threads (1 behaves as `Seq`)
    Threads(usize),
}

impl Par {
    /// `Seq` for 0 or 1 threads, else `Threads(n)`.
    pub fn threads(n: usize) -> Self {
        if n <= 1 {
            Par::Seq
        } else {
            Par::Threads(n)
        }
    }

    /// Number of threads.
    pub fn n_threads(self) -> usize {
        match self {
            Par::Seq => 1,
            Par::Threads(n) => n.max(1),
        }
    }

    /// A rayon pool for this setting, or `None` for sequential work.
    pub fn pool(self) -> Option<rayon::ThreadPool> {
        match self {
            Par::Seq | Par::Threads(0) | Par::Threads(1) => None,
            Par::Threads(n) => Some(build_pool(n)),
        }
    }

    /// A rayon pool of one thread fewer, for work that the calling thread shares (as
    /// `VecEnv::step` does), or `None` for sequential work.
    pub fn helpers(self) -> Option<rayon::ThreadPool> {
        match self {
            Par::Seq | Par::Threads(0) | Par::Threads(1) => None,
            Par::Threads(n) => Some(build_pool(n - 1)),
        }
    }
}

fn build_pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("coopmerge-{i}"))
        .build()
        .expect("cannot start the rayon thread pool")
}
