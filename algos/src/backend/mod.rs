//! Q-network backends behind the learners (docs/architecture.md, "Q-network backends"): the
//! native CPU kernels of `qnet` and `lstm` (the default, bit-exact for a seed), or libtorch
//! through tch (feature `tch`, on the CPU or a CUDA device chosen at run time).
//!
//! A learner holds an online network, its target copy and the online net's Adam state; both
//! backends keep them as one flat parameter vector in the native layout (`QNet`,
//! `RecurrentQNet`), so checkpoints and exported policies are the same files whichever backend
//! trained them. The loss and the target stay in the learner (dqn.rs, drqn.rs): a backend
//! gives Q-values, takes the loss's derivative with respect to them, and applies Adam.

// The libtorch twin of the native pairs: a child module, so that it shares this seam's types
// (configs, errors, the state of a pair) without an import cycle between two siblings.
#[cfg(feature = "tch")]
pub mod libtorch;

use crate::lstm::{RecurrentQNet, RecurrentShape, Workspace as LstmWorkspace};
use crate::qnet::{side_by_side, Adam, QNet, QNetConfig, Workspace};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Which implementation computes the networks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// the crate's own CPU kernels (faer products, `wide` activations)
    #[default]
    Native,
    /// libtorch through tch (build with `--features tch`)
    Tch,
}

/// Where the tch backend runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    #[default]
    Cpu,
    /// the first CUDA device; an error where there is none
    Cuda,
    /// CUDA where available, else the CPU
    Auto,
}

impl std::str::FromStr for BackendKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "native" => Ok(BackendKind::Native),
            "tch" => Ok(BackendKind::Tch),
            _ => Err(format!("unknown backend `{s}` (native or tch)")),
        }
    }
}

impl std::str::FromStr for DeviceKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(DeviceKind::Cpu),
            "cuda" => Ok(DeviceKind::Cuda),
            "auto" => Ok(DeviceKind::Auto),
            _ => Err(format!("unknown device `{s}` (cpu, cuda or auto)")),
        }
    }
}

/// The backend of a learner's networks.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackendConfig {
    pub kind: BackendKind,
    /// device of the tch backend (the native backend runs on the CPU only)
    pub device: DeviceKind,
    /// libtorch's CPU threads (0: its default, one per core); libtorch keeps one setting per
    /// process, so the last network built sets it
    pub threads: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error(
        "this build has no libtorch backend: rebuild with `--features tch` after \
         scripts/setup-libtorch.sh (README, \"libtorch backend\")"
    )]
    NotBuilt,
    #[error("the native backend runs on the CPU only (device `{0:?}` asked for)")]
    NativeDevice(DeviceKind),
    #[error("no CUDA device: {0}")]
    NoCuda(String),
    #[error("libtorch: {0}")]
    Torch(String),
    #[error("parameter vector of {got} values, the network has {expected}")]
    Shape { expected: usize, got: usize },
}

/// Which of the two networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    Online,
    Target,
}

/// Everything a checkpoint keeps of a network pair, flat in the native layout.
#[derive(Debug, Clone, PartialEq)]
pub struct PairState {
    pub online: Vec<f32>,
    pub target: Vec<f32>,
    pub adam_m: Vec<f32>,
    pub adam_v: Vec<f32>,
    pub adam_t: u64,
}

impl PairState {
    fn check(&self, n: usize) -> Result<(), BackendError> {
        for v in [&self.online, &self.target, &self.adam_m, &self.adam_v] {
            check_len(n, v.len())?;
        }
        Ok(())
    }
}

/// Adam's constants, shared by both backends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    pub learning_rate: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub epsilon: f32,
}

impl From<&QNetConfig> for AdamConfig {
    fn from(c: &QNetConfig) -> Self {
        AdamConfig {
            learning_rate: c.learning_rate,
            beta1: c.beta1,
            beta2: c.beta2,
            epsilon: c.epsilon,
        }
    }
}

