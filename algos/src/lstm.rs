//! The native recurrent Q-network of the reference's `--recurrent` mode (spec 9.1):
//! LSTM(15 -> 64) -> Dense(64 -> 32, ReLU) -> Dense(32 -> 7), as Flux builds it: Glorot-uniform
//! weights, zero biases but the forget gate's, which is 1; gates in the order input, forget,
//! cell, output. Batched forward over a time-major sequence, backpropagation through time, Adam
//! (the MLP head is a `QNet`). Every buffer lives in the network or its workspace, so an update
//! allocates nothing once the workspace has grown to the batch.

use crate::qnet::{side_by_side, QNet, Workspace as HeadWorkspace};
use faer::{Accum, MatMut, MatRef, Par};
use rand::RngExt;
use rand_xoshiro::Xoshiro256PlusPlus;
use wide::f32x8;

/// Shapes of the recurrent network.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecurrentShape {
    pub inputs: usize,
    /// LSTM width
    pub hidden: usize,
    /// widths of the ReLU layers of the head
    pub dense: Vec<usize>,
    pub outputs: usize,
}

impl Default for RecurrentShape {
    fn default() -> Self {
        RecurrentShape {
            inputs: 15,
            hidden: 64,
            dense: vec![32],
            outputs: 7,
        }
    }
}

/// LSTM parameters, flat: W_x [inputs x 4H] (input-major), W_h [H x 4H], b [4H], then the head.
#[derive(Debug, Clone, PartialEq)]
pub struct RecurrentQNet {
    pub shape: RecurrentShape,
    /// W_x, W_h and b of the LSTM
    pub lstm: Vec<f32>,
    pub head: QNet,
}

/// e^x on N vectors of 8 lanes for the gates: x clamped to [-87, 87], x = n·ln 2 + r, e^r by a
/// degree-6 Taylor polynomial (|r| <= ln 2 / 2: relative error below 2e-7), 2^n built in the
/// exponent bits. Plain multiplies and adds (no fused ones), so the bits are the same on every
/// x86 CPU.
///
/// n = round(x·log₂e) comes from adding 1.5·2²³, which leaves n in the low mantissa bits of the
/// sum (round half to even, exact for |n| < 2²²), so neither a rounding instruction nor a
/// float-to-int conversion is needed: `wide`'s `round` and `round_int` are a dozen instructions
/// each with their NaN and range handling, and were a third of this function.
///
/// The N vectors go through each stage together, so their independent dependency chains are
/// interleaved in the instruction stream: one e^x is a chain about 15 operations deep, and a
/// core that splits 256-bit operations in two (Zen 1) sees too little of the next chain to
/// overlap them when they come one after the other. The bits of each value are those of N = 1.
#[inline(always)]
fn exp_lanes<const N: usize>(x: [f32x8; N]) -> [f32x8; N] {
    const MAGIC: f32 = 12_582_912.0;
    let k = f32x8::splat;
    let x = x.map(|v| v.fast_max(k(-87.0)).fast_min(k(87.0)));
    let t = x.map(|v| v * k(std::f32::consts::LOG2_E) + k(MAGIC));
    let r: [f32x8; N] = std::array::from_fn(|q| {
        let n = t[q] - k(MAGIC);
        x[q] - n * k(0.693_359_4) - n * k(-2.121_944_4e-4)
    });
    // The polynomial by Estrin's scheme: its dependency chain is four operations deep instead of
    // Horner's twelve.
    let r2 = r.map(|v| v * v);
    let p: [f32x8; N] = std::array::from_fn(|q| {
        let (r, r2) = (r[q], r2[q]);
        let lo = (k(1.0) + r) + r2 * (k(0.5) + r * k(1.0 / 6.0));
        let hi = (k(1.0 / 24.0) + r * k(1.0 / 120.0)) + r2 * k(1.0 / 720.0);
        lo + (r2 * r2) * hi
    });
    // The bits of t are those of 1.5·2²³ plus n; shifted by 23 only n survives (mod 2³²).
    std::array::from_fn(|q| {
        let bits = (wide::bytemuck::cast::<f32x8, wide::i32x8>(t[q]) << 23)
            + wide::i32x8::splat(127 << 23);
        p[q] * wide::bytemuck::cast::<wide::i32x8, f32x8>(bits)
    })
}

/// e^x on 8 lanes.
#[inline]
fn exp8(x: f32x8) -> f32x8 {
    exp_lanes([x])[0]
}

/// The logistic function of x given e^-x.
#[inline(always)]
fn logistic_of_exp(e: f32x8) -> f32x8 {
    f32x8::ONE / (f32x8::ONE + e)
}

/// The logistic function on 8 lanes.
#[inline]
fn sigmoid8(x: f32x8) -> f32x8 {
    logistic_of_exp(exp8(-x))
}

/// tanh on 8 lanes, as 2·σ(2x) − 1 (absolute error below 3e-7).
#[inline]
fn tanh8(x: f32x8) -> f32x8 {
    f32x8::splat(2.0) * sigmoid8(x + x) - f32x8::ONE
}

/// The 8 values of `v` from `o`.
#[inline(always)]
pub(crate) fn load8(v: &[f32], o: usize) -> f32x8 {
    f32x8::from(<[f32; 8]>::try_from(&v[o..o + 8]).expect("8 lanes"))
}

/// Write `x` to the 8 values of `v` from `o`.
#[inline(always)]
pub(crate) fn store8(v: &mut [f32], o: usize, x: f32x8) {
    v[o..o + 8].copy_from_slice(&x.to_array());
}

/// `f` over `v` in blocks of 8 lanes; a short tail is padded, so every value goes through the
/// same lane arithmetic wherever it sits (results do not depend on the widths).
#[inline]
fn map8(v: &mut [f32], f: impl Fn(f32x8) -> f32x8) {
    let mut blocks = v.chunks_exact_mut(8);
    for b in &mut blocks {
        let x = f32x8::from(<[f32; 8]>::try_from(&*b).expect("8 lanes"));
        b.copy_from_slice(&f(x).to_array());
    }
    let tail = blocks.into_remainder();
    if !tail.is_empty() {
        let mut pad = [0.0f32; 8];
        pad[..tail.len()].copy_from_slice(tail);
        let y = f(f32x8::from(pad)).to_array();
        tail.copy_from_slice(&y[..tail.len()]);
    }
}

/// The reference activation of one gate value (the lane arithmetic of `map8`, one value).
pub fn gate_activation(v: f32, cell_gate: bool) -> f32 {
    let x = f32x8::splat(v);
    (if cell_gate { tanh8(x) } else { sigmoid8(x) }).to_array()[0]
}

