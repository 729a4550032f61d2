//! Small statistics shared by evaluation, sweeps and the report: the sample mean and
//! standard deviation, the paper's top-k mean, and a deterministic argmax.

/// Mean and sample standard deviation (denominator `n − 1`; 0 for one value, NaN for none).
///
/// ```
/// let (m, s) = delayrl::stats::mean_std([1.0, 2.0, 3.0]);
/// assert_eq!((m, s), (2.0, 1.0));
/// ```
pub fn mean_std(xs: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let xs: Vec<f64> = xs.into_iter().collect();
    let n = xs.len() as f64;
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 { xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

/// Mean of the best `k` values (all of them if fewer; NaN if none): the paper's statistic.
pub fn top_k_mean(xs: &[f64], k: usize) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(|a, b| b.total_cmp(a));
    let k = k.min(v.len());
    if k == 0 { f64::NAN } else { v[..k].iter().sum::<f64>() / k as f64 }
}

/// Index of the largest value; ties go to the lowest index, so choices are deterministic.
///
/// ```
/// assert_eq!(delayrl::stats::argmax(&[1.0, 3.0, 3.0]), 1);
/// ```
pub fn argmax<T: PartialOrd>(xs: &[T]) -> usize {
    let mut best = 0;
    for (i, x) in xs.iter().enumerate().skip(1) {
        if *x > xs[best] {
            best = i;
        }
    }
    best
}

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms; about 15 digits).
pub fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + 7.5;
    let a = G[1..].iter().enumerate().fold(G[0], |acc, (i, g)| acc + g / (x + i as f64 + 1.0));
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularised incomplete beta function `I_x(a, b)`, by its continued fraction
/// (modified Lentz), for `a, b > 0` and `x ∈ [0, 1]`.
pub fn beta_inc(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    // The fraction converges fast for x < (a + 1) / (a + b + 2); use the symmetry otherwise.
    if x > (a + 1.0) / (a + b + 2.0) {
        return 1.0 - beta_inc(b, a, 1.0 - x);
    }
    let front = (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp() / a;
    let tiny = 1e-300;
    let (mut c, mut d) = (1.0, 1.0 - (a + b) * x / (a + 1.0));
    d = if d.abs() < tiny { tiny } else { d };
    d = 1.0 / d;
    let mut f = d;
    for m in 1..300 {
        let m = m as f64;
        for num in [
            m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0)),
        ] {
            d = 1.0 + num * d;
            d = if d.abs() < tiny { tiny } else { d };
            c = 1.0 + num / c;
            c = if c.abs() < tiny { tiny } else { c };
            d = 1.0 / d;
            f *= c * d;
        }
        if (c * d - 1.0).abs() < 1e-15 {
            break;
        }
    }
    front * f
}

/// The CDF of Student's t distribution with `df` degrees of freedom.
pub fn t_cdf(t: f64, df: f64) -> f64 {
    if t.is_nan() || df.is_nan() {
        return f64::NAN;
    }
    if t.is_infinite() {
        return if t > 0.0 { 1.0 } else { 0.0 };
    }
    let tail = 0.5 * beta_inc(df / 2.0, 0.5, df / (df + t * t));
    if t > 0.0 { 1.0 - tail } else { tail }
}

