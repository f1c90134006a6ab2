//! Sequence replay for recurrent learners (spec 9.5, with R2D2's options): whole episodes stored
//! contiguously in a ring of transitions; a batch is B windows of T steps (each inside one
//! episode, padded with a mask), optionally after a burn-in prefix that only warms the recurrent
//! state, which starts from zero or from the state stored with the transition.
//!
//! Unlike the reference (spec 9.5), a window starts where it is sampled (the reference copies
//! from the episode's beginning) and an episode cut by the time limit is stored on its own (the
//! reference concatenates it with the next one).

use rand::RngExt;
use rand_xoshiro::Xoshiro256PlusPlus;
use std::collections::VecDeque;

/// Where a window's recurrent state starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartState {
    /// zeros (the reference's reset before each batch)
    Zero,
    /// the actor's state when it acted on the first step (R2D2's stored state)
    Stored,
}

/// One stored step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<'a> {
    pub obs: &'a [f32],
    pub action: u8,
    pub reward: f32,
    pub terminated: bool,
    pub next_obs: &'a [f32],
    /// the actor's (h, c) before acting on `obs` (only kept with `StartState::Stored`)
    pub state: Option<&'a [f32]>,
}

/// A sampled batch, time-major: `obs` holds T + 1 observations per window (the last is the
/// next observation of the last step), rows past a window's end are zero with mask 0.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SeqBatch {
    pub b: usize,
    pub t: usize,
    pub burn_in: usize,
    /// [burn_in x b x dim]
    pub burn_obs: Vec<f32>,
    /// per window, the first real burn-in step (burn_in when there is none)
    pub burn_start: Vec<usize>,
    /// [(t + 1) x b x dim]
    pub obs: Vec<f32>,
    /// [t x b]
    pub action: Vec<u8>,
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub mask: Vec<f32>,
    /// initial (h, c) per window [b x 2H] (zeros unless stored states are kept)
    pub state: Vec<f32>,
}

/// The replay's contents, for checkpoints.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SeqReplayState {
    pub written: u64,
    /// (absolute start, length) of each stored episode, oldest first
    pub episodes: Vec<(u64, usize)>,
}

/// Episodes in a ring of `capacity` transitions.
#[derive(Debug, Clone)]
pub struct SequenceReplay {
    dim: usize,
    state_dim: usize,
    capacity: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<u8>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    state: Vec<f32>,
    /// transitions written so far (absolute positions; slot = position % capacity)
    written: u64,
    episodes: VecDeque<(u64, usize)>,
}

impl SequenceReplay {
    /// `state_dim` = 2H to keep stored states, 0 otherwise.
    pub fn new(capacity: usize, dim: usize, state_dim: usize) -> Self {
        assert!(capacity > 0, "capacity must be positive");
        SequenceReplay {
            dim,
            state_dim,
            capacity,
            obs: vec![0.0; capacity * dim],
            next_obs: vec![0.0; capacity * dim],
            action: vec![0; capacity],
            reward: vec![0.0; capacity],
            terminated: vec![false; capacity],
            state: vec![0.0; capacity * state_dim],
            written: 0,
            episodes: VecDeque::new(),
        }
    }

    /// Stored episodes.
    pub fn episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.episodes.iter().map(|e| e.1).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    pub fn clear(&mut self) {
        self.episodes.clear();
    }

