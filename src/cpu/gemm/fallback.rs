//! The portable implementation: the `gemm` crate (NEON, AVX2, AVX-512 microkernels of its own)
//! with the bias and GELU applied around it.

use super::Problem;
use crate::cpu::gelu::gelu_rows;
use crate::model::ops::Epilogue;

/// Products below this many multiply-adds run on the calling thread.
const PARALLEL_WORK: usize = 1 << 18;

/// `y = epilogue(x·wᵀ + b)` through the `gemm` crate.
pub(super) fn gemm_nt(p: &Problem<'_>, y: &mut [f32], ldy: usize) {
    let (m, n, k) = (p.x.rows, p.n, p.k);
    let read_dst = match (p.epilogue, p.bias) {
        (Epilogue::Accumulate, Some(b)) => {
            for row in y.chunks_mut(ldy).take(m) {
                row[..n].iter_mut().zip(b).for_each(|(v, bi)| *v += bi);
            }
            true
        }
        (Epilogue::Accumulate, None) => true,
        (_, Some(b)) => {
            for row in y.chunks_mut(ldy).take(m) {
                row[..n].copy_from_slice(&b[..n]);
            }
            true
        }
        (_, None) => false,
    };
    let threads = crate::cpu::threads();
    let parallelism = if m * n * k >= PARALLEL_WORK && threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: `gemm_nt_on` checked the bounds of every index the product touches: dst rows
    // r < m with stride ldy and n columns, lhs rows r < m with stride x.stride and k columns,
    // rhs element (kk, nn) at w[nn * k + kk] with nn < n, kk < k.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            y.as_mut_ptr(),
            1,
            ldy as isize,
            read_dst,
            p.x.data.as_ptr(),
            1,
            p.x.stride as isize,
            p.w.as_ptr(),
            k as isize,
            1,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            parallelism,
        );
    }
    if p.epilogue == Epilogue::Gelu {
        gelu_rows(y, ldy, m, n);
    }
}