/// One row of one LSTM step: the gate pre-activations `z` [4H] (replaced by the activations,
/// which the backward pass reads), the previous cell, and the new cell, tanh(cell) and output.
struct CellRow<'a> {
    z: &'a mut [f32],
    c_prev: &'a [f32],
    c: &'a mut [f32],
    tanh_c: &'a mut [f32],
    h: &'a mut [f32],
}

/// The cell gate by gate, for any width: z += b; i, f, o logistic and g tanh over each gate's
/// block; c = f·c_prev + i·g; h = o·tanh(c).
fn cell_by_gate(r: CellRow<'_>, bias: &[f32]) {
    let hd = r.c.len();
    for (zk, &bk) in r.z.iter_mut().zip(bias) {
        *zk += bk;
    }
    map8(&mut r.z[..2 * hd], sigmoid8);
    map8(&mut r.z[2 * hd..3 * hd], tanh8);
    map8(&mut r.z[3 * hd..], sigmoid8);
    for j in 0..hd {
        r.c[j] = r.z[hd + j] * r.c_prev[j] + r.z[j] * r.z[2 * hd + j];
    }
    r.tanh_c.copy_from_slice(r.c);
    map8(r.tanh_c, tanh8);
    for j in 0..hd {
        r.h[j] = r.z[3 * hd + j] * r.tanh_c[j];
    }
}

/// `cell_by_gate` for widths that are a multiple of 8, in two passes of 8 lanes: the same
/// operations in the same order on every value, so the same bits. The first pass takes the
/// four gates of 8 units through one interleaved `exp_lanes` and builds the cell; the second
/// takes tanh of the cell. The gate-by-gate passes were a quarter of a DRQN update; this is
/// 1.4x faster than one pass with the five activations one after the other (14.0 against
/// 19.4 µs for a step of 32 rows; docs/benchmarks.md, "DRQN (recurrent) update").
fn cell_fused(r: CellRow<'_>, bias: &[f32]) {
    let hd = r.c.len();
    let (one, two) = (f32x8::ONE, f32x8::splat(2.0));
    for j in (0..hd).step_by(8) {
        let [zi, zf, zg, zo] =
            std::array::from_fn(|q| load8(r.z, q * hd + j) + load8(bias, q * hd + j));
        // i, f, o = σ(z) = 1 / (1 + e^-z) and g = tanh(z) = 2σ(2z) - 1, as `sigmoid8`, `tanh8`.
        let [ei, ef, eg, eo] = exp_lanes([-zi, -zf, -(zg + zg), -zo]);
        let (i, f, o) = (
            logistic_of_exp(ei),
            logistic_of_exp(ef),
            logistic_of_exp(eo),
        );
        let g = two * logistic_of_exp(eg) - one;
        store8(r.z, j, i);
        store8(r.z, hd + j, f);
        store8(r.z, 2 * hd + j, g);
        store8(r.z, 3 * hd + j, o);
        store8(r.c, j, f * load8(r.c_prev, j) + i * g);
    }
    for j in (0..hd).step_by(8) {
        let tc = tanh8(load8(r.c, j));
        store8(r.tanh_c, j, tc);
        store8(r.h, j, load8(r.z, 3 * hd + j) * tc);
    }
}

fn matmul(out: MatMut<'_, f32>, accum: Accum, a: MatRef<'_, f32>, b: MatRef<'_, f32>) {
    faer::linalg::matmul::matmul(out, accum, a, b, 1.0f32, Par::Seq);
}

/// One unit of one step of BPTT, on a value or on 8 lanes: the gate activations, tanh(c), the
/// previous cell, and the gradients arriving at h and at c.
struct CellGrad<F> {
    i: F,
    f: F,
    g: F,
    o: F,
    tanh_c: F,
    c_prev: F,
    dh: F,
    dc: F,
}

impl<F> CellGrad<F>
where
    F: Copy + std::ops::Add<Output = F> + std::ops::Sub<Output = F> + std::ops::Mul<Output = F>,
{
    /// The gradients of the gate pre-activations (i, f, g, o) and of the previous cell.
    #[inline(always)]
    fn backward(&self, one: F) -> ([F; 4], F) {
        let (i, f, g, o, th) = (self.i, self.f, self.g, self.o, self.tanh_c);
        let dc = self.dh * o * (one - th * th) + self.dc;
        let dz = [
            dc * g * i * (one - i),
            dc * self.c_prev * f * (one - f),
            dc * i * (one - g * g),
            self.dh * th * o * (one - o),
        ];
        (dz, dc * f)
    }
}

/// What BPTT reads, all steps: gate activations, tanh(cell), previous cells and the gradient
/// arriving from the head ([t x b x 4H] or [t x b x H]), and W_hᵀ [4H x H].
#[derive(Clone, Copy)]
struct BpttInputs<'a> {
    h: usize,
    b: usize,
    z: &'a [f32],
    tanh_c: &'a [f32],
    c_prev: &'a [f32],
    dh_out: &'a [f32],
    wh_t: &'a [f32],
    /// [t x b] episode starts (empty: none): no gradient crosses into the step before one
    resets: &'a [bool],
}

impl BpttInputs<'_> {
    /// BPTT of the batch rows `r0..r0 + dc.len() / H`, last step first: their gate gradients
    /// into `dz`, the cell gradient carried back in `dc` and dh_{s-1} = dZ_s·W_hᵀ in `dh`
    /// (both start at zero).
    fn bptt(&self, r0: usize, mut dz: StepRows<'_>, dh: &mut [f32], dc: &mut [f32]) {
        let (h, b) = (self.h, self.b);
        let (g4, n) = (4 * h, dc.len() / h);
        if n == 0 {
            return;
        }
        for s in (0..dz.steps).rev() {
            let dzs = dz.step(s);
            for r in 0..n {
                let row = s * b + r0 + r;
                let zr = &self.z[row * g4..(row + 1) * g4];
                let dzr = &mut dzs[r * g4..(r + 1) * g4];
                let (rh, gh) = (r * h, row * h);
                // Units 8 at a time, then one at a time: the same expression either way.
                let lanes = h - h % 8;
                for j in (0..lanes).step_by(8) {
                    let cell = CellGrad {
                        i: load8(zr, j),
                        f: load8(zr, h + j),
                        g: load8(zr, 2 * h + j),
                        o: load8(zr, 3 * h + j),
                        tanh_c: load8(self.tanh_c, gh + j),
                        c_prev: load8(self.c_prev, gh + j),
                        dh: load8(self.dh_out, gh + j) + load8(dh, rh + j),
                        dc: load8(dc, rh + j),
                    };
                    let (dzi, dc_next) = cell.backward(f32x8::ONE);
                    for (q, &v) in dzi.iter().enumerate() {
                        store8(dzr, q * h + j, v);
                    }
                    store8(dc, rh + j, dc_next);
                }
                for j in lanes..h {
                    let cell = CellGrad {
                        i: zr[j],
                        f: zr[h + j],
                        g: zr[2 * h + j],
                        o: zr[3 * h + j],
                        tanh_c: self.tanh_c[gh + j],
                        c_prev: self.c_prev[gh + j],
                        dh: self.dh_out[gh + j] + dh[rh + j],
                        dc: dc[rh + j],
                    };
                    let (dzi, dc_next) = cell.backward(1.0);
                    for (q, v) in dzi.iter().enumerate() {
                        dzr[q * h + j] = *v;
                    }
                    dc[rh + j] = dc_next;
                }
            }
            // dh_{-1} would only feed the initial state, which gets no gradient.
            if s > 0 {
                matmul(
                    MatMut::from_row_major_slice_mut(dh, n, h),
                    Accum::Replace,
                    MatRef::from_row_major_slice(dzs, n, g4),
                    MatRef::from_row_major_slice(self.wh_t, g4, h),
                );
            }
            // A row whose episode started at step s entered it from a zeroed state: nothing
            // flows back into step s - 1.
            if !self.resets.is_empty() {
                for r in 0..n {
                    if self.resets[s * b + r0 + r] {
                        dh[r * h..(r + 1) * h].fill(0.0);
                        dc[r * h..(r + 1) * h].fill(0.0);
                    }
                }
            }
        }
    }
}

