//! The Nature CNN (Mnih et al. 2015) as a Q-network, on candle.
//!
//! `[B, 4, 84, 84]` pixels in `[0, 1]` → conv 32×8×8 stride 4 → ReLU → conv 64×4×4 stride 2
//! → ReLU → conv 64×3×3 stride 1 → ReLU → flatten (3136) → optionally concatenated with
//! `extra` features (AMDP's one-hot pending actions) → linear 512 → ReLU → linear
//! `n_actions`. Weights are initialised as PyTorch initialises `Conv2d` and `Linear`
//! (uniform in `±1/√fan_in`), from our generator, and keep PyTorch's shapes.
//!
//! The convolutions run as im2col + matrix product. Activations are position-major (NHWC),
//! so `fc1` sees the flattened features in `(y, x, channel)` order where PyTorch's would be
//! `(channel, y, x)`.
//!
//! Two views of one set of weights, as for the MLP:
//! - `theta`, the master copy: each layer's weight (PyTorch's shape, row-major, so a conv
//!   weight is `[out][channel · ky · kx]`) then its bias, layer after layer. Inference and
//!   the fused trainer (`cnn::fused`: forward, backward, on `nn::gemm`) read it directly.
//! - `vars`, candle variables for the reference path: [`NatureCnn::forward_t`] in candle's
//!   graph (autograd, `AdamW`), against which the tests check the fused gradients, and
//!   checkpoints. They follow `theta` lazily, when asked for.
//!
//! Why fused: through candle's graph one batch-32 update cost 261 ms on the 2-vCPU EPYC VM
//! (graph nodes, a megabyte allocation per op, `index_add`, `AdamW` as a dozen tensor
//! ops over 1.7 M weights); see design §5.43 for the fused figures.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{DType, Device, Tensor, Var};

use super::{Fused, Network, NnError, Trainable, Workspace};
use crate::par::Workers;
use crate::rng::{Rng, RngExt};

mod fused;
pub use fused::CnnTape;

/// Input planes, height and width.
pub const INPUT: [usize; 3] = [4, 84, 84];
/// Pixels per input.
pub const PIXELS: usize = 4 * 84 * 84;
/// Pixels per frame of the stack (the newest frame is the last `FRAME_PIXELS` of an input).
pub const FRAME_PIXELS: usize = 84 * 84;
/// Width of the flattened convolutional features.
pub const CONV_OUT: usize = 64 * 7 * 7;

/// `(out_channels, kernel, stride)` of the three convolutions.
const CONVS: [(usize, usize, usize); 3] = [(32, 8, 4), (64, 4, 2), (64, 3, 1)];
const HIDDEN: usize = 512;

/// The network.
#[derive(Debug)]
pub struct NatureCnn {
    extra: usize,
    actions: usize,
    /// conv1..3 then fc1, fc2, each `(weight, bias)`; see the module doc.
    vars: Vec<(Var, Var)>,
    /// The master weights; see the module doc for the layout.
    theta: Vec<f32>,
    /// Whether `vars` lag behind `theta` (set when `theta` moves, cleared by `push_vars`).
    stale: AtomicBool,
    /// Gather indices of conv2's and conv3's patches into the previous layer's activations
    /// (one image's), for the candle path.
    patches: [Tensor; 2],
    /// conv2's and conv3's weights in the fused pass's patch order, derived from `theta`
    /// (see `cnn::fused`); refreshed by `refresh`.
    w_patch: [Vec<f32>; 2],
    /// The threads the fused passes split their large products and patch copies over
    /// (one by default); the bits do not depend on how many ([`NatureCnn::set_workers`]).
    workers: Workers,
}

/// Side of each layer's output: 84 → 20 → 9 → 7.
const SIDES: [usize; 4] = [84, 20, 9, 7];

/// For a conv with `k × k` kernels and `stride` over an NHWC map of side `side` with `c`
/// channels: for each output position and each weight `(channel, ky, kx)` in PyTorch order,
/// the flat index of the input value it multiplies.
fn patch_indices(side: usize, c: usize, k: usize, stride: usize) -> Vec<u32> {
    let out = (side - k) / stride + 1;
    let mut idx = Vec::with_capacity(out * out * c * k * k);
    for oy in 0..out {
        for ox in 0..out {
            for ch in 0..c {
                for ky in 0..k {
                    for kx in 0..k {
                        idx.push((((oy * stride + ky) * side + ox * stride + kx) * c + ch) as u32);
                    }
                }
            }
        }
    }
    idx
}

