//! x86 vector building blocks shared by the network kernels and the Atari preprocessing.
//!
//! Every function here moves or converts values and never rounds, so a caller that uses
//! it in place of a scalar loop keeps the scalar loop's bits.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// The transpose of an 8 × 8 tile of `f32` held in eight AVX registers: lane `c` of row
/// `r` comes back as lane `r` of row `c`. Three rounds of shuffles, no memory.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx")]
pub(crate) fn transpose8_ps(r: [__m256; 8]) -> [__m256; 8] {
    let [r0, r1, r2, r3, r4, r5, r6, r7] = r;
    let (t0, t1) = (_mm256_unpacklo_ps(r0, r1), _mm256_unpackhi_ps(r0, r1));
    let (t2, t3) = (_mm256_unpacklo_ps(r2, r3), _mm256_unpackhi_ps(r2, r3));
    let (t4, t5) = (_mm256_unpacklo_ps(r4, r5), _mm256_unpackhi_ps(r4, r5));
    let (t6, t7) = (_mm256_unpacklo_ps(r6, r7), _mm256_unpackhi_ps(r6, r7));
    let (s0, s1) = (_mm256_shuffle_ps::<0x44>(t0, t2), _mm256_shuffle_ps::<0xEE>(t0, t2));
    let (s2, s3) = (_mm256_shuffle_ps::<0x44>(t1, t3), _mm256_shuffle_ps::<0xEE>(t1, t3));
    let (s4, s5) = (_mm256_shuffle_ps::<0x44>(t4, t6), _mm256_shuffle_ps::<0xEE>(t4, t6));
    let (s6, s7) = (_mm256_shuffle_ps::<0x44>(t5, t7), _mm256_shuffle_ps::<0xEE>(t5, t7));
    [
        _mm256_permute2f128_ps::<0x20>(s0, s4),
        _mm256_permute2f128_ps::<0x20>(s1, s5),
        _mm256_permute2f128_ps::<0x20>(s2, s6),
        _mm256_permute2f128_ps::<0x20>(s3, s7),
        _mm256_permute2f128_ps::<0x31>(s0, s4),
        _mm256_permute2f128_ps::<0x31>(s1, s5),
        _mm256_permute2f128_ps::<0x31>(s2, s6),
        _mm256_permute2f128_ps::<0x31>(s3, s7),
    ]
}

/// Eight bytes from each of eight rows `stride` apart, from `src`, transposed and widened:
/// entry `c` holds byte `c` of every row, as `f32`, row `r` in lane `r`. Three rounds of
/// byte, word and dword unpacks, then one widening per column.
///
/// # Safety
/// The CPU has AVX2, and `src + r·stride .. src + r·stride + 8` is readable for every
/// `r < 8`.
#[cfg(all(target_arch = "x86_64", feature = "atari"))]
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn transpose8_u8_to_ps(src: *const u8, stride: usize) -> [__m256; 8] {
    // SAFETY: the caller vouches for the eight 8-byte reads.
    let a = std::array::from_fn::<__m128i, 8, _>(|r| unsafe { _mm_loadl_epi64(src.add(r * stride).cast()) });
    // Pairs of rows, byte by byte; then quads, pair by pair; then all eight: two columns a
    // register, eight bytes each.
    let t = [0, 2, 4, 6].map(|r| _mm_unpacklo_epi8(a[r], a[r + 1]));
    let (u0, u1) = (_mm_unpacklo_epi16(t[0], t[1]), _mm_unpackhi_epi16(t[0], t[1]));
    let (u2, u3) = (_mm_unpacklo_epi16(t[2], t[3]), _mm_unpackhi_epi16(t[2], t[3]));
    let v = [
        _mm_unpacklo_epi32(u0, u2),
        _mm_unpackhi_epi32(u0, u2),
        _mm_unpacklo_epi32(u1, u3),
        _mm_unpackhi_epi32(u1, u3),
    ];
    let widen = |x: __m128i| _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(x));
    std::array::from_fn(|c| {
        let pair = v[c / 2];
        if c % 2 == 0 { widen(pair) } else { widen(_mm_srli_si128::<8>(pair)) }
    })
}