/// One side of a buffer of `steps` blocks of `stride` values, each block cut at `cut`: the
/// part before the cut of every block, or the part after it. The two sides of one buffer are
/// disjoint, so two threads can each own one (the two halves of a batch through time).
struct StepRows<'a> {
    ptr: *mut f32,
    steps: usize,
    stride: usize,
    /// offset and length of this side within each block
    start: usize,
    len: usize,
    _buffer: std::marker::PhantomData<&'a mut [f32]>,
}

// SAFETY: a `StepRows` is the only access to its side of the buffer while the `&mut` borrow
// it came from lives (see `split`), as a `&mut [f32]` would be.
unsafe impl Send for StepRows<'_> {}

impl<'a> StepRows<'a> {
    /// The two sides of `buf` (`steps` x `stride` values) cut at `cut` within each block.
    fn split(buf: &'a mut [f32], steps: usize, stride: usize, cut: usize) -> (Self, Self) {
        assert!(cut <= stride && buf.len() >= steps * stride);
        let ptr = buf.as_mut_ptr();
        let side = |start, len| StepRows {
            ptr,
            steps,
            stride,
            start,
            len,
            _buffer: std::marker::PhantomData,
        };
        (side(0, cut), side(cut, stride - cut))
    }

    /// This side of block `s`.
    fn step(&mut self, s: usize) -> &mut [f32] {
        assert!(s < self.steps);
        // SAFETY: in bounds (asserted above and in `split`); the two sides of a block never
        // overlap, and `&mut self` keeps this side's blocks from being borrowed twice.
        unsafe {
            std::slice::from_raw_parts_mut(self.ptr.add(s * self.stride + self.start), self.len)
        }
    }
}

impl RecurrentQNet {
    pub fn new(shape: &RecurrentShape, rng: &mut Xoshiro256PlusPlus) -> Self {
        let (i, h) = (shape.inputs, shape.hidden);
        assert!(
            i > 0 && h > 0 && shape.outputs > 0,
            "positive widths needed"
        );
        // Flux's LSTMCell: each of W_x (4H x in) and W_h (4H x H) Glorot-uniform as a whole.
        let ax = (6.0 / (i + 4 * h) as f32).sqrt();
        let ah = (6.0 / (h + 4 * h) as f32).sqrt();
        let mut lstm: Vec<f32> = (0..i * 4 * h).map(|_| rng.random_range(-ax..ax)).collect();
        lstm.extend((0..h * 4 * h).map(|_| rng.random_range(-ah..ah)));
        lstm.extend((0..4 * h).map(|k| if (h..2 * h).contains(&k) { 1.0 } else { 0.0 }));
        let mut sizes = vec![h];
        sizes.extend(&shape.dense);
        sizes.push(shape.outputs);
        RecurrentQNet {
            shape: shape.clone(),
            lstm,
            head: QNet::new(&sizes, rng),
        }
    }

    /// A network from explicit LSTM and head parameters.
    pub fn from_params(shape: &RecurrentShape, lstm: Vec<f32>, head: Vec<f32>) -> Option<Self> {
        let (i, h) = (shape.inputs, shape.hidden);
        let mut sizes = vec![h];
        sizes.extend(&shape.dense);
        sizes.push(shape.outputs);
        (lstm.len() == (i + h + 1) * 4 * h).then_some(())?;
        Some(RecurrentQNet {
            shape: shape.clone(),
            lstm,
            head: QNet::from_params(&sizes, head)?,
        })
    }

    pub fn n_params(&self) -> usize {
        self.lstm.len() + self.head.params.len()
    }

    fn split(&self) -> (&[f32], &[f32], &[f32]) {
        let (i, h) = (self.shape.inputs, self.shape.hidden);
        let (wx, rest) = self.lstm.split_at(i * 4 * h);
        let (wh, b) = rest.split_at(h * 4 * h);
        (wx, wh, b)
    }

    /// Unroll over `t` steps of a batch of `b` sequences: `x` is time-major [t x b x inputs],
    /// the initial state `h0`, `c0` [b x H]. Q-values go to `ws.q()` [t x b x outputs] and the
    /// final state to `ws.state(t)`.
    pub fn forward(
        &self,
        x: &[f32],
        t: usize,
        b: usize,
        h0: &[f32],
        c0: &[f32],
        ws: &mut Workspace,
    ) {
        ws.resets.clear();
        self.unroll(x, t, b, h0, c0, None, ws);
    }

