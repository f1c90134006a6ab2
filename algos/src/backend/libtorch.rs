//! The libtorch Q-network backend (feature `tch`; docs/architecture.md, "Q-network
//! backends"): the same MLP and LSTM as `qnet` and `lstm` (spec 9.1), with autograd for the
//! backward pass and Adam written out in tensor operations so its moments can be checkpointed.
//!
//! Parameters live on the device as one flat tensor in the native layout (weights input-major,
//! then biases; LSTM W_x, W_h, b, then the head), so a layer is a view of it, the gradient is
//! one tensor, a target copy is one `copy_`, and checkpoints are the native backend's files.

use super::{AdamConfig, BackendConfig, BackendError, DeviceKind, PairState, Unroll, Which};
use crate::lstm::{RecurrentQNet, RecurrentShape};
use crate::qnet::QNet;
use tch::{Device, Kind, Tensor};

/// The device a config asks for; CUDA needs libtorch_cuda, which is loaded here on first use
/// (the build links only the CPU libraries, see scripts/setup-libtorch.sh).
pub fn device(cfg: &BackendConfig) -> Result<Device, BackendError> {
    if cfg.threads > 0 {
        tch::set_num_threads(cfg.threads as i32);
    }
    match cfg.device {
        DeviceKind::Cpu => Ok(Device::Cpu),
        DeviceKind::Cuda => {
            let loaded = load_cuda();
            if tch::Cuda::is_available() {
                Ok(Device::Cuda(0))
            } else {
                Err(BackendError::NoCuda(match loaded {
                    Err(e) => e,
                    Ok(()) => "libtorch_cuda loaded but it sees no CUDA device".into(),
                }))
            }
        }
        DeviceKind::Auto => {
            let _ = load_cuda();
            Ok(Device::cuda_if_available())
        }
    }
}

