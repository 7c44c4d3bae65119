//! Row-wise building blocks of SPEC §2 on the CPU: RMSNorm, LayerNorm, the
//! exponential and the lane-parallel sums the attention (`attention`) shares. Each works on a
//! batch of rows and spreads large batches over the threads.

use rayon::prelude::*;

use crate::model::ops::{LN_EPS, RMS_EPS};
use crate::model::weights::Norm;

/// Rows per parallel task for the row-wise operations.
pub(crate) const ROWS_PER_TASK: usize = 256;

/// `exp(−x)` for `x` in `[0, 87.3]`: `2^−k · e^−r` with `r` reduced to `|r| ≤ ln2/2` (Cody-Waite
/// split of ln 2) and a degree-7 Taylor polynomial (truncation below 6e-9 relative).
///
/// `k` is rounded (to even) by adding and subtracting `1.5·2^23`, which leaves it as an integer
/// in the low mantissa bits of the sum: integer arithmetic on those bits makes `2^−k`, and all
/// of it vectorises (a float-to-int cast would not: Rust's saturating `as` runs lane by lane).
#[inline(always)]
pub(crate) fn exp_neg(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const ROUND: f32 = 12_582_912.0; // 1.5·2^23
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let k = shifted - ROUND;
    // k ∈ [0, 126] here, so 127 − k is a normal float's biased exponent.
    let bias = 127u32.wrapping_sub(shifted.to_bits().wrapping_sub(ROUND.to_bits()));
    let r = (-x).mul_add(1.0, k * LN2_HI) + k * LN2_LO; // −x + k·ln2, |r| ≤ 0.35
    let mut p: f32 = 1.0 / 5040.0;
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p.mul_add(r, c);
    }
    p * f32::from_bits(bias << 23)
}

/// Runs `f` on each row (`width` values at the start of every `stride`-long chunk) of `x`,
/// in parallel for large batches.
fn rows_mut(x: &mut [f32], stride: usize, width: usize, f: impl Fn(&mut [f32]) + Sync) {
    let rows = x.len().div_ceil(stride);
    if rows >= 2 * ROWS_PER_TASK && crate::cpu::threads() > 1 {
        x.par_chunks_mut(stride * ROWS_PER_TASK)
            .for_each(|block| block.chunks_mut(stride).for_each(|r| f(&mut r[..width])));
    } else {
        x.chunks_mut(stride).for_each(|r| f(&mut r[..width]));
    }
}

/// Independent partial sums in the reductions below (and the attention's vectors: a head's
/// output is accumulated, and a short softmax taken, 16 lanes at a time): they let the
/// compiler keep the lanes in vector registers (a plain `iter().sum()` is a serial chain),
/// with a fixed summation order.
pub(crate) const LANES: usize = 16;

/// `Σ f(a_i, b_i)` with [`LANES`] partial sums.
#[inline(always)]
fn reduce2(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| f(*x, *y))
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += f(x[l], y[l]);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Dot product.
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    reduce2(a, b, |x, y| x * y)
}

/// In-place RMSNorm over rows of `norm.weight.len()` values, row starts `stride` apart.
pub(crate) fn rms_norm(x: &mut [f32], stride: usize, norm: &Norm) {
    let w = &norm.weight;
    rows_mut(x, stride, w.len(), |row| rms_row(row, w));
}

/// One row of [`rms_norm`].
#[inline(always)]
fn rms_row_generic(row: &mut [f32], w: &[f32]) {
    let ms = dot(row, row) / row.len() as f32;
    let inv = 1.0 / (ms + RMS_EPS).sqrt();
    row.iter_mut().zip(w).for_each(|(v, g)| *v = *v * inv * g);
}

crate::cpu::isa::isa_dispatch!(
    /// [`rms_row_generic`] for the CPU's family.
    fn rms_row(row: &mut [f32], w: &[f32]) => rms_row_generic
);

/// One row of [`layer_norm`]: `o = (x − mean)/sqrt(var + ε)·w (+ b)`.
#[inline(always)]
fn layer_row_generic(xr: &[f32], o: &mut [f32], w: &[f32], b: Option<&[f32]>) {
    let n = w.len() as f32;
    let mean = reduce2(xr, xr, |v, _| v) / n;
    let var = reduce2(xr, xr, |v, _| (v - mean) * (v - mean)) / n;
    let inv = 1.0 / (var + LN_EPS).sqrt();
    match b {
        Some(b) => {
            for (((o, v), g), bi) in o.iter_mut().zip(xr).zip(w).zip(b) {
                *o = (v - mean) * inv * g + bi;
            }
        }
        None => {
            for ((o, v), g) in o.iter_mut().zip(xr).zip(w) {
                *o = (v - mean) * inv * g;
            }
        }
    }
}

