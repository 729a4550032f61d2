//! A multilayer perceptron: `x -> Linear -> ReLU -> … -> Linear`, weights `[out, in]` as
//! in `candle_nn::Linear`, so `y = x @ w.t() + b` per layer.
//!
//! Three views of one set of weights:
//! - `theta`, the master copy: every layer's weight (`[out][in]`, row-major) then its bias,
//!   layer after layer, in plain `f32`. The fused trainer ([`super::fused`]) steps it.
//! - `fast`, the inference copy derived from `theta` (transposed and padded for the kernel).
//! - `vars`, candle variables for the reference path (autograd, checkpoints). They are
//!   brought up to date from `theta` lazily, when someone asks for them, because copying six
//!   tensors after every fused step would cost as much as the step.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{DType, Device, Tensor, Var};

use super::kernel;
use super::tiles::TileCode;
use super::{Network, NnError, Trainable};
use crate::rng::{Rng, RngExt};

/// Scratch buffers for [`Network::predict`]; keep one per thread and reuse it.
#[derive(Default, Debug, Clone)]
pub struct Workspace {
    a: Vec<f32>,
    b: Vec<f32>,
    /// A coded network's active input features.
    active: ActiveRows,
    /// The Nature CNN's activations.
    cnn: super::CnnTape,
}

impl Workspace {
    /// The buffers of a Nature CNN's forward pass.
    pub(super) fn cnn(&mut self) -> &mut super::CnnTape {
        &mut self.cnn
    }
}

/// The active input features of a coded network's rows: row `r`'s are
/// `idx[starts[r]..starts[r + 1]]`, with their values in `val`.
#[derive(Default, Debug, Clone)]
pub(super) struct ActiveRows {
    pub(super) idx: Vec<u32>,
    pub(super) val: Vec<f32>,
    pub(super) starts: Vec<usize>,
}

impl ActiveRows {
    /// Row `r`'s active features and their values.
    pub(super) fn row(&self, r: usize) -> (&[u32], &[f32]) {
        let span = self.starts[r]..self.starts[r + 1];
        (&self.idx[span.clone()], &self.val[span])
    }
}

/// One layer's inference copy: the weight transposed to `[in][out]` so the inner loop runs
/// over contiguous outputs and vectorises.
#[derive(Clone, Debug)]
struct Dense {
    /// `[inp][pad]`: the transposed weight, each row zero-padded to `pad` outputs.
    wt: Vec<f32>,
    /// `[pad]`: the bias, zero-padded.
    b: Vec<f32>,
    inp: usize,
    out: usize,
    /// `out` rounded up to a multiple of [`LANES`], so every output block is a full vector.
    pad: usize,
}

/// An MLP with ReLU between layers and a linear output.
#[derive(Debug)]
pub struct Mlp {
    dims: Vec<usize>,
    vars: Vec<(Var, Var)>,
    /// The master weights; see the module doc for the layout.
    theta: Vec<f32>,
    /// Whether `vars` lag behind `theta` (set by fused steps, cleared by `push_vars`).
    stale: AtomicBool,
    fast: Vec<Dense>,
    /// The fixed input code ahead of the first layer, if any; `dims[0]` is then its
    /// feature width, and the network takes the raw input.
    code: Option<TileCode>,
}

impl Mlp {
    /// An MLP `input -> hidden… -> output`, initialised as PyTorch's `nn.Linear` does
    /// (weights and biases uniform in `±1/√fan_in`), drawing from `rng`.
    pub fn new(input: usize, hidden: &[usize], output: usize, rng: &mut Rng) -> Result<Self, NnError> {
        let dims: Vec<usize> = std::iter::once(input).chain(hidden.iter().copied()).chain([output]).collect();
        let mut vars = Vec::with_capacity(dims.len() - 1);
        for w in dims.windows(2) {
            let (fan_in, fan_out) = (w[0], w[1]);
            let bound = 1.0 / (fan_in as f32).sqrt();
            let weight: Vec<f32> = (0..fan_in * fan_out).map(|_| rng.random_range(-bound..bound)).collect();
            let bias: Vec<f32> = (0..fan_out).map(|_| rng.random_range(-bound..bound)).collect();
            vars.push((
                Var::from_tensor(&Tensor::from_vec(weight, (fan_out, fan_in), &Device::Cpu)?)?,
                Var::from_tensor(&Tensor::from_vec(bias, fan_out, &Device::Cpu)?)?,
            ));
        }
        let mut mlp = Self { dims, vars, theta: vec![], stale: AtomicBool::new(false), fast: vec![], code: None };
        mlp.sync()?;
        Ok(mlp)
    }

    /// An MLP on the tile features of its input (`code`, [`super::tiles`]):
    /// `code.input_dim()` raw inputs, the first layer over `code.feature_dim()` features,
    /// initialised as [`Mlp::new`] initialises a layer of that fan-in.
    pub fn coded(code: TileCode, hidden: &[usize], output: usize, rng: &mut Rng) -> Result<Self, NnError> {
        let mut mlp = Self::new(code.feature_dim(), hidden, output, rng)?;
        mlp.code = Some(code);
        Ok(mlp)
    }