/// The `p`-quantile of Student's t with `df` degrees of freedom (bisection on [`t_cdf`]).
///
/// ```
/// let q = delayrl::stats::t_quantile(0.975, 4.0);
/// assert!((q - 2.776_445).abs() < 1e-5);
/// ```
pub fn t_quantile(p: f64, df: f64) -> f64 {
    let (mut lo, mut hi) = (-1e3, 1e3);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if t_cdf(mid, df) < p { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// A t-test of a difference of means: the difference, its standard error, the degrees of
/// freedom, the statistic and the two-sided p-value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TTest {
    /// `mean(a) − mean(b)` (or `mean(x)` for the one-sample test).
    pub diff: f64,
    /// Its standard error.
    pub se: f64,
    /// Degrees of freedom (Welch–Satterthwaite for two samples, `n − 1` for one).
    pub df: f64,
    /// Two-sided p-value of "no difference".
    pub p: f64,
}

impl TTest {
    /// The one-sided p-value of "the difference is at most `bound`" (small when it is above).
    pub fn p_above(&self, bound: f64) -> f64 {
        one_sided(self.diff - bound, self.se, self.df)
    }
    /// The one-sided p-value of "the difference is at least `bound`" (small when it is below).
    pub fn p_below(&self, bound: f64) -> f64 {
        one_sided(bound - self.diff, self.se, self.df)
    }
}

/// `P(T ≥ excess / se)`; a zero standard error decides by the sign of `excess` alone.
fn one_sided(excess: f64, se: f64, df: f64) -> f64 {
    if se == 0.0 {
        return if excess > 0.0 { 0.0 } else { 1.0 };
    }
    1.0 - t_cdf(excess / se, df)
}

fn two_sided(diff: f64, se: f64, df: f64) -> f64 {
    if se == 0.0 {
        return if diff == 0.0 { 1.0 } else { 0.0 };
    }
    (2.0 * (1.0 - t_cdf((diff / se).abs(), df))).min(1.0)
}

/// Welch's two-sample t-test; `None` when a group has fewer than 2 values or both groups are
/// constant (no variance estimate, so no test: a t statistic over a zero standard error says
/// nothing about the noise it is meant to measure).
pub fn welch(a: &[f64], b: &[f64]) -> Option<TTest> {
    let (ma, sa) = mean_std(a.iter().copied());
    let (mb, sb) = mean_std(b.iter().copied());
    welch_summary((ma, sa, a.len()), (mb, sb, b.len()))
}

/// [`welch`] from each group's `(mean, sample standard deviation, n)` alone, as a row that
/// summarises its episodes records them (the same `None` cases).
pub fn welch_summary((ma, sa, na): (f64, f64, usize), (mb, sb, nb): (f64, f64, usize)) -> Option<TTest> {
    if na < 2 || nb < 2 {
        return None;
    }
    let (va, vb) = (sa * sa / na as f64, sb * sb / nb as f64);
    let se = (va + vb).sqrt();
    if se == 0.0 || !se.is_finite() {
        return None;
    }
    let df = (va + vb).powi(2) / (va * va / (na - 1) as f64 + vb * vb / (nb - 1) as f64);
    let diff = ma - mb;
    Some(TTest { diff, se, df, p: two_sided(diff, se, df) })
}

/// The one-sample t-test of `mean(x) = 0`; `None` with fewer than 2 values or a constant
/// sample.
pub fn one_sample(x: &[f64]) -> Option<TTest> {
    if x.len() < 2 {
        return None;
    }
    let (m, s) = mean_std(x.iter().copied());
    let (se, df) = (s / (x.len() as f64).sqrt(), (x.len() - 1) as f64);
    if se == 0.0 {
        return None;
    }
    Some(TTest { diff: m, se, df, p: two_sided(m, se, df) })
}

/// The TOST p-value of equivalence within `±margin`: the larger of the two one-sided
/// p-values; equivalence is shown at level α when it is below α.
pub fn tost_p(test: &TTest, margin: f64) -> f64 {
    test.p_above(-margin).max(test.p_below(margin))
}

/// Holm–Bonferroni: which of the hypotheses with p-values `ps` are rejected at family-wise
/// level `alpha` (step-down: the k-th smallest p against `alpha / (m − k)`).
pub fn holm(ps: &[f64], alpha: f64) -> Vec<bool> {
    let mut order: Vec<usize> = (0..ps.len()).collect();
    order.sort_by(|&i, &j| ps[i].total_cmp(&ps[j]));
    let mut rejected = vec![false; ps.len()];
    for (k, &i) in order.iter().enumerate() {
        if ps[i] <= alpha / (ps.len() - k) as f64 {
            rejected[i] = true;
        } else {
            break;
        }
    }
    rejected
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn student_t_quantiles_match_the_tables() {
        for (p, df, want) in
            [(0.975, 4.0, 2.776_445), (0.975, 10.0, 2.228_139), (0.95, 8.0, 1.859_548), (0.975, 1e6, 1.959_966)]
        {
            assert!((t_quantile(p, df) - want).abs() < 2e-5, "t({p}, {df})");
        }
        assert!((t_cdf(0.0, 3.0) - 0.5).abs() < 1e-12);
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn welch_matches_a_worked_example() {
        // By hand: means 3 and 5.4, variances 2.5 and 3.675, so se = √1.235, t = −2.159622,
        // df = 1.235² / (0.5²/4 + 0.735²/4) = 7.720459; p from mpmath's betainc: 0.0640446.
        let (a, b) = ([1.0, 2.0, 3.0, 4.0, 5.0], [3.0, 4.5, 5.0, 6.5, 8.0]);
        let t = welch(&a, &b).unwrap();
        assert!((t.diff / t.se + 2.159_622).abs() < 1e-5, "{t:?}");
        assert!((t.df - 7.720_459).abs() < 1e-5 && (t.p - 0.064_044_6).abs() < 1e-6, "{t:?}");
        assert!(welch(&[1.0], &b).is_none(), "n = 1 has no variance estimate");
        assert!(welch(&[0.0, 0.0], &[0.0, 0.0, 0.0]).is_none(), "constant samples: no test");
    }

    #[test]
    fn holm_steps_down() {
        assert_eq!(holm(&[0.01, 0.04, 0.03, 0.005], 0.05), vec![true, false, false, true]);
        assert_eq!(holm(&[0.001, 0.2], 0.05), vec![true, false]);
        assert_eq!(holm(&[], 0.05), Vec::<bool>::new());
    }
}
