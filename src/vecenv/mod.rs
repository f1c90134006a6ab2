//! The vectorized `merge-v0` environment with Gymnasium semantics (conventions: terminated vs
//! truncated, `NextStep` / `SameStep` / `Disabled` autoreset, info as columns), over either the
//! scalar reference engine or the SIMD batch engine; both give identical results. Every env owns
//! one RNG stream (`rng.rs`), so results depend neither on the batch size nor on the threads.
//! `step` writes into a caller-owned `StepBatch` and allocates nothing.

use crate::belief::Belief;
use crate::engine::batch::{BeliefModel, Chunk, LaneOutcomes};
use crate::engine::simd::{F, LANES};
use crate::model::config::{ConfigError, ScenarioConfig, MAX_CARS};
use crate::model::observation::OBS_DIM;
use crate::model::scenario::{Scenario, StepOutcome};
use crate::par::Par;
use crate::rng::{stream, Domain, Rng};
pub use schedule::ThreadTimes;
use schedule::{run_pooled, Balance, MAX_RUNS};

pub mod audit;
mod schedule;

/// What happens after an episode ends (Gymnasium's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Autoreset {
    /// The step after an episode end resets the env: its action is ignored, reward 0.
    NextStep,
    /// The ending step resets at once; its final observation goes to `final_obs`.
    SameStep,
    /// The caller resets finished envs with `reset_done` / `reset_envs`.
    Disabled,
}

/// Which engine steps the scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Engine {
    /// one f64 scenario at a time (the reference)
    Scalar,
    /// four scenarios per f64x4 SIMD vector
    Batch,
}

/// Misuse of the environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("n_envs must be at least 1")]
    NoEnvs,
    #[error("expected {expected} values (one per env), got {got}")]
    ShapeMismatch { expected: usize, got: usize },
    #[error("env {env}: action {action} is not in 1..=7")]
    InvalidAction { env: usize, action: u8 },
    #[error("env {env} has finished its episode and autoreset is disabled: call reset_done or reset_envs first")]
    NeedsReset { env: usize },
    #[error("StepBatch holds {got} envs, the env has {expected}")]
    BatchSize { expected: usize, got: usize },
    #[error("StepBatch column {column} has {got} entries, expected {expected} for {n_envs} envs")]
    BatchColumn {
        column: &'static str,
        expected: usize,
        got: usize,
        n_envs: usize,
    },
    #[error("{n_envs} envs: {message}")]
    TooLarge { n_envs: usize, message: String },
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// Per-step outputs as columns, one entry per env; observations are `[n_envs x 15]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct StepBatch {
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// the episode ended in a collision in this step
    pub collision: Vec<bool>,
    /// the ego reached the goal in this step
    pub goal: Vec<bool>,
    /// the time limit was reached in this step (same as `truncated`)
    pub timeout: Vec<bool>,
    /// steps of the current (or just ended) episode
    pub episode_length: Vec<u32>,
    /// undiscounted return of the current (or just ended) episode
    pub episode_return: Vec<f32>,
    /// `SameStep` only: the last observation of an episode that ended in this step
    pub final_obs: Vec<f32>,
    pub has_final_obs: Vec<bool>,
}

impl StepBatch {
    pub fn new(n_envs: usize) -> Self {
        StepBatch {
            obs: vec![0.0; n_envs * OBS_DIM],
            reward: vec![0.0; n_envs],
            terminated: vec![false; n_envs],
            truncated: vec![false; n_envs],
            collision: vec![false; n_envs],
            goal: vec![false; n_envs],
            timeout: vec![false; n_envs],
            episode_length: vec![0; n_envs],
            episode_return: vec![0.0; n_envs],
            final_obs: vec![0.0; n_envs * OBS_DIM],
            has_final_obs: vec![false; n_envs],
        }
    }

    pub fn n_envs(&self) -> usize {
        self.reward.len()
    }

    /// Observation row of env `i`.
    pub fn obs_row(&self, i: usize) -> &[f32] {
        &self.obs[i * OBS_DIM..(i + 1) * OBS_DIM]
    }

    fn view<'a>(&'a mut self, actions: &'a [u8]) -> OutView<'a> {
        OutView {
            actions,
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            collision: &mut self.collision,
            goal: &mut self.goal,
            timeout: &mut self.timeout,
            episode_length: &mut self.episode_length,
            episode_return: &mut self.episode_return,
            final_obs: &mut self.final_obs,
            has_final_obs: &mut self.has_final_obs,
        }
    }
}

/// A contiguous range of envs of a `StepBatch`, with their actions (or reset mask).
struct OutView<'a> {
    actions: &'a [u8],
    obs: &'a mut [f32],
    reward: &'a mut [f32],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
    collision: &'a mut [bool],
    goal: &'a mut [bool],
    timeout: &'a mut [bool],
    episode_length: &'a mut [u32],
    episode_return: &'a mut [f32],
    final_obs: &'a mut [f32],
    has_final_obs: &'a mut [bool],
}

impl<'a> OutView<'a> {
    fn len(&self) -> usize {
        self.reward.len()
    }

