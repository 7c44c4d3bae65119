//! The dot-product path for few rows (batch-1 inference, M ≈ 3–18) or few output columns: each
//! output is `dot(x_r, w_c)` over `k` with AVX-512 FMAs. A register tile of `MB` rows of `x` by
//! `NW` rows of `w` (up to 16 accumulators: 4×4, 3×4, 2×8, 1×8) loads each 16-float slice of
//! those rows once per step; the 16 accumulators are then reduced together by a shuffle tree
//! (15 adds, 30 shuffles) instead of one horizontal sum each. A block of 16 weight rows is
//! streamed from memory once and re-read from L1/L2 by every chunk of rows of `x`; the first
//! chunk prefetches the next block as it streams this one, so that memory and compute overlap.

use core::arch::x86_64::*;
use std::ops::Range;

use rayon::prelude::*;

use super::{Problem, SharedOut};
use crate::cpu::gelu::gelu_512;
use crate::model::ops::Epilogue;

/// Weight rows swept by every chunk of rows before moving on (the widest tile).
const N_BLOCK: usize = 16;
/// Multiply-adds a parallel task must have to be worth waking another thread (~3 µs of work).
const TASK_WORK: usize = 1 << 17;
/// Most tasks per thread (a few more than one evens out threads slowed by other processes).
const TASKS_PER_THREAD: usize = 2;

/// `y = epilogue(x·wᵀ + b)` by dot products; needs AVX-512F.
pub(super) fn gemm_nt(p: &Problem<'_>, y: &mut [f32], ldy: usize) {
    split(p, y, N_BLOCK, |rows, cols, out| {
        // SAFETY: the caller checked that this CPU has AVX-512F; `gemm_nt_on` checked the
        // bounds of x, w, bias and y for rows < m and cols < n; tasks get disjoint ranges.
        unsafe { block(p, rows, cols, out, ldy) }
    });
}

/// Runs `run(rows, cols, out)` over tasks that split the product's outputs: along N (in
/// multiples of `n_block`) when there are few rows, else along M; one task for small work.
pub(super) fn split(
    p: &Problem<'_>,
    y: &mut [f32],
    n_block: usize,
    run: impl Fn(Range<usize>, Range<usize>, SharedOut) + Sync,
) {
    let (m, n) = (p.x.rows, p.n);
    let out = SharedOut(y.as_mut_ptr());
    let work = m * n * p.k.max(1);
    let threads = crate::cpu::threads();
    let tasks = (work / TASK_WORK).clamp(1, TASKS_PER_THREAD * threads);
    if tasks == 1 {
        run(0..m, 0..n, out);
    } else if m <= n {
        // Few rows: every task streams its own share of the weights.
        let per = n.div_ceil(tasks).next_multiple_of(n_block);
        (0..n.div_ceil(per))
            .into_par_iter()
            .for_each(|t| run(0..m, t * per..n.min((t + 1) * per), out));
    } else {
        let per = m.div_ceil(tasks);
        (0..m.div_ceil(per))
            .into_par_iter()
            .for_each(|t| run(t * per..m.min((t + 1) * per), 0..n, out));
    }
}

/// Outputs `rows × cols`: each block of [`N_BLOCK`] weight rows meets the rows of `x` four at a
/// time (then three, two or one).
///
/// # Safety
/// AVX-512F present; `rows` and `cols` within the problem; no other thread writes these outputs.
#[target_feature(enable = "avx512f")]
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
            // The first strip streams the block from memory: it prefetches the next block's
            // rows as it goes (the others read this block from the cache).
            let ahead = r == rows.start && cs.end < cols.end;
            // SAFETY (all three): forwarded from the caller; the tile's rows end by rows.end.
            r += match rows.end - r {
                4.. => unsafe { strip::<4, 4>(p, r, cs.clone(), out, ldy, ahead) },
                3 => unsafe { strip::<3, 4>(p, r, cs.clone(), out, ldy, ahead) },
                2 => unsafe { strip::<2, 8>(p, r, cs.clone(), out, ldy, ahead) },
                _ => unsafe { strip::<1, 8>(p, r, cs.clone(), out, ldy, ahead) },
            };
        }
    }
}

