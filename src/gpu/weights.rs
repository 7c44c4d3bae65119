//! The model's weights on the device, uploaded once by [`crate::gpu::GpuModel::new`]: every
//! Linear layer with its rows padded to a multiple of 4 (the GEMM reads them as vec4), every
//! norm's scale and shift or, where the GEMM folds norms, each norm folded into the Linear
//! layer that reads it ([`GNormLinear`]), the mask tokens, and the candidate-independent
//! context-token input ([`context_input`], computed on the host once).

use crate::error::{Error, Result};
use crate::gpu::context::Gpu;
use crate::gpu::gemm::pad4;
use crate::gpu::norm::NormKind;
use crate::model::ops::context_input;
use crate::model::weights::{self, Weights};

/// A Linear layer on the device, rows padded to a multiple of 4 for the vec4 reads.
#[derive(Debug)]
pub(super) struct GLinear {
    pub(super) w: wgpu::Buffer,
    pub(super) b: Option<wgpu::Buffer>,
    pub(super) out: usize,
    pub(super) inp: usize,
}

impl GLinear {
    /// Uploads `l`, its weight in f16 (rounded to nearest) where `half`.
    pub(super) fn new(gpu: &Gpu, name: &str, l: &weights::Linear, half: bool) -> Result<GLinear> {
        let ld = pad4(l.in_features);
        let mut padded = vec![0f32; l.out_features * ld];
        for (dst, src) in padded
            .chunks_mut(ld)
            .zip(l.weight.chunks(l.in_features.max(1)))
        {
            dst[..l.in_features].copy_from_slice(src);
        }
        let w = if half {
            gpu.upload_f16(name, &padded)?
        } else {
            gpu.upload(name, &padded)?
        };
        Ok(GLinear {
            w,
            b: l.bias.as_ref().map(|b| gpu.upload(name, b)).transpose()?,
            out: l.out_features,
            inp: l.in_features,
        })
    }
}

/// A norm's scale (and shift) on the device.
#[derive(Debug)]
pub(super) struct GNorm {
    pub(super) w: wgpu::Buffer,
    pub(super) b: Option<wgpu::Buffer>,
    pub(super) width: usize,
}

impl GNorm {
    pub(super) fn new(gpu: &Gpu, name: &str, n: &weights::Norm) -> Result<GNorm> {
        Ok(GNorm {
            w: gpu.upload(name, &n.weight)?,
            b: n.bias.as_ref().map(|b| gpu.upload(name, b)).transpose()?,
            width: n.weight.len(),
        })
    }
}

/// A norm and the Linear layer that alone reads its output. Folded (`norm` is `None`): one
/// product of the norm's input, the weight times the norm's scale (`W·diag(γ)`), the bias
/// `b + W·β` and, for LayerNorm, the scaled weight's row sums after it (`gpu/gemm.rs`,
/// [`crate::gpu::gemm::FoldedNorm`]; the bias buffer is `[b + W·β | W·diag(γ)·1]`). Not folded:
/// the norm and the Linear layer as given, two dispatches.
#[derive(Debug)]
pub(super) struct GNormLinear {
    pub(super) lin: GLinear,
    /// The norm on its own; `None` where it is folded into `lin`.
    pub(super) norm: Option<GNorm>,
    pub(super) kind: NormKind,
    /// Rows of the bias: 1, or one per position where a per-position table is folded in
    /// ([`crate::gpu::gemm::RowMap`]); the row sums follow them.
    pub(super) bias_rows: usize,
}

impl GNormLinear {
    /// `n` (of `kind`) then `l`, folded where `fold`, the weight in f16 where `half`.
    fn new(
        gpu: &Gpu,
        name: &str,
        (n, kind): (&weights::Norm, NormKind),
        l: &weights::Linear,
        half: bool,
        fold: bool,
    ) -> Result<GNormLinear> {
        GNormLinear::with_positions(gpu, name, (n, kind), l, None, (half, fold))
    }

