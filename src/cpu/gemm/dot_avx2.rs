//! The dot-product path on AVX2 with FMA, for few rows (batch-1 inference) or few output
//! columns: the AVX-512 path's design (`dot`) in 8-lane vectors. A register tile of `MB` rows
//! of `x` by `NW` rows of `w` (8 accumulators: 4×2, 2×4, 1×8) loads each 8-float slice of those
//! rows once per step; the 8 accumulators are reduced together by a horizontal-add tree into
//! one vector of 8 outputs. A block of 8 weight rows is streamed from memory once (the first
//! strip prefetching the next block) and re-read from L1 by every strip of rows of `x`.

use core::arch::x86_64::*;
use std::ops::Range;

use super::dot::{column_group, lane_range, split};
use super::{Problem, SharedOut};
use crate::model::ops::Epilogue;

/// Weight rows swept by every strip of rows before moving on (the widest tile).
const N_BLOCK: usize = 8;

/// `y = epilogue(x·wᵀ + b)` by dot products; needs AVX2 and FMA.
pub(super) fn gemm_nt(p: &Problem<'_>, y: &mut [f32], ldy: usize) {
    split(p, y, N_BLOCK, |rows, cols, out| {
        // SAFETY: the caller checked that this CPU has AVX2 and FMA; `gemm_nt_on` checked the
        // bounds of x, w, bias and y for rows < m and cols < n; tasks get disjoint ranges.
        unsafe { block(p, rows, cols, out, ldy) }
    });
}

/// Outputs `rows × cols`, one block of [`N_BLOCK`] weight rows at a time.
///
/// # Safety
/// AVX2 and FMA present; `rows` and `cols` within the problem; no other thread writes these
/// outputs.
#[target_feature(enable = "avx2,fma")]
unsafe fn block(
    p: &Problem<'_>,
    rows: Range<usize>,
    cols: Range<usize>,
    out: SharedOut,
    ldy: usize,
) {
    for c0 in cols.clone().step_by(N_BLOCK) {
        let cs = c0..cols.end.min(c0 + N_BLOCK);
        let mut r = rows.start;
        while r < rows.end {
            let ahead = r == rows.start && cs.end < cols.end;
            // SAFETY (all three): forwarded from the caller; the tile's rows end by rows.end.
            r += match rows.end - r {
                4.. => unsafe { strip::<4, 2>(p, r, cs.clone(), out, ldy, ahead) },
                2 | 3 => unsafe { strip::<2, 4>(p, r, cs.clone(), out, ldy, ahead) },
                _ => unsafe { strip::<1, 8>(p, r, cs.clone(), out, ldy, ahead) },
            };
        }
    }
}

/// Outputs rows `r0..r0 + MB`, columns `cols`, `NW` at a time (`dot::column_group`).
/// Returns `MB`.
///
/// # Safety
/// As [`block`], for rows `r0..r0 + MB`.
#[target_feature(enable = "avx2,fma")]
unsafe fn strip<const MB: usize, const NW: usize>(
    p: &Problem<'_>,
    r0: usize,
    cols: Range<usize>,
    out: SharedOut,
    ldy: usize,
    ahead: bool,
) -> usize {
    let (n, k, ldx) = (p.n, p.k, p.x.stride);
    let x = p.x.data[r0 * ldx..].as_ptr();
    let mut c = cols.start;
    while c < cols.end {
        let (base, ldw, next) = column_group(c, n, NW, k);
        let w = p.w[base * k..].as_ptr();
        let pf = if ahead && ldw == k { N_BLOCK * k } else { 0 };
        // SAFETY: rows r0..r0+MB of x and base..base+NW of w (or row base alone) hold k values.
        let d = unsafe { dots::<MB, NW>(x, ldx, w, ldw, k, pf) };
        let mut lanes = [0f32; 8];
        // SAFETY: `lanes` holds 8 floats.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), d) };
        // Lane i·NW + j is output (r0 + i, base + j); columns c..next are this group's.
        let live = (c - base)..(next.min(cols.end) - base);
        for i in 0..MB {
            for j in live.clone() {
                let col = base + j;
                // SAFETY: output (r0 + i, col) lies in y and belongs to this task.
                unsafe { finish(p, lanes[i * NW + j], col, out.0.add((r0 + i) * ldy + col)) };
            }
        }
        c = next.min(cols.end);
    }
    MB
}

