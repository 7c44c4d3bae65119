//! AVX-512 register helpers that the GEMM kernels and the attention share.

use core::arch::x86_64::*;

/// Mask of the first `min(len, 16)` lanes.
#[inline]
pub(crate) fn lane_mask(len: usize) -> __mmask16 {
    if len >= 16 { !0 } else { (1u16 << len) - 1 }
}

/// The transpose of a 16×16 block held as 16 rows.
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn transpose16(r: [__m512; 16]) -> [__m512; 16] {
    // Interleave pairs of rows (32-bit), then pairs of pairs (64-bit): u[4q + c] holds rows
    // 4q..4q+4 of column 4L + c in 128-bit lane L.
    let t: [__m512; 16] = std::array::from_fn(|i| {
        let (a, b) = (r[i & !1], r[i | 1]);
        if i % 2 == 0 {
            _mm512_unpacklo_ps(a, b)
        } else {
            _mm512_unpackhi_ps(a, b)
        }
    });
    let u: [__m512; 16] = std::array::from_fn(|i| {
        let (q, c) = (i / 4, i % 4);
        let a = _mm512_castps_pd(t[4 * q + c / 2]);
        let b = _mm512_castps_pd(t[4 * q + 2 + c / 2]);
        _mm512_castpd_ps(if c % 2 == 0 {
            _mm512_unpacklo_pd(a, b)
        } else {
            _mm512_unpackhi_pd(a, b)
        })
    });
    // Gather lane L of u[c], u[4 + c], u[8 + c], u[12 + c] into output row 4L + c.
    let mut o = [_mm512_setzero_ps(); 16];
    for c in 0..4 {
        let lo01 = _mm512_shuffle_f32x4::<0x44>(u[c], u[4 + c]);
        let hi01 = _mm512_shuffle_f32x4::<0xEE>(u[c], u[4 + c]);
        let lo23 = _mm512_shuffle_f32x4::<0x44>(u[8 + c], u[12 + c]);
        let hi23 = _mm512_shuffle_f32x4::<0xEE>(u[8 + c], u[12 + c]);
        o[c] = _mm512_shuffle_f32x4::<0x88>(lo01, lo23);
        o[4 + c] = _mm512_shuffle_f32x4::<0xDD>(lo01, lo23);
        o[8 + c] = _mm512_shuffle_f32x4::<0x88>(hi01, hi23);
        o[12 + c] = _mm512_shuffle_f32x4::<0xDD>(hi01, hi23);
    }
    o
}