/// conv1's patches of `rows` inputs (each `[4, 84, 84]` pixels, the rows `stride` values
/// apart) as `[rows · 400, 256]`, weight order `(channel, ky, kx)`, into `cols`.
fn first_patches(x: &[f32], rows: usize, row_stride: usize, cols: &mut Vec<f32>) {
    first_patches_into(x, 0, row_stride, fused::sized(cols, rows * FIRST_PATCHES));
}

/// Values of one input's conv1 patches.
const FIRST_PATCHES: usize = SIDES[1] * SIDES[1] * INPUT[0] * CONVS[0].1 * CONVS[0].1;

/// [`first_patches`] of the inputs from `first` on, as many as `cols` has room for.
fn first_patches_into(x: &[f32], first: usize, row_stride: usize, cols: &mut [f32]) {
    let (side, c, k, stride, out) = (SIDES[0], INPUT[0], CONVS[0].1, CONVS[0].2, SIDES[1]);
    let width = c * k * k;
    for (r, patches) in cols.chunks_exact_mut(FIRST_PATCHES).enumerate() {
        let start = (first + r) * row_stride;
        let img = &x[start..start + PIXELS];
        for (pos, dst) in patches.chunks_exact_mut(width).enumerate() {
            let (oy, ox) = (pos / out, pos % out);
            for ch in 0..c {
                for ky in 0..k {
                    let src = ch * side * side + (oy * stride + ky) * side + ox * stride;
                    dst[(ch * k + ky) * k..][..k].copy_from_slice(&img[src..src + k]);
                }
            }
        }
    }
}

fn uniform(shape: &[usize], fan_in: usize, rng: &mut Rng) -> Result<Var, NnError> {
    let bound = 1.0 / (fan_in as f32).sqrt();
    let n: usize = shape.iter().product();
    let data: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..bound)).collect();
    Ok(Var::from_tensor(&Tensor::from_vec(data, shape, &Device::Cpu)?)?)
}