crate::cpu::isa::isa_dispatch!(
    /// [`layer_row_generic`] for the CPU's family.
    fn layer_row(xr: &[f32], o: &mut [f32], w: &[f32], b: Option<&[f32]>) => layer_row_generic
);

/// `out = LayerNorm(x)` for contiguous rows of width `norm.weight.len()`.
pub(crate) fn layer_norm(x: &[f32], norm: &Norm, out: &mut [f32]) {
    let d = norm.weight.len();
    let (w, b) = (&norm.weight, norm.bias.as_deref());
    let row = |xr: &[f32], o: &mut [f32]| layer_row(xr, o, w, b);
    let out = &mut out[..x.len()];
    if x.len() >= 2 * ROWS_PER_TASK * d && crate::cpu::threads() > 1 {
        out.par_chunks_mut(ROWS_PER_TASK * d)
            .zip(x.par_chunks(ROWS_PER_TASK * d))
            .for_each(|(o, xb)| {
                o.chunks_mut(d)
                    .zip(xb.chunks(d))
                    .for_each(|(o, xr)| row(xr, o))
            });
    } else {
        out.chunks_mut(d)
            .zip(x.chunks(d))
            .for_each(|(o, xr)| row(xr, o));
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// `len` values spread over ±4 with a few exact zeros, NaN-free.
    pub(crate) fn values(len: usize, seed: u32) -> Vec<f32> {
        (0..len)
            .map(|i| {
                let h = (i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed);
                if h.is_multiple_of(17) {
                    0.0
                } else {
                    (h % 10_007) as f32 / 1250.0 - 4.0
                }
            })
            .collect()
    }

    #[test]
    fn dispatched_row_kernels_equal_the_portable_code_bit_for_bit() {
        // The dispatched kernels are the portable code compiled for the CPU's family: with no
        // contraction of separate multiplies and adds, the results must be identical on every
        // width, tails included. (Run under VERTIFORMER_CPU_KERNELS=portable this compares the
        // portable code with itself; CI runs both.)
        println!("kernels: {}", crate::cpu::isa::Isa::detected());
        for d in [1, 3, 15, 16, 17, 33, 64, 127, 128, 129, 512] {
            let w = values(d, 1);
            let b = values(d, 2);
            let x = values(3 * d, 3);
            let (mut got, mut want) = (x.clone(), x.clone());
            for (g, r) in got.chunks_mut(d).zip(want.chunks_mut(d)) {
                rms_row(g, &w);
                rms_row_generic(r, &w);
            }
            assert_eq!(bits(&got), bits(&want), "rms d={d}");
            for bias in [None, Some(&b[..])] {
                let (mut got, mut want) = (vec![0.0; 3 * d], vec![0.0; 3 * d]);
                for ((xr, g), r) in x.chunks(d).zip(got.chunks_mut(d)).zip(want.chunks_mut(d)) {
                    layer_row(xr, g, &w, bias);
                    layer_row_generic(xr, r, &w, bias);
                }
                assert_eq!(bits(&got), bits(&want), "layer d={d}");
            }
        }
    }

    pub(crate) fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn rms_norm_and_layer_norm_match_their_formulas() {
        let x: Vec<f32> = (0..12).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
        let norm = Norm {
            weight: vec![0.5, 1.0, 1.5, 2.0, -1.0, 0.25],
            bias: Some(vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
        };
        let mut ln = vec![0f32; 12];
        layer_norm(&x, &norm, &mut ln);
        let mut rms = x.clone();
        rms_norm(
            &mut rms,
            6,
            &Norm {
                weight: norm.weight.clone(),
                bias: None,
            },
        );
        for r in 0..2 {
            let row: Vec<f64> = x[r * 6..r * 6 + 6].iter().map(|&v| v as f64).collect();
            let mean = row.iter().sum::<f64>() / 6.0;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 6.0;
            let ms = row.iter().map(|v| v * v).sum::<f64>() / 6.0;
            for i in 0..6 {
                let g = norm.weight[i] as f64;
                let want_ln = (row[i] - mean) / (var + 1e-5).sqrt() * g
                    + norm.bias.as_ref().unwrap()[i] as f64;
                let want_rms = row[i] / (ms + f32::EPSILON as f64).sqrt() * g;
                assert!((ln[r * 6 + i] as f64 - want_ln).abs() < 1e-5);
                assert!((rms[r * 6 + i] as f64 - want_rms).abs() < 1e-5);
            }
        }
    }
}
