//! Every GPU kernel against its CPU twin (`cpu::gemm`, `cpu::ops`) on random inputs with odd
//! sizes. Output buffers (and the padding lanes of vec4-read operands) are poisoned with NaN
//! before each run, so an element the kernel fails to write, or a padding value it wrongly
//! reads, fails the comparison.
//!
//! Tolerances: the two sides sum in different orders, and the error of an f32 sum of `K` terms
//! with a different order is about `ε·sqrt(K)` times the sum of the terms' magnitudes
//! (`ε = 1.19e-7`, random-walk rounding). The bounds below are `1e-6·sqrt(K)` (about 8ε·sqrt(K))
//! times that magnitude: loose enough for any summation order, tight enough that a wrong index,
//! a dropped bias or a missing term (errors of the order of the values themselves) fails.
#![cfg(feature = "gpu")]

mod common;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vertiformer::cpu::gemm::{Mat, gemm_nt};
use vertiformer::cpu::ops::{self, Rows};
use vertiformer::gpu::Style;
use vertiformer::gpu::attention::{Attention, AttnOperands, AttnPlaces, AttnShape, Place};
use vertiformer::gpu::embed::{CopyOperands, CopyShape, Embed, RowMap};
use vertiformer::gpu::gemm::{Gemm, GemmOperands, GemmShape, pad4};
use vertiformer::gpu::norm::{Norm, NormKind, NormOperands, NormShape};
use vertiformer::gpu::{BindCache, Gpu, Recorder, Uniforms};
use vertiformer::model::ops::Epilogue;
use vertiformer::model::weights;

