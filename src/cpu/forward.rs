//! The VertiFormer forward on the CPU (SPEC §3–4), split into **encode** (history → context) and
//! **decode** (context + futures → predictions) so a planner encodes once and decodes for many
//! candidates.
//!
//! A batch runs in **candidate blocks** sized so that a block's activations stay in the cache
//! (a batch-1000 layer's buffers are tens of MB, and streaming them from memory between
//! operations cost as much as the products): the threads take blocks, and within a block the
//! rows of all its candidates go through each Linear as one GEMM; attention runs per candidate
//! and head. A batch too small to split runs as one block with the threads inside each GEMM.

use std::cell::Cell;
use std::ops::Range;
use std::sync::Arc;

use rayon::prelude::*;

use crate::cpu::bf16::Bf16Weights;
use crate::cpu::gemm::{Mat, gemm_nt, gemm_nt_bf16};
use crate::cpu::ops::{AttnShape, Layout, Rows, attention, layer_norm, rms_norm};
use crate::error::{Error, Result};
use crate::model::io::{Futures, History, Prediction};
use crate::model::ops::{Epilogue, context_input};
use crate::model::precision::Precision;
use crate::model::weights::{Attention, DecoderLayer, EncoderLayer, Linear, Norm, Weights};

/// The encoder's output for a batch of histories, ready for any number of decodes.
///
/// A context of batch 1 is broadcast by [`CpuModel::decode`] to any batch without copying.
#[derive(Debug, Clone)]
pub struct Context {
    batch: usize,
    /// `[B, P, D]`: the encoder output after its `patch_decoder` (reference: `encoder.encode`).
    encoded: Vec<f32>,
    /// `[B, P, D]`: the decoder memory `patch_encoder(encoded)` (reference: `context`).
    memory: Vec<f32>,
    /// Per decoder layer, `[B·P, 2D]`: the cross-attention keys and values of the memory, which
    /// depend on the context only and so are computed once per encode.
    cross_kv: Vec<Vec<f32>>,
}

impl Context {
    /// A zeroed context for `batch` candidates of `p` tokens of width `d`, `layers` decoder
    /// layers.
    fn zeroed(batch: usize, p: usize, d: usize, layers: usize) -> Self {
        let rows = batch * p;
        Context {
            batch,
            encoded: vec![0.0; rows * d],
            memory: vec![0.0; rows * d],
            cross_kv: vec![vec![0.0; rows * 2 * d]; layers],
        }
    }

    /// The context's buffers cut into the candidate blocks `blocks` (consecutive from 0).
    fn split_mut(&mut self, blocks: &[Range<usize>]) -> Vec<ContextMut<'_>> {
        let batch = self.batch;
        let mut encoded = split_blocks(&mut self.encoded, batch, blocks).into_iter();
        let mut memory = split_blocks(&mut self.memory, batch, blocks).into_iter();
        let mut kv: Vec<_> = self
            .cross_kv
            .iter_mut()
            .map(|l| split_blocks(l, batch, blocks).into_iter())
            .collect();
        blocks
            .iter()
            .map(|_| ContextMut {
                encoded: encoded.next().expect("one part per block"),
                memory: memory.next().expect("one part per block"),
                cross_kv: kv
                    .iter_mut()
                    .map(|l| l.next().expect("one part per block"))
                    .collect(),
            })
            .collect()
    }

    /// Each decoder layer's memory for the candidates `r` of a decode (all of a shared context).
    fn memories(&self, r: &Range<usize>) -> Vec<Memory<'_>> {
        let shared = self.batch == 1;
        self.cross_kv
            .iter()
            .map(|kv| {
                let per = kv.len() / self.batch;
                Memory {
                    kv: if shared {
                        kv
                    } else {
                        &kv[r.start * per..r.end * per]
                    },
                    shared,
                }
            })
            .collect()
    }

    /// Number of candidates the context was encoded for.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// `[B, P, D]` encoder output (before the top-level `patch_encoder`).
    pub fn encoded(&self) -> &[f32] {
        &self.encoded
    }

    /// `[B, P, D]` decoder memory.
    pub fn memory(&self) -> &[f32] {
        &self.memory
    }
}

/// One candidate block's part of a [`Context`] being encoded.
struct ContextMut<'a> {
    encoded: &'a mut [f32],
    memory: &'a mut [f32],
    cross_kv: Vec<&'a mut [f32]>,
}

