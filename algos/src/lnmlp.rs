//! The Q-network of parallel Q-learning (Gallici et al. 2024, "Simplifying Deep Temporal
//! Difference Learning", §4): an MLP whose every hidden layer is Linear → LayerNorm → ReLU, the
//! normalisation being what lets PQN learn without a target network or a replay. Native f32
//! forward and backward over a batch of rows; every buffer lives in a `Workspace`, so a step
//! allocates nothing once the workspace has grown to its batch. Exported in the PyTorch layout
//! (`l{k}.weight` [out, in], `l{k}.bias`, `ln{k}.weight`, `ln{k}.bias`), which `mlp::Mlp` loads
//! for evaluation.

use rand::RngExt;
use rand_xoshiro::Xoshiro256PlusPlus;

/// PyTorch's `nn.LayerNorm` default ε, added to the variance.
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// Parameters, flat. Per layer: W [in x out] (input-major, as `QNet`), b [out], then for a
/// hidden layer with normalisation γ [out] (starts at 1) and β [out] (starts at 0).
#[derive(Debug, Clone, PartialEq)]
pub struct LnMlp {
    /// layer widths, input first, number of actions last
    pub sizes: Vec<usize>,
    /// LayerNorm after each hidden layer (off: a plain ReLU MLP)
    pub layer_norm: bool,
    pub params: Vec<f32>,
    offsets: Vec<usize>,
}

/// Where layer `l`'s tensors start in `params`.
#[derive(Debug, Clone, Copy)]
struct Layer {
    inp: usize,
    out: usize,
    w: usize,
    b: usize,
    /// γ's start; β follows it
    norm: Option<usize>,
}

impl LnMlp {
    /// Glorot-uniform weights U(±√(6/(in+out))) and zero biases (as `QNet`), γ = 1, β = 0.
    /// `None` for fewer than two widths or a zero width.
    pub fn new(sizes: &[usize], layer_norm: bool, rng: &mut Xoshiro256PlusPlus) -> Option<Self> {
        let mut net = Self::zeros(sizes, layer_norm)?;
        for l in 0..net.n_layers() {
            let L {
                inp,
                out,
                w,
                b,
                norm,
            } = net.at(l);
            let a = (6.0 / (inp + out) as f32).sqrt();
            for p in &mut net.params[w..b] {
                *p = rng.random_range(-a..a);
            }
            if let Some(g) = norm {
                net.params[g..g + out].fill(1.0);
            }
        }
        Some(net)
    }

    /// A network from explicit parameters in the flat layout.
    pub fn from_params(sizes: &[usize], layer_norm: bool, params: Vec<f32>) -> Option<Self> {
        let mut net = Self::zeros(sizes, layer_norm)?;
        (net.params.len() == params.len()).then_some(())?;
        net.params = params;
        Some(net)
    }

    fn zeros(sizes: &[usize], layer_norm: bool) -> Option<Self> {
        if sizes.len() < 2 || sizes.contains(&0) {
            return None;
        }
        let nl = sizes.len() - 1;
        let mut offsets = Vec::with_capacity(nl);
        let mut n = 0;
        for (l, w) in sizes.windows(2).enumerate() {
            offsets.push(n);
            n += w[0] * w[1] + w[1];
            if layer_norm && l + 1 < nl {
                n += 2 * w[1];
            }
        }
        Some(LnMlp {
            sizes: sizes.to_vec(),
            layer_norm,
            params: vec![0.0; n],
            offsets,
        })
    }

    fn at(&self, l: usize) -> Layer {
        let (inp, out) = (self.sizes[l], self.sizes[l + 1]);
        let w = self.offsets[l];
        let b = w + inp * out;
        let norm = (self.layer_norm && l + 1 < self.n_layers()).then_some(b + out);
        Layer {
            inp,
            out,
            w,
            b,
            norm,
        }
    }

    pub fn n_layers(&self) -> usize {
        self.sizes.len() - 1
    }

    pub fn inputs(&self) -> usize {
        self.sizes[0]
    }

