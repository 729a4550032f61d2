//! One small matrix product for the fused trainer's backward pass,
//! `y = x · m` with `x` row-major `rows × k` and `m` row-major `k × n` (row stride `ms`).
//!
//! Why not a gemm crate: at these sizes (64 × 64 × 64) packing and dispatch cost more than
//! the product. Here three (or two) rows of `y` at a time accumulate in registers across
//! the whole `k` loop, each slice of `m` loaded once for all of them, as the inference
//! kernel does, and the terms zero in all of them are skipped ([`union_masks`]).

/// Output columns per wide register block (four AVX registers).
const WIDE: usize = 32;
/// Output columns per narrow block (one AVX register).
const LANES: usize = 8;

/// `y[rows × n] = x[rows × k] · m[k × n]`, `m`'s rows `ms` apart (`ms ≥ n`).
pub fn matmul(x: &[f32], rows: usize, k: usize, m: &[f32], ms: usize, n: usize, y: &mut [f32]) {
    assert!(x.len() >= rows * k && y.len() >= rows * n && ms >= n, "matmul: buffers smaller than their shapes");
    assert!(k == 0 || m.len() >= (k - 1) * ms + n, "matmul: m smaller than k × n");
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features this build of the loop uses.
            return unsafe { matmul_avx2(x, rows, k, m, ms, n, y) };
        }
    }
    matmul_generic::<false>(x, rows, k, m, ms, n, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn matmul_avx2(x: &[f32], rows: usize, k: usize, m: &[f32], ms: usize, n: usize, y: &mut [f32]) {
    matmul_generic::<true>(x, rows, k, m, ms, n, y)
}

#[inline(always)]
fn matmul_generic<const FMA: bool>(x: &[f32], rows: usize, k: usize, m: &[f32], ms: usize, n: usize, y: &mut [f32]) {
    if k == 0 {
        y[..rows * n].fill(0.0);
        return;
    }
    // The last `n % LANES` columns go through one more narrow block, over a copy of them
    // padded to a whole vector: one at a time, each column was two chains of scalar
    // multiply-adds, latency-bound, and the first layer's weight gradient of a network with
    // 4 or 14 inputs is mostly such columns.
    let c_tail = n - n % LANES;
    let tail = if c_tail < n { pad_columns(m, k, ms, c_tail, n) } else { Vec::new() };
    // Three rows at a time: three rows of four registers keep twelve chains of
    // multiply-adds in flight, where two rows kept eight, exactly the FMA units' latency
    // times their throughput, so that any late operand stalled them all. The last one or
    // two rows go as a pair (an odd row as both of it, its outputs written twice, alike).
    let mut r = 0;
    while r + 3 <= rows {
        product_rows::<3, FMA>([r, r + 1, r + 2], x, k, m, ms, n, &tail, y);
        r += 3;
    }
    while r < rows {
        product_rows::<2, FMA>([r, (r + 1).min(rows - 1)], x, k, m, ms, n, &tail, y);
        r += 2;
    }
}

/// Rows `at` of `y = x · m`, `R` at a time; `tail` is `m`'s last `n % LANES` columns
/// padded ([`pad_columns`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn product_rows<const R: usize, const FMA: bool>(
    at: [usize; R],
    x: &[f32],
    k: usize,
    m: &[f32],
    ms: usize,
    n: usize,
    tail: &[f32],
    y: &mut [f32],
) {
    let xs = at.map(|r| &x[r * k..(r + 1) * k]);
    // Spans of the inner dimension, each skipping the terms zero in every row; the next
    // span carries on from the partial sums in `y`, so every output is one chain of
    // multiply-adds in ascending order.
    for base in (0..k).step_by(SPAN) {
        let end = (base + SPAN).min(k);
        let mut masks = [0u64; SPAN / 64];
        let masks = union_masks::<R, FMA>(xs.map(|x| &x[base..end]), &mut masks);
        let rows = Rows { x: xs, at, n, base, end, first: base == 0 };
        let mut c = 0;
        while c + WIDE <= n {
            block::<R, WIDE, FMA>(&rows, masks, m, ms, c, y);
            c += WIDE;
        }
        while c + LANES <= n {
            block::<R, LANES, FMA>(&rows, masks, m, ms, c, y);
            c += LANES;
        }
        if c < n {
            tail_block::<R, FMA>(&rows, masks, tail, c, y);
        }
    }
}

/// The inner dimension's longest span whose nonzero masks live on the stack.
pub(super) const SPAN: usize = 512;

/// Where one span of `R` rows goes: rows `at` of `x` and `y` (a row may repeat; its
/// outputs are then written twice, alike), inner indices `base..end`; `first` when no
/// earlier span has written `y`.
struct Rows<'a, const R: usize> {
    x: [&'a [f32]; R],
    at: [usize; R],
    n: usize,
    base: usize,
    end: usize,
    first: bool,
}

