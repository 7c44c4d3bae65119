//! The bf16 product (AVX512-BF16): the AVX-512 packed scheme (`packed`: 14×32 register tile,
//! the same blocking and epilogues) over pairs of depth steps. `vdpbf16ps` multiplies 16 pairs
//! of bf16 values and adds both products to 16 f32 accumulators, so a packed panel holds, per
//! pair of `k`, one 32-bit word per row or column: the two bf16 values of that pair.
//!
//! `W` is rounded to bf16 and packed once, when the model is prepared ([`PackedBf16`]); each
//! task rounds its rows of `X` to bf16 (nearest even, `vcvtne2ps2bf16`) as it packs them.
//! Accumulation, bias, residual and GELU stay f32.

use core::arch::x86_64::*;

use super::Problem;
use super::blocked::{self, Aligned, Finish, PackedKernel};
use super::packed::{MR, MRP, NR, for_w_halves, lane_mask, prefetch_tile, store_tile, transpose16};

/// Pairs of depth steps in one pass (K = 512 in one pass, as the f32 kernel).
const KC: usize = 256;

/// `W` (`[n, k]`, PyTorch's layout) rounded to bf16 and packed for [`gemm_nt`].
#[derive(Debug, Clone)]
pub(crate) struct PackedBf16 {
    n: usize,
    k: usize,
    panels: Aligned,
}

impl PackedBf16 {
    /// Rounds and packs `w` (`n` rows of `k`); `None` where the CPU lacks AVX512-BF16 or
    /// `k == 0` (the caller keeps the f32 product).
    pub(crate) fn new(w: &[f32], n: usize, k: usize) -> Option<PackedBf16> {
        if !crate::cpu::Isa::has_bf16() || k == 0 || n == 0 {
            return None;
        }
        assert!(w.len() >= n * k, "PackedBf16: w too short");
        let p = Problem::of_w(w, n, k, 0);
        // SAFETY: `has_bf16` checked AVX-512F and AVX512-BF16; `w` holds n·k values; k > 0.
        let panels = unsafe { blocked::pack_all::<Bf16>(&p) };
        Some(PackedBf16 { n, k, panels })
    }

    /// Output columns (rows of `W`).
    pub(crate) fn n(&self) -> usize {
        self.n
    }

    /// Depth.
    pub(crate) fn k(&self) -> usize {
        self.k
    }
}

/// `y = epilogue(x·wᵀ + b)` with `W` from `w` (its `n` and `k`); the caller checked the bounds
/// of `x`, `bias` and `y` for that shape.
pub(super) fn gemm_nt(p: &Problem<'_>, w: &PackedBf16, y: &mut [f32], ldy: usize) {
    // SAFETY: a `PackedBf16` exists only where the CPU has AVX-512F and AVX512-BF16, and holds
    // every panel of this problem's W (same n and k, checked by the caller); k > 0.
    unsafe { blocked::gemm_nt_packed::<Bf16>(p, w.panels.as_slice(), y, ldy) }
}

/// This kernel, for the shared driver.
struct Bf16;

impl PackedKernel for Bf16 {
    const MR: usize = MR;
    const XP: usize = MRP;
    const NR: usize = NR;
    const KC: usize = KC;
    const MC: usize = MR * 12;
    const NCP: usize = 16;

    fn depth(k: usize) -> usize {
        k.div_ceil(2)
    }

    /// Packs columns `j·NR..` of `W` (zero past `n`) into `panel`: `[kk][NR]` words, a word
    /// the bf16 pair of depths `2kk, 2kk + 1`.
    ///
    /// # Safety
    /// AVX-512F and AVX512-BF16 present; `w` holds `n·k` values; `panel` holds `⌈k/2⌉·NR`.
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn pack_w_panel(p: &Problem<'_>, j: usize, panel: &mut [f32]) {
        // SAFETY: forwarded; `pack_pairs16` reads `live` rows of `k` values and writes
        // ⌈k/2⌉ rows.
        unsafe {
            for_w_halves(p, j, panel, |src, live, k, dst| {
                pack_pairs16(src, live, k, dst, NR)
            })
        }
    }

