//! Atari frame preprocessing, after Mnih et al. (2015) and Gymnasium's `AtariPreprocessing`:
//! the pixel-wise maximum of the last two frames (Atari sprites flicker), an area-average
//! resize of the grayscale screen to 84 × 84, and a stack of the last 4 results.
//!
//! Everything stays `u8`; the network scales to `[0, 1]` when it builds its input.

/// Side of the square frame the network sees.
pub const FRAME: usize = 84;
/// Frames in a stack.
pub const STACK: usize = 4;
/// Bytes in one preprocessed frame.
pub const FRAME_LEN: usize = FRAME * FRAME;

/// `out[i] = max(a[i], b[i])`.
pub fn max_pool(a: &[u8], b: &[u8], out: &mut [u8]) {
    assert!(a.len() == b.len() && b.len() == out.len(), "max_pool: buffers differ in length");
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o = x.max(y);
    }
}

/// The grayscale max-pool of two screens of palette indices, through `gray` (an
/// index's grayscale value): `out[i] = max(gray[newest[i]], gray[older[i]])`, or
/// `gray[newest[i]]` alone without an older screen. One pass over the indices, which is
/// [`max_pool`] of the two converted screens, without converting them first.
pub fn max_pool_gray(gray: &[u8; 256], newest: &[u8], older: Option<&[u8]>, out: &mut [u8]) {
    assert_eq!(newest.len(), out.len(), "max_pool_gray: buffers differ in length");
    if let Some(older) = older {
        assert_eq!(older.len(), out.len(), "max_pool_gray: buffers differ in length");
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && paired(gray) {
            // SAFETY: the CPU has AVX2, the lengths were checked above, and the table's
            // pairs are equal.
            return unsafe { max_pool_gray_avx2(gray, newest, older, out) };
        }
    }
    max_pool_gray_scalar(gray, newest, older, out)
}

/// Whether each even index's gray is its odd neighbour's too, as in ALE's palettes (a
/// colour at an even index, its gray at the odd one after it; see `csrc/ale_shim.cpp`):
/// then an index's gray is a 128-entry table's at the index halved.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
fn paired(gray: &[u8; 256]) -> bool {
    gray.chunks_exact(2).all(|p| p[0] == p[1])
}

fn max_pool_gray_scalar(gray: &[u8; 256], newest: &[u8], older: Option<&[u8]>, out: &mut [u8]) {
    match older {
        Some(older) => {
            for ((o, &x), &y) in out.iter_mut().zip(newest).zip(older) {
                *o = gray[x as usize].max(gray[y as usize]);
            }
        }
        None => {
            for (o, &x) in out.iter_mut().zip(newest) {
                *o = gray[x as usize];
            }
        }
    }
}

/// [`max_pool_gray`] 32 pixels a step. A table lookup per pixel was most of the
/// max-pool, which was 3.6% of an Atari step (perf); here the 128 distinct entries are
/// eight 16-byte tables, each looked up at once with a byte shuffle on the index's bits
/// 1–4, and a tree of blends on bits 5, 6 and 7 picks the right one. Lookups and a
/// maximum, nothing rounded: the scalar pass's bytes (a test compares them).
///
/// # Safety
/// The CPU has AVX2, the buffers have `out`'s length, and `paired(gray)`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn max_pool_gray_avx2(gray: &[u8; 256], newest: &[u8], older: Option<&[u8]>, out: &mut [u8]) {
    use std::arch::x86_64::*;
    let tables: [__m256i; 8] = std::array::from_fn(|h| {
        let part: [u8; 16] = std::array::from_fn(|k| gray[2 * (16 * h + k)]);
        // SAFETY: `part` is 16 bytes.
        _mm256_broadcastsi128_si256(unsafe { _mm_loadu_si128(part.as_ptr().cast()) })
    });
    let low4 = _mm256_set1_epi8(0x0F);
    // The grays of 32 indices. A shift of 16-bit lanes by k puts each byte's bit 7 − k in
    // that byte's top bit, which is the bit a blend reads.
    let look = |p: __m256i| {
        let at = _mm256_and_si256(_mm256_srli_epi16::<1>(p), low4);
        let r = tables.map(|t| _mm256_shuffle_epi8(t, at));
        let bit5 = _mm256_slli_epi16::<2>(p);
        let a = [0, 2, 4, 6].map(|h| _mm256_blendv_epi8(r[h], r[h + 1], bit5));
        let bit6 = _mm256_slli_epi16::<1>(p);
        let (b0, b1) = (_mm256_blendv_epi8(a[0], a[1], bit6), _mm256_blendv_epi8(a[2], a[3], bit6));
        _mm256_blendv_epi8(b0, b1, p)
    };
    let n = out.len();
    let full = n - n % 32;
    for i in (0..full).step_by(32) {
        // SAFETY: bytes i..i + 32 ≤ n of each buffer.
        unsafe {
            let mut v = look(_mm256_loadu_si256(newest.as_ptr().add(i).cast()));
            if let Some(older) = older {
                v = _mm256_max_epu8(v, look(_mm256_loadu_si256(older.as_ptr().add(i).cast())));
            }
            _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), v);
        }
    }
    max_pool_gray_scalar(gray, &newest[full..], older.map(|o| &o[full..]), &mut out[full..]);
}

