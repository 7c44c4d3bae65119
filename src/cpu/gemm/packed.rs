//! The packed path for many rows: a BLIS-style product with a 14×32 AVX-512 register tile.
//!
//! `W` (the `[k, n]` operand, stored `[n, k]`) is packed once per call into 32-column panels,
//! `[kk][32]` each; every task packs its block of `MC` rows of `X` into 14-row panels, `[kk][16]`
//! (a cache line per `kk`, rows 14 and 15 unused), one `KC`-deep slice at a time, and sweeps its
//! columns of `W` with it. Both packings are 16×16 in-register transposes. The microkernel keeps
//! 14×2 accumulators in zmm registers, broadcasting one packed `X` value per row against two
//! 16-float `W` vectors, and applies the epilogue (bias, accumulate, GELU) as it stores the tile
//! with masked stores, so any M, N, K works without copies of `Y`.

use core::arch::x86_64::*;

use super::Problem;
use super::blocked::{self, Finish, PackedKernel};
pub(super) use crate::cpu::avx512::{lane_mask, transpose16};
use crate::cpu::gelu::gelu_512;

/// Rows of the register tile.
pub(super) const MR: usize = 14;
/// Floats per `kk` in a packed `X` panel (a 64-byte line; rows `MR..MRP` are padding).
pub(super) const MRP: usize = 16;
/// Columns of the register tile (two zmm vectors).
pub(super) const NR: usize = 32;
/// Depth of one pass (K = 512 takes one: no second visit of the tile, epilogue at once). A packed
/// 14-row panel of `X`, `KC·MRP` floats (32 KiB), stays in L1 while the `W` panels stream past.
const KC: usize = 512;
/// Rows per task: the packed `X` block (`MC × KC`, 384 KiB) stays in L2.
const MC: usize = MR * 12;
/// `W` panels swept per row panel: their `KC` slices (`NCP·KC·NR` floats, 1 MiB) stay in L2.
const NCP: usize = 16;

/// `y = epilogue(x·wᵀ + b)` by packed panels; needs AVX-512F and `k > 0`.
pub(super) fn gemm_nt(p: &Problem<'_>, y: &mut [f32], ldy: usize) {
    // SAFETY: the dispatch checked the CPU features; the caller checked `k > 0` and the bounds.
    unsafe { blocked::gemm_nt::<Avx512>(p, y, ldy) }
}

/// This kernel, for the shared driver.
pub(super) struct Avx512;

impl PackedKernel for Avx512 {
    const MR: usize = MR;
    const XP: usize = MRP;
    const NR: usize = NR;
    const KC: usize = KC;
    const MC: usize = MC;
    const NCP: usize = NCP;

    /// Packs columns `j·NR..` of `W` (rows of `w`, zero past `n`) into `panel`: `[kk][NR]`.
    ///
    /// # Safety
    /// AVX-512F present; `w` holds `n·k` values; `panel` holds `k·NR` floats.
    #[target_feature(enable = "avx512f")]
    unsafe fn pack_w_panel(p: &Problem<'_>, j: usize, panel: &mut [f32]) {
        // SAFETY: forwarded; `pack16` reads `live` rows of `k` values and writes `k` rows.
        unsafe {
            for_w_halves(p, j, panel, |src, live, k, dst| {
                pack16(src, live, k, dst, NR)
            })
        }
    }

    /// Packs rows `r0..r0 + mr` (zero up to [`MRP`]), columns `k0..k0 + kc` of `X` into `dst`:
    /// `[kk][MRP]`.
    ///
    /// # Safety
    /// AVX-512F present; those rows and columns lie in `x`; `dst` holds `kc·MRP` floats.
    #[target_feature(enable = "avx512f")]
    unsafe fn pack_x_panel(
        p: &Problem<'_>,
        r0: usize,
        mr: usize,
        k0: usize,
        kc: usize,
        dst: &mut [f32],
    ) {
        let x = p.x;
        let src = |r: usize| x.data[(r0 + r) * x.stride + k0..].as_ptr();
        // SAFETY: forwarded from the caller.
        unsafe { pack16(src, mr, kc, dst.as_mut_ptr(), MRP) };
    }

    /// One 14×32 tile: `c[i][j] (+)= Σ_kk a[kk][i] · b[kk][j]`, finished by `fin`, for `i < rows`,
    /// `j < cols`.
    ///
    /// # Safety
    /// AVX-512F present; `a` holds `kc·MRP` and `b` (64-byte aligned) `kc·NR` floats; `rows × cols`
    /// outputs `ldy` apart from `c` are writable.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile(
        kc: usize,
        a: *const f32,
        b: *const f32,
        c: *mut f32,
        ldy: usize,
        rows: usize,
        cols: usize,
        fin: Finish<'_>,
    ) {
        prefetch_tile(c, ldy, rows, cols);
        let mut acc = [[_mm512_setzero_ps(); 2]; MR];
        for kk in 0..kc {
            // SAFETY: kk < kc, within the packed panels by the contract.
            let (b0, b1) = unsafe {
                (
                    _mm512_load_ps(b.add(kk * NR)),
                    _mm512_load_ps(b.add(kk * NR + 16)),
                )
            };
            for (i, row) in acc.iter_mut().enumerate() {
                // SAFETY: as above.
                let av = _mm512_set1_ps(unsafe { *a.add(kk * MRP + i) });
                row[0] = _mm512_fmadd_ps(av, b0, row[0]);
                row[1] = _mm512_fmadd_ps(av, b1, row[1]);
            }
        }
        // SAFETY: forwarded from the caller.
        unsafe { store_tile(&acc, c, ldy, rows, cols, fin) }
    }
}

