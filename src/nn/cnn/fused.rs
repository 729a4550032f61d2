//! The Nature CNN's forward and backward passes on plain buffers: im2col, one matrix
//! product per layer ([`crate::nn::gemm`]), and the ReLUs in place.
//!
//! Shapes for `B` rows (each product is `[rows, in] · Wᵀ`, `W` being `[out, in]`):
//!
//! | layer | input | output |
//! |---|---|---|
//! | conv1 | patches `[B·400, 256]` | `a1 [B·400, 32]`, one image `[20, 20, 32]` |
//! | conv2 | patches of `a1`, `[B·81, 512]` | `a2 [B·81, 64]` |
//! | conv3 | patches of `a2`, `[B·49, 576]` | `a3 [B·49, 64]`, one image 3136 features |
//! | fc1 | `h = [a3 ‖ extra]`, `[B, 3136 + extra]` | `a4 [B, 512]` |
//! | fc2 | `a4` | `q [B, actions]` |
//!
//! conv2's and conv3's patches are gathered in `(ky, kx, channel)` order, not PyTorch's
//! `(channel, ky, kx)`: in an NHWC map one kernel row of a patch is then one contiguous run
//! of `k · channels` values, copied whole. The network keeps their weights permuted to
//! match beside `theta` (refreshed whenever `theta` moves, not at every pass), and their
//! gradients are permuted back, so `theta` keeps PyTorch's layout.
//!
//! The backward pass goes layer by layer from the top: `∂z = ∂a ⊙ [a > 0]`, `∂W = ∂zᵀ · x`,
//! `∂b = Σ_rows ∂z`, and `∂x = ∂z · W`, which for conv2 and conv3 is added back onto the
//! activations the patches were gathered from (col2im). conv1's input is pixels, so its
//! `∂x` is never formed.

use super::{CONV_OUT, CONVS, FIRST_PATCHES, HIDDEN, NatureCnn, SIDES, first_patches_into};
use crate::nn::gemm::{View, matmul, matmul_on};
use crate::par::Workers;

/// conv1's output positions per image.
const POSITIONS1: usize = SIDES[1] * SIDES[1];

/// A convolution over an NHWC map of side `side` with `c` channels, as im2col sees it.
#[derive(Clone, Copy, Debug)]
struct Conv {
    side: usize,
    c: usize,
    k: usize,
    stride: usize,
    out: usize,
}

/// conv2 over conv1's output, and conv3 over conv2's.
const CONV2: Conv = Conv { side: SIDES[1], c: CONVS[0].0, k: CONVS[1].1, stride: CONVS[1].2, out: SIDES[2] };
const CONV3: Conv = Conv { side: SIDES[2], c: CONVS[1].0, k: CONVS[2].1, stride: CONVS[2].2, out: SIDES[3] };

