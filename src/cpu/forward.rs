//! The VertiFormer forward on the CPU (SPEC §3–4), split into **encode** (history → context) and
//! **decode** (context + futures → predictions) so a planner encodes once and decodes for many
//! candidates. Rows of all candidates go through each Linear as one GEMM; attention runs per
//! candidate and head.

use std::sync::Arc;

use crate::cpu::gemm::{Mat, gemm_nt, linear};
use crate::cpu::ops::{AttnShape, Layout, Rows, attention, layer_norm, rms_norm};
use crate::error::Result;
use crate::model::io::{Futures, History, Prediction};
use crate::model::ops::{Epilogue, context_input};
use crate::model::weights::{Attention, Linear, Weights};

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
}

impl CpuModel {
    /// Prepares the model (precomputes the candidate-independent context-token input).
    pub fn new(w: Arc<Weights>) -> Self {
        let mut ctx_in = context_input(&w);
        rms_norm(&mut ctx_in, w.config.d_model, &w.encoder.mid_norm);
        CpuModel { w, ctx_in }
    }

    /// The weights this model runs.
    pub fn weights(&self) -> &Arc<Weights> {
        &self.w
    }

    /// Encodes a batch of histories into context tokens.
    pub fn encode(&self, h: &History<'_>) -> Result<Context> {
        h.validate(&self.w.config)?;
        Ok(self.encode_traced(h, None))
    }

    /// Decodes `batch` candidates against a context of batch 1 (broadcast) or `batch`.
    pub fn decode(&self, ctx: &Context, f: &Futures<'_>, batch: usize) -> Result<Prediction> {
        f.validate_decode(&self.w.config, ctx.batch, batch)?;
        Ok(self.decode_traced(ctx, f, batch, None))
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
        let ctx = self.encode_traced(h, Some(&mut trace));
        let pred = self.decode_traced(&ctx, f, h.batch, Some(&mut trace));
        Ok((ctx, pred, trace))
    }

    fn encode_traced(&self, h: &History<'_>, mut trace: Option<&mut Trace>) -> Context {
        let cfg = self.w.config;
        let e = &self.w.encoder;
        let (d, p, t, ff) = (
            cfg.d_model,
            cfg.pred_len,
            cfg.history_len,
            cfg.dim_feedforward,
        );
        let n = p + t;
        let b = h.batch;
        let hist_rows = b * t;

        // Token embeddings [pa | aa | po] of the history steps, then pre_norm and patch_encoder.
        let mut emb = vec![0f32; hist_rows * d];
        linear(
            h.patches,
            hist_rows,
            &e.img_encoder,
            &mut emb,
            d,
            Epilogue::Store,
        );
        linear(
            h.actions,
            hist_rows,
            &e.action_encoder,
            &mut emb[d / 2..],
            d,
            Epilogue::Store,
        );
        linear(
            h.poses,
            hist_rows,
            &e.pose_encoder,
            &mut emb[3 * d / 4..],
            d,
            Epilogue::Store,
        );
        rms_norm(&mut emb, d, &e.pre_norm);
        let mut tok = vec![0f32; hist_rows * d];
        linear(
            &emb,
            hist_rows,
            &e.patch_encoder,
            &mut tok,
            d,
            Epilogue::Store,
        );
        for (i, row) in tok.chunks_mut(d).enumerate() {
            let pe = &e.pos[(p + i % t) * d..(p + i % t + 1) * d];
            row.iter_mut().zip(pe).for_each(|(x, pe)| *x += pe);
        }
        rms_norm(&mut tok, d, &e.mid_norm);

        // Sequence [context tokens; history tokens] per candidate.
        let rows = b * n;
        let mut x = vec![0f32; rows * d];
        for (bi, seq) in x.chunks_mut(n * d).enumerate() {
            seq[..p * d].copy_from_slice(&self.ctx_in);
            seq[p * d..].copy_from_slice(&tok[bi * t * d..(bi + 1) * t * d]);
        }
        drop((emb, tok));
        if let Some(tr) = trace.as_mut() {
            tr.transformer_in = x.clone();
        }

        let mut hbuf = vec![0f32; rows * d];
        let mut qkv = vec![0f32; rows * 3 * d];
        let mut att = vec![0f32; rows * d];
        let mut ffb = vec![0f32; rows * ff];
        let full = AttnShape {
            keys: n,
            d_model: d,
            heads: cfg.nhead,
            causal: false,
        };
        let seq = Layout::CandidateMajor { per: n };
        let layers = &e.layers;
        let (last, body) = match layers.split_last() {
            Some((last, body)) => (Some(last), body),
            None => (None, &layers[..]),
        };
        for l in body {
            layer_norm(&x, &l.norm1, &mut hbuf);
            linear(
                &hbuf,
                rows,
                &l.self_attn.in_proj,
                &mut qkv,
                3 * d,
                Epilogue::Store,
            );
            let r = |offset| Rows::candidate_major(&qkv, 3 * d, offset, n);
            attention(full, seq, 0, r(0), r(d), r(2 * d), &mut att);
            linear(
                &att,
                rows,
                &l.self_attn.out_proj,
                &mut x,
                d,
                Epilogue::Accumulate,
            );
            feed_forward(
                &mut x,
                rows,
                &mut hbuf,
                &mut ffb,
                (&l.linear1, &l.linear2),
                &l.norm2,
            );
        }

        // Context rows only from here on.
        let crows = b * p;
        let mut xc = gather_rows(&x, d, n, 0..p);
        if let Some(l) = last {
            // Keys and values over all tokens; queries, residual and feed-forward for the P
            // context tokens only (nothing downstream reads the history tokens).
            layer_norm(&x, &l.norm1, &mut hbuf);
            let kv = &mut qkv[..rows * 2 * d];
            kv_projection(&hbuf, rows, &l.self_attn, kv);
            let hq = gather_rows(&hbuf, d, n, 0..p);
            let mut q = vec![0f32; crows * d];
            q_projection(&hq, crows, &l.self_attn, &mut q);
            let qr = Rows::candidate_major(&q, d, 0, p);
            let kr = |offset| Rows::candidate_major(kv, 2 * d, offset, n);
            let ctx_only = Layout::CandidateMajor { per: p };
            attention(full, ctx_only, 0, qr, kr(0), kr(d), &mut att[..crows * d]);
            linear(
                &att,
                crows,
                &l.self_attn.out_proj,
                &mut xc,
                d,
                Epilogue::Accumulate,
            );
            feed_forward(
                &mut xc,
                crows,
                &mut hbuf,
                &mut ffb,
                (&l.linear1, &l.linear2),
                &l.norm2,
            );
        }
        if let Some(tr) = trace.as_mut() {
            tr.transformer_out_ctx = xc.clone();
        }
        rms_norm(&mut xc, d, &e.post_norm);
        let mut encoded = vec![0f32; crows * d];
        linear(
            &xc,
            crows,
            &e.patch_decoder,
            &mut encoded,
            d,
            Epilogue::Store,
        );
        let mut memory = vec![0f32; crows * d];
        linear(
            &encoded,
            crows,
            &self.w.patch_encoder,
            &mut memory,
            d,
            Epilogue::Store,
        );
        let cross_kv = self
            .w
            .decoder_layers
            .iter()
            .map(|l| {
                let mut kv = vec![0f32; crows * 2 * d];
                kv_projection(&memory, crows, &l.cross_attn, &mut kv);
                kv
            })
            .collect();
        Context {
            batch: b,
            encoded,
            memory,
            cross_kv,
        }
    }