impl AdamConfig {
    fn native(&self, n: usize) -> Adam {
        Adam::new(
            n,
            &QNetConfig {
                learning_rate: self.learning_rate,
                beta1: self.beta1,
                beta2: self.beta2,
                epsilon: self.epsilon,
                ..QNetConfig::default()
            },
        )
    }
}

/// The native backend has no device but the CPU.
fn native_on_cpu(backend: &BackendConfig) -> Result<(), BackendError> {
    match backend.device {
        DeviceKind::Cpu => Ok(()),
        other => Err(BackendError::NativeDevice(other)),
    }
}

fn check_len(expected: usize, got: usize) -> Result<(), BackendError> {
    if expected == got {
        Ok(())
    } else {
        Err(BackendError::Shape { expected, got })
    }
}

/// Scale `grad` to global L2 norm `max` where it is longer.
fn clip_norm(grad: &mut [f32], max: Option<f32>) {
    if let Some(max) = max {
        let norm = grad.iter().map(|g| g * g).sum::<f32>().sqrt();
        if norm > max {
            grad.iter_mut().for_each(|g| *g *= max / norm);
        }
    }
}

/// Online and target MLPs with the online net's Adam state.
pub enum MlpPair {
    Native(Box<NativeMlpPair>),
    #[cfg(feature = "tch")]
    Tch(Box<libtorch::TchMlpPair>),
}

pub struct NativeMlpPair {
    online: QNet,
    target: QNet,
    adam: Adam,
    ws_online: Workspace,
    ws_target: Workspace,
    grad: Vec<f32>,
}

impl MlpPair {
    /// Both nets start from `net` (initialised on the host from the learner's RNG, so a seed
    /// gives the same first weights on every backend).
    pub fn new(net: QNet, adam: AdamConfig, backend: &BackendConfig) -> Result<Self, BackendError> {
        match backend.kind {
            BackendKind::Native => {
                native_on_cpu(backend)?;
                let n = net.params.len();
                Ok(MlpPair::Native(Box::new(NativeMlpPair {
                    target: net.clone(),
                    online: net,
                    adam: adam.native(n),
                    ws_online: Workspace::default(),
                    ws_target: Workspace::default(),
                    grad: vec![0.0; n],
                })))
            }
            #[cfg(feature = "tch")]
            BackendKind::Tch => Ok(MlpPair::Tch(Box::new(libtorch::TchMlpPair::new(
                &net, adam, backend,
            )?))),
            #[cfg(not(feature = "tch"))]
            BackendKind::Tch => {
                let _ = (net, adam);
                Err(BackendError::NotBuilt)
            }
        }
    }

    /// Initialise with `sizes` from `rng` (Glorot-uniform, zero biases).
    pub fn init(
        sizes: &[usize],
        rng: &mut Xoshiro256PlusPlus,
        adam: AdamConfig,
        backend: &BackendConfig,
    ) -> Result<Self, BackendError> {
        MlpPair::new(QNet::new(sizes, rng), adam, backend)
    }

    /// Where the networks run: `native` or `libtorch <device>` (what `auto` chose).
    pub fn placement(&self) -> String {
        match self {
            MlpPair::Native(_) => "native".into(),
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => format!("libtorch {:?}", p.device()),
        }
    }

    pub fn sizes(&self) -> &[usize] {
        match self {
            MlpPair::Native(p) => &p.online.sizes,
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.sizes(),
        }
    }

    pub fn n_params(&self) -> usize {
        match self {
            MlpPair::Native(p) => p.online.params.len(),
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.numel(),
        }
    }

    /// Q-values [b x outputs] of a batch `x` [b x inputs], without gradient tracking.
    pub fn forward(&mut self, which: Which, x: &[f32], b: usize) -> &[f32] {
        match self {
            MlpPair::Native(p) => match which {
                Which::Online => {
                    p.online.forward(x, b, &mut p.ws_online);
                    p.ws_online.output(b)
                }
                Which::Target => {
                    p.target.forward(x, b, &mut p.ws_target);
                    p.ws_target.output(b)
                }
            },
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.forward(which, x, b, false),
        }
    }