    /// `forward` over sequences that hold episode boundaries: where `resets[s·b + r]` is set,
    /// row r's state is zeroed before step s (a new episode starts there), and `backward`
    /// carries no gradient across that step. Recurrent PQN unrolls its rollouts this way.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_with_resets(
        &self,
        x: &[f32],
        t: usize,
        b: usize,
        h0: &[f32],
        c0: &[f32],
        resets: &[bool],
        ws: &mut Workspace,
    ) {
        assert_eq!(resets.len(), t * b, "one reset flag per step and row");
        ws.resets.clear();
        ws.resets.extend_from_slice(resets);
        self.unroll(x, t, b, h0, c0, None, ws);
    }

    /// Warm the state over a burn-in prefix without the head: row r's sequence begins at step
    /// `starts[r]` (earlier steps are padding, during which its state stays `h0`, `c0`). The
    /// final state goes to `ws.state(t)`.
    #[allow(clippy::too_many_arguments)]
    pub fn warm(
        &self,
        x: &[f32],
        t: usize,
        b: usize,
        starts: &[usize],
        h0: &[f32],
        c0: &[f32],
        ws: &mut Workspace,
    ) {
        ws.resets.clear();
        self.unroll(x, t, b, h0, c0, Some(starts), ws);
    }

    #[allow(clippy::too_many_arguments)]
    fn unroll(
        &self,
        x: &[f32],
        t: usize,
        b: usize,
        h0: &[f32],
        c0: &[f32],
        starts: Option<&[usize]>,
        ws: &mut Workspace,
    ) {
        let (ni, h) = (self.shape.inputs, self.shape.hidden);
        let g4 = 4 * h;
        ws.ensure(&self.shape, t, b);
        let (wx, wh, bias) = self.split();
        ws.x[..t * b * ni].copy_from_slice(&x[..t * b * ni]);
        ws.h[..b * h].copy_from_slice(&h0[..b * h]);
        ws.c[..b * h].copy_from_slice(&c0[..b * h]);
        // The input part of every gate for all steps at once: Z = X·W_x.
        matmul(
            MatMut::from_row_major_slice_mut(&mut ws.gates[..t * b * g4], t * b, g4),
            Accum::Replace,
            MatRef::from_row_major_slice(&ws.x[..t * b * ni], t * b, ni),
            MatRef::from_row_major_slice(wx, ni, g4),
        );
        let with_resets = !ws.resets.is_empty();
        if with_resets && ws.h_in.len() < t * b * h {
            ws.h_in.resize(t * b * h, 0.0);
        }
        for s in 0..t {
            let (hprev, hnext) = ws.h[s * b * h..(s + 2) * b * h].split_at_mut(b * h);
            let z = &mut ws.gates[s * b * g4..(s + 1) * b * g4];
            // With episode boundaries, the state entering step s is h_{s-1} with the rows of a
            // new episode zeroed; it is kept for dW_h. h_{s-1} itself stays, since the head
            // read it as step s-1's output.
            let hin: &[f32] = if with_resets {
                let hin = &mut ws.h_in[s * b * h..(s + 1) * b * h];
                hin.copy_from_slice(hprev);
                for r in 0..b {
                    if ws.resets[s * b + r] {
                        hin[r * h..(r + 1) * h].fill(0.0);
                        ws.c[(s * b + r) * h..(s * b + r + 1) * h].fill(0.0);
                    }
                }
                hin
            } else {
                hprev
            };
            matmul(
                MatMut::from_row_major_slice_mut(z, b, g4),
                Accum::Add,
                MatRef::from_row_major_slice(hin, b, h),
                MatRef::from_row_major_slice(wh, h, g4),
            );
            let (cprev, cnext) = ws.c[s * b * h..(s + 2) * b * h].split_at_mut(b * h);
            let tc = &mut ws.tanh_c[s * b * h..(s + 1) * b * h];
            for r in 0..b {
                let rows = CellRow {
                    z: &mut z[r * g4..(r + 1) * g4],
                    c_prev: &cprev[r * h..(r + 1) * h],
                    c: &mut cnext[r * h..(r + 1) * h],
                    tanh_c: &mut tc[r * h..(r + 1) * h],
                    h: &mut hnext[r * h..(r + 1) * h],
                };
                if h % 8 == 0 {
                    cell_fused(rows, bias);
                } else {
                    cell_by_gate(rows, bias);
                }
                if starts.is_some_and(|st| st[r] > s) {
                    hnext[r * h..(r + 1) * h].copy_from_slice(&h0[r * h..(r + 1) * h]);
                    cnext[r * h..(r + 1) * h].copy_from_slice(&c0[r * h..(r + 1) * h]);
                }
            }
        }
        if starts.is_none() {
            self.head
                .forward(&ws.h[b * h..(t + 1) * b * h], t * b, &mut ws.head);
        }
    }

    /// Gradient of a loss whose derivative with respect to the Q-values of the first `steps`
    /// steps of the last `forward` is `d_q` [steps x b x outputs] (the loss does not depend on
    /// later steps: a Double-Q target reads the last step's Q-values but takes no gradient
    /// through them), through time to the initial state (which gets no gradient). `grad` has
    /// the layout of `lstm` followed by the head's parameters.
    ///
    /// The batch's sequences are independent through time, so BPTT runs on two halves of the
    /// batch, and each weight gradient on two halves of its columns; with `threads` > 1 the
    /// halves run side by side. The split is the same for any `threads`, so the gradient's
    /// bits do not depend on it.
    pub fn backward(
        &self,
        d_q: &[f32],
        steps: usize,
        ws: &mut Workspace,
        grad: &mut [f32],
        threads: usize,
    ) {
        assert!(
            steps <= ws.t,
            "{steps} steps of gradient after a {}-step forward",
            ws.t
        );
        let (t, b) = (steps, ws.b);
        let (ni, h) = (self.shape.inputs, self.shape.hidden);
        let g4 = 4 * h;
        let (_, wh, _) = self.split();
        let (glstm, ghead) = grad.split_at_mut(self.lstm.len());
        self.head.backward_to_input(
            &d_q[..t * b * self.shape.outputs],
            t * b,
            &mut ws.head,
            ghead,
            &mut ws.dh_out[..t * b * h],
            threads,
        );
        ws.dh_next[..b * h].fill(0.0);
        ws.dc_next[..b * h].fill(0.0);
        // W_hᵀ stored row-major: faer's product with it is 1.2x faster than with a transposed
        // view of W_h at these sizes, with the same bits.
        for (k, col) in ws.wh_t.chunks_exact_mut(h).enumerate() {
            for (j, v) in col.iter_mut().enumerate() {
                *v = wh[j * g4 + k];
            }
        }
        let half = b / 2;
        let with_resets = !ws.resets.is_empty();
        let steps = BpttInputs {
            h,
            b,
            z: &ws.gates[..t * b * g4],
            tanh_c: &ws.tanh_c[..t * b * h],
            c_prev: &ws.c[..t * b * h],
            dh_out: &ws.dh_out[..t * b * h],
            wh_t: &ws.wh_t,
            resets: if with_resets {
                &ws.resets[..t * b]
            } else {
                &[]
            },
        };
        let (dz_lo, dz_hi) = StepRows::split(&mut ws.dz[..t * b * g4], t, b * g4, half * g4);
        let (dh_lo, dh_hi) = ws.dh_next[..b * h].split_at_mut(half * h);
        let (dc_lo, dc_hi) = ws.dc_next[..b * h].split_at_mut(half * h);
        side_by_side(
            threads,
            move || steps.bptt(0, dz_lo, dh_lo, dc_lo),
            move || steps.bptt(half, dz_hi, dh_hi, dc_hi),
        );
        let (gwx, rest) = glstm.split_at_mut(ni * g4);
        let (gwh, gb) = rest.split_at_mut(h * g4);
        let dz = MatRef::from_row_major_slice(&ws.dz[..t * b * g4], t * b, g4);
        let x = MatRef::from_row_major_slice(&ws.x[..t * b * ni], t * b, ni).transpose();
        let h_prev = if with_resets { &ws.h_in } else { &ws.h };
        let hp = MatRef::from_row_major_slice(&h_prev[..t * b * h], t * b, h).transpose();
        // dW_x = Xᵀ·dZ, dW_h = H_prevᵀ·dZ over all steps at once and db = Σ dZ, each in two
        // column halves.
        let (dz_l, dz_r) = dz.split_at_col(g4 / 2);
        let (wx_l, wx_r) = MatMut::from_row_major_slice_mut(gwx, ni, g4).split_at_col_mut(g4 / 2);
        let (wh_l, wh_r) = MatMut::from_row_major_slice_mut(gwh, h, g4).split_at_col_mut(g4 / 2);
        let (gb_l, gb_r) = gb.split_at_mut(g4 / 2);
        let dz_rows = &ws.dz[..t * b * g4];
        let columns = move |gwx, gwh, dz, gb: &mut [f32], c0: usize| {
            matmul(gwx, Accum::Replace, x, dz);
            matmul(gwh, Accum::Replace, hp, dz);
            gb.fill(0.0);
            for row in dz_rows.chunks_exact(g4) {
                for (g, &d) in gb.iter_mut().zip(&row[c0..]) {
                    *g += d;
                }
            }
        };
        side_by_side(
            threads,
            move || columns(wx_l, wh_l, dz_l, gb_l, 0),
            move || columns(wx_r, wh_r, dz_r, gb_r, g4 / 2),
        );
    }

    /// The network as safetensors: `lstm.weight_ih` [4H, in], `lstm.weight_hh` [4H, H],
    /// `lstm.bias` [4H] (PyTorch's layout and gate order i, f, g, o, one bias), then the head as
    /// `l1.*`, `l2.*`, ... like the MLP.
    pub fn to_safetensors(&self) -> Vec<u8> {
        let (ni, h) = (self.shape.inputs, self.shape.hidden);
        let g4 = 4 * h;
        let (wx, wh, b) = self.split();
        let torch = |w: &[f32], inp: usize| -> Vec<f32> {
            (0..g4)
                .flat_map(|o| (0..inp).map(move |i| w[i * g4 + o]))
                .collect()
        };
        let mut tensors = crate::checkpoint::Tensors::new();
        tensors.insert("lstm.weight_ih".into(), (vec![g4, ni], torch(wx, ni)));
        tensors.insert("lstm.weight_hh".into(), (vec![g4, h], torch(wh, h)));
        tensors.insert("lstm.bias".into(), (vec![g4], b.to_vec()));
        for l in 0..self.head.n_layers() {
            let (w, bias) = self.head.layer(l);
            let (inp, out) = (self.head.sizes[l], self.head.sizes[l + 1]);
            let wt: Vec<f32> = (0..out)
                .flat_map(|o| (0..inp).map(move |i| w[i * out + o]))
                .collect();
            tensors.insert(format!("l{}.weight", l + 1), (vec![out, inp], wt));
            tensors.insert(format!("l{}.bias", l + 1), (vec![out], bias.to_vec()));
        }
        crate::checkpoint::to_safetensors(&tensors)
    }

    /// Load the layout `to_safetensors` writes; the shapes come from the tensors.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, String> {
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
        let get = |name: &str| -> Result<(Vec<usize>, Vec<f32>), String> {
            let v = st.tensor(name).map_err(|_| format!("no tensor `{name}`"))?;
            if v.dtype() != safetensors::Dtype::F32 {
                return Err(format!("`{name}` is not float32"));
            }
            let data = v
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            Ok((v.shape().to_vec(), data))
        };
        let (sx, wx) = get("lstm.weight_ih")?;
        let (sh, wh) = get("lstm.weight_hh")?;
        let (sb, b) = get("lstm.bias")?;
        if sx.len() != 2 || sh.len() != 2 || sx[0] % 4 != 0 {
            return Err("lstm weights must be [4H, in] and [4H, H]".into());
        }
        let (g4, ni) = (sx[0], sx[1]);
        let h = g4 / 4;
        if sh != [g4, h] || sb != [g4] {
            return Err(format!(
                "lstm shapes {sx:?}, {sh:?}, {sb:?} do not fit together"
            ));
        }
        let ours = |w: &[f32], inp: usize| -> Vec<f32> {
            (0..inp)
                .flat_map(|i| (0..g4).map(move |o| w[o * inp + i]))
                .collect()
        };
        let mut lstm = ours(&wx, ni);
        lstm.extend(ours(&wh, h));
        lstm.extend(b);
        let mut head = Vec::new();
        let mut sizes = vec![h];
        for l in 1.. {
            let Ok((sw, w)) = get(&format!("l{l}.weight")) else {
                break;
            };
            let (_, bias) = get(&format!("l{l}.bias"))?;
            if sw.len() != 2 || sw[1] != *sizes.last().unwrap() || bias.len() != sw[0] {
                return Err(format!("layer l{l}: shape {sw:?} does not follow"));
            }
            let (out, inp) = (sw[0], sw[1]);
            let w = &w;
            head.extend((0..inp).flat_map(|i| (0..out).map(move |o| w[o * inp + i])));
            head.extend(bias);
            sizes.push(out);
        }
        if sizes.len() < 2 {
            return Err("no head layers l1.*".into());
        }
        let shape = RecurrentShape {
            inputs: ni,
            hidden: h,
            dense: sizes[1..sizes.len() - 1].to_vec(),
            outputs: *sizes.last().unwrap(),
        };
        RecurrentQNet::from_params(&shape, lstm, head).ok_or_else(|| "inconsistent sizes".into())
    }

    /// Does this safetensors file hold a recurrent network?
    pub fn is_recurrent(bytes: &[u8]) -> bool {
        safetensors::SafeTensors::deserialize(bytes)
            .map(|st| st.tensor("lstm.weight_ih").is_ok())
            .unwrap_or(false)
    }
}