    /// The decoder. Rows are **token-major** (row `i·N + b` is token `i` of candidate `b`), so
    /// the tokens that need work form contiguous row ranges: with causal masks, token 0 attends
    /// to key 0 alone (its output is value 0 exactly), so neither attention computes queries for
    /// it, and with a shared context its cross-attention output is one vector for all candidates.
    fn decode_traced(
        &self,
        ctx: &Context,
        f: &Futures<'_>,
        batch: usize,
        mut trace: Option<&mut Trace>,
    ) -> Prediction {
        let w = &*self.w;
        let cfg = w.config;
        let (d, p, ff) = (cfg.d_model, cfg.pred_len, cfg.dim_feedforward);
        let rows = batch * p;
        let later = batch..rows; // rows of tokens 1..P

        // Query halves: [actions | poses], each pre_norm(encoder(future)) or the mask token.
        let mut qcat = vec![0f32; rows * d];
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
                        gemm_nt(x, width, &enc.weight, d / 2, None, y, d, Epilogue::Store);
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
        let mut x = vec![0f32; rows * d];
        linear(&qcat, rows, &w.patch_encoder, &mut x, d, Epilogue::Store);
        drop(qcat);
        if let Some(tr) = trace.as_mut() {
            tr.query = to_candidate_major(&x, batch, p, d);
        }

        let mut hbuf = vec![0f32; rows * d];
        let mut kv = vec![0f32; rows * 2 * d];
        let mut q = vec![0f32; rows * d];
        let mut att = vec![0f32; rows * d];
        let mut ffb = vec![0f32; rows * ff];
        let causal = AttnShape {
            keys: p,
            d_model: d,
            heads: cfg.nhead,
            causal: true,
        };
        let layout = Layout::TokenMajor { batch };
        let shared = ctx.batch == 1;
        for (l, mem_kv) in w.decoder_layers.iter().zip(&ctx.cross_kv) {
            // Causal self-attention; queries for tokens 1.. only.
            layer_norm(&x, &l.norm1, &mut hbuf);
            kv_projection(&hbuf, rows, &l.self_attn, &mut kv);
            q_projection(
                &hbuf[later.start * d..],
                later.len(),
                &l.self_attn,
                &mut q[later.start * d..],
            );
            let qr = Rows::token_major(&q, d, 0, batch);
            let kr = |offset| Rows::token_major(&kv, 2 * d, offset, batch);
            attention(causal, layout, 0, qr, kr(0), kr(d), &mut att);
            linear(
                &att,
                rows,
                &l.self_attn.out_proj,
                &mut x,
                d,
                Epilogue::Accumulate,
            );

            // Causal cross-attention to the memory (keys and values cached in the context).
            layer_norm(&x, &l.norm2, &mut hbuf);
            q_projection(
                &hbuf[later.start * d..],
                later.len(),
                &l.cross_attn,
                &mut q[later.start * d..],
            );
            let qr = Rows::token_major(&q, d, 0, batch);
            let step = if shared { 0 } else { p };
            let kr = |offset| Rows {
                data: mem_kv,
                stride: 2 * d,
                offset,
                cand_step: step,
                tok_step: 1,
            };
            if shared {
                // Token 0's output is out_proj(value 0 of the one memory): the same row for all.
                let mut row0 = vec![0f32; d];
                linear(
                    &mem_kv[d..2 * d],
                    1,
                    &l.cross_attn.out_proj,
                    &mut row0,
                    d,
                    Epilogue::Store,
                );
                for xr in x[..batch * d].chunks_mut(d) {
                    xr.iter_mut().zip(&row0).for_each(|(a, b)| *a += b);
                }
                let out = &mut att[later.start * d..];
                attention(causal, layout, batch, qr, kr(0), kr(d), out);
                let rest = &mut x[later.start * d..];
                linear(
                    &att[later.start * d..],
                    later.len(),
                    &l.cross_attn.out_proj,
                    rest,
                    d,
                    Epilogue::Accumulate,
                );
            } else {
                attention(causal, layout, 0, qr, kr(0), kr(d), &mut att);
                linear(
                    &att,
                    rows,
                    &l.cross_attn.out_proj,
                    &mut x,
                    d,
                    Epilogue::Accumulate,
                );
            }

            feed_forward(
                &mut x,
                rows,
                &mut hbuf,
                &mut ffb,
                (&l.linear1, &l.linear2),
                &l.norm3,
            );
        }
        if let Some(tr) = trace.as_mut() {
            tr.decoder_out = to_candidate_major(&x, batch, p, d);
        }
        rms_norm(&mut x, d, &w.mid_norm);
        let z = &mut hbuf;
        linear(&x, rows, &w.patch_decoder, z, d, Epilogue::Store);
        rms_norm(z, d, &w.post_norm);
        let mut poses = vec![0f32; rows * 6];
        let mut actions = vec![0f32; rows * 2];
        for i in 0..p {
            let zi = Mat {
                data: &z[i * batch * d..],
                rows: batch,
                stride: d,
            };
            for (head, out, width) in [
                (&w.pose_decoder, &mut poses, 6),
                (&w.action_decoder, &mut actions, 2),
            ] {
                gemm_nt(
                    zi,
                    d,
                    &head.weight,
                    width,
                    None,
                    &mut out[i * width..],
                    p * width,
                    Epilogue::Store,
                );
            }
        }
        Prediction {
            batch,
            poses,
            actions,
        }
    }
}