impl NatureCnn {
    /// A network for `actions` actions, with `extra` features appended after the
    /// convolutions (0 for the undelayed Q-function, `d × actions` for AMDP).
    pub fn new(actions: usize, extra: usize, rng: &mut Rng) -> Result<Self, NnError> {
        let mut vars = Vec::new();
        let mut channels = INPUT[0];
        for (out, k, _) in CONVS {
            let fan_in = channels * k * k;
            vars.push((uniform(&[out, channels, k, k], fan_in, rng)?, uniform(&[out], fan_in, rng)?));
            channels = out;
        }
        for (inp, out) in [(CONV_OUT + extra, HIDDEN), (HIDDEN, actions)] {
            vars.push((uniform(&[out, inp], inp, rng)?, uniform(&[out], inp, rng)?));
        }
        let gather = |side: usize, c: usize, (_, k, stride): (usize, usize, usize)| {
            let idx = patch_indices(side, c, k, stride);
            Tensor::from_vec(idx.clone(), idx.len(), &Device::Cpu)
        };
        let patches = [gather(SIDES[1], CONVS[0].0, CONVS[1])?, gather(SIDES[2], CONVS[1].0, CONVS[2])?];
        let mut net = Self {
            extra,
            actions,
            vars,
            theta: vec![],
            stale: AtomicBool::new(false),
            patches,
            w_patch: Default::default(),
            workers: Workers::new(1),
        };
        net.sync()?;
        Ok(net)
    }
    /// Runs the fused forward and backward passes on `workers` (shared with their clones),
    /// which split each large matrix product and each batch's patch copies in two halves.
    /// The halves depend on the shapes alone, so every pass gives the same bits with any
    /// number of threads; two threads shorten a batch-32 update where two cores are free
    /// (`delayrl bench-atari` measures both).
    pub fn set_workers(&mut self, workers: Workers) {
        self.workers = workers;
    }
    /// Extra features after the convolutions.
    pub fn extra(&self) -> usize {
        self.extra
    }
    /// The master weights, in the module doc's layout.
    pub fn theta(&self) -> &[f32] {
        &self.theta
    }
    /// `(inputs, outputs)` of layer `k` (conv1..3, fc1, fc2) as a matrix product: a conv's
    /// inputs are one patch.
    fn dims(&self, k: usize) -> (usize, usize) {
        [(256, 32), (512, 64), (576, 64), (CONV_OUT + self.extra, HIDDEN), (HIDDEN, self.actions)][k]
    }
    /// `(weight offset, bias offset, inputs, outputs)` of layer `k` in `theta`.
    fn layer(&self, k: usize) -> (usize, usize, usize, usize) {
        let off: usize = (0..k).map(|j| self.dims(j)).map(|(i, o)| i * o + o).sum();
        let (inp, out) = self.dims(k);
        (off, off + inp * out, inp, out)
    }
    /// Refreshes `theta` from the candle variables (after a candle step or a load).
    fn sync(&mut self) -> Result<(), NnError> {
        self.theta.clear();
        for (w, b) in &self.vars {
            self.theta.extend(w.as_tensor().flatten_all()?.to_vec1::<f32>()?);
            self.theta.extend(b.as_tensor().to_vec1::<f32>()?);
        }
        self.stale.store(false, Ordering::Release);
        self.refresh();
        Ok(())
    }
    /// Re-derives the permuted conv weights after `theta` moved.
    fn refresh(&mut self) {
        let mut w = std::mem::take(&mut self.w_patch);
        fused::patch_order_weights(self, &mut w);
        self.w_patch = w;
    }
    /// Brings the candle variables up to date with `theta`, if it moved.
    fn push_vars(&self) {
        if !self.stale.swap(false, Ordering::AcqRel) {
            return;
        }
        for (k, (w, b)) in self.vars.iter().enumerate() {
            let (ow, ob, _, out) = self.layer(k);
            // Shapes and dtypes match by construction, so these cannot fail.
            let wt = Tensor::from_slice(&self.theta[ow..ob], w.dims(), &Device::Cpu).expect("weight shape");
            let bt = Tensor::from_slice(&self.theta[ob..ob + out], out, &Device::Cpu).expect("bias shape");
            w.set(&wt).expect("weight shape");
            b.set(&bt).expect("bias shape");
        }
    }
    /// The forward pass in candle's graph, the reference the fused pass is checked against:
    /// `patches` (conv1's input patches, from [`NatureCnn::inputs`]) and `extra`
    /// `[B, extra]` (or `None` when the network has none) → `[B, actions]`.
    pub fn forward_t(&self, patches: &Tensor, extra: Option<&Tensor>) -> candle_core::Result<Tensor> {
        self.push_vars();
        let rows = patches.dim(0)? / (SIDES[1] * SIDES[1]);
        let layer = |x: &Tensor, k: usize| -> candle_core::Result<Tensor> {
            let (w, b) = &self.vars[k];
            let w = w.as_tensor().flatten_from(1)?;
            x.matmul(&w.t()?)?.broadcast_add(b.as_tensor())?.relu()
        };
        // [B·400, 256] → [B·400, 32] → gather [B·81, 512] → [B·81, 64] → gather [B·49, 576] → [B·49, 64].
        let h = layer(patches, 0)?.reshape((rows, ()))?;
        let h = h.index_select(&self.patches[0], 1)?.reshape((rows * SIDES[2] * SIDES[2], ()))?;
        let h = layer(&h, 1)?.reshape((rows, ()))?;
        let h = h.index_select(&self.patches[1], 1)?.reshape((rows * SIDES[3] * SIDES[3], ()))?;
        let mut h = layer(&h, 2)?.reshape((rows, CONV_OUT))?;
        if let Some(e) = extra {
            h = Tensor::cat(&[&h, e], 1)?;
        }
        let (w1, b1) = &self.vars[3];
        let h = h.matmul(&w1.as_tensor().t()?)?.broadcast_add(b1.as_tensor())?.relu()?;
        let (w2, b2) = &self.vars[4];
        h.matmul(&w2.as_tensor().t()?)?.broadcast_add(b2.as_tensor())
    }
    /// Turns row-major `[rows, PIXELS + extra]` inputs into what `forward_t` takes: conv1's
    /// patches and the extra features.
    pub fn inputs(&self, x: &[f32], rows: usize) -> candle_core::Result<(Tensor, Option<Tensor>)> {
        let width = PIXELS + self.extra;
        assert_eq!(x.len(), rows * width, "inputs: x must be rows × (PIXELS + extra)");
        let mut pixels = vec![];
        first_patches(x, rows, width, &mut pixels);
        let k = CONVS[0].1;
        let patches = Tensor::from_vec(pixels, (rows * SIDES[1] * SIDES[1], INPUT[0] * k * k), &Device::Cpu)?;
        let extra = if self.extra > 0 {
            let ex: Vec<f32> = x.chunks_exact(width).flat_map(|row| &row[PIXELS..]).copied().collect();
            Some(Tensor::from_vec(ex, (rows, self.extra), &Device::Cpu)?)
        } else {
            None
        };
        Ok((patches, extra))
    }
    fn names() -> [&'static str; 5] {
        ["conv1", "conv2", "conv3", "fc1", "fc2"]
    }
}

