//! Large matrix products for the Nature CNN, through the `gemm` crate (the kernel candle's
//! CPU backend uses), behind a safe, shape-checked view.
//!
//! Why a crate here and our own kernel ([`super::kernel`]) for the MLPs: the CNN's products
//! are 12,800 × 256 × 32 and the like, where packing pays for itself and a tuned
//! micro-kernel is worth having; at 64 × 64 × 64 packing costs more than the product.
//!
//! One thread ([`gemm::Parallelism::None`]): the cores run whole environments and runs,
//! and a product's bits then cannot depend on a thread count.

/// A read-only matrix view: element `(i, j)` is `data[i·rs + j·cs]`. Transposing swaps the
/// strides, so `aᵀ·b` needs no copy.
#[derive(Clone, Copy, Debug)]
pub(crate) struct View<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    /// `data` as a row-major `rows × cols` matrix.
    pub(crate) fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols, 1)
    }
    /// The first `cols` columns of a row-major matrix whose rows are `stride` apart.
    pub(crate) fn strided(data: &'a [f32], rows: usize, cols: usize, rs: usize, cs: usize) -> Self {
        let last = if rows == 0 || cols == 0 { 0 } else { (rows - 1) * rs + (cols - 1) * cs + 1 };
        assert!(
            data.len() >= last,
            "View: {} values cannot hold {rows} × {cols} with strides ({rs}, {cs})",
            data.len()
        );
        Self { data, rows, cols, rs, cs }
    }
    /// The transpose.
    pub(crate) fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, ..self }
    }
}

/// `c = a · b` into the row-major `c` (`a.rows × b.cols`), or `c += a · b` with
/// `accumulate` (to start from a broadcast bias).
pub(crate) fn matmul(a: View, b: View, c: &mut [f32], accumulate: bool) {
    assert_eq!(a.cols, b.rows, "matmul: inner dimensions differ");
    let (m, n, k) = (a.rows, b.cols, a.cols);
    assert!(c.len() >= m * n, "matmul: c holds {} values, not {m} × {n}", c.len());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    // SAFETY: the views were checked to lie inside their slices, `c` holds m × n values in
    // row-major order, and `c` is borrowed mutably, so it overlaps neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: View, b: View) -> Vec<f32> {
        let mut c = vec![0.0; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                c[i * b.cols + j] =
                    (0..a.cols).map(|k| a.data[i * a.rs + k * a.cs] * b.data[k * b.rs + j * b.cs]).sum();
            }
        }
        c
    }

    #[test]
    fn products_of_views_and_transposes_match_the_definition() {
        let x: Vec<f32> = (0..7 * 5).map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0).collect();
        let y: Vec<f32> = (0..5 * 3).map(|i| ((i * 13 % 7) as f32 - 3.0) / 2.0).collect();
        let (a, b) = (View::new(&x, 7, 5), View::new(&y, 5, 3));
        let mut c = vec![9.0; 21];
        matmul(a, b, &mut c, false);
        assert_eq!(c, naive(a, b));
        // aᵀ·a through strides, and the first 3 columns of a as a strided view.
        let mut g = vec![0.0; 25];
        matmul(a.t(), a, &mut g, false);
        assert_eq!(g, naive(a.t(), a));
        let cols = View::strided(&x, 7, 3, 5, 1);
        let mut h = vec![1.0; 7 * 7];
        matmul(cols, cols.t(), &mut h, true);
        let want: Vec<f32> = naive(cols, cols.t()).iter().map(|v| v + 1.0).collect();
        assert_eq!(h, want);
    }

    #[test]
    #[should_panic(expected = "cannot hold")]
    fn a_view_larger_than_its_data_is_refused() {
        View::new(&[0.0; 5], 2, 3);
    }
}
