//! Large matrix products for the Nature CNN, through the `gemm` crate (the kernel candle's
//! CPU backend uses), behind a safe, shape-checked view.
//!
//! Why a crate here and our own kernel ([`super::kernel`]) for the MLPs: the CNN's products
//! are 12,800 × 256 × 32 and the like, where packing pays for itself and a tuned
//! micro-kernel is worth having; at 64 × 64 × 64 packing costs more than the product.
//!
//! Each product runs on one thread ([`gemm::Parallelism::None`]). A large product may be
//! split into two halves by [`matmul_on`], which a pool of workers then runs side by side:
//! whether it is split depends on its shape alone, and a half's values are summed over the
//! inner dimension exactly as the whole product's are, so the bits depend on no thread
//! count (tested below on every product of the Nature CNN).

use crate::par::Workers;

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
        let last = if rows == 0 || cols == 0 {
            Some(0)
        } else {
            (rows - 1)
                .checked_mul(rs)
                .zip((cols - 1).checked_mul(cs))
                .and_then(|(r, c)| r.checked_add(c)?.checked_add(1))
        };
        assert!(
            last.is_some_and(|last| data.len() >= last),
            "View: {} values cannot hold {rows} × {cols} with strides ({rs}, {cs})",
            data.len()
        );
        Self { data, rows, cols, rs, cs }
    }
    /// The transpose.
    pub(crate) fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, ..self }
    }
    /// Rows `r0..r1`.
    fn rows(self, r0: usize, r1: usize) -> Self {
        assert!(r0 <= r1 && r1 <= self.rows, "View::rows: {r0}..{r1} of {} rows", self.rows);
        let data = if r1 > r0 { &self.data[r0 * self.rs..] } else { &[] };
        Self { data, rows: r1 - r0, ..self }
    }
    /// Columns `c0..c1`.
    fn cols(self, c0: usize, c1: usize) -> Self {
        self.t().rows(c0, c1).t()
    }
}

/// The smallest product [`matmul_on`] splits, in multiply-adds (`m·n·k`): below it the
/// second thread's start costs more than it saves.
const SPLIT_MIN: usize = 1 << 21;

/// The smallest half [`matmul_on`] makes along the dimension it splits. `gemm` sums a
/// product whose outputs are at most 64 × 64 in other blocks of the inner dimension than a
/// larger one, so a half stays well above that, keeping the whole product's bits.
const HALF_MIN: usize = 128;

/// The narrowest other output dimension [`matmul_on`] splits beside: `gemm` takes other
/// kernels, which sum in other blocks, for a product of at most 256 outputs (its
/// "horizontal" path) and for a matrix-vector product, so a half of a product 1 or 2 wide
/// could leave the whole product's path. At 3 wide a half has more than 256 outputs. (A
/// guard from reading `gemm`'s dispatch: on the test's thin shapes the halves happened to
/// keep the bits on AVX2 even without it.)
const SHORT_MIN: usize = 3;

/// Where [`matmul_on`] splits an `m × n` product over `k` (along its larger output
/// dimension, rows when `m ≥ n`), or `None` to leave it whole. Shapes alone decide.
fn split_point(m: usize, n: usize, k: usize) -> Option<usize> {
    let (long, short) = (m.max(n), m.min(n));
    let big = m.saturating_mul(n).saturating_mul(k) >= SPLIT_MIN;
    // Halves on a multiple of 16: `gemm`'s f32 micro-kernel tile on AVX2 (for tidiness: the
    // bits do not depend on it).
    (big && long >= 2 * HALF_MIN && short >= SHORT_MIN).then(|| (long / 2).next_multiple_of(16))
}

/// `c = a · b` (or `c += a · b`), as [`matmul`], with a large product split in two halves
/// of its larger output dimension, which `workers` run side by side (one after the other
/// on one thread). The split depends on the shape alone, and each output is summed as in
/// the whole product, so the bits are [`matmul`]'s for any thread count.
pub(crate) fn matmul_on(workers: &Workers, a: View, b: View, c: &mut [f32], accumulate: bool) {
    assert_eq!(a.cols, b.rows, "matmul: inner dimensions differ");
    let (m, n, k) = (a.rows, b.cols, a.cols);
    assert!(m.checked_mul(n).is_some_and(|mn| c.len() >= mn), "matmul: c holds {} values, not {m} × {n}", c.len());
    let Some(mid) = split_point(m, n, k) else {
        return matmul(a, b, c, accumulate);
    };
    let halves = if m >= n {
        [(a.rows(0, mid), b, 0), (a.rows(mid, m), b, mid * n)]
    } else {
        [(a, b.cols(0, mid), 0), (a, b.cols(mid, n), mid)]
    };
    let dst = Dst(c.as_mut_ptr());
    let mut halves = halves;
    workers.each(&mut halves, |_, &mut (a, b, offset)| {
        // SAFETY: `c` holds m × n values (asserted above) and stays borrowed mutably for
        // this call; the halves' outputs are disjoint blocks of it (rows `0..mid` and
        // `mid..m`, or columns `0..mid` and `mid..n`, with row stride n), so no two
        // workers write the same value, and neither operand overlaps `c`.
        unsafe { product(a, b, dst.at(offset), n, accumulate) };
    });
}

/// `c`'s first value, handed to the worker threads of [`matmul_on`].
#[derive(Clone, Copy)]
struct Dst(*mut f32);
// SAFETY: [`matmul_on`]'s workers write disjoint values through it while `c` is borrowed.
unsafe impl Send for Dst {}
unsafe impl Sync for Dst {}