    pub fn outputs(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Q-values of `b` rows of `x` [b x inputs] into `ws.output(b)`.
    pub fn forward(&self, x: &[f32], b: usize, ws: &mut Workspace) {
        ws.ensure(&self.sizes, b);
        let ni = self.inputs();
        ws.acts[0][..b * ni].copy_from_slice(&x[..b * ni]);
        for l in 0..self.n_layers() {
            let L {
                inp,
                out,
                w,
                b: bo,
                norm,
            } = self.at(l);
            let last = l + 1 == self.n_layers();
            let (head, tail) = ws.acts.split_at_mut(l + 1);
            let (xin, z) = (&head[l][..b * inp], &mut tail[0][..b * out]);
            faer::linalg::matmul::matmul(
                faer::MatMut::from_row_major_slice_mut(z, b, out),
                faer::Accum::Replace,
                faer::MatRef::from_row_major_slice(xin, b, inp),
                faer::MatRef::from_row_major_slice(&self.params[w..bo], inp, out),
                1.0f32,
                faer::Par::Seq,
            );
            let bias = &self.params[bo..bo + out];
            for (r, zr) in z.chunks_exact_mut(out).enumerate() {
                for (v, &bb) in zr.iter_mut().zip(bias) {
                    *v += bb;
                }
                if last {
                    continue;
                }
                if let Some(g) = norm {
                    let (gamma, beta) = self.params[g..g + 2 * out].split_at(out);
                    let xhat = &mut ws.xhat[l][r * out..(r + 1) * out];
                    ws.inv_std[l][r] = layer_norm_row(zr, gamma, beta, xhat);
                }
                for v in zr.iter_mut() {
                    *v = v.max(0.0);
                }
            }
        }
    }

    /// Gradient of a loss whose derivative with respect to the outputs of the last `forward`
    /// (of `b` rows) is `d_out` [b x outputs], written to `grad` (the layout of `params`).
    pub fn backward(&self, d_out: &[f32], b: usize, ws: &mut Workspace, grad: &mut [f32]) {
        let nl = self.n_layers();
        let no = self.outputs();
        ws.delta[nl][..b * no].copy_from_slice(&d_out[..b * no]);
        for l in (0..nl).rev() {
            let L {
                inp, out, w, b: bo, ..
            } = self.at(l);
            let xin = &ws.acts[l][..b * inp];
            let (dlo, dhi) = ws.delta.split_at_mut(l + 1);
            let dz = &dhi[0][..b * out];
            let (gw, gb) = grad[w..bo + out].split_at_mut(inp * out);
            // dW = Xᵀ·dZ, db = Σ_r dZ[r].
            faer::linalg::matmul::matmul(
                faer::MatMut::from_row_major_slice_mut(gw, inp, out),
                faer::Accum::Replace,
                faer::MatRef::from_row_major_slice(xin, b, inp).transpose(),
                faer::MatRef::from_row_major_slice(dz, b, out),
                1.0f32,
                faer::Par::Seq,
            );
            gb.fill(0.0);
            for row in dz.chunks_exact(out) {
                for (g, &d) in gb.iter_mut().zip(row) {
                    *g += d;
                }
            }
            if l == 0 {
                break;
            }
            // dA = dZ·Wᵀ for the layer below's activation, then back through its ReLU and
            // LayerNorm to its pre-activation.
            let da = &mut dlo[l][..b * inp];
            faer::linalg::matmul::matmul(
                faer::MatMut::from_row_major_slice_mut(da, b, inp),
                faer::Accum::Replace,
                faer::MatRef::from_row_major_slice(dz, b, out),
                faer::MatRef::from_row_major_slice(&self.params[w..bo], inp, out).transpose(),
                1.0f32,
                faer::Par::Seq,
            );
            let below = self.at(l - 1);
            for (d, &a) in da.iter_mut().zip(xin) {
                if a <= 0.0 {
                    *d = 0.0;
                }
            }
            if let Some(g) = below.norm {
                let n = below.out;
                let (ggam, gbet) = grad[g..g + 2 * n].split_at_mut(n);
                ggam.fill(0.0);
                gbet.fill(0.0);
                let gamma = &self.params[g..g + n];
                for r in 0..b {
                    layer_norm_row_backward(
                        &mut da[r * n..(r + 1) * n],
                        &ws.xhat[l - 1][r * n..(r + 1) * n],
                        ws.inv_std[l - 1][r],
                        gamma,
                        ggam,
                        gbet,
                    );
                }
            }
        }
    }

    /// The network as safetensors in the PyTorch layout: `l{k}.weight` [out, in], `l{k}.bias`,
    /// and for a normalised hidden layer `ln{k}.weight` (γ) and `ln{k}.bias` (β).
    pub fn to_safetensors(&self) -> Vec<u8> {
        let mut tensors = crate::checkpoint::Tensors::new();
        for l in 0..self.n_layers() {
            let L {
                inp,
                out,
                w,
                b,
                norm,
            } = self.at(l);
            let wt = &self.params[w..b];
            let torch: Vec<f32> = (0..out)
                .flat_map(|o| (0..inp).map(move |i| wt[i * out + o]))
                .collect();
            let k = l + 1;
            tensors.insert(format!("l{k}.weight"), (vec![out, inp], torch));
            tensors.insert(
                format!("l{k}.bias"),
                (vec![out], self.params[b..b + out].to_vec()),
            );
            if let Some(g) = norm {
                let (gamma, beta) = self.params[g..g + 2 * out].split_at(out);
                tensors.insert(format!("ln{k}.weight"), (vec![out], gamma.to_vec()));
                tensors.insert(format!("ln{k}.bias"), (vec![out], beta.to_vec()));
            }
        }
        crate::checkpoint::to_safetensors(&tensors)
    }
}

// A destructuring alias that keeps the layer arithmetic above on one line.
use Layer as L;

/// LayerNorm of one row in place: z ← γ·x̂ + β with x̂ = (z − μ)/√(σ² + ε); x̂ is kept for the
/// backward pass and 1/√(σ² + ε) returned. The mean and variance are accumulated in f64 so
/// that rows of nearly equal values do not lose their variance to cancellation.
#[inline]
pub fn layer_norm_row(z: &mut [f32], gamma: &[f32], beta: &[f32], xhat: &mut [f32]) -> f32 {
    let n = z.len() as f64;
    let mean = z.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = z.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let inv = 1.0 / (var + LAYER_NORM_EPS as f64).sqrt();
    for k in 0..z.len() {
        let xh = ((z[k] as f64 - mean) * inv) as f32;
        xhat[k] = xh;
        z[k] = gamma[k].mul_add(xh, beta[k]);
    }
    inv as f32
}

/// Back through one row's LayerNorm: `d` holds ∂L/∂y on entry and ∂L/∂z on return, with
/// ∂L/∂z = (1/σ)·(g − mean(g) − x̂·mean(g·x̂)) where g = γ·∂L/∂y; γ's and β's gradients are
/// accumulated into `ggam` and `gbet`.
#[inline]
pub fn layer_norm_row_backward(
    d: &mut [f32],
    xhat: &[f32],
    inv_std: f32,
    gamma: &[f32],
    ggam: &mut [f32],
    gbet: &mut [f32],
) {
    let n = d.len() as f32;
    let (mut mean_g, mut mean_gx) = (0.0f32, 0.0f32);
    for k in 0..d.len() {
        ggam[k] = d[k].mul_add(xhat[k], ggam[k]);
        gbet[k] += d[k];
        let g = gamma[k] * d[k];
        mean_g += g;
        mean_gx = g.mul_add(xhat[k], mean_gx);
        d[k] = g;
    }
    mean_g /= n;
    mean_gx /= n;
    for k in 0..d.len() {
        d[k] = inv_std * (d[k] - mean_g - xhat[k] * mean_gx);
    }
}

/// Activations (post-ReLU, the input first), x̂ and 1/σ of each normalised layer, and the
/// backward deltas of a batch, reused across calls.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    acts: Vec<Vec<f32>>,
    delta: Vec<Vec<f32>>,
    xhat: Vec<Vec<f32>>,
    inv_std: Vec<Vec<f32>>,
    batch: usize,
    sizes: Vec<usize>,
}