/// Most source pixels one output pixel covers on an axis: a scale below 3 covers at most 4.
const TAPS: usize = 4;

/// Weights of one axis of an area resize: for each output pixel, the source pixels it
/// covers and the fraction of each it covers (OpenCV's `INTER_AREA` rule), padded with
/// zero weights to [`TAPS`] so the inner loops have a fixed length.
#[derive(Clone, Debug)]
struct Axis {
    taps: Vec<[(usize, f32); TAPS]>,
}

impl Axis {
    fn new(src: usize, dst: usize) -> Self {
        let scale = src as f64 / dst as f64;
        assert!(scale < 3.0, "an area resize by {scale} needs more than {TAPS} taps");
        let taps = (0..dst)
            .map(|o| {
                let (lo, hi) = (o as f64 * scale, (o + 1) as f64 * scale);
                let mut row = [(0, 0.0); TAPS];
                let (mut i, mut k) = (lo.floor() as usize, 0);
                while (i as f64) < hi && i < src {
                    let cover = (hi.min(i as f64 + 1.0) - lo.max(i as f64)) / scale;
                    if cover > 1e-9 {
                        row[k] = (i, cover as f32);
                        k += 1;
                    }
                    i += 1;
                }
                row
            })
            .collect();
        Self { taps }
    }
}

/// An area-average resize from `height × width` to [`FRAME`] × [`FRAME`].
#[derive(Clone, Debug)]
pub struct Resizer {
    height: usize,
    width: usize,
    rows: Axis,
    cols: Axis,
}