    fn split_at(self, n: usize) -> (OutView<'a>, OutView<'a>) {
        let (a0, a1) = self.actions.split_at(n);
        let (o0, o1) = self.obs.split_at_mut(n * OBS_DIM);
        let (r0, r1) = self.reward.split_at_mut(n);
        let (te0, te1) = self.terminated.split_at_mut(n);
        let (tr0, tr1) = self.truncated.split_at_mut(n);
        let (c0, c1) = self.collision.split_at_mut(n);
        let (g0, g1) = self.goal.split_at_mut(n);
        let (ti0, ti1) = self.timeout.split_at_mut(n);
        let (l0, l1) = self.episode_length.split_at_mut(n);
        let (e0, e1) = self.episode_return.split_at_mut(n);
        let (f0, f1) = self.final_obs.split_at_mut(n * OBS_DIM);
        let (h0, h1) = self.has_final_obs.split_at_mut(n);
        (
            OutView {
                actions: a0,
                obs: o0,
                reward: r0,
                terminated: te0,
                truncated: tr0,
                collision: c0,
                goal: g0,
                timeout: ti0,
                episode_length: l0,
                episode_return: e0,
                final_obs: f0,
                has_final_obs: h0,
            },
            OutView {
                actions: a1,
                obs: o1,
                reward: r1,
                terminated: te1,
                truncated: tr1,
                collision: c1,
                goal: g1,
                timeout: ti1,
                episode_length: l1,
                episode_return: e1,
                final_obs: f1,
                has_final_obs: h1,
            },
        )
    }

    fn obs_row(&mut self, l: usize) -> &mut [f32] {
        &mut self.obs[l * OBS_DIM..(l + 1) * OBS_DIM]
    }

    /// The view with every column sliced again to its env count, where the compiler sees it:
    /// a run's leaf then knows the columns' lengths equal, and one test of a chunk's rows
    /// stands for the eleven bounds checks of its columns (5 instructions per env step).
    /// `self.split_at(n).0` would say the same in one line, but the compiler then keeps the
    /// checks (969.7 instructions per env step against 964.6, `scripts/instructions.sh`).
    #[inline(always)]
    fn even(self) -> Self {
        let n = self.len();
        OutView {
            actions: &self.actions[..n],
            obs: &mut self.obs[..n * OBS_DIM],
            reward: &mut self.reward[..n],
            terminated: &mut self.terminated[..n],
            truncated: &mut self.truncated[..n],
            collision: &mut self.collision[..n],
            goal: &mut self.goal[..n],
            timeout: &mut self.timeout[..n],
            episode_length: &mut self.episode_length[..n],
            episode_return: &mut self.episode_return[..n],
            final_obs: &mut self.final_obs[..n * OBS_DIM],
            has_final_obs: &mut self.has_final_obs[..n],
        }
    }

    /// Columns of a freshly reset env.
    fn clear(&mut self, l: usize) {
        self.rows(l, 1).clear(0);
    }

    /// `Rows::record` for the envs of rows `base..base + outcomes.len()` (one batch chunk), whose
    /// episode clocks are `t` and books `books`; an env whose book is already `done` (waiting
    /// from an earlier step) gets the columns of a reset env instead. Returns the bitmask of the
    /// envs to reset now.
    fn record_rows(
        &mut self,
        base: usize,
        outcomes: &[StepOutcome],
        t: &[u32],
        books: &mut [Book],
        mode: Autoreset,
    ) -> u32 {
        let mut rows = self.rows(base, outcomes.len());
        let mut reset_now = 0;
        for (l, ((o, &t), book)) in outcomes.iter().zip(t).zip(books).enumerate() {
            let now = if book.done {
                rows.clear(l);
                true
            } else {
                rows.record(l, o, t, book, mode)
            };
            reset_now |= (now as u32) << l;
        }
        reset_now
    }

    /// `record_rows` for the four envs of rows `base..base + 4` (a full batch chunk), none of
    /// whose books is `done`, from their outcomes as lane bitmasks: each column of the four is
    /// one store (env by env, with its `StepOutcome` built lane by lane, the columns were half
    /// of the batch leaf's own instructions).
    fn record_chunk(
        &mut self,
        base: usize,
        o: &LaneOutcomes,
        t: &[u32; LANES],
        books: &mut [Book; LANES],
        mode: Autoreset,
        cfg: &ScenarioConfig,
    ) -> u32 {
        let mut rows = self.rows(base, LANES);
        let flags = |m: u32| -> [bool; LANES] { std::array::from_fn(|l| m >> l & 1 != 0) };
        let (mut reward, mut ret) = ([0.0f32; LANES], [0.0f32; LANES]);
        for (l, book) in books.iter_mut().enumerate() {
            let r = o.lane(l, cfg).reward;
            book.ret += r;
            reward[l] = r as f32;
            ret[l] = book.ret as f32;
        }
        rows.reward.copy_from_slice(&reward);
        rows.terminated.copy_from_slice(&flags(o.terminated()));
        rows.truncated.copy_from_slice(&flags(o.truncated));
        rows.collision.copy_from_slice(&flags(o.collision));
        rows.goal.copy_from_slice(&flags(o.goal));
        rows.timeout.copy_from_slice(&flags(o.truncated));
        rows.episode_length.copy_from_slice(t);
        rows.episode_return.copy_from_slice(&ret);
        rows.has_final_obs.copy_from_slice(&[false; LANES]);
        let (mut ended, mut reset_now) = (o.ended(), 0);
        while ended != 0 {
            let l = ended.trailing_zeros() as usize;
            reset_now |= (rows.end(l, &mut books[l], mode) as u32) << l;
            ended &= ended - 1;
        }
        reset_now
    }

    /// The outcome columns of envs `base..base + n`.
    #[inline(always)]
    fn rows(&mut self, base: usize, n: usize) -> Rows<'_> {
        let (env, obs) = (base..base + n, base * OBS_DIM..(base + n) * OBS_DIM);
        Rows {
            obs: &self.obs[obs.clone()],
            reward: &mut self.reward[env.clone()],
            terminated: &mut self.terminated[env.clone()],
            truncated: &mut self.truncated[env.clone()],
            collision: &mut self.collision[env.clone()],
            goal: &mut self.goal[env.clone()],
            timeout: &mut self.timeout[env.clone()],
            episode_length: &mut self.episode_length[env.clone()],
            episode_return: &mut self.episode_return[env.clone()],
            final_obs: &mut self.final_obs[obs],
            has_final_obs: &mut self.has_final_obs[env],
        }
    }
}