    /// [`GNormLinear::new`] with a per-position table (`[rows, out]`, row after row) added
    /// to the bias: the layer's bias becomes one row per position.
    fn with_positions(
        gpu: &Gpu,
        name: &str,
        (n, kind): (&weights::Norm, NormKind),
        l: &weights::Linear,
        positions: Option<&[f32]>,
        (half, fold): (bool, bool),
    ) -> Result<GNormLinear> {
        let (k, out) = (l.in_features, l.out_features);
        let table = positions.unwrap_or(&[]);
        let bias_rows = if positions.is_some() {
            if out == 0 || !table.len().is_multiple_of(out) {
                return Err(Error::config(
                    name,
                    format!(
                        "a positional table of {} values for {out} outputs",
                        table.len()
                    ),
                ));
            }
            table.len() / out
        } else {
            1
        };
        // Bias row `t`: the layer's bias (plus the folded shift) plus row `t` of the table.
        let rows_of_bias = |base: &[f32]| -> Vec<f32> {
            if table.is_empty() {
                return base.to_vec();
            }
            table
                .chunks(out)
                .flat_map(|row| row.iter().zip(base).map(|(t, b)| b + t))
                .collect()
        };
        if !fold {
            let bias = (l.bias.is_some() || positions.is_some())
                .then(|| rows_of_bias(&l.bias.clone().unwrap_or_else(|| vec![0.0; out])));
            let l = weights::Linear { bias, ..l.clone() };
            return Ok(GNormLinear {
                lin: GLinear::new(gpu, name, &l, half)?,
                norm: Some(GNorm::new(gpu, name, n)?),
                kind,
                bias_rows,
            });
        }
        if n.weight.len() != k || n.bias.as_ref().is_some_and(|b| b.len() != k) {
            let width = n.weight.len();
            return Err(Error::config(
                name,
                format!("a norm of width {width} before a Linear layer of {k} inputs"),
            ));
        }
        let round = |v: f32| {
            if half {
                half::f16::from_f32(v).to_f32()
            } else {
                v
            }
        };
        let scaled: Vec<f32> = l
            .weight
            .chunks(k.max(1))
            .flat_map(|row| row.iter().zip(&n.weight).map(|(w, g)| w * g))
            .collect();
        let shifted: Vec<f32> = (0..out)
            .map(|o| {
                let row = &l.weight[o * k..][..k];
                let shift = n.bias.as_ref().map_or(0.0, |b| {
                    row.iter().zip(b).map(|(w, b)| *w as f64 * *b as f64).sum()
                });
                (l.bias.as_ref().map_or(0.0, |b| b[o] as f64) + shift) as f32
            })
            .collect();
        let mut bias = rows_of_bias(&shifted);
        if kind == NormKind::Layer {
            // The row sums of the weight the kernel multiplies by: rounded as uploaded.
            bias.extend(
                scaled
                    .chunks(k.max(1))
                    .map(|row| row.iter().map(|v| round(*v) as f64).sum::<f64>() as f32),
            );
        }
        let folded = weights::Linear {
            weight: scaled,
            bias: Some(bias),
            out_features: out,
            in_features: k,
        };
        Ok(GNormLinear {
            lin: GLinear::new(gpu, name, &folded, half)?,
            norm: None,
            kind,
            bias_rows,
        })
    }
}

/// One encoder layer on the device.
#[derive(Debug)]
pub(super) struct GEncLayer {
    /// `norm1` and the attention's input projection (queries, keys, values).
    pub(super) qkv: GNormLinear,
    pub(super) out_proj: GLinear,
    /// `norm2` and `linear1`.
    pub(super) l1: GNormLinear,
    pub(super) l2: GLinear,
}

/// One decoder layer on the device.
#[derive(Debug)]
pub(super) struct GDecLayer {
    /// `norm1` and the self-attention's input projection.
    pub(super) qkv: GNormLinear,
    pub(super) out_proj: GLinear,
    /// `norm2` and the cross-attention's query projection (rows `[0, D)` of its input
    /// projection); its keys and values are every layer's at once, [`GWeights::cross_kv`].
    pub(super) cross_q: GNormLinear,
    pub(super) cross_out: GLinear,
    /// `norm3` and `linear1`.
    pub(super) l1: GNormLinear,
    pub(super) l2: GLinear,
}