    /// The online net's Q-values of `x`, kept for the `backward` that follows.
    pub fn forward_train(&mut self, x: &[f32], b: usize) -> &[f32] {
        match self {
            MlpPair::Native(_) => self.forward(Which::Online, x, b),
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.forward(Which::Online, x, b, true),
        }
    }

    /// Gradient of the loss whose derivative with respect to the Q-values of the last
    /// `forward_train` is `d_q` [b x outputs].
    pub fn backward(&mut self, d_q: &[f32], b: usize) {
        match self {
            MlpPair::Native(p) => p.online.backward(d_q, b, &mut p.ws_online, &mut p.grad),
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.backward(d_q),
        }
    }

    /// One Adam step on the last gradient, clipped first to `max_grad_norm` where given.
    pub fn step(&mut self, max_grad_norm: Option<f32>) {
        match self {
            MlpPair::Native(p) => {
                clip_norm(&mut p.grad, max_grad_norm);
                p.adam.step(&mut p.online.params, &p.grad);
            }
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.step(max_grad_norm),
        }
    }

    /// The last gradient, flat (for tests and diagnostics).
    pub fn grad(&self) -> Vec<f32> {
        match self {
            MlpPair::Native(p) => p.grad.clone(),
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.grad(),
        }
    }

    /// Hard copy online -> target.
    pub fn sync_target(&mut self) {
        match self {
            MlpPair::Native(p) => p.target.params.copy_from_slice(&p.online.params),
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.sync_target(),
        }
    }

    /// A host copy of one net.
    pub fn net(&self, which: Which) -> QNet {
        match self {
            MlpPair::Native(p) => match which {
                Which::Online => p.online.clone(),
                Which::Target => p.target.clone(),
            },
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.net(which),
        }
    }

    /// Replace the online net's parameters (flat, native layout).
    pub fn set_online(&mut self, params: &[f32]) -> Result<(), BackendError> {
        check_len(self.n_params(), params.len())?;
        match self {
            MlpPair::Native(p) => p.online.params.copy_from_slice(params),
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.set_online(params),
        }
        Ok(())
    }

    pub fn state(&self) -> PairState {
        match self {
            MlpPair::Native(p) => PairState {
                online: p.online.params.clone(),
                target: p.target.params.clone(),
                adam_m: p.adam.m.clone(),
                adam_v: p.adam.v.clone(),
                adam_t: p.adam.t,
            },
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.state(),
        }
    }

    pub fn set_state(&mut self, s: PairState) -> Result<(), BackendError> {
        s.check(self.n_params())?;
        match self {
            MlpPair::Native(p) => {
                p.online.params = s.online;
                p.target.params = s.target;
                p.adam.m = s.adam_m;
                p.adam.v = s.adam_v;
                p.adam.t = s.adam_t;
            }
            #[cfg(feature = "tch")]
            MlpPair::Tch(p) => p.p.set_state(&s),
        }
        Ok(())
    }
}

/// Q-values and final state of an unroll, borrowed from the backend's buffers.
pub struct Unroll<'a> {
    /// [t x b x outputs]
    pub q: &'a [f32],
    /// [b x H] each
    pub h: &'a [f32],
    pub c: &'a [f32],
}

/// Online and target recurrent nets with the online net's Adam state (one Adam over the flat
/// vector LSTM then head).
pub enum RecurrentPair {
    Native(Box<NativeRecurrentPair>),
    #[cfg(feature = "tch")]
    Tch(Box<libtorch::TchRecurrentPair>),
}