/// The outcome columns of a run of envs, sliced once: each column holds exactly the run's envs,
/// so writing an env's outcome checks no bounds (checked column by column, the nine checks and
/// the reloads of the nine column pointers were half of `record`'s instructions).
struct Rows<'b> {
    obs: &'b [f32],
    reward: &'b mut [f32],
    terminated: &'b mut [bool],
    truncated: &'b mut [bool],
    collision: &'b mut [bool],
    goal: &'b mut [bool],
    timeout: &'b mut [bool],
    episode_length: &'b mut [u32],
    episode_return: &'b mut [f32],
    final_obs: &'b mut [f32],
    has_final_obs: &'b mut [bool],
}

impl Rows<'_> {
    /// Columns of a freshly reset env.
    #[inline(always)]
    fn clear(&mut self, l: usize) {
        self.reward[l] = 0.0;
        self.terminated[l] = false;
        self.truncated[l] = false;
        self.collision[l] = false;
        self.goal[l] = false;
        self.timeout[l] = false;
        self.episode_length[l] = 0;
        self.episode_return[l] = 0.0;
        self.has_final_obs[l] = false;
    }

    /// Record a step's outcome for env `l` of the run (its observation is already in `obs`).
    /// Returns `true` when the env must be reset now (`SameStep`), after copying the final
    /// observation.
    #[inline(always)]
    fn record(
        &mut self,
        l: usize,
        o: &StepOutcome,
        t: u32,
        book: &mut Book,
        mode: Autoreset,
    ) -> bool {
        book.ret += o.reward;
        self.reward[l] = o.reward as f32;
        self.terminated[l] = o.terminated;
        self.truncated[l] = o.truncated;
        self.collision[l] = o.collision;
        self.goal[l] = o.goal;
        self.timeout[l] = o.truncated;
        self.episode_length[l] = t;
        self.episode_return[l] = book.ret as f32;
        self.has_final_obs[l] = false;
        if !(o.terminated || o.truncated) {
            return false;
        }
        self.end(l, book, mode)
    }

    /// The episode of env `l` ended in this step: mark its book to wait for a reset, or with
    /// `SameStep` copy its final observation and return `true` (reset it now).
    #[inline(always)]
    fn end(&mut self, l: usize, book: &mut Book, mode: Autoreset) -> bool {
        match mode {
            Autoreset::NextStep | Autoreset::Disabled => {
                book.done = true;
                false
            }
            Autoreset::SameStep => {
                let (src, dst) = (l * OBS_DIM, (l + 1) * OBS_DIM);
                self.final_obs[src..dst].copy_from_slice(&self.obs[src..dst]);
                self.has_final_obs[l] = true;
                true
            }
        }
    }
}

/// Per-env bookkeeping beside the engine state.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Book {
    rng: Rng,
    /// undiscounted return so far, f64 so long episodes do not drift
    ret: f64,
    /// episode over, waiting for a reset
    done: bool,
    /// the ego's belief over the cooperation levels, when the env tracks one
    belief: Option<Belief>,
}

impl Book {
    fn new(rng: Rng, cfg: &ScenarioConfig) -> Self {
        Book {
            rng,
            ret: 0.0,
            done: false,
            belief: cfg.belief.as_ref().map(Belief::new),
        }
    }

    /// A new episode from this env's stream.
    fn fresh(&mut self, cfg: &ScenarioConfig) -> Scenario {
        let mut sc = Scenario::empty();
        let steps = self.fresh_before_burn_in_into(cfg, &mut sc);
        sc.burn_in(steps, cfg);
        sc
    }

    /// `fresh` up to the burn-in, into `sc`: the episode's state before it, and its number of
    /// steps returned (`Scenario::sample_before_burn_in_into`).
    fn fresh_before_burn_in_into(&mut self, cfg: &ScenarioConfig, sc: &mut Scenario) -> u32 {
        self.ret = 0.0;
        self.done = false;
        if let Some(b) = &mut self.belief {
            b.reset();
        }
        Scenario::sample_before_burn_in_into(cfg, &mut self.rng, sc)
    }

    /// Write the observation of `sc` (with the belief encoded, if any) into `row`.
    fn observe(&self, sc: &Scenario, cfg: &ScenarioConfig, row: &mut [f32]) {
        sc.observe(cfg.observe_cooperation, row);
        self.encode(sc, cfg, row);
    }

    fn encode(&self, sc: &Scenario, cfg: &ScenarioConfig, row: &mut [f32]) {
        if let (Some(b), Some(bc)) = (&self.belief, &cfg.belief) {
            b.encode(sc, bc.encoding, row);
        }
    }

    /// Belief update after the transition prev --action--> next.
    fn update(&mut self, prev: &Scenario, action: u8, next: &Scenario, cfg: &ScenarioConfig) {
        if let Some(b) = &mut self.belief {
            b.update(prev, action, next, cfg);
        }
    }
}