    /// Store a finished episode (longer than the ring: only its last `capacity` steps).
    pub fn push_episode<'a>(&mut self, steps: impl ExactSizeIterator<Item = Step<'a>>) {
        let n = steps.len();
        let skip = n.saturating_sub(self.capacity);
        let len = n - skip;
        if len == 0 {
            return;
        }
        let start = self.written;
        for s in steps.skip(skip) {
            let k = (self.written % self.capacity as u64) as usize;
            let d = self.dim;
            self.obs[k * d..(k + 1) * d].copy_from_slice(s.obs);
            self.next_obs[k * d..(k + 1) * d].copy_from_slice(s.next_obs);
            self.action[k] = s.action;
            self.reward[k] = s.reward;
            self.terminated[k] = s.terminated;
            if let (Some(st), sd) = (s.state, self.state_dim) {
                if sd > 0 {
                    self.state[k * sd..(k + 1) * sd].copy_from_slice(st);
                }
            }
            self.written += 1;
        }
        self.episodes.push_back((start, len));
        // Drop the episodes the ring has overwritten.
        let oldest = self.written.saturating_sub(self.capacity as u64);
        while self.episodes.front().is_some_and(|&(s, _)| s < oldest) {
            self.episodes.pop_front();
        }
    }

    fn slot(&self, pos: u64) -> usize {
        (pos % self.capacity as u64) as usize
    }

    /// Sample `b` windows of `t` steps after up to `burn_in` warm-up steps: an episode uniformly,
    /// then a start uniformly among those that keep the window inside it (any start when the
    /// episode is shorter than `t`, which pads).
    pub fn sample(
        &self,
        b: usize,
        t: usize,
        burn_in: usize,
        rng: &mut Xoshiro256PlusPlus,
        out: &mut SeqBatch,
    ) {
        assert!(!self.episodes.is_empty(), "sample from an empty replay");
        let d = self.dim;
        let sd = self.state_dim;
        out.b = b;
        out.t = t;
        out.burn_in = burn_in;
        resize(&mut out.burn_obs, burn_in * b * d);
        resize(&mut out.burn_start, b);
        resize(&mut out.obs, (t + 1) * b * d);
        resize(&mut out.action, t * b);
        resize(&mut out.reward, t * b);
        resize(&mut out.terminated, t * b);
        resize(&mut out.mask, t * b);
        resize(&mut out.state, b * sd);
        out.burn_obs.fill(0.0);
        out.obs.fill(0.0);
        out.mask.fill(0.0);
        out.reward.fill(0.0);
        out.action.fill(0);
        out.terminated.fill(false);
        for r in 0..b {
            let (start, len) = self.episodes[rng.random_range(0..self.episodes.len())];
            let j = rng.random_range(0..=len.saturating_sub(t)) as u64;
            let n = t.min(len - j as usize);
            let warm = burn_in.min(j as usize);
            out.burn_start[r] = burn_in - warm;
            for k in 0..warm {
                let src = self.slot(start + j - warm as u64 + k as u64);
                let dst = (burn_in - warm + k) * b + r;
                out.burn_obs[dst * d..(dst + 1) * d]
                    .copy_from_slice(&self.obs[src * d..(src + 1) * d]);
            }
            if sd > 0 {
                let src = self.slot(start + j - warm as u64);
                out.state[r * sd..(r + 1) * sd]
                    .copy_from_slice(&self.state[src * sd..(src + 1) * sd]);
            }
            for k in 0..n {
                let src = self.slot(start + j + k as u64);
                let dst = k * b + r;
                out.obs[dst * d..(dst + 1) * d].copy_from_slice(&self.obs[src * d..(src + 1) * d]);
                out.action[dst] = self.action[src];
                out.reward[dst] = self.reward[src];
                out.terminated[dst] = self.terminated[src];
                out.mask[dst] = 1.0;
                if k + 1 == n {
                    let last = (k + 1) * b + r;
                    out.obs[last * d..(last + 1) * d]
                        .copy_from_slice(&self.next_obs[src * d..(src + 1) * d]);
                }
            }
        }
    }

    /// Contents for a checkpoint: the bookkeeping, and the columns (obs, next_obs, reward,
    /// state) as flat vectors, with actions and flags.
    pub fn export(&self) -> (SeqReplayState, [&[f32]; 4], &[u8], &[bool]) {
        (
            SeqReplayState {
                written: self.written,
                episodes: self.episodes.iter().copied().collect(),
            },
            [&self.obs, &self.next_obs, &self.reward, &self.state],
            &self.action,
            &self.terminated,
        )
    }

    /// Restore what `export` gave (same capacity and widths).
    pub fn import(
        &mut self,
        s: SeqReplayState,
        cols: [Vec<f32>; 4],
        action: Vec<u8>,
        terminated: Vec<bool>,
    ) -> Result<(), String> {
        let [obs, next_obs, reward, state] = cols;
        if obs.len() != self.obs.len()
            || next_obs.len() != self.next_obs.len()
            || reward.len() != self.capacity
            || state.len() != self.state.len()
            || action.len() != self.capacity
            || terminated.len() != self.capacity
        {
            return Err("sequence replay: sizes differ from this run's".into());
        }
        self.obs = obs;
        self.next_obs = next_obs;
        self.reward = reward;
        self.state = state;
        self.action = action;
        self.terminated = terminated;
        self.written = s.written;
        self.episodes = s.episodes.into();
        Ok(())
    }
}