/// Activation floats a candidate block aims at (4 MiB: a block's buffers stay in L2 and L3
/// between the operations of a layer).
const BLOCK_FLOATS: usize = 1 << 20;

/// The candidate blocks of a batch whose candidates each need `floats` floats of activations:
/// as many as [`BLOCK_FLOATS`] asks for, at least one per thread, of near-equal sizes.
fn blocks(batch: usize, floats: usize) -> Vec<Range<usize>> {
    let per = (BLOCK_FLOATS / floats.max(1)).max(1);
    let n = batch
        .div_ceil(per)
        .max(crate::cpu::threads().min(batch))
        .max(1);
    (0..n).map(|i| i * batch / n..(i + 1) * batch / n).collect()
}

/// A candidate-major buffer of `batch` candidates cut into the parts of the consecutive
/// candidate blocks `blocks`.
fn split_blocks<'a>(v: &'a mut [f32], batch: usize, blocks: &[Range<usize>]) -> Vec<&'a mut [f32]> {
    let per = v.len() / batch.max(1);
    let mut rest = v;
    blocks
        .iter()
        .map(|r| {
            let (part, tail) = std::mem::take(&mut rest).split_at_mut(r.len() * per);
            rest = tail;
            part
        })
        .collect()
}

/// Runs `f` on every item: on this thread when there is one (its kernels then use the
/// threads), else spread over the threads (one block each at a time).
fn for_each_block<T: Send>(items: Vec<T>, f: impl Fn(T) + Sync + Send) {
    if items.len() == 1 {
        items.into_iter().for_each(f);
    } else {
        items.into_par_iter().for_each(f);
    }
}

/// A zeroed prediction for `batch` candidates of `p` steps.
fn zeroed_prediction(batch: usize, p: usize) -> Prediction {
    Prediction {
        batch,
        poses: vec![0.0; batch * p * 6],
        actions: vec![0.0; batch * p * 2],
    }
}

/// The candidates `r` of a history.
fn sub_history<'a>(h: &History<'a>, r: &Range<usize>) -> History<'a> {
    let per = |v: &'a [f32]| {
        let n = v.len() / h.batch;
        &v[r.start * n..r.end * n]
    };
    History {
        batch: r.len(),
        patches: per(h.patches),
        actions: per(h.actions),
        poses: per(h.poses),
    }
}

/// The candidates `r` of a batch's futures.
fn sub_futures<'a>(f: &Futures<'a>, batch: usize, r: &Range<usize>) -> Futures<'a> {
    let per = |v: &'a [f32]| {
        let n = v.len() / batch;
        &v[r.start * n..r.end * n]
    };
    Futures {
        actions: f.actions.map(per),
        poses: f.poses.map(per),
    }
}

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
    precision: Precision,
}

impl CpuModel {
    /// Prepares the model in f32 (precomputes the candidate-independent context-token input).
    pub fn new(w: Arc<Weights>) -> Self {
        let mut ctx_in = context_input(&w);
        rms_norm(&mut ctx_in, w.config.d_model, &w.encoder.mid_norm);
        CpuModel {
            w,
            ctx_in,
            bf16: Bf16Weights::default(),
            precision: Precision::F32,
        }
    }

    /// Prepares the model in `precision`; bf16 packs the large products' weights in bf16,
    /// and needs a CPU with AVX512-BF16 (an error naming `--precision` elsewhere).
    pub fn with_precision(w: Arc<Weights>, precision: Precision) -> Result<Self> {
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
        let blocks = blocks(h.batch, floats);
        let parts = ctx.split_mut(&blocks);
        let items: Vec<_> = blocks.iter().zip(parts).collect();
        for_each_block(items, |(r, out)| {
            self.encode_traced(&sub_history(h, r), out, None)
        });
        Ok(ctx)
    }

