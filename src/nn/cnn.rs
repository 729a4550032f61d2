//! The Nature CNN (Mnih et al. 2015) as a Q-network, on candle.
//!
//! `[B, 4, 84, 84]` pixels in `[0, 1]` → conv 32×8×8 stride 4 → ReLU → conv 64×4×4 stride 2
//! → ReLU → conv 64×3×3 stride 1 → ReLU → flatten (3136) → optionally concatenated with
//! `extra` features (AMDP's one-hot pending actions) → linear 512 → ReLU → linear
//! `n_actions`. Weights are initialised as PyTorch initialises `Conv2d` and `Linear`
//! (uniform in `±1/√fan_in`), from our generator, and keep PyTorch's shapes.
//!
//! The convolutions run as im2col + matrix product, not as candle's `conv2d`: on the CPU its
//! backward pass (a transposed convolution, computed even for the input pixels) made one
//! batch-32 update cost 287 ms, against the matrix products' fraction of that. The first
//! layer's patches are gathered outside the graph, since pixels need no gradient; the next
//! two gather with `index_select`, whose backward is a cheap `index_add`. Activations are
//! position-major (NHWC), so `fc1` sees the flattened features in `(y, x, channel)` order
//! where PyTorch's would be `(channel, y, x)`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};

use super::{Network, NnError, Trainable, Workspace};
use crate::rng::{Rng, RngExt};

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
    /// conv1..3 then fc1, fc2, each `(weight, bias)`.
    vars: Vec<(Var, Var)>,
    /// Gather indices of conv2's and conv3's patches into the previous layer's activations.
    patches: [Tensor; 2],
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

/// conv1's patches of `[rows, 4, 84, 84]` pixels as `[rows · 400, 256]`, weight order
/// `(channel, ky, kx)`.
fn first_patches(x: &[f32], rows: usize) -> Vec<f32> {
    let (side, c, k, stride, out) = (SIDES[0], INPUT[0], CONVS[0].1, CONVS[0].2, SIDES[1]);
    let width = c * k * k;
    let mut cols = vec![0f32; rows * out * out * width];
    for r in 0..rows {
        let img = &x[r * PIXELS..(r + 1) * PIXELS];
        for oy in 0..out {
            for ox in 0..out {
                let dst = &mut cols[((r * out + oy) * out + ox) * width..][..width];
                for ch in 0..c {
                    for ky in 0..k {
                        let src = ch * side * side + (oy * stride + ky) * side + ox * stride;
                        dst[(ch * k + ky) * k..][..k].copy_from_slice(&img[src..src + k]);
                    }
                }
            }
        }
    }
    cols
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
        let patches = [
            Tensor::from_vec(
                patch_indices(SIDES[1], CONVS[0].0, CONVS[1].1, CONVS[1].2),
                SIDES[2] * SIDES[2] * CONVS[0].0 * CONVS[1].1 * CONVS[1].1,
                &Device::Cpu,
            )?,
            Tensor::from_vec(
                patch_indices(SIDES[2], CONVS[1].0, CONVS[2].1, CONVS[2].2),
                SIDES[3] * SIDES[3] * CONVS[1].0 * CONVS[2].1 * CONVS[2].1,
                &Device::Cpu,
            )?,
        ];
        Ok(Self { extra, actions, vars, patches })
    }
    /// Extra features after the convolutions.
    pub fn extra(&self) -> usize {
        self.extra
    }
    /// The forward pass: `patches` (conv1's input patches, from [`NatureCnn::inputs`]) and
    /// `extra` `[B, extra]` (or `None` when the network has none) → `[B, actions]`.
    pub fn forward_t(&self, patches: &Tensor, extra: Option<&Tensor>) -> candle_core::Result<Tensor> {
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
        let (pixels, extra): (Vec<f32>, Vec<f32>) = if self.extra == 0 {
            (first_patches(x, rows), vec![])
        } else {
            let mut px = Vec::with_capacity(rows * PIXELS);
            let mut ex = Vec::with_capacity(rows * self.extra);
            for row in x.chunks_exact(width) {
                px.extend_from_slice(&row[..PIXELS]);
                ex.extend_from_slice(&row[PIXELS..]);
            }
            (first_patches(&px, rows), ex)
        };
        let k = CONVS[0].1;
        let patches = Tensor::from_vec(pixels, (rows * SIDES[1] * SIDES[1], INPUT[0] * k * k), &Device::Cpu)?;
        let extra =
            if self.extra > 0 { Some(Tensor::from_vec(extra, (rows, self.extra), &Device::Cpu)?) } else { None };
        Ok((patches, extra))
    }
    fn names() -> [&'static str; 5] {
        ["conv1", "conv2", "conv3", "fc1", "fc2"]
    }
}

impl Network for NatureCnn {
    fn input_dim(&self) -> usize {
        PIXELS + self.extra
    }
    fn output_dim(&self) -> usize {
        self.actions
    }
    fn predict(&self, x: &[f32], rows: usize, out: &mut Vec<f32>, _ws: &mut Workspace) {
        assert_eq!(x.len(), rows * self.input_dim(), "predict: x must be rows × input_dim");
        let q = self
            .inputs(x, rows)
            .and_then(|(p, e)| self.forward_t(&p, e.as_ref()))
            .and_then(|q| q.flatten_all()?.to_vec1::<f32>())
            .expect("candle CPU ops on well-shaped inputs do not fail");
        out.clear();
        out.extend_from_slice(&q);
    }
}

impl Trainable for NatureCnn {
    fn vars(&self) -> Vec<Var> {
        self.vars.iter().flat_map(|(w, b)| [w.clone(), b.clone()]).collect()
    }
    fn forward_rows(&self, x: &[f32], rows: usize) -> candle_core::Result<Tensor> {
        let (patches, extra) = self.inputs(x, rows)?;
        self.forward_t(&patches, extra.as_ref())
    }
    /// Writes the weights to a safetensors file (`conv1.weight`, …, `fc2.bias`).
    fn save(&self, path: &Path) -> Result<(), NnError> {
        let mut t = HashMap::new();
        for (name, (w, b)) in Self::names().iter().zip(&self.vars) {
            t.insert(format!("{name}.weight"), w.as_tensor().clone());
            t.insert(format!("{name}.bias"), b.as_tensor().clone());
        }
        candle_core::safetensors::save(&t, path)?;
        Ok(())
    }
    /// Reads weights written by `save` for a network of the same shape.
    fn load(&mut self, path: &Path) -> Result<(), NnError> {
        let bad = |why: String| NnError::Checkpoint { path: path.display().to_string(), why };
        let t = candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| bad(format!("unreadable ({e})")))?;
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
                var.set(v)?;
            }
        }
        Ok(())
    }
}
