//! One small matrix product for the fused trainer's backward pass,
//! `y = x · m` with `x` row-major `rows × k` and `m` row-major `k × n` (row stride `ms`).
//!
//! Why not a gemm crate: at these sizes (64 × 64 × 64) packing and dispatch cost more than
//! the product. Here two rows of `y` at a time accumulate in registers across the whole
//! `k` loop, each slice of `m` loaded once for both, as the inference kernel does.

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
    let mut r = 0;
    while r < rows {
        // An odd last row rides as both rows of the pair; only one output is kept.
        let r1 = if r + 1 < rows { r + 1 } else { r };
        let (x0, x1) = (&x[r * k..(r + 1) * k], &x[r1 * k..(r1 + 1) * k]);
        let mut c = 0;
        while c + WIDE <= n {
            block::<WIDE, FMA>(x0, x1, m, ms, c, y, r, r1, n);
            c += WIDE;
        }
        while c + LANES <= n {
            block::<LANES, FMA>(x0, x1, m, ms, c, y, r, r1, n);
            c += LANES;
        }
        for col in c..n {
            let (mut a0, mut a1) = (0.0f32, 0.0f32);
            for i in 0..k {
                a0 = madd::<FMA>(x0[i], m[i * ms + col], a0);
                a1 = madd::<FMA>(x1[i], m[i * ms + col], a1);
            }
            y[r * n + col] = a0;
            y[r1 * n + col] = a1;
        }
        r += 2;
    }
}

/// Columns `c..c + W` of rows `r` and `r1`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn block<const W: usize, const FMA: bool>(
    x0: &[f32],
    x1: &[f32],
    m: &[f32],
    ms: usize,
    c: usize,
    y: &mut [f32],
    r: usize,
    r1: usize,
    n: usize,
) {
    let (mut a0, mut a1) = ([0.0f32; W], [0.0f32; W]);
    for (i, (&u, &v)) in x0.iter().zip(x1).enumerate() {
        let w: &[f32; W] = m[i * ms + c..i * ms + c + W].try_into().expect("W wide");
        for j in 0..W {
            a0[j] = madd::<FMA>(u, w[j], a0[j]);
            a1[j] = madd::<FMA>(v, w[j], a1[j]);
        }
    }
    y[r * n + c..r * n + c + W].copy_from_slice(&a0);
    y[r1 * n + c..r1 * n + c + W].copy_from_slice(&a1);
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
}
