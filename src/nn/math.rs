//! `exp`, `ln(1 + x)` and softplus in `f32` as branch-free polynomials (Cephes' `expf` and
//! `logf` coefficients), so that a loop over many values vectorises. Planning decodes every
//! model output through two softplus bounds and an `exp`; as libm calls, one value at a
//! time, that was about a quarter of an SMBS decision. Accurate to a few ulp (a test sweeps
//! them against `f64`).

/// Round to nearest by the 1.5·2²³ trick: `round` is a libm call on the baseline x86-64
/// target (no SSE4.1), and the trick vectorises.
const MAGIC: f32 = 12_582_912.0;

/// `e^x`, for `x` clamped to `[-87.3, 88.7]` (the finite, normal range of `f32`).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.3, 88.7);
    let t = x * std::f32::consts::LOG2_E + MAGIC;
    let n = t - MAGIC;
    // The integer n from t's low mantissa bits (t = 1.5·2²³ + n exactly): the same value as
    // `n as i32`, without the saturating conversion, which compiled to scalar converts and
    // selects inside the vector loop.
    let ni = t.to_bits() as i32 - MAGIC.to_bits() as i32;
    // x − n·ln 2 in two parts, so the reduction loses no bits.
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let p = 1.987_569_2e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 5e-1;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(((ni + 127) as u32) << 23)
}

/// `ln w` for a finite `w > 0`.
#[inline(always)]
fn ln(w: f32) -> f32 {
    let bits = w.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 126;
    // The mantissa in [0.5, 1), then centred on 1 as Cephes does (selects, not branches).
    let m = f32::from_bits((bits & 0x807f_ffff) | 0x3f00_0000);
    let small = m < std::f32::consts::FRAC_1_SQRT_2;
    let x = if small { m + m - 1.0 } else { m - 1.0 };
    let e = (if small { e - 1 } else { e }) as f32;
    let z = x * x;
    let p = 7.037_683_6e-2;
    let p = p * x - 1.151_461e-1;
    let p = p * x + 1.167_699_9e-1;
    let p = p * x - 1.242_014_1e-1;
    let p = p * x + 1.424_932_3e-1;
    let p = p * x - 1.666_805_8e-1;
    let p = p * x + 2.000_071_4e-1;
    let p = p * x - 2.499_999_4e-1;
    let p = p * x + 3.333_333e-1;
    let y = p * x * z + e * -2.121_944_4e-4 - 0.5 * z;
    x + y + e * 0.693_359_4
}

/// `ln(1 + u)` for `u ≥ 0`, accurate for small `u` too: `ln(w)·u/(w − 1)` with `w = 1 + u`
/// cancels the rounding of `w` (Goldberg's trick).
#[inline(always)]
pub fn ln_1p(u: f32) -> f32 {
    let w = 1.0 + u;
    let d = w - 1.0;
    let scaled = ln(w) * (u / if d == 0.0 { 1.0 } else { d });
    if d == 0.0 { u } else { scaled }
}

/// `softplus(x) = ln(1 + eˣ)`, as `max(x, 0) + ln(1 + e^{−|x|})`, which cannot overflow.
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + ln_1p(exp(-x.abs()))
}

/// The Gaussian model's standard deviation from raw log-variances, over a batch:
/// `out[i] = exp(lv/2)` with `lv = min + softplus(max − softplus(max − raw[i]) − min)`.
pub fn soft_bounded_std(raw: &[f32], max: f32, min: f32, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features this build of the loop uses.
            return unsafe { soft_bounded_std_avx2(raw, max, min, out) };
        }
    }
    soft_bounded_std_generic(raw, max, min, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn soft_bounded_std_avx2(raw: &[f32], max: f32, min: f32, out: &mut [f32]) {
    soft_bounded_std_generic(raw, max, min, out)
}

/// In five passes over `out`, each a short loop. As one loop with the whole chain per value
/// (two softplus and an `exp`, about 100 operations) the vectorised body spilled and ran at
/// half the speed of its parts (measured: 12.8 ns a value, against 2.8 for a softplus pass
/// and 0.7 for an `exp` pass). The operations and their order are the same, so the bits are.
#[inline(always)]
fn soft_bounded_std_generic(raw: &[f32], max: f32, min: f32, out: &mut [f32]) {
    let n = raw.len().min(out.len());
    let (raw, out) = (&raw[..n], &mut out[..n]);
    for (o, &r) in out.iter_mut().zip(raw) {
        *o = max - r;
    }
    // Plain loops: a closure here may be compiled without the caller's target features.
    for o in out.iter_mut() {
        *o = softplus(*o);
    }
    // lv = max − softplus(max − raw); then lv − min.
    for o in out.iter_mut() {
        *o = max - *o - min;
    }
    for o in out.iter_mut() {
        *o = softplus(*o);
    }
    for o in out.iter_mut() {
        *o = exp(0.5 * (min + *o));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The largest relative error of `f` against `reference` over a sweep of `[lo, hi]`.
    fn max_rel(f: impl Fn(f32) -> f32, reference: impl Fn(f64) -> f64, lo: f32, hi: f32) -> f64 {
        (0..=200_000)
            .map(|i| lo + (hi - lo) * i as f32 / 200_000.0)
            .map(|x| {
                let want = reference(x as f64);
                ((f(x) as f64 - want) / want.abs().max(f64::MIN_POSITIVE)).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_polynomials_are_within_a_few_ulp_of_f64() {
        let ulp = f32::EPSILON as f64;
        assert!(max_rel(exp, f64::exp, -87.0, 88.0) < 3.0 * ulp, "exp");
        assert!(max_rel(ln_1p, f64::ln_1p, 0.0, 1.0) < 3.0 * ulp, "ln_1p on [0, 1]");
        assert!(max_rel(ln_1p, f64::ln_1p, 0.0, 1e-6) < 3.0 * ulp, "ln_1p near 0");
        let sp = |x: f64| x.max(0.0) + (-x.abs()).exp().ln_1p();
        assert!(max_rel(softplus, sp, -80.0, 80.0) < 4.0 * ulp, "softplus");
        assert_eq!((ln_1p(0.0), exp(0.0)), (0.0, 1.0));
    }

    #[test]
    fn the_batched_std_is_the_scalar_formula_on_every_path() {
        let raw: Vec<f32> = (0..37).map(|i| i as f32 * 0.7 - 13.0).collect();
        let mut out = vec![0.0; raw.len()];
        soft_bounded_std(&raw, 0.5, -10.0, &mut out);
        for (&r, &o) in raw.iter().zip(&out) {
            let sp = |x: f64| x.max(0.0) + (-x.abs()).exp().ln_1p();
            let lv = -10.0 + sp(0.5 - sp(0.5 - r as f64) + 10.0);
            let want = (0.5 * lv).exp();
            assert!(((o as f64 - want) / want).abs() < 1e-6, "raw {r}: {o} vs {want}");
        }
    }
}
