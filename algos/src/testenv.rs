//! Small environments for testing learners, written here so the learners' tests need no
//! simulator: a chain MDP whose far end pays more than its near end, and a memory task (`Cue`)
//! that only a learner with memory can solve.

use crate::env::{EnvBatch, EnvError, VecEnv};

/// A chain of `length` cells, start at cell 1, observation = one-hot cell. Action 0 moves left,
/// 1 right. Cell 0 ends the episode with reward 0.1, the last cell with reward 1; time-out after
/// `limit` steps. With γ = 0.95 the optimal policy always moves right.
#[derive(Debug, Clone)]
pub struct Chain {
    pub length: usize,
    pub limit: u32,
    pos: Vec<usize>,
    t: Vec<u32>,
    ret: Vec<f32>,
}

impl Chain {
    pub fn new(n_envs: usize, length: usize, limit: u32) -> Self {
        assert!(length >= 3);
        Chain {
            length,
            limit,
            pos: vec![1; n_envs],
            t: vec![0; n_envs],
            ret: vec![0.0; n_envs],
        }
    }

    fn write_obs(&self, i: usize, row: &mut [f32]) {
        row.fill(0.0);
        row[self.pos[i]] = 1.0;
    }
}

impl VecEnv for Chain {
    fn n_envs(&self) -> usize {
        self.pos.len()
    }
    fn obs_dim(&self) -> usize {
        self.length
    }
    fn n_actions(&self) -> usize {
        2
    }
    fn reset(&mut self, _seed: u64, out: &mut EnvBatch) -> Result<(), EnvError> {
        let d = self.length;
        for i in 0..self.n_envs() {
            self.pos[i] = 1;
            self.t[i] = 0;
            self.ret[i] = 0.0;
            self.write_obs(i, &mut out.obs[i * d..(i + 1) * d]);
        }
        Ok(())
    }
    fn current_obs(&self, out: &mut EnvBatch) {
        let d = self.length;
        for i in 0..self.n_envs() {
            self.write_obs(i, &mut out.obs[i * d..(i + 1) * d]);
        }
    }
    fn step(&mut self, actions: &[u8], out: &mut EnvBatch) -> Result<(), EnvError> {
        let d = self.length;
        for i in 0..self.n_envs() {
            match actions[i] {
                0 => self.pos[i] -= 1,
                1 => self.pos[i] += 1,
                a => return Err(format!("env {i}: action {a} is not 0 or 1").into()),
            }
            self.t[i] += 1;
            let (r, term) = match self.pos[i] {
                0 => (0.1, true),
                p if p == d - 1 => (1.0, true),
                _ => (0.0, false),
            };
            let trunc = !term && self.t[i] >= self.limit;
            self.ret[i] += r;
            out.reward[i] = r;
            out.terminated[i] = term;
            out.truncated[i] = trunc;
            out.episode_return[i] = self.ret[i];
            out.episode_length[i] = self.t[i];
            out.has_final_obs[i] = term || trunc;
            if term || trunc {
                let (a, b) = (i * d, (i + 1) * d);
                self.write_obs(i, &mut out.final_obs[a..b]);
                self.pos[i] = 1;
                self.t[i] = 0;
                self.ret[i] = 0.0;
            }
            self.write_obs(i, &mut out.obs[i * d..(i + 1) * d]);
        }
        Ok(())
    }
}

/// A memory task: the first observation shows a cue (one of two, [1, 0, 0] or [0, 1, 0]), the
/// next `delay` observations hide it ([0, 0, 1]), and the last action is rewarded +1 if it names
/// the cue and -1 otherwise (every earlier step pays 0). A memoryless policy sees the same
/// observation whatever the cue, so it scores 0 on average; a recurrent one can score 1.
#[derive(Debug, Clone)]
pub struct Cue {
    pub delay: u32,
    cue: Vec<u8>,
    t: Vec<u32>,
    ret: Vec<f32>,
    rng: rand_xoshiro::Xoshiro256PlusPlus,
}

impl Cue {
    pub fn new(n_envs: usize, delay: u32) -> Self {
        use rand::SeedableRng;
        Cue {
            delay,
            cue: vec![0; n_envs],
            t: vec![0; n_envs],
            ret: vec![0.0; n_envs],
            rng: rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(0),
        }
    }

    fn write_obs(&self, i: usize, row: &mut [f32]) {
        row.fill(0.0);
        if self.t[i] == 0 {
            row[self.cue[i] as usize] = 1.0;
        } else {
            row[2] = 1.0;
        }
    }

    fn new_episode(&mut self, i: usize) {
        use rand::RngExt;
        self.cue[i] = self.rng.random_range(0..2);
        self.t[i] = 0;
        self.ret[i] = 0.0;
    }

    /// The env's state, for checkpoint tests.
    pub fn save_state(&self) -> Vec<u8> {
        serde_json::to_vec(&(&self.cue, &self.t, &self.ret, &self.rng)).expect("serialisable")
    }

    pub fn load_state(&mut self, bytes: &[u8]) {
        (self.cue, self.t, self.ret, self.rng) = serde_json::from_slice(bytes).expect("saved");
    }
}

impl VecEnv for Cue {
    fn n_envs(&self) -> usize {
        self.cue.len()
    }
    fn obs_dim(&self) -> usize {
        3
    }
    fn n_actions(&self) -> usize {
        2
    }
    fn reset(&mut self, seed: u64, out: &mut EnvBatch) -> Result<(), EnvError> {
        use rand::SeedableRng;
        self.rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
        for i in 0..self.n_envs() {
            self.new_episode(i);
            self.write_obs(i, &mut out.obs[i * 3..(i + 1) * 3]);
        }
        Ok(())
    }
    fn current_obs(&self, out: &mut EnvBatch) {
        for i in 0..self.n_envs() {
            self.write_obs(i, &mut out.obs[i * 3..(i + 1) * 3]);
        }
    }
    fn step(&mut self, actions: &[u8], out: &mut EnvBatch) -> Result<(), EnvError> {
        for i in 0..self.n_envs() {
            if actions[i] > 1 {
                return Err(format!("env {i}: action {} is not 0 or 1", actions[i]).into());
            }
            let last = self.t[i] == self.delay;
            let r = match (last, actions[i] == self.cue[i]) {
                (false, _) => 0.0,
                (true, true) => 1.0,
                (true, false) => -1.0,
            };
            self.t[i] += 1;
            self.ret[i] += r;
            out.reward[i] = r;
            out.terminated[i] = last;
            out.truncated[i] = false;
            out.episode_return[i] = self.ret[i];
            out.episode_length[i] = self.t[i];
            out.has_final_obs[i] = last;
            if last {
                self.write_obs(i, &mut out.final_obs[i * 3..(i + 1) * 3]);
                self.new_episode(i);
            }
            self.write_obs(i, &mut out.obs[i * 3..(i + 1) * 3]);
        }
        Ok(())
    }
}
