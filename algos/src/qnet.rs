//! The native CPU Q-network: an MLP (default 15 -> 64 -> 32 -> 7, ReLU, identity output) with
//! Glorot-uniform weights and zero biases as Flux initialises them, batched forward and backward
//! passes, and Adam (β = 0.9 / 0.999, ε = 1e-8, as Flux's ADAM) (spec 9.1). f32 throughout;
//! every buffer lives in the network or its workspace, so an update allocates nothing.

use rand::RngExt;
use rand_xoshiro::Xoshiro256PlusPlus;

/// Layer sizes and the optimiser's constants.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QNetConfig {
    /// layer widths, input first, output (number of actions) last
    pub sizes: Vec<usize>,
    /// Adam step size
    pub learning_rate: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub epsilon: f32,
}

impl Default for QNetConfig {
    fn default() -> Self {
        QNetConfig {
            sizes: vec![15, 64, 32, 7],
            learning_rate: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        }
    }
}

/// Parameters of an MLP, flat: W1 stored input-major [in x out] (so the batched products run
/// along contiguous output rows), b1, W2, b2, ...; `to_safetensors` writes PyTorch's [out, in].
#[derive(Debug, Clone, PartialEq)]
pub struct QNet {
    pub sizes: Vec<usize>,
    pub params: Vec<f32>,
    /// start of each layer's weights in `params`; its bias follows the weights
    offsets: Vec<usize>,
}

impl QNet {
    /// Glorot-uniform weights U(±√(6/(in+out))) and zero biases.
    pub fn new(sizes: &[usize], rng: &mut Xoshiro256PlusPlus) -> Self {
        assert!(
            sizes.len() >= 2 && sizes.iter().all(|&s| s > 0),
            "an MLP needs at least two positive widths"
        );
        let mut offsets = Vec::new();
        let mut params = Vec::new();
        for w in sizes.windows(2) {
            let (inp, out) = (w[0], w[1]);
            offsets.push(params.len());
            let a = (6.0 / (inp + out) as f32).sqrt();
            params.extend((0..inp * out).map(|_| rng.random_range(-a..a)));
            params.extend(std::iter::repeat_n(0.0, out));
        }
        QNet {
            sizes: sizes.to_vec(),
            params,
            offsets,
        }
    }

    /// A network from explicit parameters in the flat layout.
    pub fn from_params(sizes: &[usize], params: Vec<f32>) -> Option<Self> {
        let mut offsets = Vec::new();
        let mut n = 0;
        for w in sizes.windows(2) {
            offsets.push(n);
            n += w[0] * w[1] + w[1];
        }
        (n == params.len() && sizes.len() >= 2).then(|| QNet {
            sizes: sizes.to_vec(),
            params,
            offsets,
        })
    }

    /// Start of each layer's weights in `params` (its bias follows them): the flat layout that
    /// other backends view the same parameters through.
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    pub fn n_layers(&self) -> usize {
        self.sizes.len() - 1
    }

    pub fn inputs(&self) -> usize {
        self.sizes[0]
    }