/// The tile a strip computes from output column `c` on with `nw`-wide tiles over `W` of `n`
/// rows of `k`: `(base, ldw, next)`, tile columns `base..base + nw` (weight rows `ldw` apart)
/// of which columns `c..next` are written. A short last group is the `nw` columns ending at
/// `n` (those before `c` dropped), or, when `n < nw`, one column with every weight row of the
/// tile aliasing it (`ldw = 0`).
pub(super) fn column_group(c: usize, n: usize, nw: usize, k: usize) -> (usize, usize, usize) {
    if c + nw <= n {
        (c, k, c + nw)
    } else if n >= nw {
        (n - nw, k, n)
    } else {
        (c, 0, c + 1)
    }
}

/// Outputs rows `r0..r0 + MB`, columns `cols`, `NW` at a time ([`column_group`]). Returns
/// `MB`.
///
/// # Safety
/// As [`block`], for rows `r0..r0 + MB`.
#[target_feature(enable = "avx512f")]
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
        // SAFETY: rows r0..r0+MB of x and base..base+NW of w (or row base alone, ldw = 0) hold
        // k values each.
        let pf = if ahead && ldw == k { N_BLOCK * k } else { 0 };
        let d = unsafe { dots::<MB, NW>(x, ldx, w, ldw, k, pf) };
        // Lane i·NW + j of d is output (r0 + i, base + j): for each row, a masked store at
        // address y[r0 + i][base] - i·NW puts its lanes in place.
        let live = lane_range(c - base, next.min(cols.end) - base);
        for i in 0..MB {
            let mask = live << (i * NW);
            // SAFETY: the lanes in mask address outputs (r0 + i, c..next) of y, which belong
            // to this task, and bias entries c..next; other lanes are not accessed.
            unsafe {
                let dst = out.0.add((r0 + i) * ldy + base).wrapping_sub(i * NW);
                finish_lanes(p, d, mask, base.wrapping_sub(i * NW), dst);
            }
        }
        c = next.min(cols.end);
    }
    MB
}

/// Mask of lanes `start..end` (`end ≤ 16`).
pub(super) fn lane_range(start: usize, end: usize) -> __mmask16 {
    (((1u32 << end) - 1) & !((1u32 << start) - 1)) as __mmask16
}

/// Finishes the lanes in `mask` of `d` as outputs `dst[l]` of columns `col0 + l` (`col0` may
/// wrap below zero for lanes outside the mask).
///
/// # Safety
/// AVX-512F present; for lanes `l` in `mask`, `dst + l` is an output of this task and
/// `col0 + l < n`.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn finish_lanes(p: &Problem<'_>, d: __m512, mask: __mmask16, col0: usize, dst: *mut f32) {
    let mut v = d;
    if let Some(b) = p.bias {
        // SAFETY: lanes in mask address bias entries col0 + l < n ≤ b.len().
        let bv = unsafe { _mm512_maskz_loadu_ps(mask, b.as_ptr().wrapping_add(col0)) };
        v = _mm512_add_ps(v, bv);
    }
    if p.epilogue == Epilogue::Accumulate {
        // SAFETY: guaranteed by the caller.
        v = _mm512_add_ps(v, unsafe { _mm512_maskz_loadu_ps(mask, dst) });
    }
    if p.epilogue == Epilogue::Gelu {
        v = gelu_512(v);
    }
    // SAFETY: guaranteed by the caller.
    unsafe { _mm512_mask_storeu_ps(dst, mask, v) };
}