/// Columns `c..c + W` of the rows, over the span's nonzero terms.
#[inline(always)]
fn block<const R: usize, const W: usize, const FMA: bool>(
    rows: &Rows<R>,
    masks: &[u64],
    m: &[f32],
    ms: usize,
    c: usize,
    y: &mut [f32],
) {
    let Rows { at, n, first, .. } = *rows;
    let mut a = [[0.0f32; W]; R];
    if !first {
        for (a, &r) in a.iter_mut().zip(&at) {
            *a = y[r * n + c..r * n + c + W].try_into().expect("W wide");
        }
    }
    accumulate::<R, W, FMA>(rows, masks, m, ms, c, &mut a);
    for (a, &r) in a.iter().zip(&at) {
        y[r * n + c..r * n + c + W].copy_from_slice(a);
    }
}

/// Columns `c..n` (fewer than [`LANES`]) of the rows, over `tail`, those columns of `m`
/// padded to `LANES` ([`pad_columns`]); the padding's outputs are dropped.
#[inline(always)]
fn tail_block<const R: usize, const FMA: bool>(rows: &Rows<R>, masks: &[u64], tail: &[f32], c: usize, y: &mut [f32]) {
    let Rows { at, n, first, .. } = *rows;
    let valid = n - c;
    let mut a = [[0.0f32; LANES]; R];
    if !first {
        for (a, &r) in a.iter_mut().zip(&at) {
            a[..valid].copy_from_slice(&y[r * n + c..r * n + n]);
        }
    }
    accumulate::<R, LANES, FMA>(rows, masks, tail, LANES, 0, &mut a);
    for (a, &r) in a.iter().zip(&at) {
        y[r * n + c..r * n + n].copy_from_slice(&a[..valid]);
    }
}

/// Columns `c..n` of `m`'s `k` rows (`ms` apart), each row zero-padded to [`LANES`].
fn pad_columns(m: &[f32], k: usize, ms: usize, c: usize, n: usize) -> Vec<f32> {
    let mut tail = vec![0.0; k * LANES];
    for (i, dst) in tail.chunks_exact_mut(LANES).enumerate() {
        dst[..n - c].copy_from_slice(&m[i * ms + c..i * ms + n]);
    }
    tail
}

/// `a[r][j] += Σ x_r[i]·m[i][c + j]` for each row over the span's terms set in `masks`,
/// in ascending order.
#[inline(always)]
fn accumulate<const R: usize, const W: usize, const FMA: bool>(
    rows: &Rows<R>,
    masks: &[u64],
    m: &[f32],
    ms: usize,
    c: usize,
    a: &mut [[f32; W]; R],
) {
    let Rows { x, base, end, .. } = *rows;
    let mut b = *a;
    // Every index is checked once here instead of at each read in the loop below (as in
    // `mlp::accumulate_rows`): the masks are copied with any bit at or past the span's end
    // cleared, and the slices hold every index below it.
    assert!(base <= end && end - base <= SPAN && x.iter().all(|x| x.len() >= end));
    assert!(end == 0 || (end - 1).checked_mul(ms).and_then(|v| v.checked_add(c + W)).is_some_and(|v| v <= m.len()));
    let below = masks_below(masks, end - base);
    for_each_set(&below[..masks.len().min(SPAN / 64)], base, |i| {
        // SAFETY: every set bit of `below` gives base ≤ i < end, so i < x_r.len() for each
        // row, and i·ms + c + W ≤ (end − 1)·ms + c + W ≤ m.len(), by the asserts.
        let w = unsafe { &*(m.as_ptr().add(i * ms + c) as *const [f32; W]) };
        // SAFETY: as above.
        let u: [f32; R] = std::array::from_fn(|r| unsafe { *x[r].get_unchecked(i) });
        // Columns outer, rows inner, so that both loops unroll and the accumulators live
        // in registers (as in `mlp::accumulate_rows`).
        for j in 0..W {
            for r in 0..R {
                b[r][j] = madd::<FMA>(u[r], w[j], b[r][j]);
            }
        }
    });
    *a = b;
}