pub struct NativeRecurrentPair {
    online: RecurrentQNet,
    target: RecurrentQNet,
    adam: Adam,
    /// the online net's training unroll (kept for `backward`)
    ws_train: LstmWorkspace,
    ws_online: LstmWorkspace,
    ws_target: LstmWorkspace,
    grad: Vec<f32>,
    flat: Vec<f32>,
}

impl NativeRecurrentPair {
    fn ws(&mut self, which: Which) -> (&RecurrentQNet, &mut LstmWorkspace) {
        match which {
            Which::Online => (&self.online, &mut self.ws_online),
            Which::Target => (&self.target, &mut self.ws_target),
        }
    }
}

fn unroll_of<'a>(ws: &'a LstmWorkspace, t: usize, hidden: usize, head: bool) -> Unroll<'a> {
    let (h, c) = ws.state(t, hidden);
    Unroll {
        q: if head { ws.q() } else { &[] },
        h,
        c,
    }
}

impl RecurrentPair {
    pub fn new(
        net: RecurrentQNet,
        adam: AdamConfig,
        backend: &BackendConfig,
    ) -> Result<Self, BackendError> {
        match backend.kind {
            BackendKind::Native => {
                native_on_cpu(backend)?;
                let n = net.n_params();
                Ok(RecurrentPair::Native(Box::new(NativeRecurrentPair {
                    target: net.clone(),
                    online: net,
                    adam: adam.native(n),
                    ws_train: LstmWorkspace::default(),
                    ws_online: LstmWorkspace::default(),
                    ws_target: LstmWorkspace::default(),
                    grad: vec![0.0; n],
                    flat: Vec::new(),
                })))
            }
            #[cfg(feature = "tch")]
            BackendKind::Tch => Ok(RecurrentPair::Tch(Box::new(
                libtorch::TchRecurrentPair::new(&net, adam, backend)?,
            ))),
            #[cfg(not(feature = "tch"))]
            BackendKind::Tch => {
                let _ = (net, adam);
                Err(BackendError::NotBuilt)
            }
        }
    }

    /// Where the networks run: `native` or `libtorch <device>` (what `auto` chose).
    pub fn placement(&self) -> String {
        match self {
            RecurrentPair::Native(_) => "native".into(),
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => format!("libtorch {:?}", p.device()),
        }
    }

    pub fn shape(&self) -> &RecurrentShape {
        match self {
            RecurrentPair::Native(p) => &p.online.shape,
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.shape(),
        }
    }

    /// Parameters of the LSTM part (the head's follow in the flat vector).
    pub fn n_lstm(&self) -> usize {
        let s = self.shape();
        (s.inputs + s.hidden + 1) * 4 * s.hidden
    }

    pub fn n_params(&self) -> usize {
        match self {
            RecurrentPair::Native(p) => p.online.n_params(),
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.numel(),
        }
    }

    /// Unroll one net over `x` [t x b x inputs] from (`h0`, `c0`) [b x H], without gradient.
    pub fn forward(
        &mut self,
        which: Which,
        x: &[f32],
        t: usize,
        b: usize,
        h0: &[f32],
        c0: &[f32],
    ) -> Unroll<'_> {
        match self {
            RecurrentPair::Native(p) => {
                let hd = p.online.shape.hidden;
                let (net, ws) = p.ws(which);
                net.forward(x, t, b, h0, c0, ws);
                unroll_of(ws, t, hd, true)
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.forward(which, x, t, b, h0, c0),
        }
    }

    /// Warm one net's state over a burn-in prefix (see `RecurrentQNet::warm`); no Q-values.
    #[allow(clippy::too_many_arguments)]
    pub fn warm(
        &mut self,
        which: Which,
        x: &[f32],
        t: usize,
        b: usize,
        starts: &[usize],
        h0: &[f32],
        c0: &[f32],
    ) -> Unroll<'_> {
        match self {
            RecurrentPair::Native(p) => {
                let hd = p.online.shape.hidden;
                let (net, ws) = p.ws(which);
                net.warm(x, t, b, starts, h0, c0, ws);
                unroll_of(ws, t, hd, false)
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.warm(which, x, t, b, starts, h0, c0),
        }
    }