/// Lane `i·NW + j` is `Σ_kk x[i·ldx + kk] · w[j·ldw + kk]` for `i < MB`, `j < NW` (`MB·NW ≤ 16`).
/// With `pf > 0`, each step also prefetches the weights `pf` floats past the ones it loads
/// (the next block's rows: streaming them while this block computes overlaps the two).
///
/// # Safety
/// AVX-512F present; `x` points at `MB` rows `ldx` apart and `w` at `NW` rows `ldw` apart, each
/// with `k` readable values.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn dots<const MB: usize, const NW: usize>(
    x: *const f32,
    ldx: usize,
    w: *const f32,
    ldw: usize,
    k: usize,
    pf: usize,
) -> __m512 {
    const { assert!(MB * NW <= 16) };
    let mut acc = [[_mm512_setzero_ps(); NW]; MB];
    // Weight rows are streamed from L3 and a 16-float load straddling two cache lines costs two:
    // when the rows share their alignment, shift the slices back by `sh` lanes so that every
    // weight load is aligned, and mask the lanes before the rows' start and past their end
    // (the sum does not care which lane a product lands in).
    let sh = if (ldw * 4).is_multiple_of(64) {
        (w as usize / 4) % 16
    } else {
        0
    };
    let end = k + sh;
    let (x, w) = (x.wrapping_sub(sh), w.wrapping_sub(sh));
    // Masked-off lanes are neither read nor faulted, and load as zero.
    // SAFETY (all three steps): the lanes in each mask are columns 0..k of every row, in bounds
    // by the contract.
    unsafe { step(&mut acc, x, ldx, w, ldw, lane_range(sh, end.min(16)), pf) };
    let mut kk = 16;
    while kk + 16 <= end {
        unsafe {
            step(
                &mut acc,
                x.wrapping_add(kk),
                ldx,
                w.wrapping_add(kk),
                ldw,
                !0,
                pf,
            )
        };
        kk += 16;
    }
    if kk < end {
        let mask = lane_range(0, end - kk);
        unsafe {
            step(
                &mut acc,
                x.wrapping_add(kk),
                ldx,
                w.wrapping_add(kk),
                ldw,
                mask,
                pf,
            )
        };
    }
    // The tree leaves sum(slot 4t + l) in lane 4l + t: feed slot s the accumulator whose sum
    // belongs in lane e = 4(s % 4) + s / 4 (zero past the tile's MB·NW).
    let slots: [__m512; 16] = std::array::from_fn(|s| {
        let e = 4 * (s % 4) + s / 4;
        if e < MB * NW {
            acc[e / NW][e % NW]
        } else {
            _mm512_setzero_ps()
        }
    });
    reduce16(slots)
}

/// One 16-lane slice (lanes in `mask`) of every row into the accumulators, prefetching `pf`
/// floats ahead of each weight load when `pf > 0`.
///
/// # Safety
/// AVX-512F present; the lanes in `mask` of `MB` rows `ldx` apart from `x` and `NW` rows `ldw`
/// apart from `w` are readable (the others are not accessed).
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn step<const MB: usize, const NW: usize>(
    acc: &mut [[__m512; NW]; MB],
    x: *const f32,
    ldx: usize,
    w: *const f32,
    ldw: usize,
    mask: __mmask16,
    pf: usize,
) {
    let mut wv = [_mm512_setzero_ps(); NW];
    for (j, v) in wv.iter_mut().enumerate() {
        // SAFETY: guaranteed by the caller.
        *v = unsafe { _mm512_maskz_loadu_ps(mask, w.wrapping_add(j * ldw)) };
        if pf > 0 {
            // A prefetch never faults, wherever it points.
            _mm_prefetch::<_MM_HINT_T0>(w.wrapping_add(j * ldw + pf) as *const i8);
        }
    }
    for (i, row) in acc.iter_mut().enumerate() {
        // SAFETY: guaranteed by the caller.
        let xv = unsafe { _mm512_maskz_loadu_ps(mask, x.wrapping_add(i * ldx)) };
        for (a, wj) in row.iter_mut().zip(&wv) {
            *a = _mm512_fmadd_ps(xv, *wj, *a);
        }
    }
}

/// Lane `4l + t` of the result is the sum of the 16 lanes of `v[4t + l]`.
#[target_feature(enable = "avx512f")]
#[inline]
fn reduce16(v: [__m512; 16]) -> __m512 {
    // Halve the lanes per source at each step, packing two sources into each result: first
    // 256-bit halves (sources side by side in 256-bit halves), then 128-bit lanes (one source
    // per lane), then pairs and single floats within lanes.
    let c: [__m512; 8] = std::array::from_fn(|i| {
        let (a, b) = (v[2 * i], v[2 * i + 1]);
        _mm512_add_ps(
            _mm512_shuffle_f32x4::<0x44>(a, b),
            _mm512_shuffle_f32x4::<0xEE>(a, b),
        )
    });
    let e: [__m512; 4] = std::array::from_fn(|i| {
        let (a, b) = (c[2 * i], c[2 * i + 1]);
        _mm512_add_ps(
            _mm512_shuffle_f32x4::<0x88>(a, b),
            _mm512_shuffle_f32x4::<0xDD>(a, b),
        )
    });
    let g: [__m512; 2] = std::array::from_fn(|i| {
        let (a, b) = (e[2 * i], e[2 * i + 1]);
        _mm512_add_ps(
            _mm512_shuffle_ps::<0x44>(a, b),
            _mm512_shuffle_ps::<0xEE>(a, b),
        )
    });
    _mm512_add_ps(
        _mm512_shuffle_ps::<0x88>(g[0], g[1]),
        _mm512_shuffle_ps::<0xDD>(g[0], g[1]),
    )
}