/// Every weight the forward reads, on the device.
#[derive(Debug)]
pub(super) struct GWeights {
    /// `[P, D]`: `patch_encoder(pre_norm(ctx_token)) + pe[0..P]`, the context tokens' input to
    /// `mid_norm` (candidate-independent, [`context_input`] on the host once).
    pub(super) ctx_pre: wgpu::Buffer,
    pub(super) img: GLinear,
    pub(super) enc_action: GLinear,
    pub(super) enc_pose: GLinear,
    /// `encoder.pre_norm` and `encoder.patch_encoder`.
    pub(super) enc_patch_encoder: GNormLinear,
    pub(super) enc_mid_norm: GNorm,
    pub(super) enc_layers: Vec<GEncLayer>,
    /// `encoder.post_norm` and `encoder.patch_decoder`.
    pub(super) enc_patch_decoder: GNormLinear,
    pub(super) action_encoder: GLinear,
    pub(super) pose_encoder: GLinear,
    pub(super) pre_norm: GNorm,
    pub(super) patch_encoder: GLinear,
    /// `mid_norm` and `patch_decoder`.
    pub(super) patch_decoder: GNormLinear,
    pub(super) mask_actions: wgpu::Buffer,
    pub(super) mask_poses: wgpu::Buffer,
    pub(super) dec_layers: Vec<GDecLayer>,
    /// Every decoder layer's cross-attention key and value projections as one product over
    /// the context: `[L·2D, D]`, layer `l`'s keys at rows `l·2D..`, its values `D` further.
    pub(super) cross_kv: GLinear,
    /// `post_norm` and the two output heads as one product: `pose_decoder`'s rows, then
    /// `action_decoder`'s.
    pub(super) heads: GNormLinear,
}

impl GWeights {
    /// Uploads `w`, the Linear weights in f16 where `half`, each norm folded into the Linear
    /// layer after it where `fold` (the GEMM's [`crate::gpu::gemm::Gemm::folds_norms`]).
    pub(super) fn new(gpu: &Gpu, w: &Weights, half: bool, fold: bool) -> Result<GWeights> {
        let e = &w.encoder;
        let lin = |name: &str, l| GLinear::new(gpu, name, l, half);
        let (layer, rms) = (NormKind::Layer, NormKind::Rms);
        let normed =
            |name: &str, n, l: &weights::Linear| GNormLinear::new(gpu, name, n, l, half, fold);
        Ok(GWeights {
            ctx_pre: gpu.upload("ctx_pre", &context_input(w))?,
            img: lin("encoder.img_encoder", &e.img_encoder)?,
            enc_action: lin("encoder.action_encoder", &e.action_encoder)?,
            enc_pose: lin("encoder.pose_encoder", &e.pose_encoder)?,
            enc_patch_encoder: GNormLinear::with_positions(
                gpu,
                "encoder.patch_encoder",
                (&e.pre_norm, rms),
                &e.patch_encoder,
                Some(history_positions(w)),
                (half, fold),
            )?,
            enc_mid_norm: GNorm::new(gpu, "encoder.mid_norm", &e.mid_norm)?,
            enc_layers: e
                .layers
                .iter()
                .map(|l| {
                    Ok(GEncLayer {
                        qkv: normed("encoder.self_attn", (&l.norm1, layer), &l.self_attn.in_proj)?,
                        out_proj: lin("encoder.self_attn", &l.self_attn.out_proj)?,
                        l1: normed("encoder.linear1", (&l.norm2, layer), &l.linear1)?,
                        l2: lin("encoder.linear2", &l.linear2)?,
                    })
                })
                .collect::<Result<_>>()?,
            enc_patch_decoder: normed(
                "encoder.patch_decoder",
                (&e.post_norm, rms),
                &e.patch_decoder,
            )?,
            action_encoder: lin("action_encoder", &w.action_encoder)?,
            pose_encoder: lin("pose_encoder", &w.pose_encoder)?,
            pre_norm: GNorm::new(gpu, "pre_norm", &w.pre_norm)?,
            patch_encoder: lin("patch_encoder", &w.patch_encoder)?,
            patch_decoder: normed("patch_decoder", (&w.mid_norm, rms), &w.patch_decoder)?,
            mask_actions: gpu.upload("input_mask_actions", &w.input_mask_actions)?,
            mask_poses: gpu.upload("input_mask_poses", &w.input_mask_poses)?,
            dec_layers: w
                .decoder_layers
                .iter()
                .map(|l| {
                    Ok(GDecLayer {
                        qkv: normed("decoder.self_attn", (&l.norm1, layer), &l.self_attn.in_proj)?,
                        out_proj: lin("decoder.self_attn", &l.self_attn.out_proj)?,
                        cross_q: normed(
                            "decoder.multihead_attn",
                            (&l.norm2, layer),
                            &rows_of(&l.cross_attn.in_proj, 0..1),
                        )?,
                        cross_out: lin("decoder.multihead_attn", &l.cross_attn.out_proj)?,
                        l1: normed("decoder.linear1", (&l.norm3, layer), &l.linear1)?,
                        l2: lin("decoder.linear2", &l.linear2)?,
                    })
                })
                .collect::<Result<_>>()?,
            cross_kv: lin("decoder.cross_kv", &cross_kv(w))?,
            heads: normed("output heads", (&w.post_norm, rms), &heads(w))?,
        })
    }
}