/// `x += linear2(GELU(linear1(LN(x))))` over `rows` rows.
fn feed_forward(
    x: &mut [f32],
    rows: usize,
    hbuf: &mut [f32],
    ffb: &mut [f32],
    (l1, l2): (&Linear, &Linear),
    norm: &crate::model::weights::Norm,
) {
    let d = l2.out_features;
    let h = &mut hbuf[..rows * d];
    layer_norm(&x[..rows * d], norm, h);
    linear(h, rows, l1, ffb, l1.out_features, Epilogue::Gelu);
    linear(ffb, rows, l2, x, d, Epilogue::Accumulate);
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

/// Rows `range` of every `per`-row candidate block of `x` (width `d`), contiguous.
fn gather_rows(x: &[f32], d: usize, per: usize, range: std::ops::Range<usize>) -> Vec<f32> {
    x.chunks(per * d)
        .flat_map(|seq| &seq[range.start * d..range.end * d])
        .copied()
        .collect()
}

/// Keys and values `[rows, 2D]` of an attention's input (rows `D..3D` of `in_proj`).
fn kv_projection(x: &[f32], rows: usize, a: &Attention, out: &mut [f32]) {
    let d = a.out_proj.out_features;
    let bias = a.in_proj.bias.as_deref().map(|b| &b[d..]);
    let xm = Mat {
        data: x,
        rows,
        stride: d,
    };
    gemm_nt(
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
fn q_projection(x: &[f32], rows: usize, a: &Attention, out: &mut [f32]) {
    let d = a.out_proj.out_features;
    let bias = a.in_proj.bias.as_deref().map(|b| &b[..d]);
    let xm = Mat {
        data: x,
        rows,
        stride: d,
    };
    gemm_nt(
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