    pub fn outputs(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// (weights [in x out], bias) of layer l.
    pub fn layer(&self, l: usize) -> (&[f32], &[f32]) {
        let (inp, out) = (self.sizes[l], self.sizes[l + 1]);
        let o = self.offsets[l];
        (
            &self.params[o..o + inp * out],
            &self.params[o + inp * out..o + inp * out + out],
        )
    }

    /// Q-values of a batch: `x` is [b x inputs], the result goes to `ws.output(b)`.
    pub fn forward(&self, x: &[f32], b: usize, ws: &mut Workspace) {
        ws.ensure(self, b);
        ws.acts[0][..b * self.inputs()].copy_from_slice(&x[..b * self.inputs()]);
        for l in 0..self.n_layers() {
            let (inp, out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, bias) = self.layer(l);
            let (head, tail) = ws.acts.split_at_mut(l + 1);
            let (xin, xout) = (&head[l][..b * inp], &mut tail[0][..b * out]);
            let last = l + 1 == self.n_layers();
            // Z = X·W with faer (about 3x faster than hand-written loops at these sizes, see
            // benches/learner.rs), then the bias and the ReLU.
            faer::linalg::matmul::matmul(
                faer::MatMut::from_row_major_slice_mut(xout, b, out),
                faer::Accum::Replace,
                faer::MatRef::from_row_major_slice(xin, b, inp),
                faer::MatRef::from_row_major_slice(w, inp, out),
                1.0f32,
                faer::Par::Seq,
            );
            for z in xout.chunks_exact_mut(out) {
                for (v, &bb) in z.iter_mut().zip(bias) {
                    *v += bb;
                    if !last {
                        *v = v.max(0.0);
                    }
                }
            }
        }
    }

    /// Gradient of the loss whose derivative with respect to the outputs of the last
    /// `forward` is `d_out` [b x outputs]; the result goes to `grad` (same layout as `params`).
    pub fn backward(&self, d_out: &[f32], b: usize, ws: &mut Workspace, grad: &mut [f32]) {
        self.backward_impl(d_out, b, ws, grad, None, 1);
    }

    /// `backward`, also writing the gradient with respect to the inputs to `d_in` [b x inputs]
    /// (for a network below this one, as the LSTM under the recurrent head). With `threads` >
    /// 1, each layer's weight gradient and input gradient are computed side by side (the same
    /// products either way, so the same bits).
    pub fn backward_to_input(
        &self,
        d_out: &[f32],
        b: usize,
        ws: &mut Workspace,
        grad: &mut [f32],
        d_in: &mut [f32],
        threads: usize,
    ) {
        self.backward_impl(d_out, b, ws, grad, Some(d_in), threads);
    }

    fn backward_impl(
        &self,
        d_out: &[f32],
        b: usize,
        ws: &mut Workspace,
        grad: &mut [f32],
        mut d_in: Option<&mut [f32]>,
        threads: usize,
    ) {
        grad.fill(0.0);
        let nl = self.n_layers();
        ws.delta[nl][..b * self.outputs()].copy_from_slice(&d_out[..b * self.outputs()]);
        for l in (0..nl).rev() {
            let (inp, out) = (self.sizes[l], self.sizes[l + 1]);
            let (w, _) = self.layer(l);
            let o = self.offsets[l];
            let (gw, gb) = grad[o..o + inp * out + out].split_at_mut(inp * out);
            let xin = &ws.acts[l][..b * inp];
            let (dlo, dhi) = ws.delta.split_at_mut(l + 1);
            let dz = &dhi[0][..b * out];
            // dW = Xᵀ·dZ, db = Σ_r dZ[r], dX = dZ·Wᵀ masked by the ReLU of the layer below.
            let weights = move || {
                faer::linalg::matmul::matmul(
                    faer::MatMut::from_row_major_slice_mut(gw, inp, out),
                    faer::Accum::Replace,
                    faer::MatRef::from_row_major_slice(xin, b, inp).transpose(),
                    faer::MatRef::from_row_major_slice(dz, b, out),
                    1.0f32,
                    faer::Par::Seq,
                );
                for dzr in dz.chunks_exact(out) {
                    axpy(1.0, dzr, gb);
                }
            };
            // The layer's input is a ReLU output (masked) or the network's input (not).
            let dx = if l > 0 {
                Some((&mut dlo[l][..b * inp], true))
            } else {
                d_in.as_deref_mut().map(|d| (&mut d[..b * inp], false))
            };
            let inputs = move || {
                if let Some((dx, relu)) = dx {
                    faer::linalg::matmul::matmul(
                        faer::MatMut::from_row_major_slice_mut(dx, b, inp),
                        faer::Accum::Replace,
                        faer::MatRef::from_row_major_slice(dz, b, out),
                        faer::MatRef::from_row_major_slice(w, inp, out).transpose(),
                        1.0f32,
                        faer::Par::Seq,
                    );
                    if relu {
                        crate::lnmlp::relu_backward(dx, xin);
                    }
                }
            };
            side_by_side(threads, weights, inputs);
        }
    }
}

impl QNet {
    /// The network as safetensors in the PyTorch `nn.Linear` layout (`l1.weight` [out, in],
    /// `l1.bias`, `l2.*`, ...), which `mlp::Mlp` and external tools load.
    pub fn to_safetensors(&self) -> Vec<u8> {
        let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        let bytes = |x: &[f32]| x.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
        for l in 0..self.n_layers() {
            let (w, b) = self.layer(l);
            let (inp, out) = (self.sizes[l], self.sizes[l + 1]);
            let torch: Vec<f32> = (0..out)
                .flat_map(|o| (0..inp).map(move |i| w[i * out + o]))
                .collect();
            bufs.push((format!("l{}.weight", l + 1), vec![out, inp], bytes(&torch)));
            bufs.push((format!("l{}.bias", l + 1), vec![out], bytes(b)));
        }
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bufs
            .iter()
            .map(|(n, s, d)| {
                (
                    n.clone(),
                    safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                        .expect("shape matches data"),
                )
            })
            .collect();
        safetensors::tensor::serialize(views, None).expect("in-memory serialisation cannot fail")
    }
}

/// Run `a` and `b`: side by side on the rayon pool when `threads` > 1, else one after the other.
/// Callers split their work the same way for any `threads`, so results never depend on it.
pub(crate) fn side_by_side(threads: usize, a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
    if threads > 1 {
        rayon::join(a, b);
    } else {
        a();
        b();
    }
}

#[inline]
fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    // `mul_add` is one fused instruction where the CPU has FMA (and exactly the same value
    // in software elsewhere), so results do not depend on the machine.
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi = alpha.mul_add(xi, *yi);
    }
}

