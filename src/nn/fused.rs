//! Fused training of small MLPs: a forward pass that keeps its activations (a [`Tape`]),
//! the backward pass, global-norm clipping and Adam, all on plain `f32` buffers.
//!
//! Why: for a 2×64 network candle spends about ten times the arithmetic on per-op
//! bookkeeping (graph nodes, allocations, locks). Here one update is a handful of loops
//! over the master weights ([`Mlp::theta`]). candle stays the reference: the tests check
//! these gradients and Adam steps against candle's autograd and `AdamW` on random networks.
//!
//! Shapes: a batch is `rows × in`, row-major. Layer `k` maps `a_k` (`rows × in_k`) to
//! `z_k = a_k W_kᵀ + b_k` (`rows × out_k`), and `a_{k+1} = relu(z_k)` except after the last
//! layer.

use super::Network;
use super::kernel::matmul;
use super::mlp::{ActiveRows, Mlp, coded_first_layer, dense_layer};
use crate::par::Workers;

/// The activations of one forward pass, for the backward pass that follows it.
#[derive(Clone, Debug, Default)]
pub struct Tape {
    /// `acts[0]` is the input, `acts[k + 1]` layer `k`'s output (after its ReLU, if any).
    acts: Vec<Vec<f32>>,
    /// `∂L/∂a` of the layer being back-propagated, and of the one below it.
    grad: Vec<f32>,
    grad_below: Vec<f32>,
    /// `∂z` transposed.
    grad_t: Vec<f32>,
    rows: usize,
    /// A coded network's active input features, row by row (`acts[0]` stays empty).
    active: ActiveRows,
    /// The first layer's weight gradient of a coded network, transposed; see
    /// [`coded_weight_grad`].
    coded: CodedGrad,
}

/// `∂W` of a coded first layer as `[in][out]` rows, zero between passes, and which rows
/// the pass touched.
#[derive(Clone, Debug, Default)]
struct CodedGrad {
    rows_t: Vec<f32>,
    touched: Vec<bool>,
    order: Vec<u32>,
}

/// `∂W[o][i] = Σ_rows ∂z[r][o]·x[r][i]` over each row's few active features `i`, into
/// `gw` (`[out][in]`, zero on entry).
///
/// Accumulated straight into `gw`, each term was a load and a store `in` floats from the
/// last: about four fifths of the backward pass of a tile-coded network (perf). So the
/// sums go into the transposed rows, contiguous over `o` and vectorised, and each touched
/// row is then written out once. Every `(o, i)` still adds its terms in the same order,
/// the rows in turn, from zero, so the bits are those of the direct loop.
fn coded_weight_grad(grad: &[f32], out: usize, inp: usize, active: &ActiveRows, acc: &mut CodedGrad, gw: &mut [f32]) {
    let CodedGrad { rows_t, touched, order } = acc;
    if rows_t.len() != inp * out || touched.len() != inp {
        rows_t.clear();
        rows_t.resize(inp * out, 0.0);
        touched.clear();
        touched.resize(inp, false);
    }
    order.clear();
    for (r, dz) in grad.chunks_exact(out).enumerate() {
        let (idx, val) = active.row(r);
        for (&i, &v) in idx.iter().zip(val) {
            let i = i as usize;
            if !touched[i] {
                touched[i] = true;
                order.push(i as u32);
            }
            for (a, &g) in rows_t[i * out..(i + 1) * out].iter_mut().zip(dz) {
                *a += g * v;
            }
        }
    }
    for &i in order.iter() {
        let i = i as usize;
        let row = &mut rows_t[i * out..(i + 1) * out];
        for (o, a) in row.iter_mut().enumerate() {
            gw[o * inp + i] = *a;
            *a = 0.0;
        }
        touched[i] = false;
    }
}

impl Tape {
    /// The network's output of the last [`Mlp::forward_tape`], `rows × out`.
    pub fn output(&self) -> &[f32] {
        self.acts.last().map_or(&[], |a| a.as_slice())
    }
}

