//! The encoder on the CPU (SPEC §3): a block of histories embedded, run through the stack over
//! `[context; history]` tokens, and turned into the decoder's memory and its cross-attention
//! keys and values.

use super::batch::{ContextMut, gather_rows};
use super::scratch::{Scratch, with_scratch};
use super::{CpuModel, Trace};
use crate::cpu::attention::{AttnShape, Layout, Rows, attention};
use crate::cpu::ops::{layer_norm, rms_norm};
use crate::model::io::History;
use crate::model::ops::Epilogue;
use crate::model::weights::EncoderLayer;

impl CpuModel {
    /// The encoder (SPEC §3) for one block of candidates: embed the history, run the stack over
    /// `[context; history]` tokens, then derive the decoder's memory from the context tokens.
    pub(super) fn encode_traced(
        &self,
        h: &History<'_>,
        out: ContextMut<'_>,
        trace: Option<&mut Trace>,
    ) {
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
        let mut stream = std::mem::take(&mut s.stream);
        let x = &mut stream[..b * n * cfg.d_model];
        self.encoder_input(h, x, s);
        if let Some(tr) = trace.as_mut() {
            tr.transformer_in = x.to_vec();
        }
        let layers = &self.w.encoder.layers;
        let (last, body) = match layers.split_last() {
            Some((last, body)) => (Some(last), body),
            None => (None, &layers[..]),
        };
        for l in body {
            self.encoder_layer(x, b, l, s);
        }
        // Context rows only from here on.
        let mut xc = std::mem::take(&mut s.context_rows);
        gather_rows(x, cfg.d_model, n, 0..cfg.pred_len, &mut xc);
        if let Some(l) = last {
            self.last_encoder_layer(x, &mut xc, b, l, s);
        }
        if let Some(tr) = trace.as_mut() {
            tr.transformer_out_ctx = xc.clone();
        }
        self.context(&mut xc, b, out);
        s.stream = stream;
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
        let qkv = &mut s.proj[..rows * 3 * d];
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
            &mut s.att[..rows * d],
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
    pub(super) fn encoder_tokens(&self) -> usize {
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
}
