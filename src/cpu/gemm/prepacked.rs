//! `W` packed once for the f32 packed GEMM the CPU runs (AVX-512 or AVX2), so that the products
//! of a batch read its panels instead of packing `W` again on every call (x86-64 only: the
//! `gemm` crate elsewhere packs for itself).

use super::blocked::{self, Aligned};
use super::{Mat, Path, Problem, check, gemm_nt_on, resolve};
use crate::cpu::isa::Isa;
use crate::model::ops::Epilogue;

/// `W` (`[n, k]`) packed for one f32 packed kernel.
#[derive(Debug, Clone)]
pub(crate) struct PackedF32 {
    n: usize,
    k: usize,
    /// The kernel whose packing this is (`Path::Packed` or `Path::PackedAvx2`).
    path: Path,
    panels: Aligned,
}

impl PackedF32 {
    /// Packs `w` (`n` rows of `k`) for the packed kernel of the CPU's family; `None` where it
    /// has none (portable builds, other targets) or `k == 0`.
    pub(crate) fn new(w: &[f32], n: usize, k: usize) -> Option<PackedF32> {
        if k == 0 || n == 0 {
            return None;
        }
        assert!(w.len() >= n * k, "PackedF32: w too short");
        let p = Problem::of_w(w, n, k, 0);
        // SAFETY (both): `detected` reports a family only where the CPU has its features; `w`
        // holds n·k values; k > 0.
        let (path, panels) = match Isa::detected() {
            Isa::Avx512 => (Path::Packed, unsafe {
                blocked::pack_all::<super::packed::Avx512>(&p)
            }),
            Isa::Avx2 => (Path::PackedAvx2, unsafe {
                blocked::pack_all::<super::packed_avx2::Avx2>(&p)
            }),
            Isa::Portable => return None,
        };
        Some(PackedF32 { n, k, path, panels })
    }
}

/// Whether an `m`-row product of `W` (`n` rows of `k`) runs on a packed kernel (and so would
/// read a [`PackedF32`]).
pub(crate) fn packs(m: usize, n: usize, k: usize) -> bool {
    let p = Problem::of_w(&[], n, k, m);
    matches!(resolve(Path::Auto, &p), Path::Packed | Path::PackedAvx2)
}

/// [`gemm_nt`](super::gemm_nt) of `W` = `w` whose packing for the CPU's packed kernel is
/// `packed` (same `n` and `k`): the packed kernel reads it; any other path reads `w`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_nt_prepacked(
    x: Mat<'_>,
    w: &[f32],
    packed: &PackedF32,
    bias: Option<&[f32]>,
    y: &mut [f32],
    ldy: usize,
    epilogue: Epilogue,
) {
    let (n, k) = (packed.n, packed.k);
    if x.rows == 0 {
        return;
    }
    check(x, k, w.len(), n, bias, y, ldy);
    let p = Problem {
        x,
        k,
        w,
        n,
        bias,
        epilogue,
    };
    let path = resolve(Path::Auto, &p);
    if path == packed.path {
        let panels = packed.panels.as_slice();
        // SAFETY (both): `packed` was made for this kernel, which `detected` found on this
        // CPU, and holds every panel of this W (same n and k); k > 0 (a packing exists).
        match path {
            Path::Packed => unsafe {
                return blocked::gemm_nt_packed::<super::packed::Avx512>(&p, panels, y, ldy);
            },
            Path::PackedAvx2 => unsafe {
                return blocked::gemm_nt_packed::<super::packed_avx2::Avx2>(&p, panels, y, ldy);
            },
            _ => {}
        }
    }
    gemm_nt_on(x, k, w, n, bias, y, ldy, epilogue, path);
}