/// The positional encoding of the history tokens: rows `P..P + T` of `encoder.pos` (the
/// context tokens take the first `P`).
fn history_positions(w: &Weights) -> &[f32] {
    let (d, p, t) = (w.config.d_model, w.config.pred_len, w.config.history_len);
    &w.encoder.pos[p * d..(p + t) * d]
}

/// Blocks `blocks` (of `in_features` rows each) of `l`'s rows: an attention's input projection
/// is three such blocks, queries, keys, values.
fn rows_of(l: &weights::Linear, blocks: std::ops::Range<usize>) -> weights::Linear {
    let d = l.in_features;
    let rows = blocks.start * d..blocks.end * d;
    weights::Linear {
        weight: l.weight[rows.start * d..rows.end * d].to_vec(),
        bias: l.bias.as_ref().map(|b| b[rows.clone()].to_vec()),
        out_features: rows.len(),
        in_features: d,
    }
}

/// Every decoder layer's cross-attention key and value rows, layer after layer (bias-free
/// layers get a zero bias where another has one).
fn cross_kv(w: &Weights) -> weights::Linear {
    let kv: Vec<weights::Linear> = w
        .decoder_layers
        .iter()
        .map(|l| rows_of(&l.cross_attn.in_proj, 1..3))
        .collect();
    let d = w.config.d_model;
    let any_bias = kv.iter().any(|l| l.bias.is_some());
    weights::Linear {
        weight: kv.iter().flat_map(|l| l.weight.iter().copied()).collect(),
        bias: any_bias.then(|| {
            kv.iter()
                .flat_map(|l| l.bias.clone().unwrap_or_else(|| vec![0.0; 2 * d]))
                .collect()
        }),
        out_features: kv.len() * 2 * d,
        in_features: d,
    }
}

/// The pose head's rows, then the action head's, as one layer (a bias-free head gets a zero
/// bias where the other has one).
fn heads(w: &Weights) -> weights::Linear {
    let (p, a) = (&w.pose_decoder, &w.action_decoder);
    let bias = (p.bias.is_some() || a.bias.is_some()).then(|| {
        let of = |l: &weights::Linear| l.bias.clone().unwrap_or_else(|| vec![0.0; l.out_features]);
        [of(p), of(a)].concat()
    });
    weights::Linear {
        weight: [&p.weight[..], &a.weight[..]].concat(),
        bias,
        out_features: p.out_features + a.out_features,
        in_features: p.in_features,
    }
}

#[cfg(test)]
mod tests {
    //! A folded norm against the CPU's norm then product.

    use super::*;
    use crate::cpu::gemm::{Mat, gemm_nt};
    use crate::cpu::ops::{layer_norm, rms_norm};
    use crate::gpu::gemm::{FoldedNorm, Gemm, GemmOperands, GemmShape, Tile};
    use crate::gpu::kernel::Style;
    use crate::gpu::testing::{gpu_or_skip, random, run, strided};
    use crate::model::ops::Epilogue;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `m` rows of `k` values: unit spread about row means of up to ±`offset`.
    fn rows_about(rng: &mut ChaCha8Rng, m: usize, k: usize, offset: f32) -> Vec<f32> {
        (0..m)
            .flat_map(|_| {
                let mean = rng.random_range(-offset..offset);
                random(rng, k).into_iter().map(move |v| mean + 1.7 * v)
            })
            .collect()
    }