impl Mlp {
    /// The forward pass of `rows` inputs, keeping every activation in `tape`; returns the
    /// output, `rows × out`. Uses the inference kernel, so the output equals
    /// [`Network::predict`](super::Network::predict)'s bit for bit.
    pub fn forward_tape<'t>(&self, x: &[f32], rows: usize, tape: &'t mut Tape) -> &'t [f32] {
        let layers = self.dims().len() - 1;
        assert_eq!(x.len(), rows * self.input_dim(), "forward_tape: x must be rows × input_dim");
        tape.rows = rows;
        tape.acts.resize_with(layers + 1, Vec::new);
        tape.acts[0].clear();
        let code = self.code();
        if code.is_none() {
            tape.acts[0].extend_from_slice(x);
        }
        let Tape { acts, active, .. } = &mut *tape;
        for k in 0..layers {
            let (below, above) = acts.split_at_mut(k + 1);
            let y = &mut above[0];
            y.clear();
            y.resize(rows * self.dims()[k + 1], 0.0);
            if k == 0 && code.is_some() {
                coded_first_layer(self, x, rows, y, k + 1 < layers, active);
            } else {
                dense_layer(self, k, &below[k], y, rows, k + 1 < layers);
            }
        }
        tape.output()
    }

    /// Back-propagates `dout = ∂L/∂output` (`rows × out`) through the pass recorded in
    /// `tape`, writing `∂L/∂θ` into `grads` in [`Mlp::theta`]'s layout (overwritten, not
    /// accumulated).
    ///
    /// Layer by layer from the top: `∂z = ∂a ⊙ [a > 0]` (ReLU layers), `∂W = ∂zᵀ a_below`,
    /// `∂b = Σ_rows ∂z`, `∂a_below = ∂z W`, the two products by our register-blocked kernel.
    pub fn backward(&self, tape: &mut Tape, dout: &[f32], grads: &mut Vec<f32>) {
        let layers = self.dims().len() - 1;
        let rows = tape.rows;
        assert_eq!(dout.len(), rows * self.dims()[layers], "backward: dout must be rows × output_dim");
        grads.clear();
        grads.resize(self.theta().len(), 0.0);
        let Tape { acts, grad, grad_below, grad_t, active, coded, .. } = tape;
        grad.clear();
        grad.extend_from_slice(dout);
        let theta = self.theta();
        for k in (0..layers).rev() {
            let (ow, ob, inp, out) = self.layer(k);
            if k + 1 < layers {
                // Through this layer's ReLU: its output is acts[k + 1].
                // A select, not a branch: half the units are off, unpredictably.
                for (g, &a) in grad.iter_mut().zip(&acts[k + 1]) {
                    *g = if a > 0.0 { *g } else { 0.0 };
                }
            }
            // ∂zᵀ, `out × rows`, so that ∂W is a product of row-major operands.
            grad_t.clear();
            grad_t.resize(out * rows, 0.0);
            for (r, dz) in grad.chunks_exact(out).enumerate() {
                for (o, &g) in dz.iter().enumerate() {
                    grad_t[o * rows + r] = g;
                }
            }
            let (gw, gb) = grads[ow..ob + out].split_at_mut(ob - ow);
            if k == 0 && self.code().is_some() {
                coded_weight_grad(grad, out, inp, active, coded, gw);
            } else {
                matmul(grad_t, out, rows, &acts[k], inp, inp, gw);
            }
            for (b, col) in gb.iter_mut().zip(grad_t.chunks_exact(rows)) {
                *b = col.iter().sum();
            }
            if k > 0 {
                grad_below.clear();
                grad_below.resize(rows * inp, 0.0);
                matmul(grad, rows, out, &theta[ow..ob], inp, inp, grad_below);
                std::mem::swap(grad, grad_below);
            }
        }
    }
}

