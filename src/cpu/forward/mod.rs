//! The VertiFormer forward on the CPU (SPEC §3–4), split into **encode** (history → context) and
//! **decode** (context + futures → predictions) so a planner encodes once and decodes for many
//! candidates.
//!
//! A batch runs in **candidate blocks** sized so that a block's activations stay in the cache
//! (a batch-1000 layer's buffers are tens of MB, and streaming them from memory between
//! operations cost as much as the products): the threads take blocks, and within a block the
//! rows of all its candidates go through each Linear as one GEMM; attention runs per candidate
//! and head. A batch too small to split runs as one block with the threads inside each GEMM.
//!
//! Here: the model, its public calls and the products every layer shares; `encoder` and
//! `decoder` hold the two stacks, `batch` the context and the candidate blocks, `scratch` the
//! per-thread buffers.

mod batch;
mod decoder;
mod encoder;
mod scratch;

use std::sync::Arc;

pub use batch::Context;
use batch::{
    Spare, blocks, for_each_block, split_blocks, sub_futures, sub_history, zeroed_prediction,
};
use scratch::Scratch;

use crate::cpu::gemm::{Mat, gemm_nt, gemm_nt_bf16, gemm_nt_prepacked, packs};
use crate::cpu::ops::{layer_norm, rms_norm};
use crate::cpu::packed_weights::{Bf16Weights, F32Panels};
use crate::error::{Error, Result};
use crate::model::io::{Futures, History, Prediction};
use crate::model::ops::{Epilogue, context_input};
use crate::model::precision::Precision;
use crate::model::weights::{Attention, Linear, Norm, Weights};

/// Intermediates of one forward, recorded on request for parity tests against the reference.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// `[B, P+T, D]`: the encoder stack's input (after positional encoding and `mid_norm`).
    pub transformer_in: Vec<f32>,
    /// `[B, P, D]`: the encoder stack's output for the context tokens.
    pub transformer_out_ctx: Vec<f32>,
    /// `[B, P, D]`: the decoder input after `patch_encoder`.
    pub query: Vec<f32>,
    /// `[B, P, D]`: the decoder stack's output, before `mid_norm`.
    pub decoder_out: Vec<f32>,
}

/// The CPU implementation of the model over shared weights.
#[derive(Debug, Clone)]
pub struct CpuModel {
    w: Arc<Weights>,
    /// `[P, D]`: the context tokens after `pre_norm`, `patch_encoder`, positional encoding
    /// ([`context_input`]) and `mid_norm`: the same for every candidate, so computed once here.
    ctx_in: Vec<f32>,
    /// The bf16 products (empty in f32).
    bf16: Bf16Weights,
    /// The f32 products' packed weights, made on first use.
    f32_panels: F32Panels,
    precision: Precision,
    /// Buffers of dropped contexts (shared by this model's clones).
    spare: Arc<Spare>,
}

impl CpuModel {
    /// Prepares the model in f32 (precomputes the candidate-independent context-token input).
    pub fn new(w: Arc<Weights>) -> Self {
        let mut ctx_in = context_input(&w);
        rms_norm(&mut ctx_in, w.config.d_model, &w.encoder.mid_norm);
        // The keys are addresses inside the weights, which sit behind the Arc and never move.
        let f32_panels = F32Panels::of(&w);
        CpuModel {
            w,
            ctx_in,
            bf16: Bf16Weights::default(),
            f32_panels,
            precision: Precision::F32,
            spare: Arc::default(),
        }
    }