/// Activations and deltas of a batch, reused across calls.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    acts: Vec<Vec<f32>>,
    delta: Vec<Vec<f32>>,
    batch: usize,
}

impl Workspace {
    fn ensure(&mut self, net: &QNet, b: usize) {
        if self.acts.len() != net.sizes.len() || self.batch < b {
            self.acts = net.sizes.iter().map(|&s| vec![0.0; s * b]).collect();
            self.delta = net.sizes.iter().map(|&s| vec![0.0; s * b]).collect();
            self.batch = b;
        }
    }

    /// The outputs of the last forward pass, [b x outputs].
    pub fn output(&self, b: usize) -> &[f32] {
        let last = self.acts.last().expect("forward first");
        &last[..b * (last.len() / self.batch)]
    }
}

/// Adam state for one parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub t: u64,
    pub learning_rate: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub epsilon: f32,
}

impl Adam {
    pub fn new(n: usize, cfg: &QNetConfig) -> Self {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            learning_rate: cfg.learning_rate,
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            epsilon: cfg.epsilon,
        }
    }

    /// One step: p -= lr · m̂ / (√v̂ + ε).
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) {
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let c1 = 1.0 - b1.powi(self.t.min(i32::MAX as u64) as i32);
        let c2 = 1.0 - b2.powi(self.t.min(i32::MAX as u64) as i32);
        for ((p, &g), (m, v)) in params
            .iter_mut()
            .zip(grad)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
        {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= self.learning_rate * (*m / c1) / ((*v / c2).sqrt() + self.epsilon);
        }
    }
}