    /// The input code, if the network has one.
    pub fn code(&self) -> Option<&TileCode> {
        self.code.as_ref()
    }

    /// The master weights, in the module doc's layout.
    pub fn theta(&self) -> &[f32] {
        &self.theta
    }

    /// Changes the master weights through `f`, then refreshes the inference copy; the
    /// candle variables follow when next asked for.
    pub fn update_theta(&mut self, f: impl FnOnce(&mut [f32])) {
        f(&mut self.theta);
        self.stale.store(true, Ordering::Release);
        self.refresh_fast();
    }

    /// `(weight offset, bias offset, inputs, outputs)` of layer `k` in `theta`.
    pub(super) fn layer(&self, k: usize) -> (usize, usize, usize, usize) {
        let mut off = 0;
        for w in self.dims.windows(2).take(k) {
            off += w[0] * w[1] + w[1];
        }
        let (inp, out) = (self.dims[k], self.dims[k + 1]);
        (off, off + inp * out, inp, out)
    }

    /// Brings the candle variables up to date with `theta`, if a fused step moved it.
    fn push_vars(&self) {
        if !self.stale.swap(false, Ordering::AcqRel) {
            return;
        }
        for (k, (w, b)) in self.vars.iter().enumerate() {
            let (ow, ob, inp, out) = self.layer(k);
            // Shapes and dtypes match by construction, so these cannot fail.
            let wt = Tensor::from_slice(&self.theta[ow..ob], (out, inp), &Device::Cpu).expect("weight shape");
            let bt = Tensor::from_slice(&self.theta[ob..ob + out], out, &Device::Cpu).expect("bias shape");
            w.set(&wt).expect("weight shape");
            b.set(&bt).expect("bias shape");
        }
    }

    /// Layer widths, input first.
    pub fn dims(&self) -> &[usize] {
        &self.dims
    }