/// Fetches the lines of a tile's `rows × cols` outputs `ldy` apart from `c` for writing: they
/// may be in L3 or further (rows are N floats apart), and arrive while the products run
/// instead of stalling the stores.
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) fn prefetch_tile(c: *mut f32, ldy: usize, rows: usize, cols: usize) {
    for i in 0..rows {
        let d = c.wrapping_add(i * ldy);
        _mm_prefetch::<_MM_HINT_ET0>(d.cast());
        _mm_prefetch::<_MM_HINT_ET0>(d.wrapping_add(cols - 1).cast());
    }
}

/// Finishes a 14×32 register tile into `rows × cols` outputs `ldy` apart from `c`: bias
/// (first pass), the values in `y` (later passes, or accumulate), GELU (last pass of the GELU
/// epilogue), masked stores.
///
/// # Safety
/// AVX-512F present; those outputs are writable; `fin.bias` holds at least `cols` values.
#[target_feature(enable = "avx512f")]
#[inline]
pub(super) unsafe fn store_tile(
    acc: &[[__m512; 2]; MR],
    c: *mut f32,
    ldy: usize,
    rows: usize,
    cols: usize,
    fin: Finish<'_>,
) {
    let masks = [lane_mask(cols), lane_mask(cols.saturating_sub(16))];
    let mut bias = [_mm512_setzero_ps(); 2];
    if let Some(b) = fin.bias {
        assert!(b.len() >= cols, "bias shorter than the tile");
        for h in 0..2 {
            // SAFETY: masked to the `cols` entries of b, which has at least that many.
            bias[h] = unsafe { _mm512_maskz_loadu_ps(masks[h], b.as_ptr().wrapping_add(16 * h)) };
        }
    }
    for (i, row) in acc.iter().enumerate().take(rows) {
        // SAFETY: row i < rows of the tile, masked to its cols columns.
        unsafe {
            let d = c.add(i * ldy);
            for h in 0..2 {
                let mut v = _mm512_add_ps(row[h], bias[h]);
                if fin.load_y {
                    v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(masks[h], d.wrapping_add(16 * h)));
                }
                if fin.gelu {
                    v = gelu_512(v);
                }
                _mm512_mask_storeu_ps(d.wrapping_add(16 * h), masks[h], v);
            }
        }
    }
}

/// Runs `pack(src, live, k, dst)` on each 16-column half of `W` panel `j`: `src(r)` the `W` row
/// of column `c0 + r` (`live` of them before `n`), `dst` the half's first float in `panel`.
///
/// # Safety
/// `w` holds `n·k` values; `pack` reads at most `k` values of the `live` rows and writes
/// within `panel` from `dst`.
#[inline(always)]
pub(super) unsafe fn for_w_halves(
    p: &Problem<'_>,
    j: usize,
    panel: &mut [f32],
    pack: impl Fn(&dyn Fn(usize) -> *const f32, usize, usize, *mut f32),
) {
    let (n, k) = (p.n, p.k);
    for half in 0..NR / 16 {
        let c0 = j * NR + half * 16;
        let live = n.saturating_sub(c0).min(16);
        let src = |r: usize| p.w[(c0 + r) * k..].as_ptr();
        pack(&src, live, k, panel[half * 16..].as_mut_ptr());
    }
}

/// Transposes `live` source rows (the rest zero) of `len` values into `len` rows of 16 floats,
/// `ld` apart from `dst`: `dst[kk·ld + r] = src(r)[kk]`.
///
/// # Safety
/// AVX-512F present; `src(r)` for `r < live` points at `len` readable values; `dst` has
/// `len·ld` floats (16 per row written).
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn pack16(
    src: impl Fn(usize) -> *const f32,
    live: usize,
    len: usize,
    dst: *mut f32,
    ld: usize,
) {
    let rows: [*const f32; 16] = std::array::from_fn(|r| if r < live { src(r) } else { dst });
    for kk0 in (0..len).step_by(16) {
        let mask = lane_mask(len - kk0);
        let v: [__m512; 16] = std::array::from_fn(|r| {
            if r < live {
                // SAFETY: lanes kk0 + l < len of row r.
                unsafe { _mm512_maskz_loadu_ps(mask, rows[r].add(kk0)) }
            } else {
                _mm512_setzero_ps()
            }
        });
        let t = transpose16(v);
        for (q, tq) in t.iter().enumerate().take(len - kk0) {
            // SAFETY: row kk0 + q < len of dst.
            unsafe { _mm512_storeu_ps(dst.add((kk0 + q) * ld), *tq) };
        }
    }
}