impl Dst {
    /// The value `offset` past the first. A method, so that closures capture the whole
    /// `Dst` (which is `Sync`) and not its pointer field (which is not).
    ///
    /// # Safety
    /// `offset` must lie inside the buffer.
    unsafe fn at(self, offset: usize) -> *mut f32 {
        // SAFETY: by the caller's contract.
        unsafe { self.0.add(offset) }
    }
}

/// `c = a · b` into the row-major `c` (`a.rows × b.cols`), or `c += a · b` with
/// `accumulate` (to start from a broadcast bias).
pub(crate) fn matmul(a: View, b: View, c: &mut [f32], accumulate: bool) {
    assert_eq!(a.cols, b.rows, "matmul: inner dimensions differ");
    let (m, n, k) = (a.rows, b.cols, a.cols);
    assert!(m.checked_mul(n).is_some_and(|mn| c.len() >= mn), "matmul: c holds {} values, not {m} × {n}", c.len());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    // SAFETY: `c` holds m × n values in row-major order, and `c` is borrowed mutably, so
    // it overlaps neither operand.
    unsafe { product(a, b, c.as_mut_ptr(), n, accumulate) }
}

/// `dst = a · b` (or `+=`), `dst` being `a.rows × b.cols` with row stride `rs` and unit
/// column stride, for a product whose dimensions are all nonzero (`gemm` reads no operand
/// and writes no output otherwise, which [`matmul`] handles).
///
/// # Safety
/// Every `dst[i·rs + j]` must be writable, and read or written by no one else during the
/// call.
unsafe fn product(a: View, b: View, dst: *mut f32, rs: usize, accumulate: bool) {
    let (m, n, k) = (a.rows, b.cols, a.cols);
    // SAFETY: the views were checked to lie inside their slices, and `dst` is the caller's.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            rs as isize,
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

    /// Every product of a Nature-CNN update (12 actions, 12 extra features) in the
    /// orientation `cnn::fused` calls it with: the split products on one worker and on two
    /// give the whole product's bits, with and without accumulation.
    #[test]
    fn split_products_give_the_whole_products_bits_on_every_cnn_product() {
        use crate::rng::{RngExt, Stream, seeded};
        // (m, n, k, orientation): 0 is x · Wᵀ (forward), 1 is ∂zᵀ · x (weight gradient),
        // 2 is ∂z · W (input gradient).
        let shapes = [
            (12_800, 32, 256, 0),
            (2592, 64, 512, 0),
            (1568, 64, 576, 0),
            (32, 512, 3148, 0),
            (32, 256, 12_800, 1),
            (64, 512, 2592, 1),
            (64, 576, 1568, 1),
            (512, 3148, 32, 1),
            (2592, 512, 64, 2),
            (1568, 576, 64, 2),
            (32, 3136, 512, 2),
        ];
        let mut rng = seeded(3, Stream::Init);
        let (one, two) = (Workers::new(1), Workers::new(2));
        let mut split = 0;
        for (m, n, k, orientation) in shapes {
            let x: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let w: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (a, b) = match orientation {
                0 => (View::new(&x, m, k), View::new(&w, n, k).t()),
                1 => (View::new(&x, k, m).t(), View::new(&w, k, n)),
                // ∂z · W over the first n of W's n + 12 columns (fc1 drops the extra inputs).
                _ => (View::new(&x, m, k), View::strided(&w, k, n - 12, n, 1)),
            };
            let n = b.cols;
            split += usize::from(split_point(m, n, k).is_some());
            for accumulate in [false, true] {
                let start: Vec<f32> = (0..m * n).map(|i| (i % 5) as f32).collect();
                let mut whole = start.clone();
                matmul(a, b, &mut whole, accumulate);
                for workers in [&one, &two] {
                    let mut c = start.clone();
                    matmul_on(workers, a, b, &mut c, accumulate);
                    let same = c.iter().zip(&whole).all(|(u, v)| u.to_bits() == v.to_bits());
                    assert!(
                        same,
                        "{m}×{n}×{k} ({orientation}, accumulate {accumulate}), {} workers",
                        workers.threads()
                    );
                }
            }
        }
        assert_eq!(split, shapes.len(), "every product here is large enough to be split");
    }

    /// Products one or two wide, whose halves `gemm` would sum on other kernels than the
    /// whole product: they are left whole, and so keep their bits on two workers.
    #[test]
    fn thin_products_are_left_whole_with_their_bits() {
        for (m, n, k) in [(300, 1, 7000), (260, 2, 4096), (2, 600, 4096), (300, 3, 4096)] {
            let x: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 101) as f32 - 50.0) / 64.0).collect();
            let w: Vec<f32> = (0..k * n).map(|i| ((i * 13 % 97) as f32 - 48.0) / 64.0).collect();
            let (a, b) = (View::new(&x, m, k), View::new(&w, n, k).t());
            assert_eq!(split_point(m, n, k).is_some(), m.min(n) >= 3, "{m}×{n}×{k}");
            let mut whole = vec![0.0; m * n];
            matmul(a, b, &mut whole, false);
            let mut c = vec![0.0; m * n];
            matmul_on(&Workers::new(2), a, b, &mut c, false);
            assert!(c.iter().zip(&whole).all(|(u, v)| u.to_bits() == v.to_bits()), "{m}×{n}×{k}");
        }
    }

    #[test]
    fn an_odd_sized_split_product_matches_the_definition() {
        let (m, n, k) = (300, 7, 1000);
        let x: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0).collect();
        let y: Vec<f32> = (0..k * n).map(|i| ((i * 13 % 7) as f32 - 3.0) / 2.0).collect();
        let (a, b) = (View::new(&x, m, k), View::new(&y, k, n));
        for (a, b) in [(a, b), (b.t(), a.t())] {
            let mut c = vec![0.0; m * n];
            matmul_on(&Workers::new(2), a, b, &mut c, false);
            assert_eq!(c, naive(a, b));
        }
    }
}
