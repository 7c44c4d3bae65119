//! The packed path for AVX2 with FMA (x86-64 CPUs without AVX-512): a BLIS-style product with a
//! 6×16 register tile.
//!
//! `W` (stored `[n, k]`) is packed once per call into 16-column panels, `[kk][16]` each; every
//! task packs its block of [`MC`] rows of `X` into 6-row panels, `[kk][6]`, one [`KC`]-deep
//! slice at a time, and sweeps its columns of `W` with it. The microkernel keeps 6×2
//! accumulators in ymm registers (12 of 16), broadcasting one packed `X` value per row against
//! two 8-float `W` vectors, and finishes the tile (bias, accumulate, GELU) in a small buffer
//! before storing its live part, so any M, N, K works without copies of `Y`. The driver is
//! `blocked`'s, shared with the AVX-512 kernel.

use core::arch::x86_64::*;

use super::Problem;
use super::blocked::{self, Finish, PackedKernel};
use crate::cpu::gelu::gelu_256;

/// Rows of the register tile.
const MR: usize = 6;
/// Columns of the register tile (two ymm vectors).
const NR: usize = 16;
/// Depth of one pass: a packed 6-row panel of `X` (`KC·MR` floats, 6 KiB) and a `W`
/// micro-panel (`KC·NR`, 16 KiB) stay in L1 together.
const KC: usize = 256;
/// Rows per task: the packed `X` block (`MC × KC`, 96 KiB) stays in L2.
const MC: usize = MR * 16;

/// `y = epilogue(x·wᵀ + b)` by packed panels; needs AVX2 and FMA and `k > 0`.
pub(super) fn gemm_nt(p: &Problem<'_>, y: &mut [f32], ldy: usize) {
    // SAFETY: the dispatch checked the CPU features; the caller checked `k > 0` and the bounds.
    unsafe { blocked::gemm_nt::<Avx2>(p, y, ldy) }
}

/// This kernel, for the shared driver.
pub(super) struct Avx2;

impl PackedKernel for Avx2 {
    const MR: usize = MR;
    const XP: usize = MR;
    const NR: usize = NR;
    const KC: usize = KC;
    const MC: usize = MC;
    const NCP: usize = 1;

    /// Packs columns `j·NR..` of `W` (rows of `w`, zero past `n`) into `panel`: `[kk][NR]`.
    unsafe fn pack_w_panel(p: &Problem<'_>, j: usize, panel: &mut [f32]) {
        let (n, k) = (p.n, p.k);
        for c in 0..NR {
            let col = j * NR + c;
            if col < n {
                let src = &p.w[col * k..col * k + k];
                for (kk, v) in src.iter().enumerate() {
                    panel[kk * NR + c] = *v;
                }
            } else {
                (0..k).for_each(|kk| panel[kk * NR + c] = 0.0);
            }
        }
    }

    /// Packs rows `r0..r0 + mr` (zero up to [`MR`]), columns `k0..k0 + kc` of `X` into `dst`:
    /// `[kk][MR]`.
    unsafe fn pack_x_panel(
        p: &Problem<'_>,
        r0: usize,
        mr: usize,
        k0: usize,
        kc: usize,
        dst: &mut [f32],
    ) {
        let x = p.x;
        for i in 0..MR {
            if i < mr {
                let start = (r0 + i) * x.stride + k0;
                for (kk, v) in x.data[start..start + kc].iter().enumerate() {
                    dst[kk * MR + i] = *v;
                }
            } else {
                (0..kc).for_each(|kk| dst[kk * MR + i] = 0.0);
            }
        }
    }

    /// One 6×16 tile: `c[i][j] (+)= Σ_kk a[kk][i] · b[kk][j]`, finished by `fin`, for `i < rows`,
    /// `j < cols`.
    ///
    /// # Safety
    /// AVX2 and FMA present; `a` holds `kc·MR` and `b` (32-byte aligned) `kc·NR` floats; `rows ×
    /// cols` outputs `ldy` apart from `c` are writable.
    #[target_feature(enable = "avx2,fma")]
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
        let mut acc = [[_mm256_setzero_ps(); 2]; MR];
        for kk in 0..kc {
            // SAFETY: kk < kc, within the packed panels by the contract.
            let (b0, b1) = unsafe {
                (
                    _mm256_load_ps(b.add(kk * NR)),
                    _mm256_load_ps(b.add(kk * NR + 8)),
                )
            };
            for (i, row) in acc.iter_mut().enumerate() {
                // SAFETY: as above.
                let av = _mm256_broadcast_ss(unsafe { &*a.add(kk * MR + i) });
                row[0] = _mm256_fmadd_ps(av, b0, row[0]);
                row[1] = _mm256_fmadd_ps(av, b1, row[1]);
            }
        }
        if cols == NR {
            // A whole-width tile: finished in registers (the same additions in the same
            // order as below) and stored with two vector stores per row.
            let bias = fin.bias.map(|b| {
                assert!(b.len() >= NR, "bias shorter than the tile");
                // SAFETY: b holds NR floats.
                unsafe {
                    (
                        _mm256_loadu_ps(b.as_ptr()),
                        _mm256_loadu_ps(b.as_ptr().add(8)),
                    )
                }
            });
            for (i, row) in acc.iter().enumerate().take(rows) {
                // SAFETY: row i < rows of the tile holds NR writable outputs from c + i·ldy.
                unsafe {
                    let d = c.add(i * ldy);
                    let (mut v0, mut v1) = (row[0], row[1]);
                    if let Some((b0, b1)) = bias {
                        v0 = _mm256_add_ps(v0, b0);
                        v1 = _mm256_add_ps(v1, b1);
                    }
                    if fin.load_y {
                        v0 = _mm256_add_ps(v0, _mm256_loadu_ps(d));
                        v1 = _mm256_add_ps(v1, _mm256_loadu_ps(d.add(8)));
                    }
                    if fin.gelu {
                        v0 = gelu_256(v0);
                        v1 = gelu_256(v1);
                    }
                    _mm256_storeu_ps(d, v0);
                    _mm256_storeu_ps(d.add(8), v1);
                }
            }
            return;
        }
        // A partial tile in lanes, finished in place: the bias, the prior `y`, GELU; then the
        // live part stored.
        let mut t = [[0f32; NR]; MR];
        for (i, row) in acc.iter().enumerate() {
            // SAFETY: t[i] holds 16 floats.
            unsafe {
                _mm256_storeu_ps(t[i].as_mut_ptr(), row[0]);
                _mm256_storeu_ps(t[i].as_mut_ptr().add(8), row[1]);
            }
        }
        let bias = fin.bias.map(|b| {
            assert!(b.len() >= cols, "bias shorter than the tile");
            &b[..cols]
        });
        for (i, ti) in t.iter_mut().enumerate().take(rows) {
            // SAFETY: row i < rows of the tile, its first `cols` values.
            let d = unsafe { std::slice::from_raw_parts_mut(c.add(i * ldy), cols) };
            let v = &mut ti[..cols];
            if let Some(b) = bias {
                v.iter_mut().zip(b).for_each(|(v, b)| *v += b);
            }
            if fin.load_y {
                v.iter_mut().zip(d.iter()).for_each(|(v, y)| *v += y);
            }
            if fin.gelu {
                crate::cpu::gelu::gelu_slice(v);
            }
            d.copy_from_slice(v);
        }
    }
}