    /// The differentiable forward pass, `[rows, in] -> [rows, out]`, for training.
    pub fn forward_t(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.push_vars();
        let mut h = x.clone();
        for (k, (w, b)) in self.vars.iter().enumerate() {
            h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
            if k + 1 < self.vars.len() {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// Refreshes the master and inference copies from the candle variables. Call after
    /// every candle optimiser step.
    pub fn sync(&mut self) -> Result<(), NnError> {
        self.theta.clear();
        for (w, b) in &self.vars {
            self.theta.extend(w.as_tensor().flatten_all()?.to_vec1::<f32>()?);
            self.theta.extend(b.as_tensor().to_vec1::<f32>()?);
        }
        self.stale.store(false, Ordering::Release);
        self.refresh_fast();
        Ok(())
    }

    /// Rebuilds the inference copy from `theta`, reusing its buffers. It runs after every
    /// optimiser step, so the transposition goes in 8 × 8 tiles ([`transpose`]), and a
    /// buffer of the right size keeps its zero padding.
    fn refresh_fast(&mut self) {
        let layers = self.dims.len() - 1;
        self.fast.resize_with(layers, || Dense { wt: vec![], b: vec![], inp: 0, out: 0, pad: 0 });
        for k in 0..layers {
            let (ow, ob, inp, out) = self.layer(k);
            let pad = out.div_ceil(LANES) * LANES;
            let d = &mut self.fast[k];
            if (d.inp, d.out, d.pad) != (inp, out, pad) || d.wt.len() != inp * pad {
                (d.inp, d.out, d.pad) = (inp, out, pad);
                d.wt.clear();
                d.wt.resize(inp * pad, 0.0);
            }
            transpose(&self.theta[ow..ob], out, inp, &mut d.wt, pad);
            d.b.clear();
            d.b.extend_from_slice(&self.theta[ob..ob + out]);
            d.b.resize(pad, 0.0);
        }
    }

    fn names(&self) -> Vec<String> {
        (0..self.vars.len()).flat_map(|k| [format!("l{k}.weight"), format!("l{k}.bias")]).collect()
    }

    /// The weights as named tensors (`l0.weight`, `l0.bias`, …), for a checkpoint.
    pub fn tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        self.names()
            .into_iter()
            .zip(Trainable::vars(self))
            .map(|(n, v)| (format!("{prefix}{n}"), v.as_tensor().clone()))
            .collect()
    }

    /// Loads weights named `prefix + l{k}.weight` etc. from a map of tensors.
    pub fn set_tensors(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        prefix: &str,
    ) -> Result<(), NnError> {
        let bad = |why: String| NnError::Checkpoint { path: String::new(), why };
        for (name, var) in self.names().into_iter().zip(Trainable::vars(self)) {
            let key = format!("{prefix}{name}");
            let t = tensors.get(&key).ok_or_else(|| bad(format!("missing tensor {key}")))?;
            if t.dims() != var.dims() || t.dtype() != DType::F32 {
                return Err(bad(format!(
                    "tensor {key} is {:?} {:?}, this network needs {:?} F32",
                    t.dtype(),
                    t.dims(),
                    var.dims()
                )));
            }
            var.set(t)?;
        }
        self.sync()
    }
}

impl Trainable for Mlp {
    /// In layer order: weight, bias, weight, bias, ….
    fn vars(&self) -> Vec<Var> {
        self.push_vars();
        self.vars.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect()
    }
    /// A coded network's rows are coded first (dense), so `forward_t` sees the features.
    fn forward_rows(&self, x: &[f32], rows: usize) -> candle_core::Result<Tensor> {
        match &self.code {
            Some(code) => self.forward_t(&Tensor::from_vec(code.dense(x, rows), (rows, self.dims[0]), &Device::Cpu)?),
            None => self.forward_t(&Tensor::from_slice(x, (rows, self.input_dim()), &Device::Cpu)?),
        }
    }
    fn after_update(&mut self) -> Result<(), NnError> {
        self.sync()
    }
    /// On the master weights, without candle: `θ ← τ·θ_other + (1 − τ)·θ` in `f32`.
    fn polyak_from(&mut self, other: &Self, tau: f64) -> Result<(), NnError> {
        // The same dimensions, not only as many weights: the inference copies are mixed
        // below, and two shapes with one weight count lay them out differently.
        if other.dims != self.dims {
            return Err(NnError::Checkpoint {
                path: String::new(),
                why: "polyak_from: networks differ in shape".into(),
            });
        }
        let (a, b) = (tau as f32, (1.0 - tau) as f32);
        let mix = |mine: &mut [f32], theirs: &[f32]| {
            for (m, &t) in mine.iter_mut().zip(theirs) {
                *m = if tau == 1.0 { t } else { t * a + *m * b };
            }
        };
        mix(&mut self.theta, &other.theta);
        self.stale.store(true, Ordering::Release);
        // The mix is elementwise, so mixing the inference copies (laid out alike, from the
        // same dimensions) gives the bits that transposing the mixed master would (padding
        // stays 0·a + 0·b = 0), without the transposition, once per update.
        for (m, t) in self.fast.iter_mut().zip(&other.fast) {
            mix(&mut m.wt, &t.wt);
            mix(&mut m.b, &t.b);
        }
        Ok(())
    }
    fn all_finite(&self) -> Result<bool, NnError> {
        Ok(self.theta.iter().all(|v| v.is_finite()))
    }
    /// Writes the weights to a safetensors file.
    fn save(&self, path: &Path) -> Result<(), NnError> {
        let tensors: std::collections::HashMap<String, Tensor> = self.tensors("").into_iter().collect();
        candle_core::safetensors::save(&tensors, path)?;
        Ok(())
    }

    /// Reads weights written by `save`. The file must hold exactly this network's
    /// tensors, with the same shapes; anything else is an error naming the difference.
    fn load(&mut self, path: &Path) -> Result<(), NnError> {
        let bad = |why: String| NnError::Checkpoint { path: path.display().to_string(), why };
        let tensors =
            candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| bad(format!("unreadable ({e})")))?;
        self.set_tensors(&tensors, "").map_err(|e| match e {
            NnError::Checkpoint { why, .. } => bad(why),
            e => e,
        })
    }
}

/// The fused trainer of [`super::fused`].
impl super::Fused for Mlp {
    type Tape = super::Tape;
    fn forward_tape<'t>(&self, x: &[f32], rows: usize, tape: &'t mut super::Tape) -> &'t [f32] {
        Mlp::forward_tape(self, x, rows, tape)
    }
    fn backward(&self, tape: &mut super::Tape, dout: &[f32], grads: &mut Vec<f32>) {
        Mlp::backward(self, tape, dout, grads)
    }
    fn theta(&self) -> &[f32] {
        &self.theta
    }
    fn update_theta(&mut self, f: impl FnOnce(&mut [f32])) {
        Mlp::update_theta(self, f)
    }
}

impl Network for Mlp {
    fn input_dim(&self) -> usize {
        self.code.as_ref().map_or(self.dims[0], TileCode::input_dim)
    }
    fn output_dim(&self) -> usize {
        self.dims[self.dims.len() - 1]
    }
    fn predict(&self, x: &[f32], rows: usize, out: &mut Vec<f32>, ws: &mut Workspace) {
        assert_eq!(x.len(), rows * self.input_dim(), "predict: x must be rows × input_dim");
        let Workspace { a, b, active, .. } = ws;
        let last = self.fast.len() - 1;
        for (k, layer) in self.fast.iter().enumerate() {
            let dst: &mut Vec<f32> = if k == last { &mut *out } else { &mut *b };
            // Every layer writes all of its output, so a buffer of the right size is reused
            // as it is, not zeroed first.
            if dst.len() != rows * layer.out {
                dst.clear();
                dst.resize(rows * layer.out, 0.0);
            }
            match &self.code {
                Some(code) if k == 0 => coded_layer(layer, code, x, rows, dst, k != last, active),
                // The first layer reads the caller's rows in place.
                _ => dense(layer, if k == 0 { x } else { a }, dst, rows, k != last),
            }
            if k != last {
                std::mem::swap(a, b);
            }
        }
    }
}