impl Workspace {
    fn ensure(&mut self, sizes: &[usize], b: usize) {
        if self.sizes != sizes || self.batch < b {
            self.acts = sizes.iter().map(|&s| vec![0.0; s * b]).collect();
            self.delta = sizes.iter().map(|&s| vec![0.0; s * b]).collect();
            self.xhat = sizes[1..].iter().map(|&s| vec![0.0; s * b]).collect();
            self.inv_std = sizes[1..].iter().map(|_| vec![0.0; b]).collect();
            self.batch = b;
            self.sizes = sizes.to_vec();
        }
    }

    /// The outputs of the last forward pass, [b x outputs].
    pub fn output(&self, b: usize) -> &[f32] {
        let no = *self.sizes.last().expect("forward first");
        &self.acts[self.acts.len() - 1][..b * no]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlp::Mlp;
    use rand::SeedableRng;

    /// Squared-error loss of the f64 evaluation network (the exported file) against `target`.
    fn loss_f64(net: &LnMlp, x: &[f32], b: usize, target: &[f64]) -> f64 {
        let m = Mlp::from_safetensors(&net.to_safetensors()).unwrap();
        let ni = net.inputs();
        let no = net.outputs();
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

    /// The f32 gradient against central differences of the f64 evaluation network, each
    /// within 1e-3 of the larger of the two magnitudes (plus 1e-6 for exact zeros): a wrong
    /// gradient fails whatever its size. The step moves each parameter by an f32-exact amount.
    fn check_gradients(layer_norm: bool) {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let net = LnMlp::new(&[5, 8, 6, 3], layer_norm, &mut rng).unwrap();
        // Non-trivial γ and β, so that their gradients are not those of the identity.
        let mut net = net;
        for p in net.params.iter_mut() {
            *p += rng.random_range(-0.2..0.2);
        }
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
            let g = grad[k] as f64;
            assert!(
                (fd - g).abs() <= 1e-3 * fd.abs().max(g.abs()) + 1e-6,
                "param {k} of {}: finite difference {fd}, gradient {g}",
                net.params.len()
            );
        }
    }

    #[test]
    fn layer_norm_gradients_match_finite_differences_of_the_f64_network() {
        check_gradients(true);
    }

    #[test]
    fn plain_gradients_match_finite_differences_of_the_f64_network() {
        check_gradients(false);
    }

    #[test]
    fn a_normalised_row_has_zero_mean_and_unit_variance_before_the_affine_map() {
        let mut z = vec![3.0f32, 1.0, -2.0, 6.0];
        let mut xhat = vec![0.0; 4];
        let inv = layer_norm_row(&mut z, &[1.0; 4], &[0.0; 4], &mut xhat);
        let mean: f32 = xhat.iter().sum::<f32>() / 4.0;
        let var: f32 = xhat.iter().map(|v| v * v).sum::<f32>() / 4.0;
        assert!(
            mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-4,
            "{mean} {var}"
        );
        // σ² of [3, 1, -2, 6] is 8.5.
        assert!((inv - 1.0 / (8.5f32 + 1e-5).sqrt()).abs() < 1e-7);
        assert_eq!(z, xhat);
    }

    #[test]
    fn the_export_loads_with_its_normalisation_and_gives_the_same_q_values() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let mut net = LnMlp::new(&[15, 64, 32, 7], true, &mut rng).unwrap();
        for p in net.params.iter_mut() {
            *p += rng.random_range(-0.1..0.1);
        }
        let m = Mlp::from_safetensors(&net.to_safetensors()).unwrap();
        assert!(m.layers[0].norm.is_some() && m.layers[2].norm.is_none());
        let x: Vec<f32> = (0..15).map(|k| k as f32 / 10.0 - 0.7).collect();
        let mut ws = Workspace::default();
        net.forward(&x, 1, &mut ws);
        let q = m
            .forward(&x.iter().map(|&v| v as f64).collect::<Vec<_>>())
            .unwrap();
        for (a, b) in ws.output(1).iter().zip(&q) {
            assert!((*a as f64 - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn shapes_without_two_positive_widths_are_refused() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        assert!(LnMlp::new(&[4], true, &mut rng).is_none());
        assert!(LnMlp::new(&[4, 0, 2], true, &mut rng).is_none());
        assert!(LnMlp::from_params(&[2, 2], true, vec![0.0; 5]).is_none());
        assert_eq!(
            LnMlp::new(&[2, 3, 2], true, &mut rng).unwrap().params.len(),
            6 + 3 + 6 + 6 + 2
        );
    }
}