/// Activations of an unroll, reused across calls.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    t: usize,
    b: usize,
    cap: (usize, usize),
    x: Vec<f32>,
    /// post-activation gates per step [t x b x 4H]
    gates: Vec<f32>,
    /// states h_0..h_t and c_0..c_t [(t + 1) x b x H]
    h: Vec<f32>,
    c: Vec<f32>,
    tanh_c: Vec<f32>,
    dz: Vec<f32>,
    dh_out: Vec<f32>,
    dh_next: Vec<f32>,
    dc_next: Vec<f32>,
    /// W_hᵀ [4H x H] for BPTT
    wh_t: Vec<f32>,
    head: HeadWorkspace,
    /// episode starts of the last `forward_with_resets` [t x b] (empty: none)
    resets: Vec<bool>,
    /// the states that entered each step with the resets applied [t x b x H]
    h_in: Vec<f32>,
}

impl Workspace {
    fn ensure(&mut self, shape: &RecurrentShape, t: usize, b: usize) {
        self.t = t;
        self.b = b;
        if self.cap.0 >= t && self.cap.1 >= b && self.x.len() >= t * b * shape.inputs {
            return;
        }
        let (t, b) = (t.max(self.cap.0), b.max(self.cap.1));
        let (ni, h) = (shape.inputs, shape.hidden);
        self.cap = (t, b);
        self.x = vec![0.0; t * b * ni];
        self.gates = vec![0.0; t * b * 4 * h];
        self.h = vec![0.0; (t + 1) * b * h];
        self.c = vec![0.0; (t + 1) * b * h];
        self.tanh_c = vec![0.0; t * b * h];
        self.dz = vec![0.0; t * b * 4 * h];
        self.dh_out = vec![0.0; t * b * h];
        self.dh_next = vec![0.0; b * h];
        self.dc_next = vec![0.0; b * h];
        self.wh_t = vec![0.0; 4 * h * h];
    }