fn random(rng: &mut ChaCha8Rng, len: usize) -> Vec<f32> {
    (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Records what `f` asks for into one submission and waits for it.
fn run(gpu: &Gpu, f: impl FnOnce(&mut Recorder<'_>)) {
    let mut cache = BindCache::default();
    let mut uniforms = Uniforms::new(gpu, 16).unwrap();
    let mut rec = Recorder::new(gpu, &mut cache, &mut uniforms);
    f(&mut rec);
    rec.submit_and_wait().unwrap();
}

/// `rows × k` values in rows `ld` apart starting at `off`, the rest NaN.
fn strided(values: &[f32], rows: usize, k: usize, ld: usize, off: usize) -> Vec<f32> {
    let mut out = vec![f32::NAN; off + rows * ld];
    for r in 0..rows {
        out[off + r * ld..off + r * ld + k].copy_from_slice(&values[r * k..(r + 1) * k]);
    }
    out
}

struct GemmCase {
    m: usize,
    n: usize,
    k: usize,
    /// Extra values between rows of X and of Y, and X's leading offset (multiples of 4 for X).
    x_pad: usize,
    y_pad: usize,
    y_off: usize,
    bias: bool,
    epilogue: Epilogue,
}

fn check_gemm(gpu: &Gpu, gemm: &Gemm, c: &GemmCase, rng: &mut ChaCha8Rng) {
    let (m, n, k) = (c.m, c.n, c.k);
    let x = random(rng, m * k);
    let w = random(rng, n * k);
    let b = random(rng, n);
    let (ldx, x_off) = (pad4(k) + c.x_pad, c.x_pad);
    let ldw = pad4(k);
    let ldy = n + c.y_pad;
    let y0: Vec<f32> = match c.epilogue {
        Epilogue::Accumulate => random(rng, c.y_off + m * ldy),
        _ => vec![f32::NAN; c.y_off + m * ldy],
    };
    let bias = c.bias.then_some(&b[..]);

    let mut want = y0.clone();
    gemm_nt(
        Mat {
            data: &x,
            rows: m,
            stride: k,
        },
        k,
        &w,
        n,
        bias,
        &mut want[c.y_off..],
        ldy,
        c.epilogue,
    );

    let xb = gpu.upload("x", &strided(&x, m, k, ldx, x_off)).unwrap();
    let wb = gpu.upload("w", &strided(&w, n, k, ldw, 0)).unwrap();
    let bb = gpu.upload("b", &b).unwrap();
    let yb = gpu.upload("y", &y0).unwrap();
    let shape = GemmShape {
        m,
        n,
        k,
        ldx,
        x_off,
        ldw,
        w_off: 0,
        ldy,
        y_off: c.y_off,
        b_off: 0,
        epilogue: c.epilogue,
    };
    run(gpu, |rec| {
        let ops = GemmOperands {
            x: &xb,
            w: &wb,
            bias: c.bias.then_some(&bb),
            y: &yb,
        };
        gemm.record(rec, ops, &shape).unwrap();
    });
    let got = gpu.read(&yb, y0.len()).unwrap();

    let tag = format!(
        "{:?} m={m} n={n} k={k} {:?} bias={}",
        gemm.variant(),
        c.epilogue,
        c.bias
    );
    let mut worst = 0f64;
    for r in 0..m {
        for col in 0..ldy {
            let i = c.y_off + r * ldy + col;
            if col >= n {
                assert!(
                    got[i].to_bits() == y0[i].to_bits() || (got[i].is_nan() && y0[i].is_nan()),
                    "{tag}: gap ({r}, {col}) was written"
                );
                continue;
            }
            // Magnitude of the terms summed into this output.
            let mut scale: f64 = (0..k)
                .map(|j| (x[r * k + j] as f64 * w[col * k + j] as f64).abs())
                .sum();
            scale += bias.map_or(0.0, |b| b[col].abs() as f64);
            if c.epilogue == Epilogue::Accumulate {
                scale += y0[i].abs() as f64;
            }
            let tol = 1e-6 * (k as f64).sqrt() * scale.max(1e-3);
            let err = (got[i] as f64 - want[i] as f64).abs();
            assert!(
                err <= tol,
                "{tag}: ({r}, {col}) gpu {} cpu {} err {err:e} tol {tol:e}",
                got[i],
                want[i]
            );
            worst = worst.max(err / tol);
        }
    }
    println!("{tag}: worst error {worst:.3} of tolerance");
}

#[test]
fn gemm_matches_cpu_on_odd_shapes_for_every_epilogue() {
    let Some(gpu) = common::gpu_or_skip("gemm_matches_cpu_on_odd_shapes_for_every_epilogue") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for variant in [Style::Shared, Style::Direct] {
        let gemm = Gemm::with_variant(&gpu, variant).unwrap();
        let shapes = [
            (1, 1, 1),
            (1, 67, 130),
            (7, 5, 3),
            (7, 33, 17),
            (9, 96, 64),
            (65, 130, 66),
            (130, 2, 6),
            (9001, 67, 259),
        ];
        for (i, &(m, n, k)) in shapes.iter().enumerate() {
            for (j, epilogue) in [Epilogue::Store, Epilogue::Gelu, Epilogue::Accumulate]
                .into_iter()
                .enumerate()
            {
                let case = GemmCase {
                    m,
                    n,
                    k,
                    x_pad: 4 * ((i + j) % 2),
                    y_pad: (i + 2 * j) % 3,
                    y_off: (i + j) % 5,
                    bias: (i + j) % 3 != 1,
                    epilogue,
                };
                check_gemm(&gpu, &gemm, &case, &mut rng);
            }
        }
    }
}

#[test]
fn gemm_gelu_erf_is_accurate_over_the_f32_range() {
    let Some(gpu) = common::gpu_or_skip("gemm_gelu_erf_is_accurate_over_the_f32_range") else {
        return;
    };
    // GELU of each input through a 1×1 product with weight 1: gelu(v) = 0.5·v·(1 + erf(v/√2)).
    let mut v: Vec<f32> = (-400_000..=400_000).map(|i| i as f32 * 2.5e-5).collect();
    let mut e = 1e-30f32;
    while e < 1e30 {
        v.extend([e, -e]);
        e *= 1.37;
    }
    let n = v.len();
    let xb = gpu.upload("x", &strided(&v, n, 1, 4, 0)).unwrap();
    let wb = gpu
        .upload("w", &[1.0, f32::NAN, f32::NAN, f32::NAN])
        .unwrap();
    let yb = gpu.upload("y", &vec![f32::NAN; n]).unwrap();
    let gemm = Gemm::new(&gpu).unwrap();
    run(&gpu, |rec| {
        let ops = GemmOperands {
            x: &xb,
            w: &wb,
            bias: None,
            y: &yb,
        };
        let shape = GemmShape::packed(n, 1, 1, 1, 0, Epilogue::Gelu);
        gemm.record(rec, ops, &shape).unwrap();
    });
    let got = gpu.read(&yb, n).unwrap();
    // Error budget: erf below 1e-7 absolute (scaled by 0.5·|v| in GELU), the f32 rounding of
    // `1 + erf` (half an ulp of a value in [0, 2], 6e-8, also scaled) and of the products
    // (two ulps of the result).
    let mut worst_erf = 0f64;
    for (x, g) in v.iter().zip(&got) {
        let x = *x as f64;
        let want = 0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2));
        let err = (*g as f64 - want).abs();
        let ulp = (want.abs() * f32::EPSILON as f64).max(f32::MIN_POSITIVE as f64);
        let tol = 0.5 * x.abs() * (1e-7 + 6e-8) + 2.0 * ulp;
        assert!(
            err <= tol,
            "gelu({x}): gpu {g} want {want} err {err:e} tol {tol:e}"
        );
        if x.abs() > 1e-3 {
            worst_erf = worst_erf.max((err - 2.0 * ulp).max(0.0) / (0.5 * x.abs()));
        }
    }
    println!("gelu: worst implied erf error {worst_erf:.2e} (budget 1e-7 + 6e-8 rounding)");
}

#[test]
fn norms_match_cpu_on_strided_rows() {
    let Some(gpu) = common::gpu_or_skip("norms_match_cpu_on_strided_rows") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let shapes = [(1, 1), (7, 33), (9001, 64), (30, 512), (5, 130)];
    let variants = [Style::Shared, Style::Direct];
    let cases = variants.into_iter().flat_map(|v| shapes.map(|s| (v, s)));
    for (variant, (rows, width)) in cases {
        let norm = Norm::with_variant(&gpu, variant).unwrap();
        for kind in [NormKind::Layer, NormKind::Rms] {
            let (ldx, x_off, ldy, y_off) = (width + 3, 2, width + 5, 1);
            // Values with an offset so LayerNorm's mean matters.
            let x: Vec<f32> = random(&mut rng, rows * width)
                .into_iter()
                .map(|v| 3.0 * v + 0.5)
                .collect();
            let nw = weights::Norm {
                weight: random(&mut rng, width),
                bias: (kind == NormKind::Layer).then(|| random(&mut rng, width)),
            };
            let mut want = vec![0f32; rows * width];
            match kind {
                NormKind::Layer => ops::layer_norm(&x, &nw, &mut want),
                NormKind::Rms => {
                    want.copy_from_slice(&x);
                    ops::rms_norm(&mut want, width, &nw);
                }
            }
            let xb = gpu
                .upload("x", &strided(&x, rows, width, ldx, x_off))
                .unwrap();
            let gb = gpu.upload("gamma", &nw.weight).unwrap();
            let bb = nw.bias.as_ref().map(|b| gpu.upload("beta", b).unwrap());
            let yb = gpu
                .upload("y", &vec![f32::NAN; y_off + rows * ldy])
                .unwrap();
            run(&gpu, |rec| {
                let ops = NormOperands {
                    x: &xb,
                    weight: &gb,
                    bias: bb.as_ref(),
                    y: &yb,
                };
                let shape = NormShape {
                    kind,
                    rows,
                    width,
                    ldx,
                    x_off,
                    ldy,
                    y_off,
                };
                norm.record(rec, ops, &shape).unwrap();
            });
            let got = gpu.read(&yb, y_off + rows * ldy).unwrap();
            // Mean and variance are sums of `width` terms: relative error ≈ ε·sqrt(width) of
            // the normalised value (|value| + |bias| bounds the magnitudes involved).
            let tol = 1e-6 * (width as f64).sqrt();
            for r in 0..rows {
                for c in 0..ldy {
                    let g = got[y_off + r * ldy + c];
                    if c >= width {
                        assert!(
                            g.is_nan(),
                            "{variant:?} {kind:?} {rows}×{width}: gap ({r},{c}) written"
                        );
                        continue;
                    }
                    let w = want[r * width + c] as f64;
                    let b = nw.bias.as_ref().map_or(0.0, |b| b[c].abs() as f64);
                    let err = (g as f64 - w).abs();
                    assert!(
                        err <= tol * (w.abs() + b + 1.0),
                        "{variant:?} {kind:?} {rows}×{width} ({r},{c}): gpu {g} cpu {w} err {err:e}"
                    );
                }
            }
        }
    }
}

#[test]
fn attention_matches_cpu_including_shared_context() {
    let Some(gpu) = common::gpu_or_skip("attention_matches_cpu_including_shared_context") else {
        return;
    };
    let attn = Attention::new(&gpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    // (queries, keys, d_model, heads, causal, batch, shared keys/values)
    let cases = [
        (9, 9, 64, 4, false, 1, false),
        (9, 9, 64, 4, false, 1000, false),
        (3, 9, 48, 3, false, 7, false),
        (3, 3, 64, 4, true, 7, false),
        (3, 3, 64, 4, true, 7, true),
        (5, 5, 512, 8, true, 3, false),
        (1, 1, 4, 1, false, 2, true),
    ];
    for &(nq, nk, d, heads, causal, batch, shared) in &cases {
        let shape = AttnShape {
            queries: nq,
            keys: nk,
            d_model: d,
            heads,
            causal,
        };
        let cpu_shape = ops::AttnShape {
            keys: nk,
            d_model: d,
            heads,
            causal,
        };
        // Queries in their own buffer (row stride d + 2, offset 1); keys and values side by
        // side in one buffer with stride 2d + 1 (as the cross-attention's K/V).
        let kv_cands = if shared { 1 } else { batch };
        let q = random(&mut rng, batch * nq * (d + 2) + 1);
        let kv = random(&mut rng, kv_cands * nk * (2 * d + 1));
        let per_kv = if shared { 0 } else { nk };
        let rows = |data, stride, offset, per| Rows::candidate_major(data, stride, offset, per);
        let mut want = vec![0f32; batch * nq * d];
        ops::attention(
            cpu_shape,
            ops::Layout::CandidateMajor { per: nq },
            0,
            rows(&q, d + 2, 1, nq),
            rows(&kv, 2 * d + 1, 0, per_kv),
            rows(&kv, 2 * d + 1, d, per_kv),
            &mut want,
        );
        let qb = gpu.upload("q", &q).unwrap();
        let kvb = gpu.upload("kv", &kv).unwrap();
        let ob = gpu.upload("out", &vec![f32::NAN; batch * nq * d]).unwrap();
        let place = |stride, offset, rows_per_candidate| Place {
            stride,
            offset,
            rows_per_candidate,
        };
        run(&gpu, |rec| {
            let ops = AttnOperands {
                q: &qb,
                k: &kvb,
                v: &kvb,
                out: &ob,
            };
            let at = AttnPlaces {
                q: place(d + 2, 1, nq),
                k: place(2 * d + 1, 0, per_kv),
                v: place(2 * d + 1, d, per_kv),
                out: place(d, 0, nq),
            };
            attn.record(rec, shape, batch, ops, &at).unwrap();
        });
        let got = gpu.read(&ob, want.len()).unwrap();
        // Scores are sums of head_dim products (|terms| ≤ 1), the output a convex mix of
        // values in [-1, 1]: absolute error ≈ ε·sqrt(head_dim) of magnitude-1 quantities.
        let tol = 1e-6 * ((d / heads) as f64).sqrt();
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            let err = (*g as f64 - *w as f64).abs();
            assert!(
                err <= tol,
                "{shape:?} batch {batch} shared {shared}: [{i}] gpu {g} cpu {w} err {err:e}"
            );
        }
    }
}

#[test]
fn copy_rows_assembles_broadcasts_and_gathers_exactly() {
    let Some(gpu) = common::gpu_or_skip("copy_rows_assembles_broadcasts_and_gathers_exactly")
    else {
        return;
    };
    let embed = Embed::new(&gpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (batch, p, t, d) = (7, 3, 6, 20);
    let n = p + t;
    let tok = random(&mut rng, batch * t * d);
    let pe = random(&mut rng, n * d);
    let ctx = random(&mut rng, p * d);
    let mask = random(&mut rng, p * d / 2);
    let (tb, peb, cb, mb) = (
        gpu.upload("tok", &tok).unwrap(),
        gpu.upload("pe", &pe).unwrap(),
        gpu.upload("ctx", &ctx).unwrap(),
        gpu.upload("mask", &mask).unwrap(),
    );
    let seq = gpu.upload("seq", &vec![f32::NAN; batch * n * d]).unwrap();
    let gathered = gpu
        .upload("gathered", &vec![f32::NAN; batch * p * d])
        .unwrap();
    let masked = gpu
        .upload("masked", &vec![f32::NAN; batch * p * d])
        .unwrap();
    let map = |stride, offset, group, first| RowMap {
        stride,
        offset,
        group,
        first,
    };
    run(&gpu, |rec| {
        // History tokens plus positions P.., then the context tokens broadcast.
        let history = CopyShape {
            rows: batch * t,
            width: d,
            per: t,
            src: map(d, 0, t, 0),
            dst: map(d, 0, n, p),
            add: Some((d, p)),
        };
        let ops = CopyOperands {
            src: &tb,
            add: Some(&peb),
            dst: &seq,
        };
        embed.record(rec, ops, &history).unwrap();
        let context = CopyShape {
            rows: batch * p,
            width: d,
            per: p,
            src: map(d, 0, 0, 0),
            dst: map(d, 0, n, 0),
            add: None,
        };
        let ops = CopyOperands {
            src: &cb,
            add: None,
            dst: &seq,
        };
        embed.record(rec, ops, &context).unwrap();
        // A mask token broadcast into the right half of every query row.
        let mask_shape = CopyShape {
            rows: batch * p,
            width: d / 2,
            per: p,
            src: map(d / 2, 0, 0, 0),
            dst: map(d, d / 2, p, 0),
            add: None,
        };
        let ops = CopyOperands {
            src: &mb,
            add: None,
            dst: &masked,
        };
        embed.record(rec, ops, &mask_shape).unwrap();
    });
    // Gather the context rows back out of the sequence (a second submission reads the first).
    run(&gpu, |rec| {
        let gather = CopyShape {
            rows: batch * p,
            width: d,
            per: p,
            src: map(d, 0, n, 0),
            dst: map(d, 0, p, 0),
            add: None,
        };
        let ops = CopyOperands {
            src: &seq,
            add: None,
            dst: &gathered,
        };
        embed.record(rec, ops, &gather).unwrap();
    });
    let got_seq = gpu.read(&seq, batch * n * d).unwrap();
    for b in 0..batch {
        for i in 0..n {
            for c in 0..d {
                let want = if i < p {
                    ctx[i * d + c]
                } else {
                    tok[(b * t + i - p) * d + c] + pe[i * d + c]
                };
                assert_eq!(got_seq[(b * n + i) * d + c], want, "seq ({b}, {i}, {c})");
            }
        }
    }
    let got_gathered = gpu.read(&gathered, batch * p * d).unwrap();
    for b in 0..batch {
        assert_eq!(
            &got_gathered[b * p * d..(b + 1) * p * d],
            &ctx[..],
            "gathered {b}"
        );
    }
    let got_masked = gpu.read(&masked, batch * p * d).unwrap();
    for r in 0..batch * p {
        let row = &got_masked[r * d..(r + 1) * d];
        assert!(
            row[..d / 2].iter().all(|v| v.is_nan()),
            "left half {r} written"
        );
        assert_eq!(&row[d / 2..], &mask[(r % p) * d / 2..(r % p + 1) * d / 2]);
    }
}

#[test]
fn naming_an_absent_adapter_is_a_clear_backend_error() {
    if common::gpu_or_skip("naming_an_absent_adapter_is_a_clear_backend_error").is_none() {
        return;
    }
    let err = Gpu::with_adapter(Some("no-such-adapter-anywhere")).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("no-such-adapter-anywhere") && msg.contains("found"),
        "{msg}"
    );
}
