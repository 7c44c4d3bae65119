//! The model's weights on the device, uploaded once by [`crate::gpu::GpuModel::new`]: every
//! Linear layer with its rows padded to a multiple of 4 (the GEMM reads them as vec4), every
//! norm's scale and shift, the mask tokens, and the candidate-independent context-token input
//! ([`context_input`], computed on the host once).

use crate::error::Result;
use crate::gpu::context::Gpu;
use crate::gpu::gemm::pad4;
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

/// An attention block's input and output projections on the device.
#[derive(Debug)]
pub(super) struct GAttn {
    pub(super) in_proj: GLinear,
    pub(super) out_proj: GLinear,
}

impl GAttn {
    pub(super) fn new(gpu: &Gpu, name: &str, a: &weights::Attention, half: bool) -> Result<GAttn> {
        Ok(GAttn {
            in_proj: GLinear::new(gpu, name, &a.in_proj, half)?,
            out_proj: GLinear::new(gpu, name, &a.out_proj, half)?,
        })
    }
}

/// One encoder layer on the device.
#[derive(Debug)]
pub(super) struct GEncLayer {
    pub(super) attn: GAttn,
    pub(super) l1: GLinear,
    pub(super) l2: GLinear,
    pub(super) n1: GNorm,
    pub(super) n2: GNorm,
}

/// One decoder layer on the device.
#[derive(Debug)]
pub(super) struct GDecLayer {
    pub(super) self_attn: GAttn,
    /// The cross-attention's query projection (rows `[0, D)` of its input projection); its
    /// keys and values are every layer's at once, [`GWeights::cross_kv`].
    pub(super) cross_q: GLinear,
    pub(super) cross_out: GLinear,
    pub(super) l1: GLinear,
    pub(super) l2: GLinear,
    pub(super) n1: GNorm,
    pub(super) n2: GNorm,
    pub(super) n3: GNorm,
}

/// Every weight the forward reads, on the device.
#[derive(Debug)]
pub(super) struct GWeights {
    /// `[P, D]`: `patch_encoder(pre_norm(ctx_token)) + pe[0..P]`, the context tokens' input to
    /// `mid_norm` (candidate-independent, [`context_input`] on the host once).
    pub(super) ctx_pre: wgpu::Buffer,
    pub(super) pos: wgpu::Buffer,
    pub(super) img: GLinear,
    pub(super) enc_action: GLinear,
    pub(super) enc_pose: GLinear,
    pub(super) enc_pre_norm: GNorm,
    pub(super) enc_patch_encoder: GLinear,
    pub(super) enc_mid_norm: GNorm,
    pub(super) enc_layers: Vec<GEncLayer>,
    pub(super) enc_post_norm: GNorm,
    pub(super) enc_patch_decoder: GLinear,
    pub(super) action_encoder: GLinear,
    pub(super) pose_encoder: GLinear,
    pub(super) pre_norm: GNorm,
    pub(super) patch_encoder: GLinear,
    pub(super) patch_decoder: GLinear,
    pub(super) mid_norm: GNorm,
    pub(super) post_norm: GNorm,
    pub(super) mask_actions: wgpu::Buffer,
    pub(super) mask_poses: wgpu::Buffer,
    pub(super) dec_layers: Vec<GDecLayer>,
    /// Every decoder layer's cross-attention key and value projections as one product over
    /// the context: `[L·2D, D]`, layer `l`'s keys at rows `l·2D..`, its values `D` further.
    pub(super) cross_kv: GLinear,
    pub(super) pose_decoder: GLinear,
    pub(super) action_decoder: GLinear,
}

impl GWeights {
    /// Uploads `w`, the Linear weights in f16 where `half`.
    pub(super) fn new(gpu: &Gpu, w: &Weights, half: bool) -> Result<GWeights> {
        let e = &w.encoder;
        let lin = |name: &str, l| GLinear::new(gpu, name, l, half);
        let norm = |name: &str, n| GNorm::new(gpu, name, n);
        Ok(GWeights {
            ctx_pre: gpu.upload("ctx_pre", &context_input(w))?,
            pos: gpu.upload("encoder.pos", &e.pos)?,
            img: lin("encoder.img_encoder", &e.img_encoder)?,
            enc_action: lin("encoder.action_encoder", &e.action_encoder)?,
            enc_pose: lin("encoder.pose_encoder", &e.pose_encoder)?,
            enc_pre_norm: norm("encoder.pre_norm", &e.pre_norm)?,
            enc_patch_encoder: lin("encoder.patch_encoder", &e.patch_encoder)?,
            enc_mid_norm: norm("encoder.mid_norm", &e.mid_norm)?,
            enc_layers: e
                .layers
                .iter()
                .map(|l| {
                    Ok(GEncLayer {
                        attn: GAttn::new(gpu, "encoder.self_attn", &l.self_attn, half)?,
                        l1: lin("encoder.linear1", &l.linear1)?,
                        l2: lin("encoder.linear2", &l.linear2)?,
                        n1: norm("encoder.norm1", &l.norm1)?,
                        n2: norm("encoder.norm2", &l.norm2)?,
                    })
                })
                .collect::<Result<_>>()?,
            enc_post_norm: norm("encoder.post_norm", &e.post_norm)?,
            enc_patch_decoder: lin("encoder.patch_decoder", &e.patch_decoder)?,
            action_encoder: lin("action_encoder", &w.action_encoder)?,
            pose_encoder: lin("pose_encoder", &w.pose_encoder)?,
            pre_norm: norm("pre_norm", &w.pre_norm)?,
            patch_encoder: lin("patch_encoder", &w.patch_encoder)?,
            patch_decoder: lin("patch_decoder", &w.patch_decoder)?,
            mid_norm: norm("mid_norm", &w.mid_norm)?,
            post_norm: norm("post_norm", &w.post_norm)?,
            mask_actions: gpu.upload("input_mask_actions", &w.input_mask_actions)?,
            mask_poses: gpu.upload("input_mask_poses", &w.input_mask_poses)?,
            dec_layers: w
                .decoder_layers
                .iter()
                .map(|l| {
                    Ok(GDecLayer {
                        self_attn: GAttn::new(gpu, "decoder.self_attn", &l.self_attn, half)?,
                        cross_q: GLinear::new(
                            gpu,
                            "decoder.multihead_attn",
                            &rows_of(&l.cross_attn.in_proj, 0..1),
                            half,
                        )?,
                        cross_out: lin("decoder.multihead_attn", &l.cross_attn.out_proj)?,
                        l1: lin("decoder.linear1", &l.linear1)?,
                        l2: lin("decoder.linear2", &l.linear2)?,
                        n1: norm("decoder.norm1", &l.norm1)?,
                        n2: norm("decoder.norm2", &l.norm2)?,
                        n3: norm("decoder.norm3", &l.norm3)?,
                    })
                })
                .collect::<Result<_>>()?,
            cross_kv: lin("decoder.cross_kv", &cross_kv(w))?,
            pose_decoder: lin("pose_decoder", &w.pose_decoder)?,
            action_decoder: lin("action_decoder", &w.action_decoder)?,
        })
    }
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
