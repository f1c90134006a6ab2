//! Parallelism as an explicit parameter (as faer's `Par`): results never depend on it.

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