fn resize<T: Clone + Default>(v: &mut Vec<T>, n: usize) {
    v.resize(n, T::default());
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// An episode whose observation k is [id, k] and reward k.
    fn push(r: &mut SequenceReplay, id: f32, len: usize, terminal: bool) {
        let obs: Vec<[f32; 2]> = (0..=len).map(|k| [id, k as f32]).collect();
        let steps: Vec<Step> = (0..len)
            .map(|k| Step {
                obs: &obs[k],
                action: k as u8,
                reward: k as f32,
                terminated: terminal && k + 1 == len,
                next_obs: &obs[k + 1],
                state: None,
            })
            .collect();
        r.push_episode(steps.into_iter());
    }

    #[test]
    fn windows_stay_inside_one_episode_and_pad_with_a_mask() {
        let mut r = SequenceReplay::new(100, 2, 0);
        push(&mut r, 1.0, 3, true);
        push(&mut r, 2.0, 30, false);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let mut b = SeqBatch::default();
        let (t, n) = (8, 16);
        for _ in 0..50 {
            r.sample(n, t, 0, &mut rng, &mut b);
            for w in 0..n {
                let id = b.obs[w * 2];
                let first = b.obs[w * 2 + 1];
                let real = (0..t).filter(|&k| b.mask[k * n + w] == 1.0).count();
                if id == 1.0 {
                    // The 3-step episode: all of it, then padding; the last obs is its next_obs.
                    assert_eq!((first, real), (0.0, 3));
                    assert_eq!(b.obs[(3 * n + w) * 2 + 1], 3.0);
                    assert!(b.terminated[2 * n + w]);
                    assert_eq!(b.obs[(4 * n + w) * 2], 0.0);
                } else {
                    assert_eq!(id, 2.0);
                    assert_eq!(real, t);
                    for k in 0..=t {
                        assert_eq!(b.obs[(k * n + w) * 2], 2.0, "crossed into another episode");
                        assert_eq!(b.obs[(k * n + w) * 2 + 1], first + k as f32);
                    }
                    // A window starts anywhere, not only at the episode's start (spec 9.5 bug).
                }
            }
        }
        let starts: std::collections::BTreeSet<u32> = (0..200)
            .map(|_| {
                r.sample(1, t, 0, &mut rng, &mut b);
                b.obs[1] as u32
            })
            .collect();
        assert!(starts.len() > 10, "{starts:?}");
    }

    #[test]
    fn burn_in_holds_the_steps_before_the_window() {
        let mut r = SequenceReplay::new(100, 2, 0);
        push(&mut r, 5.0, 40, false);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        let mut b = SeqBatch::default();
        for _ in 0..30 {
            r.sample(1, 10, 4, &mut rng, &mut b);
            let j = b.obs[1] as usize;
            assert_eq!(b.burn_start[0], 4 - j.min(4));
            for k in b.burn_start[0]..4 {
                assert_eq!(b.burn_obs[k * 2 + 1] as usize + 4 - k, j);
            }
        }
    }

    #[test]
    fn the_ring_drops_overwritten_episodes() {
        let mut r = SequenceReplay::new(10, 2, 0);
        push(&mut r, 1.0, 6, true);
        push(&mut r, 2.0, 3, true);
        assert_eq!((r.episodes(), r.len()), (2, 9));
        push(&mut r, 3.0, 4, true);
        assert_eq!((r.episodes(), r.len()), (2, 7));
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let mut b = SeqBatch::default();
        for _ in 0..20 {
            r.sample(4, 5, 0, &mut rng, &mut b);
            assert!((0..4).all(|w| b.obs[w * 2] != 1.0));
        }
        // An episode longer than the ring keeps its last steps.
        push(&mut r, 4.0, 25, false);
        assert_eq!((r.episodes(), r.len()), (1, 10));
    }
}