/// New episodes of the batch engine in their burn-in (spec 8.1), which runs four at a time in
/// one SIMD chunk (`Chunk::burn_in_step`) instead of one scalar scenario at a time: the burn-in
/// was about a fifth of a batch step. A lane takes the next new episode as soon as its last
/// one is burned in, so the chunk's lanes stay busy until the run's last episodes (burned in
/// four at a time to the longest of the four, a third of the lane steps were idle). Each lane
/// of the chunk is its own scenario, so the result is the scalar sampler's whichever episodes
/// share the chunk, and whenever they join it.
struct FreshEpisodes {
    burning: Chunk,
    /// burn-in steps each busy lane has still to run
    left: [u32; LANES],
    /// (chunk in the run, lane) where each lane of `burning` goes
    to: [(usize, usize); LANES],
    /// bitmask of the lanes of `burning` holding an episode in burn-in
    busy: u32,
    /// scratch: the episode being sampled, before it is written into its lane
    sampled: Scenario,
    /// scratch: the burn-in's accelerations
    acc: [F; MAX_CARS],
}

impl FreshEpisodes {
    const ALL: u32 = (1 << LANES) - 1;

    fn new() -> Self {
        FreshEpisodes {
            burning: Chunk::default(),
            left: [0; LANES],
            to: [(0, 0); LANES],
            busy: 0,
            sampled: Scenario::empty(),
            acc: [F::ZERO; MAX_CARS],
        }
    }

    /// Start a new episode in lane `to.1` of chunk `to.0` of `units` (whose envs are the rows
    /// of `v`): sampled now from that env's stream, written out once burned in (at the latest
    /// by `flush`).
    fn push(
        &mut self,
        units: &mut [BatchChunk],
        v: &mut OutView<'_>,
        to: (usize, usize),
        cfg: &ScenarioConfig,
        n_max: usize,
    ) {
        if self.busy == Self::ALL {
            self.run(units, v, cfg, n_max, false);
        }
        let lane = (!self.busy).trailing_zeros() as usize;
        let steps = units[to.0].books[to.1].fresh_before_burn_in_into(cfg, &mut self.sampled);
        self.burning.write_lane(lane, &self.sampled);
        self.left[lane] = steps;
        self.to[lane] = to;
        self.busy |= 1 << lane;
        if steps == 0 {
            self.finish(1 << lane, units, v, cfg, n_max);
        }
    }

    /// Burn in the waiting episodes and put each into its env with its first observation.
    fn flush(
        &mut self,
        units: &mut [BatchChunk],
        v: &mut OutView<'_>,
        cfg: &ScenarioConfig,
        n_max: usize,
    ) {
        self.run(units, v, cfg, n_max, true);
    }

    /// Step the burning chunk until a lane's burn-in ends (all lanes' with `drain`), writing
    /// out the episodes that end.
    fn run(
        &mut self,
        units: &mut [BatchChunk],
        v: &mut OutView<'_>,
        cfg: &ScenarioConfig,
        n_max: usize,
        drain: bool,
    ) {
        while self.busy != 0 {
            self.burning.burn_in_step_with(cfg, n_max, &mut self.acc);
            let mut ended = 0;
            for l in (0..LANES).filter(|&l| self.busy >> l & 1 != 0) {
                self.left[l] -= 1;
                ended |= ((self.left[l] == 0) as u32) << l;
            }
            if ended != 0 {
                self.finish(ended, units, v, cfg, n_max);
                if !drain {
                    return;
                }
            }
        }
    }

    /// Put the burned-in episodes of bitmask `lanes` into their envs, with their first
    /// observations (one SIMD observation of the chunk serves them all), and free the lanes.
    fn finish(
        &mut self,
        lanes: u32,
        units: &mut [BatchChunk],
        v: &mut OutView<'_>,
        cfg: &ScenarioConfig,
        n_max: usize,
    ) {
        let burned = &self.burning;
        let mut obs = [0.0f32; OBS_DIM * LANES];
        burned.observe(cfg.observe_cooperation, n_max, &mut obs);
        for l in (0..LANES).filter(|&l| lanes >> l & 1 != 0) {
            let (u, lane) = self.to[l];
            units[u].chunk.copy_lane(lane, burned, l);
            let row = v.obs_row(u * LANES + lane);
            row.copy_from_slice(&obs[l * OBS_DIM..(l + 1) * OBS_DIM]);
            if cfg.belief.is_some() {
                units[u].books[lane].encode(&burned.read_lane(l), cfg, row);
            }
        }
        self.busy &= !lanes;
    }
}

#[derive(Debug, Clone)]
struct ScalarSlot {
    sc: Scenario,
    book: Book,
}

#[derive(Debug, Clone)]
struct BatchChunk {
    chunk: Chunk,
    books: [Book; LANES],
}

enum State {
    Scalar(Vec<ScalarSlot>),
    Batch(Vec<BatchChunk>),
}

/// A serialisable snapshot of a `VecEnv` (see `VecEnv::snapshot`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct VecEnvState {
    scenarios: Vec<Scenario>,
    books: Vec<Book>,
    env_steps: u64,
}

/// A batch of `n_envs` independent merge scenarios.
pub struct VecEnv {
    cfg: ScenarioConfig,
    n_envs: usize,
    autoreset: Autoreset,
    state: State,
    /// the threads beside the caller's (`Par::helpers`), shared with a learner's acting
    /// (`helpers`)
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
    par: Par,
    /// env steps taken since construction (a vector step of N envs counts N)
    env_steps: u64,
    /// most cars any env can hold now: the largest `max_cars` this env has been configured with
    n_max: usize,
    /// how busy the threads of its parallel steps were (a diagnostic, never an input)
    thread_times: ThreadTimes,
    /// how a step's envs are split among the threads
    balance: Balance,
}