/// The bit masks of the terms nonzero in any of the rows `xs` (one `u64` per 64, at most
/// [`SPAN`] long), into `masks`; returns the used part.
///
/// Why skip zeros: behind a ReLU about half of a layer's inputs, and of the gradients
/// through it, are exactly zero, and `fma(0, w, a) = a` for a finite `w`, so skipping them
/// leaves every output's chain of multiply-adds, in order, as it was, for less work. Which
/// zeros a row skips depends on the rows it is grouped with (a zero is kept where another
/// row of the group is nonzero), and so on the grouping, in two cases only, where a kept
/// zero is not a no-op:
/// - a non-finite value opposite a zero (a network already diverging): kept, it turns the
///   output into NaN, skipped it does not; each update's loss check and each evaluation's
///   weight check still catch the divergence, at most a little later;
/// - the sign of an exactly zero sum (`−0 + 0·w = +0`), which no later comparison, sum or
///   Adam step of ours can tell apart.
///
/// Masks, not a branch per term: the zeros fall unpredictably.
#[inline(always)]
pub(super) fn union_masks<'m, const R: usize, const FMA: bool>(
    xs: [&[f32]; R],
    masks: &'m mut [u64; SPAN / 64],
) -> &'m [u64] {
    let len = xs[0].len().min(SPAN);
    for (j, mask) in masks[..len.div_ceil(64)].iter_mut().enumerate() {
        let chunk = j * 64..(j * 64 + 64).min(len);
        // A loop, not a fold: the fold's closure was compiled on its own, without the
        // feature, and the vector compare became a library call.
        *mask = 0;
        for x in &xs {
            *mask |= nonzero_mask::<FMA>(&x[chunk.clone()]);
        }
    }
    &masks[..len.div_ceil(64)]
}

/// A copy of `masks` (at most [`SPAN`] bits) with every bit at or past `bits` cleared: what
/// the unchecked loops iterate, so that no index they read can reach past `bits`.
#[inline(always)]
pub(super) fn masks_below(masks: &[u64], bits: usize) -> [u64; SPAN / 64] {
    let mut below = [0u64; SPAN / 64];
    for (j, (dst, &mask)) in below.iter_mut().zip(masks).enumerate() {
        let keep = bits.saturating_sub(j * 64);
        *dst = if keep >= 64 { mask } else { mask & ((1u64 << keep) - 1) };
    }
    below
}

/// Calls `f(base + j·64 + b)` for each set bit `b` of `masks[j]`, in ascending order.
/// Its one call of `f` inlines into the caller's FMA build; a closure called from two places
/// was compiled on its own, without the feature, and `mul_add` became a library call.
#[inline(always)]
pub(super) fn for_each_set(masks: &[u64], base: usize, mut f: impl FnMut(usize)) {
    for (j, &mask) in masks.iter().enumerate() {
        let mut mask = mask;
        while mask != 0 {
            f(base + j * 64 + mask.trailing_zeros() as usize);
            mask &= mask - 1;
        }
    }
}

/// Bit `i` set where `c[i] != 0` (NaN included), for `c` at most 64 long.
#[inline(always)]
fn nonzero_mask<const FMA: bool>(c: &[f32]) -> u64 {
    #[cfg(target_arch = "x86_64")]
    if FMA {
        use std::arch::x86_64::{_CMP_NEQ_UQ, _mm256_cmp_ps, _mm256_loadu_ps, _mm256_movemask_ps, _mm256_setzero_ps};
        let (mut m, mut i) = (0u64, 0);
        while i + 8 <= c.len() {
            // SAFETY: the FMA build runs only where AVX2 was detected, and `i + 8 <= len`.
            let bits = unsafe {
                _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(
                    _mm256_loadu_ps(c.as_ptr().add(i)),
                    _mm256_setzero_ps(),
                ))
            };
            m |= (bits as u32 as u64) << i;
            i += 8;
        }
        for (k, &v) in c[i..].iter().enumerate() {
            m |= ((v != 0.0) as u64) << (i + k);
        }
        return m;
    }
    c.iter().enumerate().fold(0u64, |m, (i, &v)| m | (((v != 0.0) as u64) << i))
}