    /// Prepares the model in `precision`; bf16 packs the large products' weights in bf16,
    /// and needs a CPU with AVX512-BF16 (an error naming `--precision` elsewhere).
    pub fn with_precision(w: Arc<Weights>, precision: Precision) -> Result<Self> {
        if precision == Precision::F16 {
            return Err(Error::input(
                "--precision",
                "f16 runs on the GPU backend (--backend gpu); the CPU runs f32 or bf16",
            ));
        }
        let mut m = CpuModel::new(w);
        if precision == Precision::Bf16 {
            // The keys are addresses inside `m.w`, which the model holds (and never moves:
            // it is behind the Arc) for as long as the table.
            m.bf16 = Bf16Weights::of(&m.w).ok_or_else(|| {
                Error::input(
                    "--precision",
                    format!(
                        "bf16 needs a CPU with AVX512-BF16 running the avx512 kernels; this \
                         one runs {} kernels (CPU features: {}); use --precision f32",
                        crate::cpu::Isa::detected(),
                        crate::cpu::Isa::feature_list()
                    ),
                )
            })?;
            m.precision = precision;
        }
        Ok(m)
    }

    /// The arithmetic of the products.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The weights this model runs.
    pub fn weights(&self) -> &Arc<Weights> {
        &self.w
    }

    /// Encodes a batch of histories into context tokens.
    pub fn encode(&self, h: &History<'_>) -> Result<Context> {
        h.validate(&self.w.config)?;
        let cfg = self.w.config;
        let mut ctx = self.empty_context(h.batch);
        let floats = self.encoder_tokens() * Scratch::floats_per_row(3, &cfg);
        crate::cpu::on_pool(|| {
            let blocks = blocks(h.batch, floats, self.encoder_tokens());
            let parts = ctx.split_mut(&blocks);
            let items: Vec<_> = blocks.iter().zip(parts).collect();
            for_each_block(items, |(r, out)| {
                self.encode_traced(&sub_history(h, r), out, None)
            });
        });
        Ok(ctx)
    }

    /// Decodes `batch` candidates against a context of batch 1 (broadcast) or `batch`.
    pub fn decode(&self, ctx: &Context, f: &Futures<'_>, batch: usize) -> Result<Prediction> {
        let cfg = self.w.config;
        f.validate_decode(&cfg, ctx.batch(), batch)?;
        let mut pred = zeroed_prediction(batch, cfg.pred_len);
        let floats = cfg.pred_len * Scratch::floats_per_row(2, &cfg);
        crate::cpu::on_pool(|| {
            let blocks = blocks(batch, floats, cfg.pred_len);
            let poses = split_blocks(&mut pred.poses, batch, &blocks);
            let actions = split_blocks(&mut pred.actions, batch, &blocks);
            let items: Vec<_> = blocks.iter().zip(poses).zip(actions).collect();
            for_each_block(items, |((r, poses), actions)| {
                let fr = sub_futures(f, batch, r);
                self.decode_traced(&ctx.memories(r), &fr, r.len(), (poses, actions), None);
            });
        });
        Ok(pred)
    }

    /// Encode and decode in one call (the context is per candidate).
    pub fn forward(&self, h: &History<'_>, f: &Futures<'_>) -> Result<Prediction> {
        let ctx = self.encode(h)?;
        self.decode(&ctx, f, h.batch)
    }

    /// [`CpuModel::forward`] that also records the intermediates (inputs must be valid).
    pub fn forward_traced(
        &self,
        h: &History<'_>,
        f: &Futures<'_>,
    ) -> Result<(Context, Prediction, Trace)> {
        h.validate(&self.w.config)?;
        f.validate(&self.w.config, h.batch)?;
        let mut trace = Trace::default();
        let mut ctx = self.empty_context(h.batch);
        let whole = 0..h.batch;
        let out = ctx.split_mut(std::slice::from_ref(&whole)).remove(0);
        self.encode_traced(h, out, Some(&mut trace));
        let mut pred = zeroed_prediction(h.batch, self.w.config.pred_len);
        let out = (&mut pred.poses[..], &mut pred.actions[..]);
        let memories = ctx.memories(&whole);
        self.decode_traced(&memories, f, h.batch, out, Some(&mut trace));
        Ok((ctx, pred, trace))
    }