impl VecEnv {
    /// Build `n_envs` envs (seeded with 0 until `reset`).
    pub fn new(
        cfg: ScenarioConfig,
        n_envs: usize,
        engine: Engine,
        autoreset: Autoreset,
        par: Par,
    ) -> Result<Self, EnvError> {
        cfg.validate()?;
        if n_envs == 0 {
            return Err(EnvError::NoEnvs);
        }
        Self::memory_estimate(&cfg, n_envs, engine)
            .check(crate::mem::available_bytes())
            .map_err(|message| EnvError::TooLarge { n_envs, message })?;
        let book = |i: usize| Book::new(stream(0, i as u64, Domain::Scenario), &cfg);
        let state = match engine {
            Engine::Scalar => State::Scalar(
                (0..n_envs)
                    .map(|i| ScalarSlot {
                        sc: Scenario::empty(),
                        book: book(i),
                    })
                    .collect(),
            ),
            Engine::Batch => State::Batch(
                (0..n_envs.div_ceil(LANES))
                    .map(|c| BatchChunk {
                        chunk: Chunk::default(),
                        books: std::array::from_fn(|l| book(c * LANES + l)),
                    })
                    .collect(),
            ),
        };
        let pool = par.helpers().map(std::sync::Arc::new);
        Ok(VecEnv {
            n_max: cfg.max_cars,
            cfg,
            n_envs,
            autoreset,
            state,
            balance: Balance::new(if pool.is_some() { par.n_threads() } else { 1 }),
            pool,
            par,
            env_steps: 0,
            thread_times: ThreadTimes::default(),
        })
    }

    /// The memory `n_envs` envs of `cfg` take (their state, books, beliefs and one `StepBatch`
    /// of columns), which `new` checks against the machine's available memory first.
    pub fn memory_estimate(
        cfg: &ScenarioConfig,
        n_envs: usize,
        engine: Engine,
    ) -> crate::mem::Estimate {
        use crate::mem::product;
        let state = match engine {
            Engine::Scalar => std::mem::size_of::<ScalarSlot>(),
            Engine::Batch => std::mem::size_of::<BatchChunk>().div_ceil(LANES),
        } as u64;
        // The grid filter's levels and weights on the heap (the binary filter's live inline).
        let belief = cfg.belief.as_ref().map_or(0, |b| match b.filter {
            crate::model::config::FilterKind::Grid => ((MAX_CARS + 1) * b.grid_points * 8) as u64,
            crate::model::config::FilterKind::Binary => 0,
        });
        let columns = ((2 * OBS_DIM + 3) * 4 + 8) as u64;
        let mut e = crate::mem::Estimate::default();
        e.add("envs", product(&[n_envs as u64, state + belief + columns]));
        e
    }

    pub fn n_envs(&self) -> usize {
        self.n_envs
    }
    pub fn obs_dim(&self) -> usize {
        OBS_DIM
    }
    pub fn n_actions(&self) -> usize {
        crate::model::action::N_ACTIONS
    }
    pub fn config(&self) -> &ScenarioConfig {
        &self.cfg
    }
    pub fn autoreset(&self) -> Autoreset {
        self.autoreset
    }
    pub fn par(&self) -> Par {
        self.par
    }

    /// The step's helper threads (`Par::helpers`, none for one thread), for a learner whose
    /// acting runs between two steps: on these threads it finds them awake, where a pool of
    /// its own would sleep through every step and be woken for every action.
    pub fn helpers(&self) -> Option<std::sync::Arc<rayon::ThreadPool>> {
        self.pool.clone()
    }

    /// Change the car-count range of the episodes that start from now on (a curriculum
    /// stage); running episodes keep their cars.
    pub fn set_car_range(&mut self, min_cars: usize, max_cars: usize) -> Result<(), EnvError> {
        let mut cfg = self.cfg.clone();
        cfg.min_cars = min_cars;
        cfg.max_cars = max_cars;
        cfg.validate()?;
        self.n_max = self.n_max.max(max_cars);
        self.cfg = cfg;
        Ok(())
    }

    /// Env steps taken so far.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// How busy the threads were in the steps and resets so far that ran on several threads:
    /// take it before and after a stretch of steps and compare with
    /// `ThreadTimes::utilisation_since`.
    pub fn thread_times(&self) -> ThreadTimes {
        self.thread_times
    }