/// `a·b + acc`, one fused instruction in the FMA build (without the instruction,
/// `mul_add` is a slow library call).
#[inline(always)]
pub(super) fn madd<const FMA: bool>(a: f32, b: f32, acc: f32) -> f32 {
    if FMA { a.mul_add(b, acc) } else { a * b + acc }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `matmul`'s output and the plain chain `a = madd(x[r][i], m[i][c], a)` over every
    /// `i` in order, zeros included, both in the `FMA` build.
    #[inline(always)]
    fn both<const FMA: bool>(x: &[f32], rows: usize, k: usize, m: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        let mut y = vec![f32::NAN; rows * n];
        matmul_generic::<FMA>(x, rows, k, m, n, n, &mut y);
        let want = (0..rows * n)
            .map(|o| (0..k).fold(0.0, |a, i| madd::<FMA>(x[o / n * k + i], m[i * n + o % n], a)))
            .collect();
        (y, want)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn both_fma(x: &[f32], rows: usize, k: usize, m: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        both::<true>(x, rows, k, m, n)
    }

    #[test]
    fn skipping_zero_terms_gives_the_full_chains_bits() {
        let fma = cfg!(target_arch = "x86_64")
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma");
        // Inner dimensions within one span and across two (the second carries on from `y`,
        // in the wide block and the padded tail too), every column class, tails alone
        // (n < 8, as a 4- or 6-input first layer's weight gradient), odd rows, and a row of
        // zeros only.
        for (rows, k, n) in
            [(5, 64, 41), (3, 600, 9), (3, 600, 40), (1, 70, 33), (4, 513, 8), (2, 64, 4), (3, 600, 6), (5, 70, 14)]
        {
            // A first row of zeros only (where there are more), and every third term zero.
            let x: Vec<f32> = (0..rows * k)
                .map(|v| if (v < k && rows > 1) || v % 3 == 0 { 0.0 } else { ((v * 7 % 13) as f32 - 6.0) / 4.0 })
                .collect();
            let m: Vec<f32> = (0..k * n).map(|v| ((v * 5 % 11) as f32 - 5.0) / 8.0).collect();
            let mut runs = vec![("generic", both::<false>(&x, rows, k, &m, n))];
            #[cfg(target_arch = "x86_64")]
            if fma {
                // SAFETY: the features were detected just above.
                runs.push(("fma", unsafe { both_fma(&x, rows, k, &m, n) }));
            }
            for (build, (y, want)) in runs {
                let differ = y.iter().zip(&want).position(|(a, b)| a.to_bits() != b.to_bits());
                assert_eq!(differ, None, "{build}: ({rows}, {k}, {n})");
            }
        }
    }

    #[test]
    fn matmul_matches_the_naive_product_for_every_shape_class() {
        // Widths on both sides of the wide and narrow blocks, odd and even row counts.
        for (rows, k, n, ms) in [(1, 1, 1, 1), (3, 4, 64, 64), (7, 5, 3, 9), (64, 64, 4, 4), (2, 9, 41, 50)] {
            let x: Vec<f32> = (0..rows * k).map(|v| ((v * 7 % 13) as f32 - 6.0) / 4.0).collect();
            let m: Vec<f32> = (0..k * ms).map(|v| ((v * 5 % 11) as f32 - 5.0) / 8.0).collect();
            let mut y = vec![f32::NAN; rows * n];
            matmul(&x, rows, k, &m, ms, n, &mut y);
            for r in 0..rows {
                for c in 0..n {
                    let want: f64 = (0..k).map(|i| x[r * k + i] as f64 * m[i * ms + c] as f64).sum();
                    assert!((y[r * n + c] as f64 - want).abs() < 1e-4, "({rows},{k},{n}) at ({r},{c})");
                }
            }
        }
    }

    /// A span's masks with every bit set, and NaN in `x` and `m` past the span's end: the
    /// block must read only the terms inside the span, in both builds.
    #[test]
    fn mask_bits_past_the_span_are_never_read() {
        fn run<const FMA: bool>((base, end): (usize, usize)) -> (Vec<f32>, Vec<f32>) {
            let (n, ms) = (LANES, LANES);
            let len = end + 70;
            let x0: Vec<f32> = (0..len).map(|i| if i < end { (i % 5) as f32 - 2.0 } else { f32::NAN }).collect();
            let x1: Vec<f32> = (0..len).map(|i| if i < end { (i % 3) as f32 - 1.0 } else { f32::NAN }).collect();
            let m: Vec<f32> = (0..len * ms)
                .map(|v| if v < end * ms { ((v * 5 % 11) as f32 - 5.0) / 8.0 } else { f32::NAN })
                .collect();
            let masks = [u64::MAX; SPAN / 64];
            let at = Rows { x: [&x0, &x1], at: [0, 1], n, base, end, first: true };
            let mut y = vec![0.0; 2 * n];
            block::<2, LANES, FMA>(&at, &masks[..(end - base).div_ceil(64).max(1)], &m, ms, 0, &mut y);
            let want = (0..2 * n)
                .map(|o| {
                    let x = if o < n { &x0 } else { &x1 };
                    (base..end).fold(0.0, |a, i| madd::<FMA>(x[i], m[i * ms + o % n], a))
                })
                .collect();
            (y, want)
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn run_fma(span: (usize, usize)) -> (Vec<f32>, Vec<f32>) {
            run::<true>(span)
        }
        let fma = cfg!(target_arch = "x86_64")
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma");
        // Spans from 0, and a second span (from 512) whose end is counted from its base.
        for span in [(0, 1), (0, 20), (0, 64), (0, 100), (0, 128), (512, 600)] {
            let mut runs = vec![run::<false>(span)];
            #[cfg(target_arch = "x86_64")]
            if fma {
                // SAFETY: the features were detected just above.
                runs.push(unsafe { run_fma(span) });
            }
            for (y, want) in runs {
                assert!(y.iter().all(|v| v.is_finite()), "span {span:?}: a term past it was read: {y:?}");
                assert!(y.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "span {span:?}");
            }
        }
    }
}
