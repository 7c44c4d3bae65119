//! Every implementation against a float64 reference on odd shapes, every epilogue, strided rows.
//!
//! Tolerance: an f32 sum of K products rounds at each addition with relative error at most
//! 2⁻²⁴ ≈ 6e-8 of a partial sum bounded by `scale = Σ|xᵢwᵢ| + |b| + |y₀|`; the errors are random
//! in sign, so they grow like √K in practice. `1e-6·√(K+1)·scale` leaves a factor ~16 over that
//! while a wrong index, a missing term or a wrong epilogue gives errors of order `scale/K` or
//! more. GELU has slope ≤ 1.13 and rounds once more.

use super::*;

fn data(len: usize, seed: u32) -> Vec<f32> {
    (0..len)
        .map(|i| {
            let h = (i as u32)
                .wrapping_mul(2654435761)
                .wrapping_add(seed.wrapping_mul(40503))
                .wrapping_mul(2246822519);
            (h >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        })
        .collect()
}

/// The implementations this CPU has.
fn paths() -> Vec<Path> {
    let mut p = vec![Path::Auto, Path::Fallback];
    #[cfg(target_arch = "x86_64")]
    {
        use crate::cpu::isa::Isa;
        if Isa::supported() >= Isa::Avx2 {
            p.extend([Path::PackedAvx2, Path::DotAvx2]);
        }
        if Isa::supported() >= Isa::Avx512 {
            p.extend([Path::Dot, Path::Packed]);
        }
    }
    p
}

/// One product on `path` with row strides `k + xpad` and `n + ypad`, checked element by element
/// (and the padding of `y` left alone).
#[allow(clippy::too_many_arguments)]
fn check(path: Path, m: usize, n: usize, k: usize, xpad: usize, ypad: usize, bias: bool) {
    let (ldx, ldy) = (k + xpad, n + ypad);
    let x = data(m * ldx, 1);
    let w = data(n * k, 2);
    let b = data(n, 3);
    let b = bias.then_some(&b[..]);
    let y0 = data(m * ldy, 4);
    for epi in [Epilogue::Store, Epilogue::Gelu, Epilogue::Accumulate] {
        let mut y = y0.clone();
        let mat = Mat {
            data: &x,
            rows: m,
            stride: ldx,
        };
        gemm_nt_on(mat, k, &w, n, b, &mut y, ldy, epi, path);
        let (x, w) = (&x, &w);
        check_outputs(
            &format!("{path:?}"),
            (m, n, k, ldy),
            (&y0, &y),
            epi,
            |c| b.map_or(0.0, |b| b[c] as f64),
            |r, c| (0..k).map(move |i| x[r * ldx + i] as f64 * w[c * k + i] as f64),
        );
    }
}

/// Checks every value of an `m × n` product over `k` in `y` (rows `ldy` apart, `y0` before
/// it): the padding past `n` left alone, each output within [`expected`] of the exact
/// products `terms(r, c)` plus `bias(c)`.
fn check_outputs<T: Iterator<Item = f64> + Clone>(
    what: &str,
    (m, n, k, ldy): (usize, usize, usize, usize),
    (y0, y): (&[f32], &[f32]),
    epi: Epilogue,
    bias: impl Fn(usize) -> f64,
    terms: impl Fn(usize, usize) -> T,
) {
    for r in 0..m {
        for c in 0..ldy {
            let (got, prior) = (y[r * ldy + c], y0[r * ldy + c]);
            if c >= n {
                assert_eq!(got, prior, "{what} {epi:?} {m}x{n}x{k}: padding ({r}, {c})");
                continue;
            }
            let (want, tol) = expected(terms(r, c), bias(c), prior, epi, k);
            assert!(
                (got as f64 - want).abs() <= tol,
                "{what} {epi:?} {m}x{n}x{k} ({r}, {c}): {got} vs {want} (tol {tol:e})"
            );
        }
    }
}

/// The exact output for the products `terms` (of `k` inputs), bias `bias` and the prior value
/// `prior` of `y` under `epi`, and the tolerance of an f32 evaluation (the module's comment).
fn expected(
    terms: impl Iterator<Item = f64> + Clone,
    bias: f64,
    prior: f32,
    epi: Epilogue,
    k: usize,
) -> (f64, f64) {
    let v = terms.clone().sum::<f64>() + bias;
    let mut scale = terms.map(f64::abs).sum::<f64>() + bias.abs();
    let want = match epi {
        Epilogue::Store => v,
        Epilogue::Gelu => 0.5 * v * (1.0 + libm::erf(v / std::f64::consts::SQRT_2)),
        Epilogue::Accumulate => {
            scale += (prior as f64).abs();
            prior as f64 + v
        }
    };
    let tol = 1e-6 * ((k + 1) as f64).sqrt() * scale * 1.2 + 1e-7 * want.abs();
    (want, tol)
}

/// Row counts around the register tiles (9-row dot tiles, 14-row packed tiles, 168-row blocks),
/// columns around 32-wide panels and 24-wide blocks, depths around 16-lane slices and 256-deep
/// passes, and the degenerate 1s.
const SHAPES: &[(usize, usize, usize)] = &[
    (1, 1, 1),
    (1, 37, 5),
    (3, 64, 1),
    (7, 5, 3),
    (9, 33, 17),
    (13, 1, 40),
    (18, 100, 512),
    (29, 47, 300),
    (65, 130, 64),
    (170, 33, 16),
    (300, 96, 257),
    (100, 70, 600),
    (9001, 35, 19),
    (5, 7, 0),
];

#[test]
fn every_path_matches_naive_on_odd_shapes_for_every_epilogue() {
    for path in paths() {
        for &(m, n, k) in SHAPES {
            check(path, m, n, k, 0, 0, true);
        }
    }
}

#[test]
fn strided_rows_without_bias() {
    for path in paths() {
        for &(m, n, k) in &[(5, 4, 6), (9, 50, 33), (40, 70, 300), (300, 33, 20)] {
            check(path, m, n, k, 3, 5, false);
            check(path, m, n, k, 17, 1, true);
        }
    }
}

#[test]
fn batch_one_and_model_shapes() {
    for path in paths() {
        for &(m, n, k) in &[(9, 1536, 512), (3, 256, 256), (6, 2, 512), (600, 6, 512)] {
            check(path, m, n, k, 0, 0, true);
        }
    }
}

#[test]
fn calls_nested_in_parallel_tasks_agree_with_sequential_ones() {
    use rayon::prelude::*;
    let (m, n, k) = (200, 80, 70);
    let x = data(m * k, 5);
    let w = data(n * k, 6);
    let mat = Mat {
        data: &x,
        rows: m,
        stride: k,
    };
    let mut want = vec![0.0; m * n];
    gemm_nt(mat, k, &w, n, None, &mut want, n, Epilogue::Store);
    let outs: Vec<Vec<f32>> = (0..8)
        .into_par_iter()
        .map(|_| {
            let mut y = vec![0.0; m * n];
            gemm_nt(mat, k, &w, n, None, &mut y, n, Epilogue::Store);
            y
        })
        .collect();
    for y in outs {
        assert_eq!(y, want);
    }
}

#[test]
fn auto_picks_an_implementation_this_cpu_has() {
    let x = [0.0f32; 4];
    let p = Problem {
        x: Mat {
            data: &x,
            rows: 1,
            stride: 4,
        },
        k: 4,
        w: &x,
        n: 1,
        bias: None,
        epilogue: Epilogue::Store,
    };
    assert_ne!(resolve(Path::Auto, &p), Path::Auto);
    assert_eq!(resolve(Path::Fallback, &p), Path::Fallback);
}

/// `v` rounded to the nearest bf16 (ties to even), as `vcvtne2ps2bf16` rounds.
fn bf16_round(v: f32) -> f32 {
    let b = v.to_bits();
    f32::from_bits((b + 0x7fff + ((b >> 16) & 1)) & 0xffff_0000)
}

#[test]
fn the_bf16_product_is_the_f32_product_of_bf16_rounded_operands() {
    if !crate::cpu::Isa::has_bf16() {
        println!("skipped: this CPU has no AVX512-BF16 (or the avx512 kernels are capped off)");
        return;
    }
    // Odd depths (a pair half empty), tails of the 14×32 tile, passes of 256 pairs, strides.
    for &(m, n, k, xpad, ypad) in &[
        (1, 1, 1, 0, 0),
        (3, 40, 7, 2, 1),
        (14, 32, 32, 0, 0),
        (15, 33, 33, 1, 3),
        (29, 96, 513, 0, 0),
        (200, 70, 128, 5, 0),
        (9, 1536, 512, 0, 0),
    ] {
        let (ldx, ldy) = (k + xpad, n + ypad);
        let x = data(m * ldx, 7);
        let w = data(n * k, 8);
        let b = data(n, 9);
        let y0 = data(m * ldy, 10);
        let packed = PackedBf16::new(&w, n, k).expect("the CPU has bf16");
        for epi in [Epilogue::Store, Epilogue::Gelu, Epilogue::Accumulate] {
            let mut y = y0.clone();
            let mat = Mat {
                data: &x,
                rows: m,
                stride: ldx,
            };
            gemm_nt_bf16(mat, &packed, Some(&b), &mut y, ldy, epi);
            // The exact product of the rounded operands, then f32 accumulation as in `check`
            // (each product of two bf16 values is exact in f32).
            let (x, w) = (&x, &w);
            check_outputs(
                "bf16",
                (m, n, k, ldy),
                (&y0, &y),
                epi,
                |c| b[c] as f64,
                |r, c| {
                    (0..k).map(move |i| {
                        bf16_round(x[r * ldx + i]) as f64 * bf16_round(w[c * k + i]) as f64
                    })
                },
            );
        }
    }
}

#[test]
fn a_product_over_prepacked_weights_equals_the_one_that_packs_them() {
    // The same kernel over the same panels, packed ahead or per call: identical bits, on
    // shapes that take the packed kernel (and one that does not, which ignores the panels).
    for (m, n, k, ldx) in [
        (300, 384, 128, 128),
        (97, 33, 70, 75),
        (129, 512, 17, 17),
        (3, 64, 64, 64),
    ] {
        let (x, w, b) = (data(m * ldx, 1), data(n * k, 2), data(n, 3));
        let Some(packed) = PackedF32::new(&w, n, k) else {
            println!("skipped: this CPU runs no f32 packed kernel");
            return;
        };
        #[cfg(target_arch = "x86_64")]
        {
            use crate::cpu::isa::Isa;
            let packed_kernel = match Isa::detected() {
                Isa::Avx512 => m > SMALL_M,
                _ => m >= AVX2_MIN_M,
            };
            assert_eq!(packs(m, n, k), packed_kernel, "m {m}");
        }
        let mat = Mat {
            data: &x,
            rows: m,
            stride: ldx,
        };
        for epi in [Epilogue::Store, Epilogue::Gelu, Epilogue::Accumulate] {
            let (mut got, mut want) = (data(m * n, 4), data(m * n, 4));
            gemm_nt_prepacked(mat, &w, &packed, Some(&b), &mut got, n, epi);
            gemm_nt(mat, k, &w, n, Some(&b), &mut want, n, epi);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert!(bits(&got) == bits(&want), "m {m} n {n} k {k} {epi:?}");
        }
    }
}