/// `y = x @ W^T + b` (then ReLU if `relu`), dispatched to an AVX2+FMA build of the same
/// loop where the CPU has it: the default x86-64 target only assumes SSE2.
pub(super) fn dense_layer(mlp: &Mlp, k: usize, x: &[f32], y: &mut [f32], rows: usize, relu: bool) {
    dense(&mlp.fast[k], x, y, rows, relu)
}

/// A coded network's first layer over `rows` raw inputs `x`, into `y` (`rows × out`): each
/// row's active features go into `active` (replacing what it held), and then
/// `y = b + Σ val·W[:, idx]` (then ReLU), the features in ascending order. The backward
/// pass reads `active` again.
pub(super) fn coded_first_layer(mlp: &Mlp, x: &[f32], rows: usize, y: &mut [f32], relu: bool, active: &mut ActiveRows) {
    let code = mlp.code.as_ref().expect("a coded network");
    coded_layer(&mlp.fast[0], code, x, rows, y, relu, active)
}

fn coded_layer(
    layer: &Dense,
    code: &TileCode,
    x: &[f32],
    rows: usize,
    y: &mut [f32],
    relu: bool,
    active: &mut ActiveRows,
) {
    let ActiveRows { idx, val, starts } = active;
    idx.clear();
    val.clear();
    starts.clear();
    let din = code.input_dim();
    for (r, yr) in y[..rows * layer.out].chunks_exact_mut(layer.out).enumerate() {
        let from = idx.len();
        starts.push(from);
        code.active(&x[r * din..(r + 1) * din], idx, val);
        sparse_row(layer, &idx[from..], &val[from..], yr, relu);
    }
    starts.push(idx.len());
}

/// `wt[i * pad + o] = w[o * inp + i]`: an `out × inp` row-major matrix into the rows of
/// `wt`, `pad` apart. In 8 × 8 tiles, each read and each write a short contiguous run;
/// with AVX, a whole tile goes through registers (eight loads, three rounds of shuffles,
/// eight stores) instead of 64 scalar moves, since after each optimiser step this was an
/// eighth of an AMDP run on tile features (perf). Moves only, so the bits are the same.
fn transpose(w: &[f32], out: usize, inp: usize, wt: &mut [f32], pad: usize) {
    assert!(
        w.len() >= out * inp && pad >= out && wt.len() >= inp * pad,
        "transpose: buffers smaller than their shapes"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX, and the sizes were checked above.
            return unsafe { transpose_avx(w, out, inp, wt, pad) };
        }
    }
    transpose_tiles(w, out, inp, wt, pad, 0, 0)
}

/// The scalar tiles of [`transpose`] from output `o_from` and input `i_from` on, and
/// the outputs below `o_from` for inputs from `i_from` on.
fn transpose_tiles(w: &[f32], out: usize, inp: usize, wt: &mut [f32], pad: usize, o_from: usize, i_from: usize) {
    const TILE: usize = 8;
    let mut scalar = |os: std::ops::Range<usize>, is: std::ops::Range<usize>| {
        for o0 in os.clone().step_by(TILE) {
            for i0 in is.clone().step_by(TILE) {
                for o in o0..(o0 + TILE).min(os.end) {
                    let src = &w[o * inp + i0..o * inp + (i0 + TILE).min(is.end)];
                    for (i, &v) in (i0..).zip(src) {
                        wt[i * pad + o] = v;
                    }
                }
            }
        }
    };
    scalar(o_from..out, 0..inp);
    scalar(0..o_from, i_from..inp);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn transpose_avx(w: &[f32], out: usize, inp: usize, wt: &mut [f32], pad: usize) {
    use std::arch::x86_64::*;
    let (o_full, i_full) = (out - out % 8, inp - inp % 8);
    for o0 in (0..o_full).step_by(8) {
        for i0 in (0..i_full).step_by(8) {
            // SAFETY: rows o0..o0 + 8 of `w` hold inputs i0..i0 + 8 (i0 + 8 ≤ inp), and rows
            // i0..i0 + 8 of `wt` hold outputs o0..o0 + 8 (o0 + 8 ≤ out ≤ pad): the caller
            // checked w.len() ≥ out·inp and wt.len() ≥ inp·pad.
            unsafe {
                let (src, dst) = (w.as_ptr().add(o0 * inp + i0), wt.as_mut_ptr().add(i0 * pad + o0));
                macro_rules! ld {
                    ($o:expr) => {
                        _mm256_loadu_ps(src.add($o * inp))
                    };
                }
                let rows = crate::simd::transpose8_ps([ld!(0), ld!(1), ld!(2), ld!(3), ld!(4), ld!(5), ld!(6), ld!(7)]);
                for (i, v) in rows.into_iter().enumerate() {
                    _mm256_storeu_ps(dst.add(i * pad), v);
                }
            }
        }
    }
    transpose_tiles(w, out, inp, wt, pad, o_full, i_full)
}

fn sparse_row(layer: &Dense, idx: &[u32], val: &[f32], y: &mut [f32], relu: bool) {
    let out = layer.out;
    y[..out].copy_from_slice(&layer.b[..out]);
    for (&i, &v) in idx.iter().zip(val) {
        let w = &layer.wt[i as usize * layer.pad..i as usize * layer.pad + out];
        for (o, &w) in y[..out].iter_mut().zip(w) {
            *o += v * w;
        }
    }
    if relu {
        y[..out].iter_mut().for_each(|v| *v = v.max(0.0));
    }
}

fn dense(layer: &Dense, x: &[f32], y: &mut [f32], rows: usize, relu: bool) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features this build of the loop uses.
            return unsafe { dense_avx2(layer, x, y, rows, relu) };
        }
    }
    dense_generic::<false>(layer, x, y, rows, relu)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dense_avx2(layer: &Dense, x: &[f32], y: &mut [f32], rows: usize, relu: bool) {
    dense_generic::<true>(layer, x, y, rows, relu)
}