impl Conv {
    /// Values per patch.
    const fn patch(&self) -> usize {
        self.k * self.k * self.c
    }
    /// Values per input image.
    const fn input(&self) -> usize {
        self.side * self.side * self.c
    }
    /// Output positions per image.
    const fn positions(&self) -> usize {
        self.out * self.out
    }
    /// Length of one kernel row of a patch, contiguous in the input.
    const fn run(&self) -> usize {
        self.k * self.c
    }
    /// Where each run starts in one image's input, in patch order: output positions
    /// row-major, then kernel rows.
    fn runs(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.out).flat_map(move |oy| {
            (0..self.out).flat_map(move |ox| {
                (0..self.k).map(move |ky| ((oy * self.stride + ky) * self.side + ox * self.stride) * self.c)
            })
        })
    }
    /// Index in PyTorch's `(channel, ky, kx)` order of each weight in `(ky, kx, channel)` order.
    fn pytorch_index(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.k).flat_map(move |ky| {
            (0..self.k).flat_map(move |kx| (0..self.c).map(move |ch| (ch * self.k + ky) * self.k + kx))
        })
    }
    /// `w` (`out × patch`, PyTorch order) in this module's patch order, into `dst`.
    fn weight_to_patch_order(&self, w: &[f32], dst: &mut Vec<f32>) {
        dst.clear();
        for row in w.chunks_exact(self.patch()) {
            dst.extend(self.pytorch_index().map(|j| row[j]));
        }
    }
    /// The inverse of [`Conv::weight_to_patch_order`], into `dst` (`out × patch`).
    fn weight_to_pytorch_order(&self, w: &[f32], dst: &mut [f32]) {
        for (row, out) in w.chunks_exact(self.patch()).zip(dst.chunks_exact_mut(self.patch())) {
            for (&v, j) in row.iter().zip(self.pytorch_index()) {
                out[j] = v;
            }
        }
    }
    /// im2col: every image's patches, `[rows · positions, patch]`, from `src`
    /// (`rows × input`).
    fn gather(&self, on: &Workers, src: &[f32], rows: usize, dst: &mut Vec<f32>) {
        let (run, per) = (self.run(), self.positions() * self.patch());
        by_halves(on, sized(dst, rows * per), rows, per, |first, dst| {
            for (img, out) in src[first * self.input()..].chunks_exact(self.input()).zip(dst.chunks_exact_mut(per)) {
                for (start, chunk) in self.runs().zip(out.chunks_exact_mut(run)) {
                    chunk.copy_from_slice(&img[start..start + run]);
                }
            }
        });
    }
    /// col2im, the adjoint of [`Conv::gather`]: every patch value added back where it was
    /// gathered from, into `dst` (`rows × input`, zeroed first).
    fn scatter(&self, on: &Workers, src: &[f32], rows: usize, dst: &mut Vec<f32>) {
        let (run, per) = (self.run(), self.positions() * self.patch());
        by_halves(on, sized(dst, rows * self.input()), rows, self.input(), |first, dst| {
            dst.fill(0.0);
            for (img, grads) in dst.chunks_exact_mut(self.input()).zip(src[first * per..].chunks_exact(per)) {
                for (start, chunk) in self.runs().zip(grads.chunks_exact(run)) {
                    for (d, &g) in img[start..start + run].iter_mut().zip(chunk) {
                        *d += g;
                    }
                }
            }
        });
    }
}

/// The activations of one forward pass, kept for the backward pass, and the backward
/// pass's buffers; keep one and reuse it, so that no pass allocates once it has grown.
#[derive(Clone, Debug, Default)]
pub struct CnnTape {
    rows: usize,
    /// Whether the last forward pass kept what [`backward`] needs (conv1's patches).
    taped: bool,
    p1: Vec<f32>,
    a1: Vec<f32>,
    p2: Vec<f32>,
    a2: Vec<f32>,
    p3: Vec<f32>,
    a3: Vec<f32>,
    h: Vec<f32>,
    a4: Vec<f32>,
    q: Vec<f32>,
    /// Two gradient buffers that the backward pass alternates between, and a weight
    /// gradient in patch order.
    grad: Vec<f32>,
    grad_other: Vec<f32>,
    grad_w: Vec<f32>,
}

impl CnnTape {
    /// The output of the last forward pass, `rows × actions`.
    pub fn output(&self) -> &[f32] {
        &self.q
    }
}

/// `f(first, part)` on `on` for the two halves of `rows` images whose outputs are `per`
/// values each in `dst`: `part` holds the outputs of the images from `first` on. Each
/// image's outputs depend on that image alone, so the halves give the bits of one pass.
fn by_halves(on: &Workers, dst: &mut [f32], rows: usize, per: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    if rows < 2 || on.threads() < 2 {
        return f(0, dst);
    }
    let mid = rows.div_ceil(2);
    let (lo, hi) = dst.split_at_mut(mid * per);
    on.each(&mut [(0, lo), (mid, hi)], |_, (first, part)| f(*first, part));
}

/// Resizes `v` to `n` values, reusing its allocation; callers overwrite every value.
pub(super) fn sized(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    if v.len() != n {
        v.clear();
        v.resize(n, 0.0);
    }
    v
}

/// conv2's and conv3's weights of `net`'s `theta` in patch order, into `out` (reusing its
/// buffers): what the network keeps beside `theta` whenever `theta` moves.
pub(super) fn patch_order_weights(net: &NatureCnn, out: &mut [Vec<f32>; 2]) {
    for (k, conv) in [(1, CONV2), (2, CONV3)] {
        conv.weight_to_patch_order(params(net, k).0, &mut out[k - 1]);
    }
}

/// `y = x · wᵀ + b` over `rows` rows of `x` (`w`: `out × in`), then ReLU if `relu`.
fn dense(on: &Workers, x: &[f32], rows: usize, w: &[f32], b: &[f32], y: &mut Vec<f32>, relu: bool) {
    let y = sized(y, rows * b.len());
    dense_into(Some(on), x, rows, w, b, y, relu);
}