    /// Q-values of the last forward, [t x b x outputs].
    pub fn q(&self) -> &[f32] {
        self.head.output(self.t * self.b)
    }

    /// (h, c) [b x H] after step `s` of the last forward (`s` = 0: the initial state).
    pub fn state(&self, s: usize, hidden: usize) -> (&[f32], &[f32]) {
        let n = self.b * hidden;
        (&self.h[s * n..(s + 1) * n], &self.c[s * n..(s + 1) * n])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn small() -> (RecurrentQNet, Xoshiro256PlusPlus) {
        small_with(5)
    }

    fn small_with(hidden: usize) -> (RecurrentQNet, Xoshiro256PlusPlus) {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let shape = RecurrentShape {
            inputs: 3,
            hidden,
            dense: vec![4],
            outputs: 2,
        };
        let mut net = RecurrentQNet::new(&shape, &mut rng);
        // Non-trivial biases, so every gate's path is exercised.
        for v in net.lstm.iter_mut().rev().take(20) {
            *v += rng.random_range(-0.5..0.5);
        }
        (net, rng)
    }

    /// `forward`, or `forward_with_resets` when `resets` is not empty.
    fn unroll(
        net: &RecurrentQNet,
        x: &[f32],
        t: usize,
        b: usize,
        s0: &[f32],
        resets: &[bool],
        ws: &mut Workspace,
    ) {
        if resets.is_empty() {
            net.forward(x, t, b, s0, s0, ws);
        } else {
            net.forward_with_resets(x, t, b, s0, s0, resets, ws);
        }
    }

    #[test]
    fn bptt_gradients_match_finite_differences() {
        // 5 units: one at a time; 9: a block of 8 lanes and one more (the gate-by-gate cell);
        // 16: blocks only (the fused cell).
        for hidden in [5, 9, 16] {
            bptt_matches_finite_differences(hidden, &[]);
        }
    }

    #[test]
    fn bptt_gradients_with_episode_starts_match_finite_differences() {
        // Rows 0 and 2 start new episodes at steps 2 and 4 (row 1 at none, row 0 at step 0
        // too): the gradient stops there.
        let (t, b) = (6, 3);
        let mut resets = vec![false; t * b];
        for (s, r) in [(0, 0), (2, 0), (4, 2)] {
            resets[s * b + r] = true;
        }
        for hidden in [5, 16] {
            bptt_matches_finite_differences(hidden, &resets);
        }
    }

    #[test]
    fn an_episode_start_inside_a_sequence_equals_a_new_sequence_from_zero() {
        let (net, mut rng) = small_with(9);
        let (t, b, h) = (5, 2, 9);
        let x: Vec<f32> = (0..t * b * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let s0 = vec![0.3; b * h];
        let mut resets = vec![false; t * b];
        resets[3 * b + 1] = true;
        let mut ws = Workspace::default();
        net.forward_with_resets(&x, t, b, &s0, &s0, &resets, &mut ws);
        let q = ws.q().to_vec();
        // Row 1 from step 3 on, alone and from a zero state.
        let tail: Vec<f32> = (3..t)
            .flat_map(|s| x[(s * b + 1) * 3..(s * b + 2) * 3].to_vec())
            .collect();
        let mut alone = Workspace::default();
        net.forward(&tail, t - 3, 1, &[0.0; 9], &[0.0; 9], &mut alone);
        for s in 3..t {
            assert_eq!(
                &q[(s * b + 1) * 2..(s * b + 2) * 2],
                &alone.q()[(s - 3) * 2..(s - 2) * 2],
                "step {s}"
            );
        }
        // Before the reset, and in row 0 throughout, it is the plain unroll.
        let mut plain = Workspace::default();
        net.forward(&x, t, b, &s0, &s0, &mut plain);
        for s in 0..t {
            assert_eq!(
                &q[s * b * 2..(s * b + 1) * 2],
                &plain.q()[s * b * 2..(s * b + 1) * 2]
            );
        }
        assert_eq!(
            &q[(2 * b + 1) * 2..(2 * b + 2) * 2],
            &plain.q()[(2 * b + 1) * 2..(2 * b + 2) * 2]
        );
    }

    /// The network's squared-error loss against `target` in f64, written out from the model's
    /// definition (PyTorch's LSTM cell, gates i, f, g, o; the state zeroed where `resets` says
    /// an episode starts; the head as the f64 evaluation network of its exported file), with
    /// exact logistic and tanh: the reference the f32 BPTT is checked against.
    fn loss_f64(
        net: &RecurrentQNet,
        x: &[f32],
        t: usize,
        b: usize,
        s0: f32,
        target: &[f64],
        resets: &[bool],
    ) -> f64 {
        let (ni, h) = (net.shape.inputs, net.shape.hidden);
        let g4 = 4 * h;
        let (wx, wh, bias) = net.split();
        let head = crate::mlp::Mlp::from_safetensors(&net.head.to_safetensors()).unwrap();
        let no = net.shape.outputs;
        let sigmoid = |z: f64| 1.0 / (1.0 + (-z).exp());
        let mut hs = vec![s0 as f64; b * h];
        let mut cs = vec![s0 as f64; b * h];
        let mut loss = 0.0;
        for step in 0..t {
            for r in 0..b {
                if !resets.is_empty() && resets[step * b + r] {
                    hs[r * h..(r + 1) * h].fill(0.0);
                    cs[r * h..(r + 1) * h].fill(0.0);
                }
                let xr = &x[(step * b + r) * ni..(step * b + r + 1) * ni];
                let z: Vec<f64> = (0..g4)
                    .map(|j| {
                        bias[j] as f64
                            + (0..ni)
                                .map(|k| xr[k] as f64 * wx[k * g4 + j] as f64)
                                .sum::<f64>()
                            + (0..h)
                                .map(|u| hs[r * h + u] * wh[u * g4 + j] as f64)
                                .sum::<f64>()
                    })
                    .collect();
                for u in 0..h {
                    let (ig, fg) = (sigmoid(z[u]), sigmoid(z[h + u]));
                    let (gg, og) = (z[2 * h + u].tanh(), sigmoid(z[3 * h + u]));
                    cs[r * h + u] = fg * cs[r * h + u] + ig * gg;
                    hs[r * h + u] = og * cs[r * h + u].tanh();
                }
                let q = head.forward(&hs[r * h..(r + 1) * h]).unwrap();
                let y = &target[(step * b + r) * no..(step * b + r + 1) * no];
                loss += q
                    .iter()
                    .zip(y)
                    .map(|(q, y)| 0.5 * (q - y).powi(2))
                    .sum::<f64>();
            }
        }
        loss
    }

    /// Parameter `k` of the network: the LSTM's, then the head's.
    fn param_mut(p: &mut RecurrentQNet, k: usize) -> &mut f32 {
        let n_lstm = p.lstm.len();
        if k < n_lstm {
            &mut p.lstm[k]
        } else {
            &mut p.head.params[k - n_lstm]
        }
    }

    /// The f32 BPTT gradient against central differences of the f64 reference, every parameter
    /// within 1e-3 of the larger of the two magnitudes (plus 1e-6 for exact zeros): a wrong
    /// gradient fails whatever its size. (It was checked in f32 within 2e-2 * (1 + |fd|), which
    /// any error below 0.02 passed.)
    fn bptt_matches_finite_differences(hidden: usize, resets: &[bool]) {
        // A linear head (no ReLU layer), so that the loss is smooth in every parameter and
        // every one is checked: with a ReLU head, parameters that move every step's hidden
        // state switch some ReLU within the step, and no difference quotient is the
        // derivative there. The ReLU head's own backward is checked in qnet.rs.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let shape = RecurrentShape {
            inputs: 3,
            hidden,
            dense: vec![],
            outputs: 2,
        };
        let mut net = RecurrentQNet::new(&shape, &mut rng);
        for v in net.lstm.iter_mut().rev().take(20) {
            *v += rng.random_range(-0.5..0.5);
        }
        let (t, b) = (6, 3);
        let x: Vec<f32> = (0..t * b * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let target: Vec<f64> = (0..t * b * 2)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut ws = Workspace::default();
        let s0 = vec![0.1; b * hidden];
        unroll(&net, &x, t, b, &s0, resets, &mut ws);
        let d_q: Vec<f32> = ws
            .q()
            .iter()
            .zip(&target)
            .map(|(&q, &y)| (q as f64 - y) as f32)
            .collect();
        let mut grad = vec![0.0; net.n_params()];
        net.backward(&d_q, t, &mut ws, &mut grad, 1);
        let (mut checked, mut small) = (0, 0);
        for k in 0..net.n_params() {
            let mut p = net.clone();
            let w = *param_mut(&mut p, k);
            *param_mut(&mut p, k) = w + 1e-3;
            let up_h = *param_mut(&mut p, k) as f64 - w as f64;
            let up = loss_f64(&p, &x, t, b, 0.1, &target, resets);
            *param_mut(&mut p, k) = w - 1e-3;
            let down_h = w as f64 - *param_mut(&mut p, k) as f64;
            let down = loss_f64(&p, &x, t, b, 0.1, &target, resets);
            let fd = (up - down) / (up_h + down_h);
            let g = grad[k] as f64;
            let agrees = |g: f64| (fd - g).abs() <= 1e-3 * fd.abs().max(g.abs()) + 1e-6;
            assert!(
                agrees(g),
                "hidden {hidden}, param {k}: finite difference {fd} vs backprop {g}"
            );
            if g.abs() > 1e-4 {
                // the check has teeth for small gradients too: 5 % off fails it
                assert!(
                    !agrees(g * 1.05),
                    "hidden {hidden}, param {k}: a 5 % error passed"
                );
                small += usize::from(g.abs() < 2e-2);
            }
            checked += 1;
        }
        assert_eq!(checked, net.n_params());
        assert!(
            small > 10,
            "hidden {hidden}: only {small} small gradients checked"
        );
    }

    #[test]
    fn backward_gives_the_same_bits_on_one_and_two_threads() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let net = RecurrentQNet::new(&RecurrentShape::default(), &mut rng);
        // b = 1 leaves the first half of the batch empty; b = 3 splits it unevenly.
        for (t, b) in [(4, 1), (5, 3), (9, 32)] {
            let x: Vec<f32> = (0..t * b * 15)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let d_q: Vec<f32> = (0..t * b * 7)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let s0 = vec![0.0; b * 64];
            let grad = |threads: usize| {
                let mut ws = Workspace::default();
                net.forward(&x, t, b, &s0, &s0, &mut ws);
                let mut g = vec![0.0; net.n_params()];
                net.backward(&d_q, t, &mut ws, &mut g, threads);
                g.iter().map(|v| v.to_bits()).collect::<Vec<u32>>()
            };
            let one = grad(1);
            assert!(one.iter().any(|&v| v != 0), "a gradient to compare");
            assert_eq!(one, grad(2), "t = {t}, b = {b}");
        }
    }

    #[test]
    fn bptt_lanes_give_the_bits_of_one_unit_at_a_time() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
        let mut v = |a: f32| -> [f32; 8] { std::array::from_fn(|_| rng.random_range(-a..a)) };
        let (i, f, g, o, th) = (v(1.0), v(1.0), v(1.0), v(1.0), v(1.0));
        let (c_prev, dh, dc) = (v(3.0), v(2.0), v(2.0));
        let lanes = CellGrad {
            i: f32x8::from(i),
            f: f32x8::from(f),
            g: f32x8::from(g),
            o: f32x8::from(o),
            tanh_c: f32x8::from(th),
            c_prev: f32x8::from(c_prev),
            dh: f32x8::from(dh),
            dc: f32x8::from(dc),
        };
        let (dz, dc_next) = lanes.backward(f32x8::ONE);
        for k in 0..8 {
            let one = CellGrad {
                i: i[k],
                f: f[k],
                g: g[k],
                o: o[k],
                tanh_c: th[k],
                c_prev: c_prev[k],
                dh: dh[k],
                dc: dc[k],
            };
            let (dz1, dc1) = one.backward(1.0);
            for q in 0..4 {
                assert_eq!(dz[q].to_array()[k].to_bits(), dz1[q].to_bits());
            }
            assert_eq!(dc_next.to_array()[k].to_bits(), dc1.to_bits());
        }
    }