    /// A context for `batch` candidates, its buffer reused from a dropped one where possible.
    fn empty_context(&self, batch: usize) -> Context {
        let cfg = self.w.config;
        let layers = self.w.decoder_layers.len();
        Context::reusing(&self.spare, batch, cfg.pred_len, cfg.d_model, layers)
    }
}

impl CpuModel {
    /// A [`Linear`] applied to the rows of `x` (contiguous, width `in_features`) into rows of
    /// width `ldy` of `y`.
    fn linear(
        &self,
        x: &[f32],
        rows: usize,
        l: &Linear,
        y: &mut [f32],
        ldy: usize,
        epilogue: Epilogue,
    ) {
        let xm = Mat {
            data: x,
            rows,
            stride: l.in_features,
        };
        let (k, n) = (l.in_features, l.out_features);
        self.gemm(xm, k, &l.weight, n, l.bias.as_deref(), y, ldy, epilogue);
    }

    /// `y = epilogue(x·wᵀ + bias)` over `w` (`n` rows of `k`): the bf16 product where the
    /// model runs bf16 and prepared this `w`, else f32 (over `w` packed once where the packed
    /// kernel runs it).
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        &self,
        x: Mat<'_>,
        k: usize,
        w: &[f32],
        n: usize,
        bias: Option<&[f32]>,
        y: &mut [f32],
        ldy: usize,
        epilogue: Epilogue,
    ) {
        if let Some(packed) = self.bf16.get(w, n, k) {
            return gemm_nt_bf16(x, packed, bias, y, ldy, epilogue);
        }
        // Only a product that runs the packed kernel packs W (batch-1 ones never do).
        if packs(x.rows, n, k)
            && let Some(packed) = self.f32_panels.get(w, n, k)
        {
            return gemm_nt_prepacked(x, w, packed, bias, y, ldy, epilogue);
        }
        gemm_nt(x, k, w, n, bias, y, ldy, epilogue)
    }

    /// `x += linear2(GELU(linear1(LN(x))))` over `rows` rows.
    fn feed_forward(
        &self,
        s: &mut Scratch,
        x: &mut [f32],
        rows: usize,
        (l1, l2): (&Linear, &Linear),
        norm: &Norm,
    ) {
        let d = l2.out_features;
        let h = &mut s.norm[..rows * d];
        layer_norm(&x[..rows * d], norm, h);
        self.linear(h, rows, l1, &mut s.ff, l1.out_features, Epilogue::Gelu);
        self.linear(&s.ff, rows, l2, x, d, Epilogue::Accumulate);
    }

    /// Keys and values `[rows, 2D]` of an attention's input (rows `D..3D` of `in_proj`).
    fn kv_projection(&self, x: &[f32], rows: usize, a: &Attention, out: &mut [f32]) {
        self.projection(x, rows, a, 1..3, out);
    }

    /// Queries `[rows, D]` of an attention's input (rows `0..D` of `in_proj`).
    fn q_projection(&self, x: &[f32], rows: usize, a: &Attention, out: &mut [f32]) {
        self.projection(x, rows, a, 0..1, out);
    }

    /// The parts `parts` (in `D`-row units: 0 queries, 1 keys, 2 values) of `in_proj` applied
    /// to `rows` rows of `x`, into rows as wide as those parts.
    fn projection(
        &self,
        x: &[f32],
        rows: usize,
        a: &Attention,
        parts: std::ops::Range<usize>,
        out: &mut [f32],
    ) {
        let d = a.out_proj.out_features;
        let (from, n) = (parts.start * d, parts.len() * d);
        let bias = a.in_proj.bias.as_deref().map(|b| &b[from..from + n]);
        let xm = Mat {
            data: x,
            rows,
            stride: d,
        };
        let w = &a.in_proj.weight[from * d..(from + n) * d];
        self.gemm(xm, d, w, n, bias, out, n, Epilogue::Store);
    }
}