/// Output columns per register block: 32 floats are four AVX registers.
const COLS: usize = 32;

/// The narrow output block: one AVX register. Layers are padded to a multiple of it.
const LANES: usize = 8;

#[inline(always)]
/// `FMA` fuses each multiply-add into one instruction; only the AVX2+FMA build sets it,
/// since without the instruction `mul_add` is a slow library call.
///
/// A narrow layer (at most 16 outputs: an output layer) goes four rows at a time through
/// [`block4`]: with two rows, its one or two registers per row were too few accumulator
/// chains to hide the FMA latency. Every output accumulates its bias and then its inputs in
/// order, whatever the blocking; the blocking decides only which zero terms a row skips,
/// which changes no bit but in the two cases [`kernel::union_masks`] names. (Narrow layers
/// through the sparse loop, six rows at a time, were 14% slower in `bench-smbs`.)
fn dense_generic<const FMA: bool>(layer: &Dense, x: &[f32], y: &mut [f32], rows: usize, relu: bool) {
    let (inp, out) = (layer.inp, layer.out);
    let mut r = 0;
    if layer.pad > 2 * LANES && (MIN_SPARSE..=kernel::SPAN).contains(&inp) {
        let xr = |r: usize| &x[r * inp..(r + 1) * inp];
        while r + 3 <= rows {
            sparse_rows::<3, FMA>(layer, [xr(r), xr(r + 1), xr(r + 2)], &mut y[r * out..(r + 3) * out], relu);
            r += 3;
        }
        // The last one or two rows as a pair; an odd row rides as both, one output kept.
        if r < rows {
            let pair = [xr(r), xr((r + 1).min(rows - 1))];
            sparse_rows::<2, FMA>(layer, pair, &mut y[r * out..rows * out], relu);
        }
        return;
    }
    if layer.pad <= 2 * LANES {
        while r + 4 <= rows {
            let xr = |k: usize| &x[(r + k) * inp..(r + k + 1) * inp];
            let (y01, y23) = y[r * out..(r + 4) * out].split_at_mut(2 * out);
            let (y0, y1) = y01.split_at_mut(out);
            let (y2, y3) = y23.split_at_mut(out);
            let mut o0 = 0;
            while o0 < layer.pad {
                if o0 + 2 * LANES <= layer.pad {
                    block4::<{ 2 * LANES }, FMA>(
                        layer,
                        o0,
                        [xr(0), xr(1), xr(2), xr(3)],
                        [&mut *y0, &mut *y1, &mut *y2, &mut *y3],
                    );
                    o0 += 2 * LANES;
                } else {
                    block4::<LANES, FMA>(
                        layer,
                        o0,
                        [xr(0), xr(1), xr(2), xr(3)],
                        [&mut *y0, &mut *y1, &mut *y2, &mut *y3],
                    );
                    o0 += LANES;
                }
            }
            r += 4;
        }
    }
    while r + 2 <= rows {
        let (y0, y1) = y[r * out..(r + 2) * out].split_at_mut(out);
        rows2::<FMA>(layer, &x[r * inp..(r + 1) * inp], &x[(r + 1) * inp..(r + 2) * inp], y0, Some(y1));
        r += 2;
    }
    if r < rows {
        // The odd row rides as both inputs; only one output is kept.
        let xr = &x[r * inp..(r + 1) * inp];
        rows2::<FMA>(layer, xr, xr, &mut y[r * out..(r + 1) * out], None);
    }
    if relu {
        y[..rows * out].iter_mut().for_each(|v| *v = v.max(0.0));
    }
}

/// The narrowest input the sparse loop takes: below it (a first layer over a few state
/// coordinates) the masks cost more than the zeros save. Inputs wider than
/// [`kernel::SPAN`] take the dense loop.
const MIN_SPARSE: usize = 16;