    #[test]
    fn a_gradient_over_the_first_steps_is_the_full_one_with_no_derivative_after_them() {
        let (net, mut rng) = small();
        let (t, b, steps) = (7, 4, 5);
        let x: Vec<f32> = (0..t * b * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut d_q: Vec<f32> = (0..t * b * 2)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        d_q[steps * b * 2..].fill(0.0);
        let s0 = vec![0.1; b * 5];
        let grad = |steps: usize| {
            let mut ws = Workspace::default();
            net.forward(&x, t, b, &s0, &s0, &mut ws);
            let mut g = vec![0.0; net.n_params()];
            net.backward(&d_q[..steps * b * 2], steps, &mut ws, &mut g, 1);
            g
        };
        let (short, full) = (grad(steps), grad(t));
        assert!(short.iter().any(|&v| v != 0.0), "a gradient to compare");
        for (k, (a, f)) in short.iter().zip(&full).enumerate() {
            // The same sums, but blocked differently by the products over fewer rows.
            assert!(
                (a - f).abs() <= 1e-6 * (1.0 + f.abs()),
                "param {k}: {a} vs {f}"
            );
        }
    }

    #[test]
    fn forget_bias_is_one_and_the_rest_glorot() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let net = RecurrentQNet::new(&RecurrentShape::default(), &mut rng);
        let (wx, _, b) = net.split();
        assert_eq!(wx.len(), 15 * 256);
        assert!(b[..64].iter().all(|&v| v == 0.0));
        assert!(b[64..128].iter().all(|&v| v == 1.0));
        assert!(b[128..].iter().all(|&v| v == 0.0));
        assert_eq!(net.head.sizes, vec![64, 32, 7]);
    }