/// dlopen libtorch_cuda (from `COOPMERGE_LIBTORCH_CUDA`, else the loader's search path,
/// `LD_LIBRARY_PATH` included) so that libtorch registers its CUDA kernels.
fn load_cuda() -> Result<(), String> {
    static LOADED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    LOADED
        .get_or_init(|| {
            let name = std::env::var("COOPMERGE_LIBTORCH_CUDA")
                .unwrap_or_else(|_| "libtorch_cuda.so".to_string());
            let c = std::ffi::CString::new(name.clone()).map_err(|e| e.to_string())?;
            // SAFETY: dlopen with a valid C string; the handle is kept for the process.
            let handle = unsafe { libc::dlopen(c.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
            if handle.is_null() {
                // SAFETY: dlerror returns a C string owned by the loader, or null.
                let err = unsafe { libc::dlerror() };
                let msg = if err.is_null() {
                    "unknown error".to_string()
                } else {
                    unsafe { std::ffi::CStr::from_ptr(err) }
                        .to_string_lossy()
                        .into_owned()
                };
                Err(format!(
                    "cannot load {name} ({msg}); put the machine's torch/lib on LD_LIBRARY_PATH \
                     or set COOPMERGE_LIBTORCH_CUDA"
                ))
            } else {
                Ok(())
            }
        })
        .clone()
}

fn to_device(x: &[f32], shape: &[i64], device: Device) -> Tensor {
    Tensor::from_slice(x).view(shape).to_device(device)
}

/// Copy a device tensor (any shape) into `out`, resized to fit.
fn to_host(t: &Tensor, out: &mut Vec<f32>) {
    let t = t.to_device(Device::Cpu).contiguous();
    let n = t.numel();
    out.resize(n, 0.0);
    t.copy_data(out, n);
}

fn host(t: &Tensor) -> Vec<f32> {
    let mut v = Vec::new();
    to_host(t, &mut v);
    v
}

/// An MLP on `x` [b x inputs] whose parameters are `flat` from `base` on: ReLU between
/// layers, identity output.
fn mlp_forward(
    flat: &Tensor,
    base: usize,
    sizes: &[usize],
    offsets: &[usize],
    x: &Tensor,
) -> Tensor {
    let mut a = x.shallow_clone();
    let layers = sizes.len() - 1;
    for l in 0..layers {
        let (inp, out) = (sizes[l] as i64, sizes[l + 1] as i64);
        let o = (base + offsets[l]) as i64;
        let w = flat.narrow(0, o, inp * out).view([inp, out]);
        let bias = flat.narrow(0, o + inp * out, out);
        a = bias.addmm(&a, &w);
        if l + 1 < layers {
            a = a.relu();
        }
    }
    a
}

/// Adam on the device, term for term the native `qnet::Adam::step` (p −= lr·m̂/(√v̂ + ε)), after
/// the same global-norm clipping.
struct TchAdam {
    m: Tensor,
    v: Tensor,
    t: u64,
    cfg: AdamConfig,
}

impl TchAdam {
    fn new(n: usize, cfg: AdamConfig, device: Device) -> Self {
        let z = || Tensor::zeros([n as i64], (Kind::Float, device));
        TchAdam {
            m: z(),
            v: z(),
            t: 0,
            cfg,
        }
    }

    fn step(&mut self, params: &mut Tensor, grad: &Tensor, max_grad_norm: Option<f32>) {
        tch::no_grad(|| {
            let g = match max_grad_norm {
                // min(1, max / ‖g‖) scales exactly where the native path does (‖g‖ > max).
                Some(max) => grad * (grad.norm().reciprocal() * max as f64).clamp_max(1.0),
                None => grad.shallow_clone(),
            };
            self.t += 1;
            let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
            let c1 = 1.0 - b1.powi(self.t.min(i32::MAX as u64) as i32);
            let c2 = 1.0 - b2.powi(self.t.min(i32::MAX as u64) as i32);
            self.m *= b1 as f64;
            self.m += &g * (1.0 - b1) as f64;
            self.v *= b2 as f64;
            self.v += &g * &g * (1.0 - b2) as f64;
            let step = (&self.m / c1 as f64)
                / ((&self.v / c2 as f64).sqrt() + self.cfg.epsilon as f64)
                * self.cfg.learning_rate as f64;
            *params -= step;
        });
    }

    fn set(&mut self, s: &PairState, device: Device) {
        let n = s.adam_m.len() as i64;
        self.m = to_device(&s.adam_m, &[n], device);
        self.v = to_device(&s.adam_v, &[n], device);
        self.t = s.adam_t;
    }
}

/// A trainable leaf tensor holding `params` on `device`.
fn leaf(params: &[f32], device: Device) -> Tensor {
    to_device(params, &[params.len() as i64], device).set_requires_grad(true)
}

fn copy_into(dst: &mut Tensor, src: &[f32]) {
    let device = dst.device();
    tch::no_grad(|| dst.copy_(&to_device(src, &[src.len() as i64], device)));
}

/// What both tch networks share: the online net's flat parameters (a trainable leaf), the
/// target copy and Adam's state on one device, the training forward's Q-values kept for the
/// backward pass, and the last gradient.
pub(crate) struct FlatPair {
    device: Device,
    online: Tensor,
    target: Tensor,
    adam: TchAdam,
    train_q: Option<Tensor>,
    grad: Option<Tensor>,
}

impl FlatPair {
    fn new(params: &[f32], adam: AdamConfig, device: Device) -> Self {
        FlatPair {
            device,
            online: leaf(params, device),
            target: to_device(params, &[params.len() as i64], device),
            adam: TchAdam::new(params.len(), adam, device),
            train_q: None,
            grad: None,
        }
    }

    pub(crate) fn numel(&self) -> usize {
        self.online.numel()
    }

    fn tensor(&self, which: Which) -> &Tensor {
        match which {
            Which::Online => &self.online,
            Which::Target => &self.target,
        }
    }

    /// The gradient of the loss whose derivative with respect to the kept Q-values is `d_q`.
    pub(crate) fn backward(&mut self, d_q: &[f32]) {
        let n = self.train_q.as_ref().map_or(0, |q| q.numel());
        self.backward_prefix(d_q, n);
    }

    /// `backward` of a loss that depends only on the first `n` kept Q-values (row-major), whose
    /// derivative is `d_q[..n]`.
    pub(crate) fn backward_prefix(&mut self, d_q: &[f32], n: usize) {
        let q = self.train_q.take().expect("forward_train before backward");
        let q = q.reshape([-1]).narrow(0, 0, n as i64);
        let d = to_device(&d_q[..n], &q.size(), self.device);
        // Σ d_q·Q has the gradient Σ d_q·∂Q/∂θ: the backward pass of the given derivative.
        let surrogate = (q * d).sum(Kind::Float);
        let mut g = Tensor::run_backward(&[surrogate], &[&self.online], false, false);
        self.grad = g.pop();
    }

    pub(crate) fn step(&mut self, max_grad_norm: Option<f32>) {
        let g = self.grad.take().expect("backward before step");
        self.adam.step(&mut self.online, &g, max_grad_norm);
        self.grad = Some(g);
    }

    pub(crate) fn grad(&self) -> Vec<f32> {
        self.grad
            .as_ref()
            .map_or_else(|| vec![0.0; self.numel()], host)
    }

    pub(crate) fn sync_target(&mut self) {
        tch::no_grad(|| self.target.copy_(&self.online));
    }

    fn host(&self, which: Which) -> Vec<f32> {
        host(&self.tensor(which).detach())
    }

    pub(crate) fn set_online(&mut self, params: &[f32]) {
        copy_into(&mut self.online, params);
    }

    pub(crate) fn state(&self) -> PairState {
        PairState {
            online: self.host(Which::Online),
            target: self.host(Which::Target),
            adam_m: host(&self.adam.m),
            adam_v: host(&self.adam.v),
            adam_t: self.adam.t,
        }
    }

    pub(crate) fn set_state(&mut self, s: &PairState) {
        copy_into(&mut self.online, &s.online);
        copy_into(&mut self.target, &s.target);
        self.adam.set(s, self.device);
    }
}

/// Online and target MLPs on a libtorch device.
pub struct TchMlpPair {
    sizes: Vec<usize>,
    offsets: Vec<usize>,
    pub(crate) p: FlatPair,
    out: Vec<f32>,
}

impl TchMlpPair {
    pub fn new(net: &QNet, adam: AdamConfig, cfg: &BackendConfig) -> Result<Self, BackendError> {
        let device = device(cfg)?;
        Ok(TchMlpPair {
            sizes: net.sizes.clone(),
            offsets: net.offsets().to_vec(),
            p: FlatPair::new(&net.params, adam, device),
            out: Vec::new(),
        })
    }

    pub fn device(&self) -> Device {
        self.p.device
    }

    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    pub fn forward(&mut self, which: Which, x: &[f32], b: usize, train: bool) -> &[f32] {
        let inp = self.sizes[0];
        let x = to_device(&x[..b * inp], &[b as i64, inp as i64], self.p.device);
        let flat = self.p.tensor(which);
        let q = if train && which == Which::Online {
            let q = mlp_forward(flat, 0, &self.sizes, &self.offsets, &x);
            self.p.train_q = Some(q.shallow_clone());
            q
        } else {
            tch::no_grad(|| mlp_forward(flat, 0, &self.sizes, &self.offsets, &x))
        };
        to_host(&q, &mut self.out);
        &self.out
    }

    pub fn net(&self, which: Which) -> QNet {
        QNet::from_params(&self.sizes, self.p.host(which)).expect("the layout is the native one")
    }
}

/// Online and target recurrent nets on a libtorch device.
pub struct TchRecurrentPair {
    shape: RecurrentShape,
    head_sizes: Vec<usize>,
    head_offsets: Vec<usize>,
    n_lstm: usize,
    pub(crate) p: FlatPair,
    q: Vec<f32>,
    q_target: Vec<f32>,
    h: Vec<f32>,
    c: Vec<f32>,
}

impl TchRecurrentPair {
    pub fn new(
        net: &RecurrentQNet,
        adam: AdamConfig,
        cfg: &BackendConfig,
    ) -> Result<Self, BackendError> {
        let device = device(cfg)?;
        let flat = [&net.lstm[..], &net.head.params[..]].concat();
        Ok(TchRecurrentPair {
            shape: net.shape.clone(),
            head_sizes: net.head.sizes.clone(),
            head_offsets: net.head.offsets().to_vec(),
            n_lstm: net.lstm.len(),
            p: FlatPair::new(&flat, adam, device),
            q: Vec::new(),
            q_target: Vec::new(),
            h: Vec::new(),
            c: Vec::new(),
        })
    }

    pub fn device(&self) -> Device {
        self.p.device
    }

    pub fn shape(&self) -> &RecurrentShape {
        &self.shape
    }

    /// The LSTM over `x` [t x b x inputs] from (h0, c0); with `starts`, row r keeps (h0, c0)
    /// until step starts[r]. Returns the head's Q-values [t·b x outputs] (with `head`) and the
    /// final state.
    #[allow(clippy::too_many_arguments)]
    fn unroll(
        &self,
        flat: &Tensor,
        x: &[f32],
        t: usize,
        b: usize,
        h0: &[f32],
        c0: &[f32],
        starts: Option<&[usize]>,
        head: bool,
        train: bool,
    ) -> (Option<Tensor>, Tensor, Tensor) {
        let (ni, hd) = (self.shape.inputs as i64, self.shape.hidden as i64);
        let (ti, bi) = (t as i64, b as i64);
        let g4 = 4 * hd;
        let dev = self.p.device;
        let wx = flat.narrow(0, 0, ni * g4).view([ni, g4]);
        let wh = flat.narrow(0, ni * g4, hd * g4).view([hd, g4]);
        let bias = flat.narrow(0, (ni + hd) * g4, g4);
        let x = to_device(&x[..t * b * ni as usize], &[ti * bi, ni], dev);
        let h0 = to_device(&h0[..b * hd as usize], &[bi, hd], dev);
        let c0 = to_device(&c0[..b * hd as usize], &[bi, hd], dev);
        if starts.is_none() {
            // libtorch's fused LSTM (oneDNN on the CPU, cuDNN on CUDA) with the weights in its
            // [4H, in] layout: transposed views of ours, same gate order i, f, g, o.
            let b_hh = Tensor::zeros([g4], (Kind::Float, dev));
            let (out, hn, cn) = x.view([ti, bi, ni]).lstm(
                &[h0.unsqueeze(0), c0.unsqueeze(0)],
                &[wx.tr().contiguous(), wh.tr().contiguous(), bias, b_hh],
                true,
                1,
                0.0,
                train,
                false,
                false,
            );
            let q = head.then(|| {
                let hs = out.view([ti * bi, hd]);
                mlp_forward(flat, self.n_lstm, &self.head_sizes, &self.head_offsets, &hs)
            });
            return (q, hn.squeeze_dim(0), cn.squeeze_dim(0));
        }
        // The padded burn-in: step by step, each row keeping its start state until it starts.
        let gx = bias.addmm(&x, &wx).view([ti, bi, g4]);
        let starts = starts.map(|s| {
            let s: Vec<i64> = s[..b].iter().map(|&v| v as i64).collect();
            Tensor::from_slice(&s).view([bi, 1]).to_device(dev)
        });
        let (mut h, mut c) = (h0.shallow_clone(), c0.shallow_clone());
        let mut hs = Vec::with_capacity(if head { t } else { 0 });
        for s in 0..ti {
            let z = gx.get(s) + h.mm(&wh);
            let gates = z.chunk(4, 1);
            let (i, f) = (gates[0].sigmoid(), gates[1].sigmoid());
            let (g, o) = (gates[2].tanh(), gates[3].sigmoid());
            let c_new = f * &c + i * g;
            let h_new = o * c_new.tanh();
            match &starts {
                Some(st) => {
                    let on = st.le(s);
                    h = h_new.where_self(&on, &h0);
                    c = c_new.where_self(&on, &c0);
                }
                None => {
                    h = h_new;
                    c = c_new;
                }
            }
            if head {
                hs.push(h.shallow_clone());
            }
        }
        let q = head.then(|| {
            let hs = Tensor::stack(&hs, 0).view([ti * bi, hd]);
            mlp_forward(flat, self.n_lstm, &self.head_sizes, &self.head_offsets, &hs)
        });
        (q, h, c)
    }

    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &mut self,
        which: Which,
        x: &[f32],
        t: usize,
        b: usize,
        h0: &[f32],
        c0: &[f32],
    ) -> Unroll<'_> {
        let (q, h, c) =
            tch::no_grad(|| self.unroll(self.p.tensor(which), x, t, b, h0, c0, None, true, false));
        to_host(&q.expect("head"), &mut self.q);
        to_host(&h, &mut self.h);
        to_host(&c, &mut self.c);
        Unroll {
            q: &self.q,
            h: &self.h,
            c: &self.c,
        }
    }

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
        let (_, h, c) = tch::no_grad(|| {
            self.unroll(
                self.p.tensor(which),
                x,
                t,
                b,
                h0,
                c0,
                Some(starts),
                false,
                false,
            )
        });
        to_host(&h, &mut self.h);
        to_host(&c, &mut self.c);
        Unroll {
            q: &[],
            h: &self.h,
            c: &self.c,
        }
    }

    pub fn forward_train(
        &mut self,
        x: &[f32],
        t: usize,
        b: usize,
        online0: (&[f32], &[f32]),
        target0: (&[f32], &[f32]),
    ) -> (&[f32], &[f32]) {
        let (q_tg, _, _) = tch::no_grad(|| {
            self.unroll(
                &self.p.target,
                x,
                t,
                b,
                target0.0,
                target0.1,
                None,
                true,
                false,
            )
        });
        let (q_on, _, _) = self.unroll(
            &self.p.online,
            x,
            t,
            b,
            online0.0,
            online0.1,
            None,
            true,
            true,
        );
        let q_on = q_on.expect("head");
        to_host(&q_on, &mut self.q);
        to_host(&q_tg.expect("head"), &mut self.q_target);
        self.p.train_q = Some(q_on);
        (&self.q, &self.q_target)
    }

    pub fn net(&self, which: Which) -> RecurrentQNet {
        let flat = self.p.host(which);
        let (lstm, head) = flat.split_at(self.n_lstm);
        RecurrentQNet::from_params(&self.shape, lstm.to_vec(), head.to_vec())
            .expect("the layout is the native one")
    }
}