    /// Run `gs` on every scalar slot (with its env's index in the view it is given) or `gb`
    /// on every batch chunk (with a view of its own 4 envs).
    fn dispatch<GS, GB>(&mut self, view: OutView<'_>, gs: GS, gb: GB)
    where
        GS: Fn(&mut ScalarSlot, &mut OutView<'_>, usize) + Sync,
        GB: Fn(&mut [BatchChunk], OutView<'_>) + Sync,
    {
        // A task is at least ~100 µs of work: waking the pool for less costs more than it saves.
        // Each thread takes one share of the envs (`run_pooled`), sized to its speed
        // (`Balance`). Runs of a quarter share handed out first come, first served had moved
        // the envs between the cores, and each run ended with a drain of its burn-in chunk.
        const MIN_SLOTS_PER_TASK: usize = 256;
        const MIN_CHUNKS_PER_TASK: usize = 32;
        let mut sizes = [0; MAX_RUNS];
        let pool = self.pool.as_deref();
        let (runs, times) = match &mut self.state {
            State::Scalar(slots) => {
                // One env per unit: index into the run's view rather than splitting twelve
                // columns per env (that split was 4 % of a scalar step).
                let leaf = |units: &mut [ScalarSlot], mut v: OutView<'_>| {
                    for (k, u) in units.iter_mut().enumerate() {
                        gs(u, &mut v, k);
                    }
                };
                let runs = self
                    .balance
                    .sizes(slots.len(), MIN_SLOTS_PER_TASK, &mut sizes);
                (
                    runs,
                    run_pooled(pool, slots, 1, view, &sizes[..runs], &leaf),
                )
            }
            State::Batch(chunks) => {
                // A run of chunks per call: env k of chunk u is row u * LANES + k of the view.
                let runs = self
                    .balance
                    .sizes(chunks.len(), MIN_CHUNKS_PER_TASK, &mut sizes);
                (
                    runs,
                    run_pooled(pool, chunks, LANES, view, &sizes[..runs], &gb),
                )
            }
        };
        if let Some(ns) = times {
            self.balance.update(&sizes[..runs], &ns);
            self.thread_times.add(&ns);
        }
    }

    /// `out` must hold this env's number of envs in every column (its columns are public, so a
    /// caller can resize one): a column of another length is refused by name here, where the
    /// step's workers would otherwise index past it.
    fn check_batch(&self, out: &StepBatch) -> Result<(), EnvError> {
        let n = self.n_envs;
        if out.n_envs() != n {
            return Err(EnvError::BatchSize {
                expected: n,
                got: out.n_envs(),
            });
        }
        let columns: [(&'static str, usize, usize); 11] = [
            ("obs", out.obs.len(), n * OBS_DIM),
            ("reward", out.reward.len(), n),
            ("terminated", out.terminated.len(), n),
            ("truncated", out.truncated.len(), n),
            ("collision", out.collision.len(), n),
            ("goal", out.goal.len(), n),
            ("timeout", out.timeout.len(), n),
            ("episode_length", out.episode_length.len(), n),
            ("episode_return", out.episode_return.len(), n),
            ("final_obs", out.final_obs.len(), n * OBS_DIM),
            ("has_final_obs", out.has_final_obs.len(), n),
        ];
        for (column, got, expected) in columns {
            if got != expected {
                return Err(EnvError::BatchColumn {
                    column,
                    expected,
                    got,
                    n_envs: n,
                });
            }
        }
        Ok(())
    }

    /// Re-seed every env: env i takes stream (seed, i) and starts a new episode.
    pub fn reset(&mut self, seed: u64, out: &mut StepBatch) -> Result<(), EnvError> {
        let seeds: Vec<u64> = (0..self.n_envs as u64)
            .map(|i| crate::rng::stream_seed(seed, i, Domain::Scenario))
            .collect();
        self.reset_with_seeds(&seeds, out)
    }

    /// Re-seed env i with the explicit 64-bit stream seed `seeds[i]`
    /// (`Xoshiro256PlusPlus::seed_from_u64`) and start new episodes.
    pub fn reset_with_seeds(&mut self, seeds: &[u64], out: &mut StepBatch) -> Result<(), EnvError> {
        let mask = vec![true; self.n_envs];
        self.reset_envs_with_seeds(&mask, seeds, out)
    }

    /// Re-seed the envs where `mask[i]` with the stream seed `seeds[i]` and start new episodes
    /// there; the other envs (and their entries of `seeds`) are left as they are. Gymnasium's
    /// `reset(seed=..., options={"reset_mask": ...})` of a vector env with autoreset disabled.
    pub fn reset_envs_with_seeds(
        &mut self,
        mask: &[bool],
        seeds: &[u64],
        out: &mut StepBatch,
    ) -> Result<(), EnvError> {
        use rand::SeedableRng;
        self.check_batch(out)?;
        for len in [seeds.len(), mask.len()] {
            if len != self.n_envs {
                return Err(EnvError::ShapeMismatch {
                    expected: self.n_envs,
                    got: len,
                });
            }
        }
        let mut i = 0;
        match &mut self.state {
            State::Scalar(slots) => {
                for s in slots.iter_mut() {
                    if mask[i] {
                        s.book.rng = Rng::seed_from_u64(seeds[i]);
                    }
                    i += 1;
                }
            }
            State::Batch(chunks) => {
                for c in chunks.iter_mut() {
                    for b in c.books.iter_mut() {
                        if i < seeds.len() && mask[i] {
                            b.rng = Rng::seed_from_u64(seeds[i]);
                        }
                        i += 1;
                    }
                }
            }
        }
        let m: Vec<u8> = mask.iter().map(|&b| b as u8).collect();
        self.reset_masked(&m, out);
        Ok(())
    }

    /// Start new episodes in the envs where `mask[i]`, continuing their streams; other envs'
    /// columns are left as they are.
    pub fn reset_envs(&mut self, mask: &[bool], out: &mut StepBatch) -> Result<(), EnvError> {
        self.check_batch(out)?;
        if mask.len() != self.n_envs {
            return Err(EnvError::ShapeMismatch {
                expected: self.n_envs,
                got: mask.len(),
            });
        }
        let m: Vec<u8> = mask.iter().map(|&b| b as u8).collect();
        self.reset_masked(&m, out);
        Ok(())
    }

    /// Reset exactly the envs whose episode is over (for `Autoreset::Disabled`).
    pub fn reset_done(&mut self, out: &mut StepBatch) -> Result<(), EnvError> {
        let mask: Vec<bool> = (0..self.n_envs).map(|i| self.is_done(i)).collect();
        self.reset_envs(&mask, out)
    }

    /// Whether env `i` finished its episode and waits for a reset.
    pub fn is_done(&self, i: usize) -> bool {
        match &self.state {
            State::Scalar(slots) => slots[i].book.done,
            State::Batch(chunks) => chunks[i / LANES].books[i % LANES].done,
        }
    }

    fn reset_masked(&mut self, mask: &[u8], out: &mut StepBatch) {
        let cfg = self.cfg.clone();
        let n_max = self.n_max;
        let view = out.view(mask);
        self.dispatch(
            view,
            |slot, v, k| {
                if v.actions[k] != 0 {
                    slot.sc = slot.book.fresh(&cfg);
                    slot.book.observe(&slot.sc, &cfg, v.obs_row(k));
                    v.clear(k);
                }
            },
            |units, mut v| {
                let mut fresh = FreshEpisodes::new();
                for u in 0..units.len() {
                    for l in 0..LANES.min(v.len() - u * LANES) {
                        if v.actions[u * LANES + l] != 0 {
                            v.clear(u * LANES + l);
                            fresh.push(units, &mut v, (u, l), &cfg, n_max);
                        }
                    }
                }
                fresh.flush(units, &mut v, &cfg, n_max);
            },
        );
    }

    /// One vector step: env i takes `actions[i]` (1..=7). Outputs go into `out` in place.
    pub fn step(&mut self, actions: &[u8], out: &mut StepBatch) -> Result<(), EnvError> {
        self.check_batch(out)?;
        if actions.len() != self.n_envs {
            return Err(EnvError::ShapeMismatch {
                expected: self.n_envs,
                got: actions.len(),
            });
        }
        // One branch-free pass, which vectorises, and the search only on failure: run before
        // the threads start, the early-exit search alone was 1 % of a two-thread step.
        let valid = |a: u8| crate::model::action::is_valid(a);
        if !actions.iter().fold(true, |ok, &a| ok & valid(a)) {
            if let Some(env) = actions.iter().position(|&a| !valid(a)) {
                return Err(EnvError::InvalidAction {
                    env,
                    action: actions[env],
                });
            }
        }
        if self.autoreset == Autoreset::Disabled {
            if let Some(env) = (0..self.n_envs).find(|&i| self.is_done(i)) {
                return Err(EnvError::NeedsReset { env });
            }
        }
        let cfg = self.cfg.clone();
        let oc = cfg.observe_cooperation;
        let mode = self.autoreset;
        let n_max = self.n_max;
        let belief = cfg.belief.is_some();
        let view = out.view(actions);
        self.dispatch(
            view,
            |slot, v, k| {
                if slot.book.done {
                    slot.sc = slot.book.fresh(&cfg);
                    slot.book.observe(&slot.sc, &cfg, v.obs_row(k));
                    v.clear(k);
                    return;
                }
                let action = v.actions[k];
                // The pre-step copy only feeds the belief update.
                let prev = belief.then_some(slot.sc);
                let o = slot.sc.step(action, &cfg);
                if let Some(prev) = &prev {
                    slot.book.update(prev, action, &slot.sc, &cfg);
                }
                slot.book.observe(&slot.sc, &cfg, v.obs_row(k));
                if v.rows(k, 1).record(0, &o, slot.sc.t, &mut slot.book, mode) {
                    slot.sc = slot.book.fresh(&cfg);
                    slot.book.observe(&slot.sc, &cfg, v.obs_row(k));
                }
            },
            |units, v| {
                let mut v = v.even();
                // Episodes that end here start again after the loop, their burn-ins four at a
                // time in one SIMD chunk, whichever chunks they come from.
                let mut fresh = FreshEpisodes::new();
                let mut acc = [F::ZERO; MAX_CARS];
                // The belief updater's scratch (a task's, reused by each of its chunks).
                let mut model = belief.then(BeliefModel::default);
                for u in 0..units.len() {
                    let base = u * LANES;
                    let m = LANES.min(v.len() - base);
                    let bc = &mut units[u];
                    let actions = &v.actions[base..base + m];
                    let outcomes = match &mut model {
                        Some(model) => bc
                            .chunk
                            .step_lanes_observed(actions, &cfg, n_max, &mut acc, model),
                        None => bc
                            .chunk
                            .step_lanes_unchecked(actions, &cfg, n_max, &mut acc),
                    };
                    let obs = &mut v.obs[base * OBS_DIM..(base + m) * OBS_DIM];
                    if let (Some(bcfg), Some(model)) = (&cfg.belief, &mut model) {
                        let (raw, roles) = bc.chunk.observe_raw_with_roles(oc, n_max, obs);
                        // The updater compares the scenes without cooperation levels: the
                        // observation's own features unless it shows the levels.
                        let y = if oc {
                            bc.chunk.features_raw(false, n_max)
                        } else {
                            raw
                        };
                        let n_cars = model.lane_cars();
                        // Batched belief update: the common prediction runs in SIMD for 4 envs.
                        let evidence = model.evidence(&bc.chunk, &y);
                        for (l, row) in obs.chunks_exact_mut(OBS_DIM).enumerate() {
                            let book = &mut bc.books[l];
                            if let (false, Some(b)) = (book.done, &mut book.belief) {
                                b.apply(&evidence[l], n_cars[l]);
                                b.encode_roles(roles[l], bcfg.encoding, row);
                            }
                        }
                    } else {
                        bc.chunk.observe(oc, n_max, obs);
                    }
                    let mut ending = if m == LANES && !bc.books.iter().any(|b| b.done) {
                        v.record_chunk(base, &outcomes, &bc.chunk.t, &mut bc.books, mode, &cfg)
                    } else {
                        let each = outcomes.each(&cfg);
                        v.record_rows(base, &each[..m], &bc.chunk.t, &mut bc.books, mode)
                    };
                    while ending != 0 {
                        let l = ending.trailing_zeros() as usize;
                        fresh.push(units, &mut v, (u, l), &cfg, n_max);
                        ending &= ending - 1;
                    }
                }
                fresh.flush(units, &mut v, &cfg, n_max);
            },
        );
        self.env_steps += self.n_envs as u64;
        Ok(())
    }

    /// Env `i`'s belief over its drivers' cooperation levels (when the config has `belief`).
    pub fn belief(&self, i: usize) -> Option<&Belief> {
        match &self.state {
            State::Scalar(slots) => slots[i].book.belief.as_ref(),
            State::Batch(chunks) => chunks[i / LANES].books[i % LANES].belief.as_ref(),
        }
    }

    /// Everything needed to continue these envs exactly: every scenario, RNG stream, episode
    /// return and belief (for checkpoints).
    pub fn snapshot(&self) -> VecEnvState {
        let books: Vec<Book> = match &self.state {
            State::Scalar(slots) => slots.iter().map(|s| s.book.clone()).collect(),
            State::Batch(chunks) => chunks
                .iter()
                .flat_map(|c| c.books.iter().cloned())
                .take(self.n_envs)
                .collect(),
        };
        VecEnvState {
            scenarios: (0..self.n_envs).map(|i| self.scenario(i)).collect(),
            books,
            env_steps: self.env_steps,
        }
    }

    /// Restore a snapshot of envs of the same count.
    pub fn restore(&mut self, s: VecEnvState) -> Result<(), EnvError> {
        if s.scenarios.len() != self.n_envs || s.books.len() != self.n_envs {
            return Err(EnvError::ShapeMismatch {
                expected: self.n_envs,
                got: s.scenarios.len(),
            });
        }
        for (i, (sc, book)) in s.scenarios.iter().zip(s.books).enumerate() {
            self.set_scenario(i, sc);
            match &mut self.state {
                State::Scalar(slots) => slots[i].book = book,
                State::Batch(chunks) => chunks[i / LANES].books[i % LANES] = book,
            }
        }
        self.env_steps = s.env_steps;
        Ok(())
    }

    /// The current observation of every env (belief encoded), without stepping.
    pub fn current_obs(&self, obs: &mut [f32]) {
        for i in 0..self.n_envs {
            let sc = self.scenario(i);
            let row = &mut obs[i * OBS_DIM..(i + 1) * OBS_DIM];
            match &self.state {
                State::Scalar(slots) => slots[i].book.observe(&sc, &self.cfg, row),
                State::Batch(chunks) => {
                    chunks[i / LANES].books[i % LANES].observe(&sc, &self.cfg, row)
                }
            }
        }
    }

    /// A copy of env `i`'s full state, hidden driver parameters included.
    pub fn scenario(&self, i: usize) -> Scenario {
        match &self.state {
            State::Scalar(slots) => slots[i].sc,
            State::Batch(chunks) => chunks[i / LANES].chunk.read_lane(i % LANES),
        }
    }

    /// Replace env `i`'s state (for tests and planners); its stream is kept.
    pub fn set_scenario(&mut self, i: usize, sc: &Scenario) {
        match &mut self.state {
            State::Scalar(slots) => slots[i].sc = *sc,
            State::Batch(chunks) => chunks[i / LANES].chunk.write_lane(i % LANES, sc),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn thread_times_count_parallel_steps_only() {
        let cfg = ScenarioConfig::default();
        for engine in [Engine::Scalar, Engine::Batch] {
            let mut times = Vec::new();
            for threads in [1, 2] {
                let mut env = VecEnv::new(
                    cfg.clone(),
                    1024,
                    engine,
                    Autoreset::SameStep,
                    Par::threads(threads),
                )
                .unwrap();
                let mut out = StepBatch::new(1024);
                env.reset(3, &mut out).unwrap();
                let before = env.thread_times();
                for _ in 0..5 {
                    env.step(&[1u8; 1024], &mut out).unwrap();
                }
                times.push((before, env.thread_times()));
            }
            let (before, after) = times[0];
            assert_eq!(after, ThreadTimes::default(), "one thread: {engine:?}");
            assert_eq!(after.utilisation_since(&before), None);
            let (before, after) = times[1];
            assert_eq!(
                after.parallel_steps - before.parallel_steps,
                5,
                "{engine:?}"
            );
            let u = after.utilisation_since(&before).unwrap();
            assert!(u > 0.0 && u <= 1.0, "{engine:?}: {u}");
        }
    }

    #[test]
    fn results_do_not_depend_on_how_the_threads_split_the_envs() {
        let cfg = ScenarioConfig::default();
        let n = 1024;
        for engine in [Engine::Scalar, Engine::Batch] {
            let new = |par| VecEnv::new(cfg.clone(), n, engine, Autoreset::SameStep, par).unwrap();
            let (mut seq, mut two) = (new(Par::Seq), new(Par::threads(2)));
            let (mut a, mut b) = (StepBatch::new(n), StepBatch::new(n));
            seq.reset(11, &mut a).unwrap();
            two.reset(11, &mut b).unwrap();
            let mut rng = stream(4, 0, Domain::Policy);
            // Uneven splits that move from step to step, envs changing threads mid-episode.
            for k in 0..40 {
                let left = [0.25, 0.75, 0.4, 0.6, 0.5][k % 5];
                two.balance.share = vec![left, 1.0 - left];
                let actions: Vec<u8> = (0..n).map(|_| rng.random_range(1..=7u8)).collect();
                seq.step(&actions, &mut a).unwrap();
                two.step(&actions, &mut b).unwrap();
                let bits = |o: &StepBatch| -> Vec<u32> {
                    let obs = o.obs.iter().map(|x| x.to_bits());
                    obs.chain(o.reward.iter().map(|x| x.to_bits())).collect()
                };
                assert_eq!(bits(&a), bits(&b), "{engine:?}, step {k}");
                assert_eq!(a.terminated, b.terminated);
                assert_eq!(a.truncated, b.truncated);
            }
        }
    }
}