/// Huber loss with threshold 1 and its derivative.
#[inline]
pub fn huber(x: f32) -> (f32, f32) {
    if x.abs() <= 1.0 {
        (0.5 * x * x, x)
    } else {
        (x.abs() - 0.5, x.signum())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Squared-error loss of the f64 evaluation network (the exported file) against `target`.
    fn loss_f64(net: &QNet, x: &[f32], b: usize, target: &[f64]) -> f64 {
        let m = crate::mlp::Mlp::from_safetensors(&net.to_safetensors()).unwrap();
        let (ni, no) = (net.sizes[0], *net.sizes.last().unwrap());
        (0..b)
            .map(|r| {
                let row: Vec<f64> = x[r * ni..(r + 1) * ni].iter().map(|&v| v as f64).collect();
                let q = m.forward(&row).unwrap();
                (0..no)
                    .map(|k| 0.5 * (q[k] - target[r * no + k]).powi(2))
                    .sum::<f64>()
            })
            .sum()
    }

    /// The f32 backward pass against central differences of the f64 evaluation network, every
    /// parameter within 1e-3 of the larger of the two magnitudes (plus 1e-6 for exact zeros),
    /// so that a wrong gradient fails whatever its size. (It was checked in f32 within
    /// 2e-2 * (1 + |fd|), which a wrong gradient below 0.02 passed.) A ReLU switching within
    /// the step makes the loss kinked there; such parameters are counted, and must be rare.
    #[test]
    fn gradients_match_finite_differences_of_the_f64_network() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let net = QNet::new(&[5, 8, 6, 3], &mut rng);
        let b = 4;
        let x: Vec<f32> = (0..b * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
        let target: Vec<f64> = (0..b * 3).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut ws = Workspace::default();
        net.forward(&x, b, &mut ws);
        let d_out: Vec<f32> = ws
            .output(b)
            .iter()
            .zip(&target)
            .map(|(&q, &t)| (q as f64 - t) as f32)
            .collect();
        let mut grad = vec![0.0; net.params.len()];
        net.backward(&d_out, b, &mut ws, &mut grad);
        let (mut checked, mut kinks, mut small_checked) = (0, 0, 0);
        let base = loss_f64(&net, &x, b, &target);
        for k in 0..net.params.len() {
            let mut p = net.clone();
            let w = p.params[k];
            p.params[k] = w + 1e-3;
            let up_h = p.params[k] as f64 - w as f64;
            let up = loss_f64(&p, &x, b, &target);
            p.params[k] = w - 1e-3;
            let down_h = w as f64 - p.params[k] as f64;
            let down = loss_f64(&p, &x, b, &target);
            let fd = (up - down) / (up_h + down_h);
            let (right, left) = ((up - base) / up_h, (base - down) / down_h);
            // The loss is quadratic between kinks: one-sided slopes differ by O(h) there, by
            // O(1) across a ReLU switching inside the step.
            if (right - left).abs() > 0.05 * (1.0 + fd.abs()) {
                kinks += 1;
                continue;
            }
            let g = grad[k] as f64;
            let agrees = |g: f64| (fd - g).abs() <= 1e-3 * fd.abs().max(g.abs()) + 1e-6;
            assert!(
                agrees(g),
                "param {k} of {}: finite difference {fd}, gradient {g}",
                net.params.len()
            );
            // The check has teeth for small gradients too: 5 % off fails it (the old f32
            // check, 2e-2 * (1 + |fd|), passed any error below 0.02).
            if g.abs() > 1e-4 {
                assert!(!agrees(g * 1.05), "param {k}: a 5 % error passed");
                small_checked += usize::from(g.abs() < 2e-2);
            }
            checked += 1;
        }
        assert!(
            kinks * 50 <= net.params.len(),
            "{kinks} parameters at a kink"
        );
        assert_eq!(checked + kinks, net.params.len());
        assert!(small_checked > 0, "no gradient below 0.02 was checked");
    }

    #[test]
    fn safetensors_export_loads_back_with_the_same_q_values() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let net = QNet::new(&[15, 64, 32, 7], &mut rng);
        let loaded = crate::mlp::Mlp::from_safetensors(&net.to_safetensors()).unwrap();
        let x: Vec<f32> = (0..15).map(|k| k as f32 / 10.0 - 0.7).collect();
        let mut ws = Workspace::default();
        net.forward(&x, 1, &mut ws);
        let q = loaded
            .forward(&x.iter().map(|&v| v as f64).collect::<Vec<_>>())
            .unwrap();
        for (a, b) in ws.output(1).iter().zip(&q) {
            assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn glorot_bounds_and_zero_biases() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let net = QNet::new(&[15, 64, 32, 7], &mut rng);
        let (w, b) = net.layer(0);
        let a = (6.0f32 / 79.0).sqrt();
        assert!(w.iter().all(|x| x.abs() <= a) && b.iter().all(|&x| x == 0.0));
        assert_eq!(net.params.len(), 15 * 64 + 64 + 64 * 32 + 32 + 32 * 7 + 7);
    }

    #[test]
    fn adam_moves_against_the_gradient_by_about_the_learning_rate() {
        let mut p = vec![1.0f32, -1.0];
        let mut adam = Adam::new(
            2,
            &QNetConfig {
                learning_rate: 0.01,
                ..QNetConfig::default()
            },
        );
        adam.step(&mut p, &[2.0, -0.5]);
        assert!(
            (p[0] - 0.99).abs() < 1e-6 && (p[1] + 0.99).abs() < 1e-6,
            "{p:?}"
        );
    }
}