    #[test]
    fn a_folded_norm_gives_the_norm_then_the_product() {
        // The fold computes rstd·((x − s)·W'ᵀ − (μ − s)·c1) + c2 in f32 over terms of the
        // size of (x − s)·γ·W (s: the row's first value) and the correction μ − s times the
        // row sums: the GEMM bound of `gpu::testing` (1e-6·sqrt(K)) over those magnitudes,
        // plus the row statistics' rounding (a few ε, grown by ((μ − s)·rstd)² in the
        // variance) times the result. Row means far from zero (±40 over a spread of 1.7)
        // make a fold without the shift fail it.
        let Some(gpu) = gpu_or_skip("a_folded_norm_gives_the_norm_then_the_product") else {
            return;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for tile in Tile::ALL {
            let mut gemm = Gemm::with_weights(&gpu, Style::Shared, false).unwrap();
            gemm.force_tile(tile);
            for (m, n, k) in [(7, 33, 17), (130, 67, 130), (300, 129, 64)] {
                for (kind, epilogue) in [
                    (NormKind::Layer, Epilogue::Store),
                    (NormKind::Layer, Epilogue::Accumulate),
                    (NormKind::Rms, Epilogue::Gelu),
                ] {
                    let x = rows_about(&mut rng, m, k, 40.0);
                    let norm = weights::Norm {
                        weight: random(&mut rng, k).iter().map(|v| 1.0 + 0.5 * v).collect(),
                        bias: (kind == NormKind::Layer).then(|| random(&mut rng, k)),
                    };
                    let lin = weights::Linear {
                        weight: random(&mut rng, n * k),
                        bias: Some(random(&mut rng, n)),
                        out_features: n,
                        in_features: k,
                    };
                    let mut xn = vec![0f32; m * k];
                    match kind {
                        NormKind::Layer => layer_norm(&x, &norm, &mut xn),
                        NormKind::Rms => {
                            xn.copy_from_slice(&x);
                            rms_norm(&mut xn, k, &norm);
                        }
                    }
                    let y0 = random(&mut rng, m * n);
                    let mut want = y0.clone();
                    let xm = Mat {
                        data: &xn,
                        rows: m,
                        stride: k,
                    };
                    let bias = lin.bias.as_deref();
                    gemm_nt(xm, k, &lin.weight, n, bias, &mut want, n, epilogue);

                    let folded =
                        GNormLinear::new(&gpu, "test", (&norm, kind), &lin, false, true).unwrap();
                    assert!(folded.norm.is_none());
                    let ld = pad4(k);
                    let xb = gpu.upload("x", &strided(&x, m, k, ld, 0)).unwrap();
                    let yb = gpu.upload("y", &y0).unwrap();
                    let shape = GemmShape {
                        norm: Some(FoldedNorm { kind, c1_off: n }),
                        ..GemmShape::packed(m, n, k, n, 0, epilogue)
                    };
                    run(&gpu, |rec| {
                        let ops = GemmOperands {
                            x: &xb,
                            w: &folded.lin.w,
                            bias: folded.lin.b.as_ref(),
                            y: &yb,
                        };
                        gemm.record(rec, ops, &shape).unwrap();
                    });
                    let got = gpu.read(&yb, m * n).unwrap();
                    let tag = format!("{tile:?} {kind:?} {epilogue:?} {m}×{n}×{k}");
                    let mut worst = 0f64;
                    for r in 0..m {
                        let row = &x[r * k..][..k];
                        let mean = row.iter().map(|v| *v as f64).sum::<f64>() / k as f64;
                        let (s, centre) = match kind {
                            NormKind::Layer => (row[0] as f64, mean),
                            NormKind::Rms => (0.0, 0.0),
                        };
                        let spread = row.iter().map(|v| (*v as f64 - centre).powi(2));
                        let rstd = 1.0 / (spread.sum::<f64>() / k as f64).sqrt();
                        for c in 0..n {
                            let i = r * n + c;
                            let w = &lin.weight[c * k..][..k];
                            let terms: f64 = (0..k)
                                .map(|j| {
                                    let gw = (norm.weight[j] * w[j]).abs() as f64;
                                    ((row[j] as f64 - s).abs() + (mean - s).abs()) * gw
                                })
                                .sum();
                            let mut scale = rstd * terms + bias.map_or(0.0, |b| b[c].abs() as f64);
                            if epilogue == Epilogue::Accumulate {
                                scale += y0[i].abs() as f64;
                            }
                            let shifted = ((mean - s) * rstd).powi(2);
                            let tol = 1e-6
                                * ((k as f64).sqrt() * scale
                                    + (1.0 + shifted) * want[i].abs() as f64);
                            let err = (got[i] as f64 - want[i] as f64).abs();
                            assert!(
                                err <= tol,
                                "{tag} ({r}, {c}): gpu {} cpu {} err {err:e} tol {tol:e}",
                                got[i],
                                want[i]
                            );
                            worst = worst.max(err / tol);
                        }
                    }
                    println!("{tag}: worst error {worst:.3} of tolerance");
                }
            }
        }
    }
}