impl Resizer {
    /// A resizer for `height × width` screens (each side less than 3 × 84).
    pub fn new(height: usize, width: usize) -> Self {
        Self { height, width, rows: Axis::new(height, FRAME), cols: Axis::new(width, FRAME) }
    }
    /// Resizes `src` (`height × width`) into `out` ([`FRAME_LEN`] bytes), rounding to nearest.
    pub fn resize(&self, src: &[u8], out: &mut [u8]) {
        self.resize_with(src, out, &mut Vec::new());
    }
    /// [`Resizer::resize`] with `tmp` as its working buffer, reused across calls.
    ///
    /// Columns first, into `height × 84`; then rows, each output row a weighted sum of
    /// whole rows of that. Every output is the same products added in the same order
    /// whichever path runs, so the AVX2 path gives the scalar path's bits (tests compare
    /// each pass).
    pub fn resize_with(&self, src: &[u8], out: &mut [u8], tmp: &mut Vec<f32>) {
        assert_eq!(out.len(), FRAME_LEN, "resize: output must be 84 x 84");
        assert_eq!(src.len(), self.height * self.width, "resize: input size");
        // Not zeroed first: both column passes write every entry (each line's 84 outputs),
        // and zeroing 70 KB a Freeway screen was a memset on every step.
        tmp.resize(self.height * FRAME, 0.0);
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2; the sizes were checked above, and every tap
                // lies inside its axis (`Axis::new`).
                unsafe {
                    self.columns_avx2(src, tmp);
                    self.rows_avx2(tmp, out);
                }
                return;
            }
        }
        for (line, dst) in src.chunks_exact(self.width).zip(tmp.chunks_exact_mut(FRAME)) {
            self.columns_line(line, dst);
        }
        self.rows_scalar(tmp, out);
    }

    /// The column pass of one screen line: `dst[j] = Σ_t line[i_t]·w_t` over output column
    /// `j`'s taps, in tap order.
    fn columns_line(&self, line: &[u8], dst: &mut [f32]) {
        for (d, taps) in dst.iter_mut().zip(&self.cols.taps) {
            *d = taps.iter().map(|&(i, w)| line[i] as f32 * w).sum();
        }
    }

    /// The row pass: `out[o][j] = ⌊0.5 + Σ_t tmp[i_t][j]·w_t⌋` over output row `o`'s taps,
    /// in tap order.
    fn rows_scalar(&self, tmp: &[f32], out: &mut [u8]) {
        let mut acc = [0f32; FRAME];
        for (taps, dst) in self.rows.taps.iter().zip(out.chunks_exact_mut(FRAME)) {
            acc.fill(0.5); // rounds half up below
            for &(i, w) in taps {
                for (a, &t) in acc.iter_mut().zip(&tmp[i * FRAME..(i + 1) * FRAME]) {
                    *a += t * w;
                }
            }
            // Each value is a convex mix of bytes plus 0.5, so the cast truncates in range.
            for (o, &a) in dst.iter_mut().zip(&acc) {
                *o = a as u8;
            }
        }
    }

    /// [`Resizer::columns_line`] on [`BLOCK`] lines at once, vectorised across the lines.
    /// A block's bytes are transposed into `lanes` first (entry `c` holds source column
    /// `c` of all eight lines), so that a tap is one load, one multiply and one add for
    /// eight lines; the eight sums of eight output columns are then transposed back into
    /// `tmp`'s rows. Written as scalar code, the compiler left all of it scalar, and the
    /// resize was 6% of an Atari step (perf). Each output is `columns_line`'s products
    /// added in the same order from zero (the terms are never negative, so the sum's
    /// start, −0 or +0, cannot show): the same bits.
    ///
    /// # Safety
    /// The CPU has AVX2, `src` is `height × width` and `tmp` is `height × FRAME`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn columns_avx2(&self, src: &[u8], tmp: &mut [f32]) {
        use std::arch::x86_64::*;
        let width = self.width;
        let full = width - width % 8;
        // On the stack: a side is under 3 × 84 pixels (`Axis::new` checks the scale).
        let mut lanes = [[0f32; BLOCK]; 3 * FRAME];
        let lanes = &mut lanes[..width];
        let mut blocks = src.chunks_exact(BLOCK * width);
        let mut dsts = tmp.chunks_exact_mut(BLOCK * FRAME);
        for (rows, dst) in (&mut blocks).zip(&mut dsts) {
            for c0 in (0..full).step_by(8) {
                // SAFETY: the eight lines of `rows` each hold columns c0..c0 + 8 ≤ width.
                let cols = unsafe { crate::simd::transpose8_u8_to_ps(rows.as_ptr().add(c0), width) };
                for (lane, v) in lanes[c0..c0 + 8].iter_mut().zip(cols) {
                    // SAFETY: a lane is eight floats.
                    unsafe { _mm256_storeu_ps(lane.as_mut_ptr(), v) };
                }
            }
            for (r, line) in rows.chunks_exact(width).enumerate() {
                for (lane, &v) in lanes[full..].iter_mut().zip(&line[full..]) {
                    lane[r] = v as f32;
                }
            }
            for j0 in (0..FRAME).step_by(8) {
                let n = (FRAME - j0).min(8);
                let sums = std::array::from_fn(|k| {
                    let mut acc = _mm256_set1_ps(-0.0);
                    if k < n {
                        for &(i, w) in &self.cols.taps[j0 + k] {
                            // SAFETY: a lane is eight floats.
                            let x = unsafe { _mm256_loadu_ps(lanes[i].as_ptr()) };
                            acc = _mm256_add_ps(acc, _mm256_mul_ps(x, _mm256_set1_ps(w)));
                        }
                    }
                    acc
                });
                // Line r's outputs j0..j0 + 8, in lane order.
                for (r, v) in crate::simd::transpose8_ps(sums).into_iter().enumerate() {
                    let at = r * FRAME + j0;
                    if n == 8 {
                        // SAFETY: columns j0..j0 + 8 ≤ FRAME of line r lie in `dst`.
                        unsafe { _mm256_storeu_ps(dst.as_mut_ptr().add(at), v) };
                    } else {
                        let mut part = [0f32; 8];
                        // SAFETY: `part` is eight floats.
                        unsafe { _mm256_storeu_ps(part.as_mut_ptr(), v) };
                        dst[at..at + n].copy_from_slice(&part[..n]);
                    }
                }
            }
        }
        for (line, dst) in blocks.remainder().chunks_exact(width).zip(dsts.into_remainder().chunks_exact_mut(FRAME)) {
            self.columns_line(line, dst);
        }
    }

    /// [`Resizer::rows_scalar`] eight output columns a vector: the same products added in
    /// the same order, and the same truncation as `as u8` for every `f32`: the clamp to
    /// 255 takes infinities and values of 2³¹ and up (which the truncation cannot hold),
    /// lets a NaN through (`min` returns its second operand then), and the truncation's
    /// out-of-range value and negatives pack to 0.
    ///
    /// # Safety
    /// The CPU has AVX2, `tmp` is `height × FRAME` and `out` is `FRAME × FRAME`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn rows_avx2(&self, tmp: &[f32], out: &mut [u8]) {
        use std::arch::x86_64::*;
        const FULL: usize = FRAME - FRAME % 8;
        let mut acc = [_mm256_setzero_ps(); FULL / 8];
        for (taps, dst) in self.rows.taps.iter().zip(out.chunks_exact_mut(FRAME)) {
            acc.fill(_mm256_set1_ps(0.5));
            let mut rest = [0.5f32; FRAME - FULL];
            for &(i, w) in taps {
                let row = &tmp[i * FRAME..(i + 1) * FRAME];
                let wv = _mm256_set1_ps(w);
                for (k, a) in acc.iter_mut().enumerate() {
                    // SAFETY: floats 8k..8k + 8 ≤ FULL of the row.
                    let x = unsafe { _mm256_loadu_ps(row.as_ptr().add(8 * k)) };
                    *a = _mm256_add_ps(*a, _mm256_mul_ps(x, wv));
                }
                for (a, &t) in rest.iter_mut().zip(&row[FULL..]) {
                    *a += t * w;
                }
            }
            for (k, &a) in acc.iter().enumerate() {
                let v = _mm256_cvttps_epi32(_mm256_min_ps(_mm256_set1_ps(255.0), a));
                let words = _mm_packus_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
                // SAFETY: bytes 8k..8k + 8 ≤ FULL of the output row.
                unsafe { _mm_storel_epi64(dst.as_mut_ptr().add(8 * k).cast(), _mm_packus_epi16(words, words)) };
            }
            for (o, &a) in dst[FULL..].iter_mut().zip(&rest) {
                *o = a as u8;
            }
        }
    }
}