/// `R` rows of a wide layer into `y` (its first `y.len() / out` of them; the rest are
/// dropped), skipping the inputs zero in all of them ([`kernel::union_masks`] says why that
/// changes no bit): about half of them behind a ReLU, and rows from one start share most of
/// theirs. Blocks of `COLS` outputs, then of `LANES`. Three rows of four registers keep
/// twelve chains of multiply-adds in flight, where two rows kept eight, exactly the FMA
/// units' latency times their throughput, so that any late operand stalled them all.
#[inline(always)]
fn sparse_rows<const R: usize, const FMA: bool>(layer: &Dense, x: [&[f32]; R], y: &mut [f32], relu: bool) {
    let (inp, out) = (layer.inp, layer.out);
    let x = x.map(|x| &x[..inp]);
    let mut masks = [0u64; kernel::SPAN / 64];
    let masks = kernel::union_masks::<R, FMA>(x, &mut masks);
    let mut o0 = 0;
    while o0 < layer.pad {
        let w = if o0 + COLS <= layer.pad { COLS } else { LANES };
        let mut a = [[0.0f32; COLS]; R];
        if w == COLS {
            accumulate_rows::<R, COLS, FMA>(layer, o0, masks, x, &mut a);
        } else {
            let mut l = [[0.0f32; LANES]; R];
            accumulate_rows::<R, LANES, FMA>(layer, o0, masks, x, &mut l);
            for (a, l) in a.iter_mut().zip(&l) {
                a[..LANES].copy_from_slice(l);
            }
        }
        let valid = w.min(out.saturating_sub(o0));
        for (y, a) in y.chunks_exact_mut(out).zip(&a) {
            for (dst, &v) in y[o0..o0 + valid].iter_mut().zip(a) {
                *dst = if relu { v.max(0.0) } else { v };
            }
        }
        o0 += w;
    }
}

/// `a[r][j] = b[o0 + j] + Σ x_r[i]·W[i][o0 + j]` for each row, over the inputs `i` set in
/// `masks`, in ascending order.
#[inline(always)]
fn accumulate_rows<const R: usize, const W: usize, const FMA: bool>(
    layer: &Dense,
    o0: usize,
    masks: &[u64],
    x: [&[f32]; R],
    a: &mut [[f32; W]; R],
) {
    let pad = layer.pad;
    let bias: [f32; W] = layer.b[o0..o0 + W].try_into().expect("W wide");
    let mut acc = [bias; R];
    // Every index is checked once here instead of at each read in the loop below, where
    // the bounds checks were a fifth of its instructions: the masks are copied with any bit
    // at or past `inp` cleared, and the slices are long enough for every index below it.
    let inp = layer.inp;
    assert!(inp <= kernel::SPAN && x.iter().all(|x| x.len() >= inp));
    assert!(inp.checked_mul(pad).is_some_and(|n| layer.wt.len() >= n));
    assert!(o0 + W <= pad);
    let below = kernel::masks_below(masks, inp);
    kernel::for_each_set(&below[..inp.div_ceil(64)], 0, |i| {
        // SAFETY: every set bit of `below` is below `inp`, so i < x_r.len() for each row,
        // and i·pad + o0 + W ≤ inp·pad ≤ wt.len(), by the asserts above.
        let w = unsafe { &*(layer.wt.as_ptr().add(i * pad + o0) as *const [f32; W]) };
        // SAFETY: as above.
        let u: [f32; R] = std::array::from_fn(|r| unsafe { *x[r].get_unchecked(i) });
        // Outputs outer, rows inner: the three-iteration loop unrolls first, and then the
        // whole block does, so every accumulator lives in a register (rows outer, the loop
        // over rows stayed a loop and the accumulators lived on the stack).
        for k in 0..W {
            for r in 0..R {
                acc[r][k] = kernel::madd::<FMA>(u[r], w[k], acc[r][k]);
            }
        }
    });
    *a = acc;
}

/// Two rows at once: wide blocks of `COLS` outputs, then narrow blocks of `LANES`.
#[inline(always)]
fn rows2<const FMA: bool>(layer: &Dense, x0: &[f32], x1: &[f32], y0: &mut [f32], mut y1: Option<&mut [f32]>) {
    let mut o0 = 0;
    while o0 + COLS <= layer.pad {
        block2::<COLS, FMA>(layer, o0, x0, x1, y0, y1.as_deref_mut());
        o0 += COLS;
    }
    while o0 < layer.pad {
        block2::<LANES, FMA>(layer, o0, x0, x1, y0, y1.as_deref_mut());
        o0 += LANES;
    }
}

/// Outputs `o0..o0 + W` of two rows. Register blocking: `2 × W` outputs accumulate in
/// locals across the whole input loop, and each weight slice loaded serves both rows.
#[inline(always)]
fn block2<const W: usize, const FMA: bool>(
    layer: &Dense,
    o0: usize,
    x0: &[f32],
    x1: &[f32],
    y0: &mut [f32],
    y1: Option<&mut [f32]>,
) {
    let (inp, pad) = (layer.inp, layer.pad);
    let (x0, x1) = (&x0[..inp], &x1[..inp]);
    let bias: [f32; W] = layer.b[o0..o0 + W].try_into().expect("W wide");
    let (mut a0, mut a1) = (bias, bias);
    // Rows of `wt` by iterator, so that no index is checked inside the loop.
    for ((row, &u), &v) in layer.wt.chunks_exact(pad).zip(x0).zip(x1) {
        let w: &[f32; W] = row[o0..o0 + W].try_into().expect("W wide");
        for j in 0..W {
            if FMA {
                a0[j] = u.mul_add(w[j], a0[j]);
                a1[j] = v.mul_add(w[j], a1[j]);
            } else {
                a0[j] += u * w[j];
                a1[j] += v * w[j];
            }
        }
    }
    let valid = W.min(layer.out.saturating_sub(o0));
    store(y0, o0, valid, &a0);
    if let Some(y1) = y1 {
        store(y1, o0, valid, &a1);
    }
}

