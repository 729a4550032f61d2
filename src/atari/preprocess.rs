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
    match older {
        Some(older) => {
            assert_eq!(older.len(), out.len(), "max_pool_gray: buffers differ in length");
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
    pub fn resize_with(&self, src: &[u8], out: &mut [u8], tmp: &mut Vec<f32>) {
        assert_eq!(out.len(), FRAME_LEN, "resize: output must be 84 x 84");
        assert_eq!(src.len(), self.height * self.width, "resize: input size");
        // Columns first, into `height × 84`; then rows, a weighted sum of whole rows.
        tmp.clear();
        tmp.resize(self.height * FRAME, 0.0);
        // The block's lines transposed, once a screen; on the stack, since a side is under
        // 3 × 84 pixels (`Axis::new` checks the scale).
        let mut lanes = [[0f32; BLOCK]; 3 * FRAME];
        let mut lines = src.chunks_exact(BLOCK * self.width);
        let mut dsts = tmp.chunks_exact_mut(BLOCK * FRAME);
        for (rows, dst) in (&mut lines).zip(&mut dsts) {
            self.columns_block(rows, &mut lanes[..self.width], dst);
        }
        for (line, dst) in lines.remainder().chunks_exact(self.width).zip(dsts.into_remainder().chunks_exact_mut(FRAME))
        {
            self.columns_line(line, dst);
        }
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

    /// The column pass of one screen line: `dst[j] = Σ_t line[i_t]·w_t` over output column
    /// `j`'s taps, in tap order.
    fn columns_line(&self, line: &[u8], dst: &mut [f32]) {
        for (d, taps) in dst.iter_mut().zip(&self.cols.taps) {
            *d = taps.iter().map(|&(i, w)| line[i] as f32 * w).sum();
        }
    }

    /// [`Resizer::columns_line`] on [`BLOCK`] lines at once, vectorised across the lines:
    /// the block is transposed into `lanes` first (one entry a source column), so a tap's
    /// source pixel in all of them is one contiguous load. One line at a time, each tap was
    /// a gathered scalar multiply-add, and the pass about 7% of an Atari step. Each output
    /// is the same products added in the same order from zero (the terms are never
    /// negative, so the sum's start, −0 or +0, cannot show), so the bits are
    /// `columns_line`'s (a test compares them).
    fn columns_block(&self, rows: &[u8], lanes: &mut [[f32; BLOCK]], dst: &mut [f32]) {
        for (r, line) in rows.chunks_exact(self.width).enumerate() {
            for (lane, &v) in lanes.iter_mut().zip(line) {
                lane[r] = v as f32;
            }
        }
        for (j, taps) in self.cols.taps.iter().enumerate() {
            let mut acc = [-0.0f32; BLOCK];
            for &(i, w) in taps {
                let x = &lanes[i];
                for r in 0..BLOCK {
                    acc[r] += x[r] * w;
                }
            }
            for (r, &a) in acc.iter().enumerate() {
                dst[r * FRAME + j] = a;
            }
        }
    }
}

/// Rows the column pass takes at once ([`Resizer::columns_block`]): one AVX2 vector.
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

    #[test]
    fn the_blocked_column_pass_is_the_line_pass_bit_for_bit() {
        // Whole blocks and a remainder (210 = 26 x 8 + 2), random bytes, several sizes.
        let mut x = 12345u32;
        for (h, w) in [(210, 160), (250, 160), (100, 90), (8, 84), (7, 200)] {
            let r = Resizer::new(h, w);
            let src: Vec<u8> = (0..h * w)
                .map(|_| {
                    x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                    (x >> 16) as u8
                })
                .collect();
            let mut blocked = vec![];
            r.resize_with(&src, &mut vec![0u8; FRAME_LEN], &mut blocked);
            let mut lined = vec![0f32; h * FRAME];
            for (line, dst) in src.chunks_exact(w).zip(lined.chunks_exact_mut(FRAME)) {
                r.columns_line(line, dst);
            }
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&blocked), bits(&lined), "{h} x {w}");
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