/// Rows the column pass takes at once ([`Resizer::columns_avx2`]): one AVX2 vector.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
const BLOCK: usize = 8;

/// The stack after `old` with a newest frame that `write` fills in place
/// ([`FRAME_LEN`] bytes): drops the oldest frame, and the new one is never built apart and
/// copied.
pub fn push_frame_with(old: &[u8], write: impl FnOnce(&mut [u8])) -> Vec<u8> {
    assert_eq!(old.len(), STACK * FRAME_LEN, "push_frame: stack size");
    let mut out = Vec::with_capacity(old.len());
    out.extend_from_slice(&old[FRAME_LEN..]);
    out.resize(old.len(), 0);
    write(&mut out[(STACK - 1) * FRAME_LEN..]);
    out
}

/// A stack of `STACK` copies of `frame`, as at a reset.
pub fn repeat_frame(frame: &[u8]) -> Vec<u8> {
    frame.repeat(STACK)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_screen_resizes_to_the_same_constant() {
        let r = Resizer::new(210, 160);
        let mut out = vec![0u8; FRAME_LEN];
        r.resize(&vec![137u8; 210 * 160], &mut out);
        assert!(out.iter().all(|&v| v == 137));
    }

    #[test]
    fn area_weights_sum_to_one() {
        for (src, dst) in [(210, 84), (160, 84), (168, 84)] {
            for taps in Axis::new(src, dst).taps {
                let s: f32 = taps.iter().map(|t| t.1).sum();
                assert!(taps.iter().all(|t| t.0 < src));
                assert!((s - 1.0).abs() < 1e-5, "{src}->{dst}: {s}");
            }
        }
    }

    #[test]
    fn a_reused_buffer_gives_the_same_frame() {
        // The buffer holds another screen's columns, and then another size's: each frame
        // must still be the one a fresh buffer gives.
        let (r, small) = (Resizer::new(210, 160), Resizer::new(100, 90));
        let a: Vec<u8> = (0..210 * 160).map(|i| (i * 37 % 251) as u8).collect();
        let b: Vec<u8> = (0..210 * 160).map(|i| (i * 91 % 241) as u8).collect();
        let c: Vec<u8> = (0..100 * 90).map(|i| (i * 13 % 239) as u8).collect();
        let fresh = |r: &Resizer, src: &[u8]| {
            let mut out = vec![0u8; FRAME_LEN];
            r.resize(src, &mut out);
            out
        };
        let (mut out, mut tmp) = (vec![0u8; FRAME_LEN], vec![]);
        r.resize_with(&a, &mut out, &mut tmp);
        assert_eq!(out, fresh(&r, &a));
        r.resize_with(&b, &mut out, &mut tmp);
        assert_eq!(out, fresh(&r, &b));
        assert_ne!(fresh(&r, &a), fresh(&r, &b));
        small.resize_with(&c, &mut out, &mut tmp);
        assert_eq!(out, fresh(&small, &c));
        r.resize_with(&a, &mut out, &mut tmp);
        assert_eq!(out, fresh(&r, &a));
    }

    /// Says so when the CPU lacks AVX2: a comparison of the dispatching pass with the
    /// scalar one then compares the scalar pass with itself.
    fn note_without_avx2() {
        #[cfg(target_arch = "x86_64")]
        let vector = std::is_x86_feature_detected!("avx2");
        #[cfg(not(target_arch = "x86_64"))]
        let vector = false;
        if !vector {
            eprintln!("no AVX2 here: only the scalar passes run, so this compares them with themselves");
        }
    }

    #[test]
    fn the_blocked_column_pass_is_the_line_pass_bit_for_bit() {
        // Whole blocks and remainder lines (210 = 26 x 8 + 2), widths with and without
        // remainder columns, under 8 and up to the widest a resize takes, random bytes;
        // the whole resize against the scalar passes too.
        note_without_avx2();
        let mut x = 12345u32;
        let widths = [1, 2, 3, 5, 7, 8, 9, 15, 16, 17, 31, 83, 84, 85, 90, 160, 161, 200, 249, 250, 251];
        let heights = [1, 2, 7, 8, 9, 15, 16, 17, 84, 100, 210, 250, 251];
        for (h, w) in heights.into_iter().flat_map(|h| widths.map(|w| (h, w))) {
            let r = Resizer::new(h, w);
            let src: Vec<u8> = (0..h * w)
                .map(|_| {
                    x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                    (x >> 16) as u8
                })
                .collect();
            let (mut blocked, mut out) = (vec![], vec![0u8; FRAME_LEN]);
            r.resize_with(&src, &mut out, &mut blocked);
            let mut lined = vec![0f32; h * FRAME];
            for (line, dst) in src.chunks_exact(w).zip(lined.chunks_exact_mut(FRAME)) {
                r.columns_line(line, dst);
            }
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&blocked), bits(&lined), "{h} x {w}");
            let mut scalar = vec![0u8; FRAME_LEN];
            r.rows_scalar(&lined, &mut scalar);
            assert_eq!(out, scalar, "{h} x {w}: the whole resize");
        }
    }

    #[test]
    fn the_vector_row_pass_is_the_scalar_row_pass_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::is_x86_feature_detected!("avx2") {
                eprintln!("no AVX2 here: only the scalar row pass runs, so there is nothing to compare");
                return;
            }
            // Column sums as the column pass makes them (convex mixes of bytes, so any
            // fraction in [0, 255]), including the ends, where the rounding acts, and values
            // out of range, where the clamp and the packs' saturation act.
            let mut x = 777u32;
            for (h, w) in [(210, 160), (250, 160), (100, 90)] {
                let r = Resizer::new(h, w);
                let tmp: Vec<f32> = (0..h * FRAME)
                    .map(|k| {
                        x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                        // Whole lines at the ends, so that output rows reach 0 and 255.
                        match (k / FRAME, k % 55) {
                            (0..10, _) => 255.0,
                            (10..20, _) => 0.0,
                            (20..30, _) => 254.5,
                            // No column pass makes these; the vector cast must still be
                            // `as u8`'s, which saturates and sends NaN to 0.
                            (_, 3) => [1e10, f32::INFINITY, -3.0, f32::NAN, 300.0][k / 55 % 5],
                            _ => (x >> 8) as f32 / (1u32 << 24) as f32 * 255.0,
                        }
                    })
                    .collect();
                let (mut scalar, mut vector) = (vec![0u8; FRAME_LEN], vec![0u8; FRAME_LEN]);
                r.rows_scalar(&tmp, &mut scalar);
                // SAFETY: AVX2 was detected; the buffers have the pass's sizes.
                unsafe { r.rows_avx2(&tmp, &mut vector) };
                assert_eq!(scalar, vector, "{h} x {w}");
                assert!(scalar.contains(&255) && scalar.contains(&0), "the ends were not reached");
                assert!(tmp.iter().any(|t| t.is_nan()) && tmp.contains(&f32::INFINITY), "no value out of range");
            }
        }
    }

    #[test]
    fn the_vector_max_pool_is_the_scalar_one_byte_for_byte() {
        note_without_avx2();
        // A paired table like ALE's (distinct grays, so a wrong pick shows), every index
        // value including odd ones, lengths with and without a tail; then a table whose
        // pairs differ, which must still pool by its own entries.
        let mut paired_table = [0u8; 256];
        for (k, pair) in paired_table.chunks_exact_mut(2).enumerate() {
            pair.fill((k * 73 % 128 * 2 + 1) as u8);
        }
        assert!(paired(&paired_table));
        let unpaired: [u8; 256] = std::array::from_fn(|i| (i * 151 % 256) as u8);
        let mut x = 4242u32;
        let mut bytes = |n: usize| -> Vec<u8> {
            (0..n)
                .map(|_| {
                    x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                    (x >> 16) as u8
                })
                .collect()
        };
        for table in [&paired_table, &unpaired] {
            for n in (0..200).chain([210 * 160]) {
                let (a, b) = (bytes(n), bytes(n));
                for older in [Some(&b[..]), None] {
                    let (mut fast, mut slow) = (vec![0u8; n], vec![0u8; n]);
                    max_pool_gray(table, &a, older, &mut fast);
                    max_pool_gray_scalar(table, &a, older, &mut slow);
                    assert_eq!(fast, slow, "n {n}, older {}", older.is_some());
                    let want: Vec<u8> = (0..n)
                        .map(|i| older.map_or(table[a[i] as usize], |o| table[a[i] as usize].max(table[o[i] as usize])))
                        .collect();
                    assert_eq!(fast, want, "n {n}: not the pool of the table's grays");
                }
            }
        }
    }

    #[test]
    fn an_exact_halving_averages_pairs() {
        // 168 -> 84 is an exact 2:1, so each output is the mean of a 2 x 2 block.
        let r = Resizer::new(168, 168);
        let src: Vec<u8> = (0..168 * 168).map(|i| if (i / 168) % 2 == 0 { 100 } else { 200 }).collect();
        let mut out = vec![0u8; FRAME_LEN];
        r.resize(&src, &mut out);
        assert!(out.iter().all(|&v| v == 150), "{:?}", &out[..4]);
    }
}