    /// Decodes `batch` candidates against a context of batch 1 (broadcast) or `batch`.
    pub fn decode(&self, ctx: &Context, f: &Futures<'_>, batch: usize) -> Result<Prediction> {
        let cfg = self.w.config;
        f.validate_decode(&cfg, ctx.batch, batch)?;
        let mut pred = zeroed_prediction(batch, cfg.pred_len);
        let floats = cfg.pred_len * Scratch::floats_per_row(2, &cfg);
        let blocks = blocks(batch, floats);
        let poses = split_blocks(&mut pred.poses, batch, &blocks);
        let actions = split_blocks(&mut pred.actions, batch, &blocks);
        let items: Vec<_> = blocks.iter().zip(poses).zip(actions).collect();
        for_each_block(items, |((r, poses), actions)| {
            let fr = sub_futures(f, batch, r);
            self.decode_traced(&ctx.memories(r), &fr, r.len(), (poses, actions), None);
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

    /// A zeroed context for `batch` candidates.
    fn empty_context(&self, batch: usize) -> Context {
        let cfg = self.w.config;
        let layers = self.w.decoder_layers.len();
        Context::zeroed(batch, cfg.pred_len, cfg.d_model, layers)
    }

    /// The encoder (SPEC §3) for one block of candidates: embed the history, run the stack over
    /// `[context; history]` tokens, then derive the decoder's memory from the context tokens.
    fn encode_traced(&self, h: &History<'_>, out: ContextMut<'_>, trace: Option<&mut Trace>) {
        with_scratch(|s| self.encode_block(h, out, trace, s));
    }

    fn encode_block(
        &self,
        h: &History<'_>,
        out: ContextMut<'_>,
        mut trace: Option<&mut Trace>,
        s: &mut Scratch,
    ) {
        let cfg = self.w.config;
        let (b, n) = (h.batch, cfg.pred_len + cfg.history_len);
        s.size(b * n, 3, &cfg);
        let mut x = std::mem::take(&mut s.stream);
        self.encoder_input(h, &mut x, s);
        if let Some(tr) = trace.as_mut() {
            tr.transformer_in = x.clone();
        }
        let layers = &self.w.encoder.layers;
        let (last, body) = match layers.split_last() {
            Some((last, body)) => (Some(last), body),
            None => (None, &layers[..]),
        };
        for l in body {
            self.encoder_layer(&mut x, b, l, s);
        }
        // Context rows only from here on.
        let mut xc = std::mem::take(&mut s.context_rows);
        gather_rows(&x, cfg.d_model, n, 0..cfg.pred_len, &mut xc);
        if let Some(l) = last {
            self.last_encoder_layer(&x, &mut xc, b, l, s);
        }
        if let Some(tr) = trace.as_mut() {
            tr.transformer_out_ctx = xc.clone();
        }
        self.context(&mut xc, b, out);
        s.stream = x;
        s.context_rows = xc;
    }

    /// `x` (`[B, P+T, D]`): per candidate the shared context tokens, then the history's token
    /// embeddings `[pa | aa | po]` after `pre_norm`, `patch_encoder`, positional encoding and
    /// `mid_norm`.
    fn encoder_input(&self, h: &History<'_>, x: &mut [f32], s: &mut Scratch) {
        let e = &self.w.encoder;
        let (d, p, t) = (
            self.w.config.d_model,
            self.w.config.pred_len,
            self.w.config.history_len,
        );
        let hist_rows = h.batch * t;
        let emb = &mut s.norm[..hist_rows * d];
        let embeddings = [
            (h.patches, &e.img_encoder, 0),
            (h.actions, &e.action_encoder, d / 2),
            (h.poses, &e.pose_encoder, 3 * d / 4),
        ];
        for (input, encoder, col) in embeddings {
            self.linear(
                input,
                hist_rows,
                encoder,
                &mut emb[col..],
                d,
                Epilogue::Store,
            );
        }
        rms_norm(emb, d, &e.pre_norm);
        let tok = &mut s.att[..hist_rows * d];
        self.linear(emb, hist_rows, &e.patch_encoder, tok, d, Epilogue::Store);
        for (i, row) in tok.chunks_mut(d).enumerate() {
            let pe = &e.pos[(p + i % t) * d..(p + i % t + 1) * d];
            row.iter_mut().zip(pe).for_each(|(x, pe)| *x += pe);
        }
        rms_norm(tok, d, &e.mid_norm);

        // Sequence [context tokens; history tokens] per candidate.
        for (bi, seq) in x.chunks_mut((p + t) * d).enumerate() {
            seq[..p * d].copy_from_slice(&self.ctx_in);
            seq[p * d..].copy_from_slice(&tok[bi * t * d..(bi + 1) * t * d]);
        }
    }

    /// One encoder layer over all `B·(P+T)` rows of `x` (candidate-major), in place.
    fn encoder_layer(&self, x: &mut [f32], batch: usize, l: &EncoderLayer, s: &mut Scratch) {
        let (d, n) = (self.w.config.d_model, self.encoder_tokens());
        let rows = batch * n;
        let qkv = &mut s.proj;
        layer_norm(x, &l.norm1, &mut s.norm);
        let in_proj = &l.self_attn.in_proj;
        self.linear(&s.norm, rows, in_proj, qkv, 3 * d, Epilogue::Store);
        let r = |offset| Rows::candidate_major(qkv, 3 * d, offset, n);
        let seq = Layout::CandidateMajor { per: n };
        attention(
            self.encoder_shape(),
            seq,
            0,
            r(0),
            r(d),
            r(2 * d),
            &mut s.att,
        );
        let out_proj = &l.self_attn.out_proj;
        self.linear(&s.att, rows, out_proj, x, d, Epilogue::Accumulate);
        self.feed_forward(s, x, rows, (&l.linear1, &l.linear2), &l.norm2);
    }

    /// The last encoder layer: keys and values over all tokens of `x`; queries, residual and
    /// feed-forward for the `P` context tokens `xc` only (nothing downstream reads the history
    /// tokens).
    fn last_encoder_layer(
        &self,
        x: &[f32],
        xc: &mut [f32],
        batch: usize,
        l: &EncoderLayer,
        s: &mut Scratch,
    ) {
        let (d, p, n) = (
            self.w.config.d_model,
            self.w.config.pred_len,
            self.encoder_tokens(),
        );
        let (rows, crows) = (batch * n, batch * p);
        layer_norm(x, &l.norm1, &mut s.norm);
        let kv = &mut s.proj[..rows * 2 * d];
        self.kv_projection(&s.norm, rows, &l.self_attn, kv);
        let mut hq = std::mem::take(&mut s.gather);
        gather_rows(&s.norm, d, n, 0..p, &mut hq);
        let q = &mut s.q[..crows * d];
        self.q_projection(&hq, crows, &l.self_attn, q);
        s.gather = hq;
        let qr = Rows::candidate_major(q, d, 0, p);
        let kr = |offset| Rows::candidate_major(kv, 2 * d, offset, n);
        let ctx_only = Layout::CandidateMajor { per: p };
        let att = &mut s.att[..crows * d];
        attention(self.encoder_shape(), ctx_only, 0, qr, kr(0), kr(d), att);
        let out_proj = &l.self_attn.out_proj;
        self.linear(&s.att, crows, out_proj, xc, d, Epilogue::Accumulate);
        self.feed_forward(s, xc, crows, (&l.linear1, &l.linear2), &l.norm2);
    }

    /// The context of the encoder stack's output `xc` (`[B, P, D]`, normalised in place) into
    /// `out`: `post_norm` and `patch_decoder` (encoded), `patch_encoder` (memory), and each
    /// decoder layer's cross-attention keys and values of the memory.
    fn context(&self, xc: &mut [f32], batch: usize, out: ContextMut<'_>) {
        let w = &*self.w;
        let d = w.config.d_model;
        let crows = batch * w.config.pred_len;
        rms_norm(xc, d, &w.encoder.post_norm);
        let patch_decoder = &w.encoder.patch_decoder;
        self.linear(xc, crows, patch_decoder, out.encoded, d, Epilogue::Store);
        let patch_encoder = &w.patch_encoder;
        self.linear(
            out.encoded,
            crows,
            patch_encoder,
            out.memory,
            d,
            Epilogue::Store,
        );
        for (l, kv) in w.decoder_layers.iter().zip(out.cross_kv) {
            self.kv_projection(out.memory, crows, &l.cross_attn, kv);
        }
    }

    /// Tokens per candidate in the encoder: `P` context tokens, then `T` history tokens.
    fn encoder_tokens(&self) -> usize {
        self.w.config.pred_len + self.w.config.history_len
    }

    /// The encoder's full (non-causal) self-attention over `P+T` tokens.
    fn encoder_shape(&self) -> AttnShape {
        AttnShape {
            keys: self.encoder_tokens(),
            d_model: self.w.config.d_model,
            heads: self.w.config.nhead,
            causal: false,
        }
    }

    /// The decoder (SPEC §4). Rows are **token-major** (row `i·N + b` is token `i` of candidate
    /// `b`), so the tokens that need work form contiguous row ranges: with causal masks, token 0
    /// attends to key 0 alone (its output is value 0 exactly), so neither attention computes
    /// queries for it, and with a shared context its cross-attention output is one vector for
    /// all candidates.
    fn decode_traced(
        &self,
        memories: &[Memory<'_>],
        f: &Futures<'_>,
        batch: usize,
        out: (&mut [f32], &mut [f32]),
        trace: Option<&mut Trace>,
    ) {
        with_scratch(|s| self.decode_block(memories, f, batch, out, trace, s));
    }

    fn decode_block(
        &self,
        memories: &[Memory<'_>],
        f: &Futures<'_>,
        batch: usize,
        out: (&mut [f32], &mut [f32]),
        mut trace: Option<&mut Trace>,
        s: &mut Scratch,
    ) {
        let cfg = self.w.config;
        let (d, p) = (cfg.d_model, cfg.pred_len);
        s.size(batch * p, 2, &cfg);
        let mut x = std::mem::take(&mut s.stream);
        self.decoder_query(f, batch, &mut x, s);
        if let Some(tr) = trace.as_mut() {
            tr.query = to_candidate_major(&x, batch, p, d);
        }
        for (l, memory) in self.w.decoder_layers.iter().zip(memories) {
            self.decoder_layer(&mut x, batch, l, *memory, s);
        }
        if let Some(tr) = trace.as_mut() {
            tr.decoder_out = to_candidate_major(&x, batch, p, d);
        }
        self.heads(&mut x, batch, &mut s.norm, out);
        s.stream = x;
    }

    /// `[P, B, D]` (token-major): `patch_encoder` of the query halves `[actions | poses]`, each
    /// `pre_norm(encoder(future))` or the mask token where that future is unknown.
    fn decoder_query(&self, f: &Futures<'_>, batch: usize, x: &mut [f32], s: &mut Scratch) {
        let w = &*self.w;
        let (d, p) = (w.config.d_model, w.config.pred_len);
        let rows = batch * p;
        let qcat = &mut s.norm[..rows * d];
        let halves = [
            (f.actions, &w.action_encoder, &w.input_mask_actions, 0),
            (f.poses, &w.pose_encoder, &w.input_mask_poses, d / 2),
        ];
        for (future, enc, mask, col) in halves {
            let width = enc.in_features;
            match future {
                Some(values) => {
                    for i in 0..p {
                        let x = Mat {
                            data: &values[i * width..],
                            rows: batch,
                            stride: p * width,
                        };
                        let y = &mut qcat[i * batch * d + col..];
                        self.gemm(x, width, &enc.weight, d / 2, None, y, d, Epilogue::Store);
                    }
                    rms_norm(&mut qcat[col..], d, &w.pre_norm);
                }
                None => {
                    for (r, row) in qcat.chunks_mut(d).enumerate() {
                        let i = r / batch;
                        row[col..col + d / 2].copy_from_slice(&mask[i * d / 2..(i + 1) * d / 2]);
                    }
                }
            }
        }
        self.linear(qcat, rows, &w.patch_encoder, x, d, Epilogue::Store);
    }

    /// One decoder layer over the token-major rows `x`, in place: causal self-attention,
    /// causal cross-attention to the memory, feed-forward.
    fn decoder_layer(
        &self,
        x: &mut [f32],
        batch: usize,
        l: &DecoderLayer,
        memory: Memory<'_>,
        s: &mut Scratch,
    ) {
        let d = self.w.config.d_model;
        let rows = batch * self.w.config.pred_len;
        let later = batch..rows; // rows of tokens 1..P
        let layout = Layout::TokenMajor { batch };

        // Causal self-attention; queries for tokens 1.. only.
        layer_norm(x, &l.norm1, &mut s.norm);
        self.kv_projection(&s.norm, rows, &l.self_attn, &mut s.proj);
        let q = &mut s.q[later.start * d..];
        self.q_projection(&s.norm[later.start * d..], later.len(), &l.self_attn, q);
        let qr = Rows::token_major(&s.q, d, 0, batch);
        let kr = |offset| Rows::token_major(&s.proj, 2 * d, offset, batch);
        attention(
            self.decoder_shape(),
            layout,
            0,
            qr,
            kr(0),
            kr(d),
            &mut s.att,
        );
        let out_proj = &l.self_attn.out_proj;
        self.linear(&s.att, rows, out_proj, x, d, Epilogue::Accumulate);

        self.cross_attention(x, batch, l, memory, s);
        self.feed_forward(s, x, rows, (&l.linear1, &l.linear2), &l.norm3);
    }

    /// `x += out_proj(causal attention of LN(x) to the memory)`, keys and values cached in the
    /// context. With a shared memory token 0's output is one row for all candidates.
    fn cross_attention(
        &self,
        x: &mut [f32],
        batch: usize,
        l: &DecoderLayer,
        memory: Memory<'_>,
        s: &mut Scratch,
    ) {
        let (d, p) = (self.w.config.d_model, self.w.config.pred_len);
        let rows = batch * p;
        let later = batch..rows; // rows of tokens 1..P
        let layout = Layout::TokenMajor { batch };
        let (a, mem_kv) = (&l.cross_attn, memory.kv);
        layer_norm(x, &l.norm2, &mut s.norm);
        let q = &mut s.q[later.start * d..];
        self.q_projection(&s.norm[later.start * d..], later.len(), a, q);
        let qr = Rows::token_major(&s.q, d, 0, batch);
        let kr = |offset| Rows {
            data: mem_kv,
            stride: 2 * d,
            offset,
            cand_step: if memory.shared { 0 } else { p },
            tok_step: 1,
        };
        let causal = self.decoder_shape();
        if memory.shared {
            // Token 0's output is out_proj(value 0 of the one memory): the same row for all.
            let mut row0 = vec![0f32; d];
            self.linear(
                &mem_kv[d..2 * d],
                1,
                &a.out_proj,
                &mut row0,
                d,
                Epilogue::Store,
            );
            for xr in x[..batch * d].chunks_mut(d) {
                xr.iter_mut().zip(&row0).for_each(|(a, b)| *a += b);
            }
            let out = &mut s.att[later.start * d..];
            attention(causal, layout, batch, qr, kr(0), kr(d), out);
            let (att, rest) = (&s.att[later.start * d..], &mut x[later.start * d..]);
            self.linear(att, later.len(), &a.out_proj, rest, d, Epilogue::Accumulate);
        } else {
            attention(causal, layout, 0, qr, kr(0), kr(d), &mut s.att);
            self.linear(&s.att, rows, &a.out_proj, x, d, Epilogue::Accumulate);
        }
    }

    /// The decoder's causal attentions over `P` tokens.
    fn decoder_shape(&self) -> AttnShape {
        AttnShape {
            keys: self.w.config.pred_len,
            d_model: self.w.config.d_model,
            heads: self.w.config.nhead,
            causal: true,
        }
    }

    /// The heads: `mid_norm`, `patch_decoder` and `post_norm` of the decoder output `x`
    /// (token-major, into `z`), then the pose and action decoders into candidate-major
    /// `[B, P, 6]` and `[B, P, 2]`.
    fn heads(
        &self,
        x: &mut [f32],
        batch: usize,
        z: &mut [f32],
        (poses, actions): (&mut [f32], &mut [f32]),
    ) {
        let w = &*self.w;
        let (d, p) = (w.config.d_model, w.config.pred_len);
        let rows = batch * p;
        rms_norm(x, d, &w.mid_norm);
        self.linear(x, rows, &w.patch_decoder, z, d, Epilogue::Store);
        rms_norm(z, d, &w.post_norm);
        for i in 0..p {
            let zi = Mat {
                data: &z[i * batch * d..],
                rows: batch,
                stride: d,
            };
            for (head, out, width) in [
                (&w.pose_decoder, &mut *poses, 6),
                (&w.action_decoder, &mut *actions, 2),
            ] {
                let y = &mut out[i * width..];
                self.gemm(
                    zi,
                    d,
                    &head.weight,
                    width,
                    None,
                    y,
                    p * width,
                    Epilogue::Store,
                );
            }
        }
    }
}

/// One decoder layer's cross-attention keys and values `[B·P, 2D]` (or `[P, 2D]` when shared).
#[derive(Clone, Copy)]
struct Memory<'a> {
    kv: &'a [f32],
    /// A context of batch 1, broadcast to every candidate.
    shared: bool,
}

thread_local! {
    /// The calling thread's [`Scratch`], kept between blocks and calls (its buffers grow to the
    /// largest block the thread has run; blocks are bounded by [`BLOCK_FLOATS`]).
    static SCRATCH: Cell<Scratch> = Cell::new(Scratch::default());
}

/// Runs `f` with this thread's scratch buffers.
fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    let mut s = SCRATCH.take();
    let r = f(&mut s);
    SCRATCH.set(s);
    r
}

/// Buffers a block reuses across its layers, sized by [`Scratch::size`] for its rows.
#[derive(Default)]
struct Scratch {
    /// `[rows, D]`: the residual stream.
    stream: Vec<f32>,
    /// `[rows, D]`: the layer norm of the residual stream (a sublayer's input).
    norm: Vec<f32>,
    /// `[rows, k·D]`: projections (`[q | k | v]` in the encoder, `[k | v]` in the decoder).
    proj: Vec<f32>,
    /// `[rows, D]`: the decoder's queries.
    q: Vec<f32>,
    /// `[rows, D]`: attention outputs before `out_proj`.
    att: Vec<f32>,
    /// `[rows, F]`: the feed-forward's hidden layer.
    ff: Vec<f32>,
    /// `[B·P, D]`: the encoder's context rows from its last layer on.
    context_rows: Vec<f32>,
    /// `[B·P, D]`: rows gathered for the last encoder layer's queries.
    gather: Vec<f32>,
}

impl Scratch {
    /// Floats per row of a stack whose projections are `proj_width`·D wide.
    fn floats_per_row(proj_width: usize, cfg: &crate::model::config::ModelConfig) -> usize {
        (4 + proj_width) * cfg.d_model + cfg.dim_feedforward
    }

    /// Sizes the buffers for `rows` rows of a stack with `proj_width`·D wide projections
    /// (growing an allocation only past the largest size seen).
    fn size(&mut self, rows: usize, proj_width: usize, cfg: &crate::model::config::ModelConfig) {
        let d = cfg.d_model;
        let fit = |v: &mut Vec<f32>, n: usize| v.resize(n, 0.0);
        fit(&mut self.stream, rows * d);
        fit(&mut self.norm, rows * d);
        fit(&mut self.proj, rows * proj_width * d);
        fit(&mut self.q, rows * d);
        fit(&mut self.att, rows * d);
        fit(&mut self.ff, rows * cfg.dim_feedforward);
    }
}

/// Token-major `[P, B, D]` rows reordered candidate-major `[B, P, D]`.
fn to_candidate_major(x: &[f32], batch: usize, p: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    for i in 0..p {
        for b in 0..batch {
            out[(b * p + i) * d..][..d].copy_from_slice(&x[(i * batch + b) * d..][..d]);
        }
    }
    out
}

/// Rows `range` of every `per`-row candidate block of `x` (width `d`), contiguous, into `out`.
fn gather_rows(x: &[f32], d: usize, per: usize, range: Range<usize>, out: &mut Vec<f32>) {
    out.clear();
    for seq in x.chunks(per * d) {
        out.extend_from_slice(&seq[range.start * d..range.end * d]);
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
    /// model runs bf16 and prepared this `w`, else f32.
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
        match self.bf16.get(w, n, k) {
            Some(packed) => gemm_nt_bf16(x, packed, bias, y, ldy, epilogue),
            None => gemm_nt(x, k, w, n, bias, y, ldy, epilogue),
        }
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
        let d = a.out_proj.out_features;
        let bias = a.in_proj.bias.as_deref().map(|b| &b[d..]);
        let xm = Mat {
            data: x,
            rows,
            stride: d,
        };
        self.gemm(
            xm,
            d,
            &a.in_proj.weight[d * d..],
            2 * d,
            bias,
            out,
            2 * d,
            Epilogue::Store,
        );
    }

    /// Queries `[rows, D]` of an attention's input (rows `0..D` of `in_proj`).
    fn q_projection(&self, x: &[f32], rows: usize, a: &Attention, out: &mut [f32]) {
        let d = a.out_proj.out_features;
        let bias = a.in_proj.bias.as_deref().map(|b| &b[..d]);
        let xm = Mat {
            data: x,
            rows,
            stride: d,
        };
        self.gemm(
            xm,
            d,
            &a.in_proj.weight[..d * d],
            d,
            bias,
            out,
            d,
            Epilogue::Store,
        );
    }
}