/// Finishes one output (bias, accumulate, GELU) into `dst`.
///
/// # Safety
/// AVX2 and FMA present; `dst` is an output of this task; `col < n`.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn finish(p: &Problem<'_>, d: f32, col: usize, dst: *mut f32) {
    let mut v = d;
    if let Some(b) = p.bias {
        v += b[col];
    }
    if p.epilogue == Epilogue::Accumulate {
        // SAFETY: guaranteed by the caller.
        v += unsafe { *dst };
    }
    if p.epilogue == Epilogue::Gelu {
        v = crate::cpu::gelu::gelu(v);
    }
    // SAFETY: guaranteed by the caller.
    unsafe { *dst = v };
}

/// Lane `i·NW + j` is `Σ_kk x[i·ldx + kk] · w[j·ldw + kk]` for `i < MB`, `j < NW` (`MB·NW = 8`),
/// prefetching the weights `pf` floats past each load when `pf > 0`.
///
/// # Safety
/// AVX2 and FMA present; `x` points at `MB` rows `ldx` apart and `w` at `NW` rows `ldw` apart,
/// each with `k` readable values.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn dots<const MB: usize, const NW: usize>(
    x: *const f32,
    ldx: usize,
    w: *const f32,
    ldw: usize,
    k: usize,
    pf: usize,
) -> __m256 {
    const { assert!(MB * NW == 8) };
    let mut acc = [[_mm256_setzero_ps(); NW]; MB];
    let mut kk = 0;
    while kk + 8 <= k {
        // SAFETY: 8 values from kk lie in every row.
        unsafe { step(&mut acc, x.add(kk), ldx, w.add(kk), ldw, None, pf) };
        kk += 8;
    }
    if kk < k {
        let mask = tail_mask(k - kk);
        // SAFETY: the lanes in the mask lie in every row; the others are not accessed.
        unsafe { step(&mut acc, x.add(kk), ldx, w.add(kk), ldw, Some(mask), pf) };
    }
    let v: [__m256; 8] = std::array::from_fn(|e| acc[e / NW][e % NW]);
    reduce8(v)
}

/// The mask of the first `len` (< 8) lanes for `_mm256_maskload_ps`.
#[target_feature(enable = "avx2")]
#[inline]
fn tail_mask(len: usize) -> __m256i {
    let bits = lane_range(0, len) as i32;
    let lane = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(bits), lane), lane)
}

/// One 8-float slice (the lanes of `mask`, all without one) of every row into the
/// accumulators.
///
/// # Safety
/// AVX2 and FMA present; the lanes loaded lie in `MB` rows `ldx` apart from `x` and `NW` rows
/// `ldw` apart from `w`.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn step<const MB: usize, const NW: usize>(
    acc: &mut [[__m256; NW]; MB],
    x: *const f32,
    ldx: usize,
    w: *const f32,
    ldw: usize,
    mask: Option<__m256i>,
    pf: usize,
) {
    // SAFETY (both): guaranteed by the caller; masked-off lanes are not read.
    let load = |ptr: *const f32| unsafe {
        match mask {
            None => _mm256_loadu_ps(ptr),
            Some(m) => _mm256_maskload_ps(ptr, m),
        }
    };
    let mut wv = [_mm256_setzero_ps(); NW];
    for (j, v) in wv.iter_mut().enumerate() {
        *v = load(w.wrapping_add(j * ldw));
        if pf > 0 {
            // A prefetch never faults, wherever it points.
            _mm_prefetch::<_MM_HINT_T0>(w.wrapping_add(j * ldw + pf) as *const i8);
        }
    }
    for (i, row) in acc.iter_mut().enumerate() {
        let xv = load(x.wrapping_add(i * ldx));
        for (a, wj) in row.iter_mut().zip(&wv) {
            *a = _mm256_fmadd_ps(xv, *wj, *a);
        }
    }
}

/// Lane `e` of the result is the sum of the 8 lanes of `v[e]`.
#[target_feature(enable = "avx2")]
#[inline]
fn reduce8(v: [__m256; 8]) -> __m256 {
    // hadd sums adjacent pairs within 128-bit halves: two rounds leave, in each half, the
    // half-sums of four sources; adding the two halves finishes them.
    let t: [__m256; 4] = std::array::from_fn(|i| _mm256_hadd_ps(v[2 * i], v[2 * i + 1]));
    let u0 = _mm256_hadd_ps(t[0], t[1]);
    let u1 = _mm256_hadd_ps(t[2], t[3]);
    // u0 = [s0 s1 s2 s3 | s0' s1' s2' s3'] for sources 0..4 (low and high halves), u1 for 4..8.
    let lo = _mm256_permute2f128_ps::<0x20>(u0, u1);
    let hi = _mm256_permute2f128_ps::<0x31>(u0, u1);
    _mm256_add_ps(lo, hi)
}