/// Scales `grads` so that their global L2 norm is at most `max_norm`, as
/// `q::ddqn::clip_grad_norm` does for candle's gradients: by `max_norm / (norm + 1e-6)`.
///
/// The norm is the sum of squares in index order, whose bits the runs keep. That sum is
/// one chain of dependent additions, about a seventh of an AMDP run on tile features
/// (perf), so a sum in eight independent lanes decides first ([`screen`]), and the
/// ordered sum runs only when the lanes cannot tell what it would give.
pub fn clip_global_norm(grads: &mut [f32], max_norm: f64) {
    let scale = match screen(grads, max_norm) {
        Screen::Within => return,
        Screen::Scale(scale) => scale,
        Screen::Ordered => {
            let norm = grads.iter().map(|&g| g as f64 * g as f64).sum::<f64>().sqrt();
            // Not `norm <= max_norm`: a NaN on either side scales nothing.
            if norm.partial_cmp(&max_norm) != Some(std::cmp::Ordering::Greater) {
                return;
            }
            clip_scale(max_norm, norm)
        }
    };
    grads.iter_mut().for_each(|g| *g *= scale);
}

/// The factor a clip scales by at norm `norm`. One function for the ordered path and for
/// both ends of [`screen`]'s bounds, whose proof needs the very same operations.
#[inline(always)]
fn clip_scale(max_norm: f64, norm: f64) -> f32 {
    (max_norm / (norm + 1e-6)) as f32
}

/// What the ordered clip of some gradients does, as far as [`screen`] can tell.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Screen {
    /// The norm is at most `max_norm`: nothing is scaled.
    Within,
    /// Everything is scaled by this factor, the ordered computation's to the bit.
    Scale(f32),
    /// Too close to call: the ordered sum decides.
    Ordered,
}

/// The clip of `grads` decided from a sum of their squares in eight lanes.
///
/// Each square of an `f32` is exact in `f64` (24-bit significands, 48-bit product), so
/// both orders sum the same nonnegative terms, and each lies within a relative
/// `γ = (n − 1)·u / (1 − (n − 1)·u)` of the exact sum (`u = 2⁻⁵³`; Higham, *Accuracy and
/// Stability of Numerical Algorithms*, §4.2). So the ordered sum lies in
/// `[lanes·(1 − γ)/(1 + γ), lanes·(1 + γ)/(1 − γ)]`, widened here to `8(n + 1)·u` (at least
/// four times what that needs) for the rounding of the
/// bounds themselves. Every later step (the square root, `+ 1e-6`, `max_norm / ·`, the
/// cast to `f32`) is a correctly rounded, monotone operation, so the ordered result lies
/// between the results at the two ends: where they agree, it is theirs. They disagree
/// only when the norm sits within about `10⁻¹¹` of `max_norm` or of a rounding boundary of
/// the `f32` scale, one update in thousands. A NaN or an infinity takes the ordered path.
fn screen(grads: &[f32], max_norm: f64) -> Screen {
    const LANES: usize = 8;
    let n = grads.len();
    if n >= 1 << 40 || !(max_norm.is_finite() && max_norm > 0.0) {
        return Screen::Ordered;
    }
    let mut acc = [0.0f64; LANES];
    let chunks = grads.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &g) in acc.iter_mut().zip(c) {
            *a += g as f64 * g as f64;
        }
    }
    for (a, &g) in acc.iter_mut().zip(rest) {
        *a += g as f64 * g as f64;
    }
    let lanes: f64 = acc.iter().sum();
    if !lanes.is_finite() {
        return Screen::Ordered;
    }
    let slack = 8.0 * (n as f64 + 1.0) * f64::EPSILON / 2.0;
    let (lo, hi) = ((lanes * (1.0 - slack)).sqrt(), (lanes * (1.0 + slack)).sqrt());
    match (lo > max_norm, hi > max_norm) {
        (false, false) => Screen::Within,
        (true, true) => {
            let (small, big) = (clip_scale(max_norm, hi), clip_scale(max_norm, lo));
            if small == big { Screen::Scale(small) } else { Screen::Ordered }
        }
        _ => Screen::Ordered,
    }
}