/// [`dense`] into `y` (`rows × out`), with the product split over `on` or, without it, on
/// the calling thread; the bits are the same either way.
fn dense_into(on: Option<&Workers>, x: &[f32], rows: usize, w: &[f32], b: &[f32], y: &mut [f32], relu: bool) {
    let out = b.len();
    for row in y.chunks_exact_mut(out) {
        row.copy_from_slice(b);
    }
    let (a, wt) = (View::new(x, rows, w.len() / out), View::new(w, out, w.len() / out).t());
    match on {
        Some(on) => matmul_on(on, a, wt, y, true),
        None => matmul(a, wt, y, true),
    }
    if relu {
        y.iter_mut().for_each(|v| *v = v.max(0.0));
    }
}

/// Images per slice of conv1 in a pass that keeps no tape: one image's patches take 400 KB,
/// so a slice's stay in cache instead of a batch's 13 MB going out to memory and back.
const SLICE: usize = 2;

thread_local! {
    /// A slice's conv1 patches, per thread.
    static SLICE_PATCHES: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// conv1's activations of `rows` inputs into `a1`, `SLICE` images at a time, without keeping
/// the patches. Each slice's product has more than 64 rows, so `gemm` sums every output as in
/// the whole batch's product: the bits are those of the taped pass (tested).
fn conv1_untaped(on: &Workers, x: &[f32], rows: usize, width: usize, (w, b): (&[f32], &[f32]), a1: &mut Vec<f32>) {
    let per = POSITIONS1 * b.len();
    by_halves(on, sized(a1, rows * per), rows, per, |first, dst| {
        SLICE_PATCHES.with_borrow_mut(|patches| {
            for (j, y) in dst.chunks_mut(SLICE * per).enumerate() {
                let images = y.len() / per;
                let patches = sized(patches, images * FIRST_PATCHES);
                first_patches_into(x, first + j * SLICE, width, patches);
                dense_into(None, patches, images * POSITIONS1, w, b, y, true);
            }
        })
    });
}

/// Layer `k`'s weight and bias in `theta`.
fn params(net: &NatureCnn, k: usize) -> (&[f32], &[f32]) {
    let (ow, ob, _, out) = net.layer(k);
    (&net.theta[ow..ob], &net.theta[ob..ob + out])
}

/// The forward pass of `rows` inputs (`rows × input_dim`), keeping every activation in
/// `t` for [`backward`] (with `taped`; otherwise conv1's patches are not kept); returns
/// `q`, `rows × actions`.
pub(super) fn forward<'t>(net: &NatureCnn, x: &[f32], rows: usize, t: &'t mut CnnTape, taped: bool) -> &'t [f32] {
    use crate::nn::Network;
    let width = net.input_dim();
    assert_eq!(x.len(), rows * width, "forward_tape: x must be rows × input_dim");
    (t.rows, t.taped) = (rows, taped);
    let on = &net.workers;
    let (w, b) = params(net, 0);
    if taped {
        by_halves(on, sized(&mut t.p1, rows * FIRST_PATCHES), rows, FIRST_PATCHES, |first, dst| {
            first_patches_into(x, first, width, dst)
        });
        dense(on, &t.p1, rows * POSITIONS1, w, b, &mut t.a1, true);
    } else {
        conv1_untaped(on, x, rows, width, (w, b), &mut t.a1);
    }
    CONV2.gather(on, &t.a1, rows, &mut t.p2);
    dense(on, &t.p2, rows * CONV2.positions(), &net.w_patch[0], params(net, 1).1, &mut t.a2, true);
    CONV3.gather(on, &t.a2, rows, &mut t.p3);
    dense(on, &t.p3, rows * CONV3.positions(), &net.w_patch[1], params(net, 2).1, &mut t.a3, true);
    // fc1's input: each image's 3136 conv features, then its extra features.
    let fc_in = CONV_OUT + net.extra;
    let h = sized(&mut t.h, rows * fc_in);
    for ((h, a3), x) in h.chunks_exact_mut(fc_in).zip(t.a3.chunks_exact(CONV_OUT)).zip(x.chunks_exact(width)) {
        h[..CONV_OUT].copy_from_slice(a3);
        h[CONV_OUT..].copy_from_slice(&x[width - net.extra..]);
    }
    let ((w3, b3), (w4, b4)) = (params(net, 3), params(net, 4));
    dense(on, &t.h, rows, w3, b3, &mut t.a4, true);
    dense(on, &t.a4, rows, w4, b4, &mut t.q, false);
    &t.q
}