/// `y[o0..o0 + valid] = a[..valid]`. A whole block is a copy of constant length, inlined
/// as vector moves; with `valid` unknown at compile time it was a `memcpy` call, 2.8% of an
/// SMBS decision (perf).
#[inline(always)]
fn store<const W: usize>(y: &mut [f32], o0: usize, valid: usize, a: &[f32; W]) {
    if valid == W {
        let dst: &mut [f32; W] = (&mut y[o0..o0 + W]).try_into().expect("W wide");
        *dst = *a;
    } else {
        y[o0..o0 + valid].copy_from_slice(&a[..valid]);
    }
}

/// Outputs `o0..o0 + W` of four rows, for narrow layers: `4 × W` accumulators in locals.
#[inline(always)]
fn block4<const W: usize, const FMA: bool>(layer: &Dense, o0: usize, x: [&[f32]; 4], y: [&mut [f32]; 4]) {
    let (inp, pad) = (layer.inp, layer.pad);
    let (x0, x1, x2, x3) = (&x[0][..inp], &x[1][..inp], &x[2][..inp], &x[3][..inp]);
    let bias: [f32; W] = layer.b[o0..o0 + W].try_into().expect("W wide");
    let (mut a0, mut a1, mut a2, mut a3) = (bias, bias, bias, bias);
    for (i, row) in layer.wt.chunks_exact(pad).take(inp).enumerate() {
        let w: &[f32; W] = row[o0..o0 + W].try_into().expect("W wide");
        let (u0, u1, u2, u3) = (x0[i], x1[i], x2[i], x3[i]);
        for j in 0..W {
            if FMA {
                a0[j] = u0.mul_add(w[j], a0[j]);
                a1[j] = u1.mul_add(w[j], a1[j]);
                a2[j] = u2.mul_add(w[j], a2[j]);
                a3[j] = u3.mul_add(w[j], a3[j]);
            } else {
                a0[j] += u0 * w[j];
                a1[j] += u1 * w[j];
                a2[j] += u2 * w[j];
                a3[j] += u3 * w[j];
            }
        }
    }
    let valid = W.min(layer.out.saturating_sub(o0));
    let [y0, y1, y2, y3] = y;
    store(y0, o0, valid, &a0);
    store(y1, o0, valid, &a1);
    store(y2, o0, valid, &a2);
    store(y3, o0, valid, &a3);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tiled_transpose_moves_every_weight_to_its_place() {
        // Whole tiles, ragged edges on either side or both, and fewer than a tile.
        for (out, inp) in [(16usize, 24usize), (13, 8), (8, 21), (37, 45), (3, 5), (1, 1), (128, 440)] {
            let w: Vec<f32> = (0..out * inp).map(|k| k as f32).collect();
            let pad = out.div_ceil(LANES) * LANES;
            let mut wt = vec![-1.0; inp * pad];
            transpose(&w, out, inp, &mut wt, pad);
            for i in 0..inp {
                for o in 0..pad {
                    let want = if o < out { w[o * inp + i] } else { -1.0 };
                    assert_eq!(wt[i * pad + o], want, "{out}×{inp}: input {i}, output {o}");
                }
            }
            let mut scalar = vec![-1.0; inp * pad];
            transpose_tiles(&w, out, inp, &mut scalar, pad, 0, 0);
            assert_eq!(wt, scalar, "{out}×{inp}: the scalar tiles differ");
        }
    }

    #[test]
    fn polyak_refuses_another_shape_with_as_many_weights() {
        // 8-16-8 and 16-8-16 both hold 280 weights; mixing their inference copies would
        // scramble them.
        let mut rng = crate::rng::seeded(1, crate::rng::Stream::Init);
        let mut a = Mlp::new(8, &[16], 8, &mut rng).unwrap();
        let b = Mlp::new(16, &[8], 16, &mut rng).unwrap();
        assert_eq!(a.theta().len(), b.theta().len());
        assert!(a.polyak_from(&b, 0.5).is_err());
        let c = Mlp::new(8, &[16], 8, &mut rng).unwrap();
        a.polyak_from(&c, 0.5).unwrap();
        // The mixed inference copy is what transposing the mixed master gives.
        let mixed: Vec<Vec<f32>> = a.fast.iter().map(|d| d.wt.clone()).collect();
        a.refresh_fast();
        assert_eq!(mixed, a.fast.iter().map(|d| d.wt.clone()).collect::<Vec<_>>());
    }

    /// The sparse loop's output and the dense loop's over every row pair, as before zeros
    /// were skipped, both in the `FMA` build.
    #[inline(always)]
    fn both<const FMA: bool>(layer: &Dense, x: &[f32], rows: usize, relu: bool) -> (Vec<f32>, Vec<f32>) {
        let (inp, out) = (layer.inp, layer.out);
        let mut y = vec![f32::NAN; rows * out];
        dense_generic::<FMA>(layer, x, &mut y, rows, relu);
        let mut want = vec![f32::NAN; rows * out];
        let mut r = 0;
        while r < rows {
            let r1 = if r + 1 < rows { r + 1 } else { r };
            let mut y1 = vec![0.0; out];
            let (x0, x1) = (&x[r * inp..(r + 1) * inp], &x[r1 * inp..(r1 + 1) * inp]);
            rows2::<FMA>(layer, x0, x1, &mut want[r * out..(r + 1) * out], Some(&mut y1));
            if r1 != r {
                want[r1 * out..(r1 + 1) * out].copy_from_slice(&y1);
            }
            r += 2;
        }
        if relu {
            want.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        (y, want)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn both_fma(layer: &Dense, x: &[f32], rows: usize, relu: bool) -> (Vec<f32>, Vec<f32>) {
        both::<true>(layer, x, rows, relu)
    }

    #[test]
    fn skipping_zero_inputs_gives_the_dense_loops_bits() {
        let mut rng = crate::rng::seeded(1, crate::rng::Stream::Init);
        let fma = cfg!(target_arch = "x86_64")
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma");
        // Inputs inside the sparse range; below and above it (6, 600: the dense loop, so
        // the dispatch is checked); widths with and without a narrow tail block; odd and
        // even row counts; rows sharing some zeros.
        let shapes = [(64, 64, 50), (64, 72, 7), (20, 33, 3), (6, 64, 5), (600, 40, 4), (128, 128, 1)];
        // Narrow layers (one or two registers a row): four rows at a time and the rest.
        let narrow = [(64, 9, 50), (64, 2, 13), (20, 16, 7), (128, 4, 6), (16, 1, 5), (6, 9, 9)];
        for (inp, out, rows) in shapes.into_iter().chain(narrow) {
            let mlp = Mlp::new(inp, &[], out, &mut rng).unwrap();
            let layer = &mlp.fast[0];
            let x: Vec<f32> = (0..rows * inp)
                .map(|i| if (i * 7919 + i / inp * 13) % 5 < 2 { 0.0 } else { rng.random_range(-1.0..1.0f32) })
                .collect();
            for relu in [false, true] {
                let mut runs = vec![("generic", both::<false>(layer, &x, rows, relu))];
                #[cfg(target_arch = "x86_64")]
                if fma {
                    // SAFETY: the features were detected just above.
                    runs.push(("fma", unsafe { both_fma(layer, &x, rows, relu) }));
                }
                for (build, (y, want)) in runs {
                    let differ = y.iter().zip(&want).position(|(a, b)| a.to_bits() != b.to_bits());
                    assert_eq!(differ, None, "{build}: inp {inp}, out {out}, rows {rows}, relu {relu}");
                }
            }
        }
    }

    #[test]
    fn mask_bits_past_the_inputs_are_never_read() {
        // The loop reads without bounds checks; its safety rests on clearing every bit at or
        // past `inp` first. Here the rows and the weights go on past `inp` (so a stray read
        // stays in bounds) with NaN there: any bit left set would turn its output NaN. All
        // masks are all ones; inp = 20 ends inside the first word, 100 inside the second,
        // 128 on a word's end.
        let mut rng = crate::rng::seeded(2, crate::rng::Stream::Init);
        for inp in [20, 100, 128] {
            let (pad, span) = (COLS, kernel::SPAN);
            let mut wt: Vec<f32> = (0..span * pad).map(|_| rng.random_range(-1.0..1.0f32)).collect();
            wt[inp * pad..].fill(f32::NAN);
            let b: Vec<f32> = (0..pad).map(|_| rng.random_range(-1.0..1.0f32)).collect();
            let layer = Dense { wt, b, inp, out: pad, pad };
            let row = |s: f32| -> Vec<f32> {
                (0..span).map(|i| if i < inp { s * i as f32 - 1.0 } else { f32::NAN }).collect()
            };
            let (x0, x1) = (row(0.03), row(-0.02));
            let mut a = [[0.0; COLS]; 2];
            accumulate_rows::<2, COLS, false>(&layer, 0, &[u64::MAX; kernel::SPAN / 64], [&x0, &x1], &mut a);
            let [a0, a1] = a;
            let want = |x: &[f32]| -> Vec<f32> {
                (0..COLS).map(|o| (0..inp).fold(layer.b[o], |acc, i| acc + x[i] * layer.wt[i * pad + o])).collect()
            };
            assert_eq!(a0.to_vec(), want(&x0), "inp {inp}, row 0");
            assert_eq!(a1.to_vec(), want(&x1), "inp {inp}, row 1");
        }
    }
}