/// Rows per forward pass in [`Network::predict`]: a batch's conv1 patches take 400 KB a
/// row, so larger calls run in slices of this many rows.
const PREDICT_ROWS: usize = 32;

impl Network for NatureCnn {
    fn input_dim(&self) -> usize {
        PIXELS + self.extra
    }
    fn output_dim(&self) -> usize {
        self.actions
    }
    /// The fused forward pass (no candle), in slices of 32 rows.
    fn predict(&self, x: &[f32], rows: usize, out: &mut Vec<f32>, ws: &mut Workspace) {
        let width = self.input_dim();
        assert_eq!(x.len(), rows * width, "predict: x must be rows × input_dim");
        out.clear();
        for chunk in x.chunks(PREDICT_ROWS * width) {
            out.extend_from_slice(fused::forward(self, chunk, chunk.len() / width, ws.cnn(), false));
        }
    }
}

impl Fused for NatureCnn {
    type Tape = CnnTape;
    fn forward_tape<'t>(&self, x: &[f32], rows: usize, tape: &'t mut CnnTape) -> &'t [f32] {
        fused::forward(self, x, rows, tape, true)
    }
    fn backward(&self, tape: &mut CnnTape, dout: &[f32], grads: &mut Vec<f32>) {
        fused::backward(self, tape, dout, grads)
    }
    fn theta(&self) -> &[f32] {
        &self.theta
    }
    fn update_theta(&mut self, f: impl FnOnce(&mut [f32])) {
        f(&mut self.theta);
        self.stale.store(true, Ordering::Release);
        self.refresh();
    }
    fn workers(&self) -> Option<&Workers> {
        Some(&self.workers)
    }
}

impl Trainable for NatureCnn {
    fn vars(&self) -> Vec<Var> {
        self.push_vars();
        self.vars.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect()
    }
    fn forward_rows(&self, x: &[f32], rows: usize) -> candle_core::Result<Tensor> {
        let (patches, extra) = self.inputs(x, rows)?;
        self.forward_t(&patches, extra.as_ref())
    }
    fn after_update(&mut self) -> Result<(), NnError> {
        self.sync()
    }
    /// On the master weights, without candle: `θ ← τ·θ_other + (1 − τ)·θ` in `f32`.
    fn polyak_from(&mut self, other: &Self, tau: f64) -> Result<(), NnError> {
        if (other.extra, other.actions) != (self.extra, self.actions) {
            return Err(NnError::Shape("polyak_from: networks differ in shape".into()));
        }
        let (a, b) = (tau as f32, (1.0 - tau) as f32);
        for (m, &t) in self.theta.iter_mut().zip(&other.theta) {
            *m = if tau == 1.0 { t } else { t * a + *m * b };
        }
        self.stale.store(true, Ordering::Release);
        self.refresh();
        Ok(())
    }
    fn all_finite(&self) -> Result<bool, NnError> {
        Ok(self.theta.iter().all(|v| v.is_finite()))
    }
    /// Writes the weights to a safetensors file (`conv1.weight`, …, `fc2.bias`).
    fn save(&self, path: &Path) -> Result<(), NnError> {
        self.push_vars();
        let mut t = HashMap::new();
        for (name, (w, b)) in Self::names().iter().zip(&self.vars) {
            t.insert(format!("{name}.weight"), w.as_tensor().clone());
            t.insert(format!("{name}.bias"), b.as_tensor().clone());
        }
        candle_core::safetensors::save(&t, path)?;
        Ok(())
    }
    /// Reads weights written by `save` for a network of the same shape. Every tensor is
    /// checked before any is set, so a refused file leaves the network as it was.
    fn load(&mut self, path: &Path) -> Result<(), NnError> {
        let bad = |why: String| NnError::Checkpoint { path: path.display().to_string(), why };
        let t = candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| bad(format!("unreadable ({e})")))?;
        let mut found = vec![];
        for (name, (w, b)) in Self::names().iter().zip(&self.vars) {
            for (suffix, var) in [("weight", w), ("bias", b)] {
                let key = format!("{name}.{suffix}");
                let v = t.get(&key).ok_or_else(|| bad(format!("missing tensor {key}")))?;
                if v.dims() != var.dims() || v.dtype() != DType::F32 {
                    return Err(bad(format!(
                        "tensor {key} is {:?} {:?}, this network needs {:?} F32",
                        v.dtype(),
                        v.dims(),
                        var.dims()
                    )));
                }
                found.push((var.clone(), v));
            }
        }
        for (var, v) in found {
            var.set(v)?;
        }
        self.sync()
    }
}