/// `∂W = ∂zᵀ · x` and `∂b = Σ_rows ∂z` from `∂z` (`rows × out`) and the input `x`
/// (`rows × in`), into `gw` (`out × in`) and `gb` (`out`), overwritten.
fn weight_grads(on: &Workers, x: &[f32], dz: &[f32], rows: usize, gw: &mut [f32], gb: &mut [f32]) {
    let out = gb.len();
    matmul_on(on, View::new(dz, rows, out).t(), View::new(x, rows, gw.len() / out), gw, false);
    gb.fill(0.0);
    for row in dz.chunks_exact(out) {
        for (b, &g) in gb.iter_mut().zip(row) {
            *b += g;
        }
    }
}

/// Layer `k`'s gradient buffers in `grads` (`theta`'s layout): its weight's, its bias's.
fn grads_of<'g>(net: &NatureCnn, k: usize, grads: &'g mut [f32]) -> (&'g mut [f32], &'g mut [f32]) {
    let (ow, ob, _, out) = net.layer(k);
    grads[ow..ob + out].split_at_mut(ob - ow)
}

/// `∂x = ∂z · w` (`w`: `out × in`) for the first `cols` inputs, into `dx` (`rows × cols`).
fn input_grads(on: &Workers, dz: &[f32], rows: usize, w: &[f32], out: usize, cols: usize, dx: &mut Vec<f32>) {
    let dx = sized(dx, rows * cols);
    matmul_on(on, View::new(dz, rows, out), View::strided(w, out, cols, w.len() / out, 1), dx, false);
}

/// Through a ReLU whose output was `a`: `g ← g ⊙ [a > 0]`. A select, not a branch: about
/// half the units are off, unpredictably.
fn relu_back(g: &mut [f32], a: &[f32]) {
    for (g, &a) in g.iter_mut().zip(a) {
        *g = if a > 0.0 { *g } else { 0.0 };
    }
}

/// Back-propagates `dout = ∂L/∂q` (`rows × actions`) through the pass recorded in `t`,
/// writing `∂L/∂θ` into `grads` in `theta`'s layout (overwritten, not accumulated).
pub(super) fn backward(net: &NatureCnn, t: &mut CnnTape, dout: &[f32], grads: &mut Vec<f32>) {
    let (rows, actions) = (t.rows, net.actions);
    assert_eq!(dout.len(), rows * actions, "backward: dout must be rows × output_dim");
    assert!(t.taped, "backward: the last forward pass on this tape kept no tape (predict's pass)");
    let grads = sized(grads, net.theta.len());
    let on = &net.workers;
    let CnnTape { p1, a1, p2, a2, p3, a3, h, a4, grad, grad_other, grad_w, .. } = t;
    // fc2, then fc1 through its ReLU.
    let (gw, gb) = grads_of(net, 4, grads);
    weight_grads(on, a4, dout, rows, gw, gb);
    input_grads(on, dout, rows, params(net, 4).0, actions, HIDDEN, grad);
    relu_back(grad, a4);
    let (gw, gb) = grads_of(net, 3, grads);
    weight_grads(on, h, grad, rows, gw, gb);
    // fc1's gradient reaches conv3 through its conv features only, not the extra inputs.
    input_grads(on, grad, rows, params(net, 3).0, HIDDEN, CONV_OUT, grad_other);
    std::mem::swap(grad, grad_other);
    relu_back(grad, a3);
    // conv3, then conv2: each weight gradient in patch order, then PyTorch's; each input
    // gradient onto the patches, then added back onto the map below (col2im).
    for (k, conv, patches, below) in [(2, CONV3, &*p3, &*a2), (1, CONV2, &*p2, &*a1)] {
        let (prows, out) = (rows * conv.positions(), net.dims(k).1);
        let (gw, gb) = grads_of(net, k, grads);
        grad_w.resize(gw.len(), 0.0);
        weight_grads(on, patches, grad, prows, grad_w, gb);
        conv.weight_to_pytorch_order(grad_w, gw);
        input_grads(on, grad, prows, &net.w_patch[k - 1], out, conv.patch(), grad_other);
        conv.scatter(on, grad_other, rows, grad);
        relu_back(grad, below);
    }
    // conv1, whose input (the pixels) needs no gradient.
    let (gw, gb) = grads_of(net, 0, grads);
    weight_grads(on, p1, grad, rows * POSITIONS1, gw, gb);
}
