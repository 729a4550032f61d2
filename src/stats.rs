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
