//! The Q-network of parallel Q-learning (Gallici et al. 2024, "Simplifying Deep Temporal
//! Difference Learning", §4): an MLP whose every hidden layer is Linear → LayerNorm → ReLU, the
//! normalisation being what lets PQN learn without a target network or a replay. Native f32
//! forward and backward over a batch of rows; every buffer lives in a `Workspace`, so a step
//! allocates nothing once the workspace has grown to its batch. Exported in the PyTorch layout
//! (`l{k}.weight` [out, in], `l{k}.bias`, `ln{k}.weight`, `ln{k}.bias`), which `mlp::Mlp` loads
//! for evaluation.

use crate::lstm::{load8, store8};
use rand::RngExt;
use rand_xoshiro::Xoshiro256PlusPlus;
use wide::f32x8;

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
        let Workspace {
            acts,
            xhat,
            inv_std,
            row_a,
            ..
        } = ws;
        acts[0][..b * ni].copy_from_slice(&x[..b * ni]);
        for l in 0..self.n_layers() {
            let L {
                inp,
                out,
                w,
                b: bo,
                norm,
            } = self.at(l);
            let (head, tail) = acts.split_at_mut(l + 1);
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
            if l + 1 == self.n_layers() {
                for zr in z.chunks_exact_mut(out) {
                    for (v, &bb) in zr.iter_mut().zip(bias) {
                        *v += bb;
                    }
                }
            } else if let Some(g) = norm {
                let (gamma, beta) = self.params[g..g + 2 * out].split_at(out);
                bias_norm_relu_rows(
                    z,
                    out,
                    bias,
                    gamma,
                    beta,
                    &mut xhat[l][..b * out],
                    &mut inv_std[l][..b],
                    &mut row_a[..b],
                );
            } else {
                for zr in z.chunks_exact_mut(out) {
                    for (v, &bb) in zr.iter_mut().zip(bias) {
                        *v = (*v + bb).max(0.0);
                    }
                }
            }
        }
    }

    /// Gradient of a loss whose derivative with respect to the outputs of the last `forward`
    /// (of `b` rows) is `d_out` [b x outputs], written to `grad` (the layout of `params`).
    pub fn backward(&self, d_out: &[f32], b: usize, ws: &mut Workspace, grad: &mut [f32]) {
        let nl = self.n_layers();
        let no = self.outputs();
        let Workspace {
            acts,
            delta,
            xhat,
            inv_std,
            row_a,
            row_b,
            ..
        } = ws;
        delta[nl][..b * no].copy_from_slice(&d_out[..b * no]);
        for l in (0..nl).rev() {
            let L {
                inp, out, w, b: bo, ..
            } = self.at(l);
            let xin = &acts[l][..b * inp];
            let (dlo, dhi) = delta.split_at_mut(l + 1);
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
            if let Some(g) = below.norm {
                let n = below.out;
                let (ggam, gbet) = grad[g..g + 2 * n].split_at_mut(n);
                norm_rows_backward(
                    da,
                    xin,
                    n,
                    &xhat[l - 1][..b * n],
                    &inv_std[l - 1][..b],
                    &self.params[g..g + n],
                    ggam,
                    gbet,
                    &mut row_a[..b],
                    &mut row_b[..b],
                );
            } else {
                relu_backward(da, xin);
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

/// Bias, LayerNorm and ReLU of `z`'s rows of `width` in place: z ← max(0, γ·x̂ + β) with
/// x̂ = (z + bias − μ)/√(σ² + ε), x̂ kept in `xhat` and 1/√(σ² + ε) in `inv_std` for the
/// backward pass; `mean` is scratch, one per row. Each row's two passes (μ, then Σ(z − μ)²)
/// run in 8 f32 lanes summed in a fixed order, so the variance never comes from E[z²] − μ²
/// (rows of nearly equal values keep it) and no operation is fused (the bits do not depend on
/// the instruction set). The rows go through each pass together, which lets the CPU overlap
/// their reductions.
#[allow(clippy::too_many_arguments)]
pub fn bias_norm_relu_rows(
    z: &mut [f32],
    width: usize,
    bias: &[f32],
    gamma: &[f32],
    beta: &[f32],
    xhat: &mut [f32],
    inv_std: &mut [f32],
    mean: &mut [f32],
) {
    let n = width;
    let lanes = n - n % 8;
    let inv_n = 1.0 / n as f32;
    for (zr, m) in z.chunks_exact_mut(n).zip(mean.iter_mut()) {
        let mut acc = f32x8::ZERO;
        for o in (0..lanes).step_by(8) {
            let v = load8(zr, o) + load8(bias, o);
            store8(zr, o, v);
            acc += v;
        }
        let mut tail = 0.0f32;
        for k in lanes..n {
            zr[k] += bias[k];
            tail += zr[k];
        }
        *m = (sum8(acc) + tail) * inv_n;
    }
    for ((zr, &m), inv) in z.chunks_exact(n).zip(mean.iter()).zip(inv_std.iter_mut()) {
        let m8 = f32x8::splat(m);
        let mut acc = f32x8::ZERO;
        for o in (0..lanes).step_by(8) {
            let c = load8(zr, o) - m8;
            acc += c * c;
        }
        let tail: f32 = zr[lanes..].iter().map(|&v| (v - m) * (v - m)).sum();
        *inv = (sum8(acc) + tail) * inv_n;
    }
    for inv in inv_std.iter_mut() {
        *inv = 1.0 / (*inv + LAYER_NORM_EPS).sqrt();
    }
    let zero = f32x8::ZERO;
    for (((zr, xr), &m), &inv) in z
        .chunks_exact_mut(n)
        .zip(xhat.chunks_exact_mut(n))
        .zip(mean.iter())
        .zip(inv_std.iter())
    {
        let (m8, i8) = (f32x8::splat(m), f32x8::splat(inv));
        for o in (0..lanes).step_by(8) {
            let xh = (load8(zr, o) - m8) * i8;
            store8(xr, o, xh);
            store8(zr, o, (load8(gamma, o) * xh + load8(beta, o)).max(zero));
        }
        for k in lanes..n {
            let xh = (zr[k] - m) * inv;
            xr[k] = xh;
            zr[k] = (gamma[k] * xh + beta[k]).max(0.0);
        }
    }
}

/// Back through a ReLU: `d[k]` ← 0 where the activation `a[k]` ≤ 0 (`QNet`'s layers, and this
/// network without its LayerNorm; with it, `norm_rows_backward` does the same in registers).
/// Each 8 values are read with a volatile load: from a plain load LLVM folds this select and
/// its store back into a conditional store of zero (`vmaskmovps`), slow on AMD.
pub fn relu_backward(d: &mut [f32], a: &[f32]) {
    let n = d.len().min(a.len());
    let lanes = n - n % 8;
    let zero = f32x8::ZERO;
    for o in (0..lanes).step_by(8) {
        // SAFETY: o + 8 <= lanes <= d.len(), and [f32; 8] has f32's alignment.
        let dv = unsafe { std::ptr::read_volatile(d.as_ptr().add(o) as *const [f32; 8]) };
        let off = load8(a, o).simd_le(zero);
        store8(d, o, off.select(zero, f32x8::from(dv)));
    }
    for k in lanes..n {
        if a[k] <= 0.0 {
            d[k] = 0.0;
        }
    }
}

/// The sum of 8 lanes in one fixed order (wide's `reduce_add` orders them by instruction set).
#[inline(always)]
fn sum8(x: f32x8) -> f32 {
    let a = x.to_array();
    ((a[0] + a[4]) + (a[2] + a[6])) + ((a[1] + a[5]) + (a[3] + a[7]))
}

/// Back through the ReLU and the LayerNorm of each row of `width`: `d` holds ∂L/∂a on entry,
/// the gradient with respect to the ReLU's output `act`, and ∂L/∂z on return. The ReLU passes
/// ∂L/∂y = ∂L/∂a where `act` > 0 and 0 elsewhere, and ∂L/∂z = (1/σ)·(g − mean(g) − x̂·mean(g·x̂))
/// with g = γ·∂L/∂y; γ's and β's gradients are summed over the rows into `ggam` and `gbet`
/// (overwritten). `mean_g` and `mean_gx` are scratch, one per row. In 8 f32 lanes, unfused, as
/// the forward. The ReLU's select is done here, in registers: as a pass of its own over `d`,
/// LLVM turns it into a conditional store (`vmaskmovps`), slow on AMD, which was 72 % of
/// `LnMlp::backward`'s own time.
#[allow(clippy::too_many_arguments)]
pub fn norm_rows_backward(
    d: &mut [f32],
    act: &[f32],
    width: usize,
    xhat: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
    ggam: &mut [f32],
    gbet: &mut [f32],
    mean_g: &mut [f32],
    mean_gx: &mut [f32],
) {
    let n = width;
    let lanes = n - n % 8;
    let inv_n = 1.0 / n as f32;
    ggam.fill(0.0);
    gbet.fill(0.0);
    let zero = f32x8::ZERO;
    for ((((dr, ar), xr), mg), mgx) in d
        .chunks_exact_mut(n)
        .zip(act.chunks_exact(n))
        .zip(xhat.chunks_exact(n))
        .zip(mean_g.iter_mut())
        .zip(mean_gx.iter_mut())
    {
        let (mut sg, mut sgx) = (f32x8::ZERO, f32x8::ZERO);
        for o in (0..lanes).step_by(8) {
            let off = load8(ar, o).simd_le(zero);
            let (dk, xk) = (off.select(zero, load8(dr, o)), load8(xr, o));
            store8(ggam, o, load8(ggam, o) + dk * xk);
            store8(gbet, o, load8(gbet, o) + dk);
            let g = load8(gamma, o) * dk;
            sg += g;
            sgx += g * xk;
            store8(dr, o, g);
        }
        let (mut tg, mut tgx) = (0.0f32, 0.0f32);
        for k in lanes..n {
            let dk = if ar[k] <= 0.0 { 0.0 } else { dr[k] };
            ggam[k] += dk * xr[k];
            gbet[k] += dk;
            let g = gamma[k] * dk;
            tg += g;
            tgx += g * xr[k];
            dr[k] = g;
        }
        *mg = (sum8(sg) + tg) * inv_n;
        *mgx = (sum8(sgx) + tgx) * inv_n;
    }
    for ((((dr, xr), &mg), &mgx), &inv) in d
        .chunks_exact_mut(n)
        .zip(xhat.chunks_exact(n))
        .zip(mean_g.iter())
        .zip(mean_gx.iter())
        .zip(inv_std.iter())
    {
        let (i8, g8, gx8) = (f32x8::splat(inv), f32x8::splat(mg), f32x8::splat(mgx));
        for o in (0..lanes).step_by(8) {
            store8(dr, o, i8 * (load8(dr, o) - g8 - load8(xr, o) * gx8));
        }
        for k in lanes..n {
            dr[k] = inv * (dr[k] - mg - xr[k] * mgx);
        }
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
    /// per-row scratch of the normalisation passes
    row_a: Vec<f32>,
    row_b: Vec<f32>,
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
            self.row_a = vec![0.0; b];
            self.row_b = vec![0.0; b];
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

    /// The 8-lane ReLU backward is the scalar rule `if a <= 0 { d = 0 }` on every element, in
    /// the lanes and in the tail, for zeros of both signs, NaN activations and gradients.
    #[test]
    fn relu_backward_is_the_scalar_select() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let specials = [
            0.0f32,
            -0.0,
            f32::NAN,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1.0,
        ];
        for n in [0usize, 1, 7, 8, 9, 64, 70] {
            let a: Vec<f32> = (0..n)
                .map(|k| match k % 4 {
                    0 => specials[rng.random_range(0..specials.len())],
                    _ => rng.random_range(-1.0..1.0),
                })
                .collect();
            let d: Vec<f32> = (0..n)
                .map(|k| {
                    if k % 5 == 0 {
                        f32::NAN
                    } else {
                        rng.random_range(-3.0..3.0)
                    }
                })
                .collect();
            let mut got = d.clone();
            relu_backward(&mut got, &a);
            for k in 0..n {
                let want = if a[k] <= 0.0 { 0.0 } else { d[k] };
                assert_eq!(
                    got[k].to_bits(),
                    want.to_bits(),
                    "n {n}, element {k}, a {}",
                    a[k]
                );
            }
        }
    }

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
        // Two rows, the second of 11 values (one block of 8 lanes and a tail of 3).
        let first = [3.0f32, 1.0, -2.0, 6.0];
        let mut z = first.to_vec();
        let (mut xhat, mut inv, mut mean) = (vec![0.0; 4], vec![0.0; 1], vec![0.0; 1]);
        bias_norm_relu_rows(
            &mut z, 4, &[0.0; 4], &[1.0; 4], &[0.0; 4], &mut xhat, &mut inv, &mut mean,
        );
        let m: f32 = xhat.iter().sum::<f32>() / 4.0;
        let var: f32 = xhat.iter().map(|v| v * v).sum::<f32>() / 4.0;
        assert!(m.abs() < 1e-6 && (var - 1.0).abs() < 1e-4, "{m} {var}");
        // σ² of [3, 1, -2, 6] is 8.5.
        assert!((inv[0] - 1.0 / (8.5f32 + 1e-5).sqrt()).abs() < 1e-7);
        let relu: Vec<f32> = xhat.iter().map(|v| v.max(0.0)).collect();
        assert_eq!(z, relu);
        // Nearly equal values keep their variance (two passes, not E[z²] − μ²), and a bias
        // shifts nothing but μ.
        let row: Vec<f32> = (0..11).map(|k| 1000.0 + k as f32 * 1e-2).collect();
        let mut z = [row.clone(), row].concat();
        let bias: Vec<f32> = vec![-1000.0; 11];
        let (mut xhat, mut inv, mut mean) = (vec![0.0; 22], vec![0.0; 2], vec![0.0; 2]);
        let (g, b) = (vec![1.0; 11], vec![0.0; 11]);
        bias_norm_relu_rows(&mut z, 11, &bias, &g, &b, &mut xhat, &mut inv, &mut mean);
        // σ² of 0, 0.01, ..., 0.1 is 0.01² · 10; 1/inv is √(σ² + ε)
        let sd = (1e-4f64 * 10.0 + 1e-5).sqrt();
        assert!(
            ((1.0 / inv[0] as f64) - sd).abs() < 1e-4,
            "{}",
            1.0 / inv[0]
        );
        assert_eq!(xhat[..11], xhat[11..]);
        assert!((xhat[10] as f64 - 0.05 / sd).abs() < 2e-2, "{}", xhat[10]);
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