    /// Packs rows `r0..r0 + mr` (zero up to [`MRP`]), pairs `k0..k0 + kc` of `X`, rounded to
    /// bf16, into `dst`: `[kk][MRP]` words.
    ///
    /// # Safety
    /// AVX-512F and AVX512-BF16 present; those rows lie in `x`; `dst` holds `kc·MRP` floats.
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn pack_x_panel(
        p: &Problem<'_>,
        r0: usize,
        mr: usize,
        k0: usize,
        kc: usize,
        dst: &mut [f32],
    ) {
        let x = p.x;
        let src = |r: usize| x.data[(r0 + r) * x.stride + 2 * k0..].as_ptr();
        let avail = (p.k - 2 * k0).min(2 * kc);
        // SAFETY: row r0 + r holds `avail` values from depth 2·k0; dst holds kc·MRP floats.
        unsafe { pack_pairs16(src, mr, avail, dst.as_mut_ptr(), MRP) };
    }

    /// One 14×32 tile over `kc` pairs: `c[i][j] (+)= Σ_kk a[kk][i] · b[kk][j]` (each a bf16
    /// pair's two products), finished by `fin`.
    ///
    /// # Safety
    /// AVX-512F and AVX512-BF16 present; `a` holds `kc·MRP` and `b` (64-byte aligned) `kc·NR`
    /// words; `rows × cols` outputs `ldy` apart from `c` are writable.
    #[target_feature(enable = "avx512f,avx512bf16")]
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
                    bh(_mm512_load_ps(b.add(kk * NR))),
                    bh(_mm512_load_ps(b.add(kk * NR + 16))),
                )
            };
            for (i, row) in acc.iter_mut().enumerate() {
                // SAFETY: as above.
                let av = bh(_mm512_set1_ps(unsafe { *a.add(kk * MRP + i) }));
                row[0] = _mm512_dpbf16_ps(row[0], av, b0);
                row[1] = _mm512_dpbf16_ps(row[1], av, b1);
            }
        }
        // SAFETY: forwarded from the caller.
        unsafe { store_tile(&acc, c, ldy, rows, cols, fin) }
    }
}

/// The 32 bf16 values held in the bits of `v`.
#[inline(always)]
fn bh(v: __m512) -> __m512bh {
    // SAFETY: both are 64 bytes of plain data; every bit pattern is a valid value of each.
    unsafe { std::mem::transmute::<__m512, __m512bh>(v) }
}

/// Rounds `len` values of each of `live` source rows (the rest zero) to bf16 and transposes
/// their pairs into `⌈len/2⌉` rows of 16 words, `ld` floats apart from `dst`: word `r` of row
/// `q` is the pair `src(r)[2q], src(r)[2q + 1]` (zero past `len`).
///
/// # Safety
/// AVX-512F and AVX512-BF16 present; `src(r)` for `r < live` points at `len` readable values;
/// `dst` has `⌈len/2⌉·ld` floats (16 per row written).
#[target_feature(enable = "avx512f,avx512bf16")]
#[inline]
unsafe fn pack_pairs16(
    src: impl Fn(usize) -> *const f32,
    live: usize,
    len: usize,
    dst: *mut f32,
    ld: usize,
) {
    let rows: [*const f32; 16] = std::array::from_fn(|r| if r < live { src(r) } else { dst });
    let pairs = len.div_ceil(2);
    for q0 in (0..pairs).step_by(16) {
        let at = 2 * q0;
        let (lo, hi) = (lane_mask(len - at), lane_mask(len.saturating_sub(at + 16)));
        let v: [__m512; 16] = std::array::from_fn(|r| {
            if r < live {
                // SAFETY: lanes at + l < len of row r.
                unsafe {
                    let a = _mm512_maskz_loadu_ps(lo, rows[r].add(at));
                    let b = _mm512_maskz_loadu_ps(hi, rows[r].wrapping_add(at + 16));
                    std::mem::transmute::<__m512bh, __m512>(_mm512_cvtne2ps_pbh(b, a))
                }
            } else {
                _mm512_setzero_ps()
            }
        });
        let t = transpose16(v);
        for (q, tq) in t.iter().enumerate().take(pairs - q0) {
            // SAFETY: row q0 + q < pairs of dst.
            unsafe { _mm512_storeu_ps(dst.add((q0 + q) * ld), *tq) };
        }
    }
}