    /// The training unroll: both nets over the same `x` [t x b x inputs], the online one from
    /// `online0` and kept for `backward`, the target one from `target0` ((h, c) [b x H]
    /// each). With `threads` > 1 the native backend runs the two side by side (same result).
    /// Returns (online Q, target Q), [t x b x outputs] each.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_train(
        &mut self,
        x: &[f32],
        t: usize,
        b: usize,
        online0: (&[f32], &[f32]),
        target0: (&[f32], &[f32]),
        threads: usize,
    ) -> (&[f32], &[f32]) {
        match self {
            RecurrentPair::Native(p) => {
                let (online, target) = (&p.online, &p.target);
                let (ws_on, ws_tg) = (&mut p.ws_train, &mut p.ws_target);
                side_by_side(
                    threads,
                    || target.forward(x, t, b, target0.0, target0.1, ws_tg),
                    || online.forward(x, t, b, online0.0, online0.1, ws_on),
                );
                (p.ws_train.q(), p.ws_target.q())
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.forward_train(x, t, b, online0, target0),
        }
    }

    /// BPTT of the loss whose derivative with respect to the online Q-values of the first
    /// `steps` steps of the last `forward_train` is `d_q` (exactly [steps x b x outputs]); the
    /// loss does not depend on later steps (a Double-Q target reads them without gradient).
    /// With `threads` > 1 the native backend runs the two halves of the batch side by side
    /// (same result).
    pub fn backward(&mut self, d_q: &[f32], steps: usize, threads: usize) {
        match self {
            RecurrentPair::Native(p) => {
                p.online
                    .backward(d_q, steps, &mut p.ws_train, &mut p.grad, threads)
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.backward_prefix(d_q, d_q.len()),
        }
    }

    /// One Adam step on the last gradient.
    pub fn step(&mut self, max_grad_norm: Option<f32>) {
        match self {
            RecurrentPair::Native(p) => {
                clip_norm(&mut p.grad, max_grad_norm);
                // One Adam over LSTM then head: the flat copy keeps the update allocation-free.
                let nl = p.online.lstm.len();
                p.flat.clear();
                p.flat.extend_from_slice(&p.online.lstm);
                p.flat.extend_from_slice(&p.online.head.params);
                p.adam.step(&mut p.flat, &p.grad);
                p.online.lstm.copy_from_slice(&p.flat[..nl]);
                p.online.head.params.copy_from_slice(&p.flat[nl..]);
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.step(max_grad_norm),
        }
    }

    pub fn grad(&self) -> Vec<f32> {
        match self {
            RecurrentPair::Native(p) => p.grad.clone(),
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.grad(),
        }
    }

    pub fn sync_target(&mut self) {
        match self {
            RecurrentPair::Native(p) => p.target.clone_from(&p.online),
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.sync_target(),
        }
    }

    pub fn net(&self, which: Which) -> RecurrentQNet {
        match self {
            RecurrentPair::Native(p) => match which {
                Which::Online => p.online.clone(),
                Which::Target => p.target.clone(),
            },
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.net(which),
        }
    }

    /// Replace the online net's parameters (flat: LSTM then head).
    pub fn set_online(&mut self, params: &[f32]) -> Result<(), BackendError> {
        check_len(self.n_params(), params.len())?;
        match self {
            RecurrentPair::Native(p) => {
                let nl = p.online.lstm.len();
                p.online.lstm.copy_from_slice(&params[..nl]);
                p.online.head.params.copy_from_slice(&params[nl..]);
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.set_online(params),
        }
        Ok(())
    }

    pub fn state(&self) -> PairState {
        match self {
            RecurrentPair::Native(p) => {
                let flat = |n: &RecurrentQNet| [&n.lstm[..], &n.head.params[..]].concat();
                PairState {
                    online: flat(&p.online),
                    target: flat(&p.target),
                    adam_m: p.adam.m.clone(),
                    adam_v: p.adam.v.clone(),
                    adam_t: p.adam.t,
                }
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.state(),
        }
    }

    pub fn set_state(&mut self, s: PairState) -> Result<(), BackendError> {
        s.check(self.n_params())?;
        match self {
            RecurrentPair::Native(p) => {
                let nl = p.online.lstm.len();
                p.online.lstm.copy_from_slice(&s.online[..nl]);
                p.online.head.params.copy_from_slice(&s.online[nl..]);
                p.target.lstm.copy_from_slice(&s.target[..nl]);
                p.target.head.params.copy_from_slice(&s.target[nl..]);
                p.adam.m = s.adam_m;
                p.adam.v = s.adam_v;
                p.adam.t = s.adam_t;
            }
            #[cfg(feature = "tch")]
            RecurrentPair::Tch(p) => p.p.set_state(&s),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The error of building a small MLP pair on `cfg`.
    fn refusal(cfg: BackendConfig) -> String {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        MlpPair::init(&[3, 4, 2], &mut rng, (&QNetConfig::default()).into(), &cfg)
            .err()
            .expect("refused")
            .to_string()
    }

    #[test]
    fn the_native_backend_refuses_a_gpu_device() {
        let err = refusal(BackendConfig {
            device: DeviceKind::Cuda,
            ..BackendConfig::default()
        });
        assert!(err.contains("CPU only"), "{err}");
    }

    #[cfg(not(feature = "tch"))]
    #[test]
    fn asking_for_tch_without_the_feature_says_how_to_get_it() {
        let err = refusal(BackendConfig {
            kind: BackendKind::Tch,
            ..BackendConfig::default()
        });
        assert!(err.contains("--features tch"), "{err}");
    }

    #[test]
    fn a_pair_state_of_the_wrong_length_is_refused() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let mut p = MlpPair::init(
            &[3, 4, 2],
            &mut rng,
            (&QNetConfig::default()).into(),
            &BackendConfig::default(),
        )
        .unwrap();
        let mut s = p.state();
        s.adam_v.pop();
        assert!(matches!(
            p.set_state(s),
            Err(BackendError::Shape { expected: 26, .. })
        ));
    }

    #[test]
    fn one_adam_over_lstm_and_head_equals_two_adams() {
        // The checkpoint layout keeps LSTM and head moments apart; one Adam over the
        // concatenation must move every parameter exactly as two would.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        let shape = RecurrentShape {
            inputs: 3,
            hidden: 4,
            dense: vec![5],
            outputs: 2,
        };
        let net = RecurrentQNet::new(&shape, &mut rng);
        let cfg = QNetConfig::default();
        let mut pair = RecurrentPair::new(net.clone(), (&cfg).into(), &BackendConfig::default())
            .expect("native");
        let x: Vec<f32> = (0..2 * 3 * 3).map(|k| (k as f32 * 0.37).sin()).collect();
        let z = vec![0.0; 3 * 4];
        pair.forward_train(&x, 2, 3, (&z, &z), (&z, &z), 1);
        let d_q: Vec<f32> = (0..2 * 3 * 2).map(|k| (k as f32 * 0.11).cos()).collect();
        pair.backward(&d_q, 2, 1);
        let grad = pair.grad();
        pair.step(None);
        let nl = net.lstm.len();
        let (mut lstm, mut head) = (net.lstm.clone(), net.head.params.clone());
        let mut a1 = Adam::new(nl, &cfg);
        let mut a2 = Adam::new(head.len(), &cfg);
        a1.step(&mut lstm, &grad[..nl]);
        a2.step(&mut head, &grad[nl..]);
        assert_eq!(pair.state().online, [lstm, head].concat());
    }
}