/// A subnormal moment is set to zero. A moment that decays towards zero (a dead unit's
/// gradient) spends hundreds of steps subnormal, where every operation on it costs about a
/// hundred times a normal one; its contribution to a step is below `1e-30` either way.
#[inline(always)]
fn flush(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
}

/// Adam without weight decay, step for step the arithmetic of `candle_nn::AdamW` with
/// `weight_decay = 0` (β₁ = 0.9, β₂ = 0.999, ε = 1e-8), on flat buffers, but for
/// the flushing of subnormal moments to zero.
#[derive(Clone, Debug)]
pub struct Adam {
    /// The learning rate.
    pub lr: f64,
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl Adam {
    /// Adam at learning rate `lr` over `n` parameters, moments at zero.
    pub fn new(lr: f64, n: usize) -> Self {
        Self { lr, m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    /// One step of `theta` along `grads`.
    pub fn step(&mut self, theta: &mut [f32], grads: &[f32]) {
        self.step_on(None, theta, grads)
    }

    /// [`Adam::step`], split in two halves of the parameters over `workers` when given
    /// (a Nature CNN's 1.7 M): each parameter's arithmetic is its own, so the bits are the
    /// same on any number of threads.
    pub fn step_on(&mut self, workers: Option<&Workers>, theta: &mut [f32], grads: &[f32]) {
        assert_eq!(theta.len(), self.m.len(), "Adam::step: theta has another size than the optimiser");
        assert_eq!(grads.len(), self.m.len(), "Adam::step: grads have another size than the optimiser");
        self.t += 1;
        let (beta1, beta2, eps) = (0.9f64, 0.999f64, 1e-8f64);
        // candle applies each scalar as an f32 affine map; so do we, in the same order.
        let scale_m = (1.0 / (1.0 - beta1.powi(self.t))) as f32;
        let scale_v = (1.0 / (1.0 - beta2.powi(self.t))) as f32;
        let (b1, c1, b2, c2) = (beta1 as f32, (1.0 - beta1) as f32, beta2 as f32, (1.0 - beta2) as f32);
        let (lr, eps) = (self.lr as f32, eps as f32);
        let k = AdamStep { scale_m, scale_v, b1, c1, b2, c2, lr, eps };
        let n = theta.len();
        match workers.filter(|w| w.threads() > 1 && n >= SPLIT_ADAM) {
            Some(workers) => {
                let mid = n / 2;
                let (t0, t1) = theta.split_at_mut(mid);
                let (m0, m1) = self.m.split_at_mut(mid);
                let (v0, v1) = self.v.split_at_mut(mid);
                let (g0, g1) = grads.split_at(mid);
                workers.each(&mut [(t0, m0, v0, g0), (t1, m1, v1, g1)], |_, (t, m, v, g)| k.dispatch(t, m, v, g));
            }
            None => k.dispatch(theta, &mut self.m, &mut self.v, grads),
        }
    }
}

/// The fewest parameters [`Adam::step_on`] splits: below it a thread's wake-up costs more
/// than half the step.
const SPLIT_ADAM: usize = 1 << 16;

/// One Adam step's constants, as `f32`.
struct AdamStep {
    scale_m: f32,
    scale_v: f32,
    b1: f32,
    c1: f32,
    b2: f32,
    c2: f32,
    lr: f32,
    eps: f32,
}

impl AdamStep {
    /// The step over these parameters, on the widest build the CPU runs.
    fn dispatch(&self, theta: &mut [f32], m: &mut [f32], v: &mut [f32], grads: &[f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports the features this build of the loop uses.
                return unsafe { self.run_avx2(theta, m, v, grads) };
            }
        }
        self.run(theta, m, v, grads)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&self, theta: &mut [f32], m: &mut [f32], v: &mut [f32], grads: &[f32]) {
        self.run(theta, m, v, grads)
    }

    #[inline(always)]
    fn run(&self, theta: &mut [f32], m: &mut [f32], v: &mut [f32], grads: &[f32]) {
        for (((th, m), v), &g) in theta.iter_mut().zip(m).zip(v).zip(grads) {
            *m = flush(*m * self.b1 + g * self.c1);
            *v = flush(*v * self.b2 + (g * g) * self.c2);
            let adjusted = (*m * self.scale_m) / ((*v * self.scale_v).sqrt() + self.eps);
            *th -= adjusted * self.lr;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clip without its screen: the ordered sum, always.
    fn clip_ordered(grads: &mut [f32], max_norm: f64) {
        let norm = grads.iter().map(|&g| g as f64 * g as f64).sum::<f64>().sqrt();
        if norm > max_norm {
            let scale = (max_norm / (norm + 1e-6)) as f32;
            grads.iter_mut().for_each(|g| *g *= scale);
        }
    }

    #[test]
    fn the_screened_clip_scales_exactly_as_the_ordered_sum_does() {
        use crate::rng::{RngExt, Stream, seeded};
        let mut rng = seeded(9, Stream::Init);
        let mut decided = [0usize; 3];
        for n in [1, 7, 8, 9, 1_000, 73_000] {
            for _ in 0..20 {
                let base: Vec<f32> =
                    (0..n).map(|i| if i % 3 == 0 { 0.0 } else { rng.random_range(-1.0f32..1.0).powi(3) }).collect();
                let norm = base.iter().map(|&g| g as f64 * g as f64).sum::<f64>().sqrt();
                // Thresholds far above and below the norm, and at it to the last bits on both
                // sides, where only the ordered sum can decide.
                let near = [1.0, 1.0 + 1e-15, 1.0 - 1e-15, 1.0 + 1e-7, 1.0 - 1e-7, 1.0 + 1e-5, 0.5, 0.1, 2.0];
                let odd = [0.0, -1.0, f64::INFINITY, f64::NAN];
                for max_norm in near.into_iter().map(|f| norm * f).chain(odd) {
                    let (mut a, mut b) = (base.clone(), base.clone());
                    clip_global_norm(&mut a, max_norm);
                    clip_ordered(&mut b, max_norm);
                    assert!(
                        a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                        "n {n}, max_norm {max_norm}: the screened clip moved other bits"
                    );
                    decided[match screen(&base, max_norm) {
                        Screen::Within => 0,
                        Screen::Scale(_) => 1,
                        Screen::Ordered => 2,
                    }] += 1;
                }
            }
        }
        // Each way was taken, or this test checked nothing of it.
        assert!(decided.iter().all(|&k| k >= 20), "ways taken (within, scale, ordered): {decided:?}");
        // A NaN or an infinite gradient always reaches the ordered comparison.
        assert_eq!(screen(&[1.0, f32::NAN], 10.0), Screen::Ordered);
        assert_eq!(screen(&[f32::INFINITY], 10.0), Screen::Ordered);
    }

    #[test]
    fn adam_split_over_two_threads_takes_the_one_thread_steps() {
        use crate::rng::{RngExt, Stream, seeded};
        // Past the split threshold, an odd count, and gradients that change sign and size.
        let n = SPLIT_ADAM + 12_345;
        let mut rng = seeded(4, Stream::Init);
        let start: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut one, mut two) = (start.clone(), start);
        let (mut a, mut b) = (Adam::new(1e-3, n), Adam::new(1e-3, n));
        let workers = Workers::new(2);
        for _ in 0..3 {
            let grads: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0).powi(3)).collect();
            a.step(&mut one, &grads);
            b.step_on(Some(&workers), &mut two, &grads);
        }
        assert!(one.iter().zip(&two).all(|(x, y)| x.to_bits() == y.to_bits()), "the split step moved other bits");
        assert!(a.m.iter().zip(&b.m).chain(a.v.iter().zip(&b.v)).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
}