    #[test]
    fn one_long_unroll_equals_steps_carried_by_hand() {
        let (net, mut rng) = small();
        let (t, b) = (5, 2);
        let x: Vec<f32> = (0..t * b * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let mut ws = Workspace::default();
        let zero = vec![0.0; b * 5];
        net.forward(&x, t, b, &zero, &zero, &mut ws);
        let whole = ws.q().to_vec();
        let (mut h, mut c) = (zero.clone(), zero.clone());
        let mut ws1 = Workspace::default();
        for s in 0..t {
            net.forward(&x[s * b * 3..(s + 1) * b * 3], 1, b, &h, &c, &mut ws1);
            assert_eq!(ws1.q(), &whole[s * b * 2..(s + 1) * b * 2]);
            let (hn, cn) = ws1.state(1, 5);
            (h, c) = (hn.to_vec(), cn.to_vec());
        }
    }

    #[test]
    fn warm_up_with_padding_equals_the_unpadded_sequence() {
        let (net, mut rng) = small();
        let (t, b) = (6, 2);
        let x: Vec<f32> = (0..t * b * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let s0: Vec<f32> = (0..b * 5).map(|k| k as f32 * 0.05).collect();
        let mut ws = Workspace::default();
        // Row 1 starts at step 2: the same as unrolling its steps 2..6 alone.
        net.warm(&x, t, b, &[0, 2], &s0, &s0, &mut ws);
        let (hw, cw) = ws.state(t, 5);
        let (hw, cw) = (hw[5..].to_vec(), cw[5..].to_vec());
        let alone: Vec<f32> = (2..t)
            .flat_map(|s| x[(s * b + 1) * 3..(s * b + 2) * 3].to_vec())
            .collect();
        let mut ws1 = Workspace::default();
        net.forward(&alone, t - 2, 1, &s0[5..], &s0[5..], &mut ws1);
        let (h1, c1) = ws1.state(t - 2, 5);
        // Equal up to the rounding of a batch-of-1 versus batch-of-2 product.
        for (a, b) in h1.iter().chain(c1).zip(hw.iter().chain(&cw)) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    #[test]
    fn lane_activations_are_close_to_libm_and_position_independent() {
        for k in -4000..=4000 {
            let v = k as f32 / 97.0;
            let s = gate_activation(v, false);
            let t = gate_activation(v, true);
            assert!(
                (s - 1.0 / (1.0 + (-v).exp())).abs() < 3e-7,
                "sigmoid({v}) = {s}"
            );
            assert!((t - v.tanh()).abs() < 6e-7, "tanh({v}) = {t}");
            // A value gives the same bits in a full block and in a padded tail.
            let mut block = [v; 8];
            map8(&mut block, sigmoid8);
            let mut tail = [v; 3];
            map8(&mut tail, sigmoid8);
            assert_eq!((block[5], tail[2]), (s, s));
        }
    }

    #[test]
    fn the_fused_cell_gives_the_bits_of_the_gate_by_gate_cell() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(21);
        let hd = 64;
        let mut v =
            |n: usize, a: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-a..a)).collect() };
        let (z, bias, c_prev) = (v(4 * hd, 6.0), v(4 * hd, 1.0), v(hd, 3.0));
        let run = |fused: bool| {
            let mut z = z.clone();
            let (mut c, mut tc, mut h) = (vec![0.0; hd], vec![0.0; hd], vec![0.0; hd]);
            let row = CellRow {
                z: &mut z,
                c_prev: &c_prev,
                c: &mut c,
                tanh_c: &mut tc,
                h: &mut h,
            };
            if fused {
                cell_fused(row, &bias);
            } else {
                cell_by_gate(row, &bias);
            }
            [z, c, tc, h]
                .concat()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<u32>>()
        };
        assert_eq!(run(true), run(false));
    }

    #[test]
    fn safetensors_round_trip() {
        let (net, _) = small();
        let back = RecurrentQNet::from_safetensors(&net.to_safetensors()).unwrap();
        assert_eq!(back, net);
        assert!(RecurrentQNet::is_recurrent(&net.to_safetensors()));
    }
}
