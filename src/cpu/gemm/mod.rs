//! The CPU path's one matrix product: `Y = epilogue(X·Wᵀ + b)` with PyTorch's `[out, in]` weight
//! layout, strided rows, and fused epilogues (store, GELU, accumulate into `Y`).

use crate::cpu::ops::gelu;
use crate::model::weights::Linear;

/// What happens to `X·Wᵀ + b` before it lands in `Y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epilogue {
    /// `Y = X·Wᵀ + b`.
    Store,
    /// `Y = GELU(X·Wᵀ + b)` (exact erf form).
    Gelu,
    /// `Y += X·Wᵀ + b` (residual connection).
    Accumulate,
}

/// A matrix operand: `rows × cols` values, row `r` starting at `r * stride`.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    /// Backing slice (at least `(rows - 1) * stride + cols` long).
    pub data: &'a [f32],
    /// Number of rows.
    pub rows: usize,
    /// Distance between row starts.
    pub stride: usize,
}

/// `y[r, 0..n] = epilogue(x[r, 0..k] · w[0..n, 0..k]ᵀ + bias)` for `r < x.rows`, where `w` is
/// row-major `[n, k]` and row `r` of `y` starts at `r * ldy`.
pub fn gemm_nt(
    x: Mat<'_>,
    k: usize,
    w: &[f32],
    n: usize,
    bias: Option<&[f32]>,
    y: &mut [f32],
    ldy: usize,
    epilogue: Epilogue,
) {
    let m = x.rows;
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        x.stride >= k && ldy >= n,
        "gemm_nt: row strides shorter than rows"
    );
    assert!(
        x.data.len() >= (m - 1) * x.stride + k,
        "gemm_nt: x too short"
    );
    assert!(y.len() >= (m - 1) * ldy + n, "gemm_nt: y too short");
    assert!(w.len() >= n * k, "gemm_nt: w too short");
    if let Some(b) = bias {
        assert!(b.len() >= n, "gemm_nt: bias too short");
    }
    let read_dst = match (epilogue, bias) {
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
    let work = m * n * k;
    let parallelism = if work >= 1 << 18 && rayon::current_num_threads() > 1 {
        gemm::Parallelism::Rayon(rayon::current_num_threads())
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the asserts above bound every index the product touches: dst rows r < m with
    // stride ldy and n columns, lhs rows r < m with stride x.stride and k columns, rhs
    // element (kk, nn) at w[nn * k + kk] with nn < n, kk < k.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            y.as_mut_ptr(),
            1,
            ldy as isize,
            read_dst,
            x.data.as_ptr(),
            1,
            x.stride as isize,
            w.as_ptr(),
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
    if epilogue == Epilogue::Gelu {
        for row in y.chunks_mut(ldy).take(m) {
            row[..n].iter_mut().for_each(|v| *v = gelu(*v));
        }
    }
}

/// Applies a [`Linear`] layer to the rows of `x` (contiguous, width `in_features`), writing rows
/// of width `ldy` in `y`.
pub fn linear(x: &[f32], rows: usize, l: &Linear, y: &mut [f32], ldy: usize, epilogue: Epilogue) {
    gemm_nt(
        Mat {
            data: x,
            rows,
            stride: l.in_features,
        },
        l.in_features,
        &l.weight,
        l.out_features,
        l.bias.as_deref(),
        y,
        ldy,
        epilogue,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, x: &[f32], w: &[f32], b: &[f32]) -> Vec<f64> {
        let mut y = vec![0f64; m * n];
        for r in 0..m {
            for c in 0..n {
                let mut s = b[c] as f64;
                for i in 0..k {
                    s += x[r * k + i] as f64 * w[c * k + i] as f64;
                }
                y[r * n + c] = s;
            }
        }
        y
    }

    fn data(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                let h = (i as u32)
                    .wrapping_mul(2654435761)
                    .wrapping_add(seed.wrapping_mul(40503));
                (h >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect()
    }

    #[test]
    fn matches_naive_on_odd_shapes_for_every_epilogue() {
        for &(m, n, k) in &[
            (1, 1, 1),
            (7, 5, 3),
            (9, 33, 17),
            (65, 130, 64),
            (300, 96, 257),
        ] {
            let x = data(m * k, 1);
            let w = data(n * k, 2);
            let b = data(n, 3);
            let want = naive(m, n, k, &x, &w, &b);
            let mat = Mat {
                data: &x,
                rows: m,
                stride: k,
            };
            let tol = 1e-5 * (k as f64).sqrt();
            let mut y = vec![f32::NAN; m * n];
            gemm_nt(mat, k, &w, n, Some(&b), &mut y, n, Epilogue::Store);
            for (a, e) in y.iter().zip(&want) {
                assert!(
                    (*a as f64 - e).abs() <= tol,
                    "store {m}x{n}x{k}: {a} vs {e}"
                );
            }
            let mut y = vec![1.0f32; m * n];
            gemm_nt(mat, k, &w, n, Some(&b), &mut y, n, Epilogue::Accumulate);
            for (a, e) in y.iter().zip(&want) {
                assert!(
                    (*a as f64 - (e + 1.0)).abs() <= tol,
                    "accumulate {m}x{n}x{k}"
                );
            }
            let mut y = vec![f32::NAN; m * n];
            gemm_nt(mat, k, &w, n, Some(&b), &mut y, n, Epilogue::Gelu);
            for (a, e) in y.iter().zip(&want) {
                let g = 0.5 * e * (1.0 + libm::erf(e / std::f64::consts::SQRT_2));
                assert!((*a as f64 - g).abs() <= tol, "gelu {m}x{n}x{k}");
            }
        }
    }

    #[test]
    fn strided_rows_leave_the_gaps_untouched() {
        let (m, n, k) = (5, 4, 6);
        let x = data(m * 10, 4);
        let w = data(n * k, 5);
        let mut y = vec![-7.0f32; m * 9];
        gemm_nt(
            Mat {
                data: &x,
                rows: m,
                stride: 10,
            },
            k,
            &w,
            n,
            None,
            &mut y,
            9,
            Epilogue::Store,
        );
        for r in 0..m {
            for c in 0..9 {
                let v = y[r * 9 + c];
                if c >= n {
                    assert_eq!(v, -7.0);
                } else {
                    let e: f32 = (0..k).map(|i| x[r * 10 + i] * w[c * k + i]).sum();
                    assert!((v - e).abs() < 1e-5);
                }
            }
        }
    }
}
