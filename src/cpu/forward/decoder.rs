//! The decoder on the CPU (SPEC §4): a block of candidates' queries through the causal stack
//! against a context's memory, then the pose and action heads.

use super::batch::{Memory, to_candidate_major};
use super::scratch::{Scratch, with_scratch};
use super::{CpuModel, Trace};
use crate::cpu::attention::{AttnShape, Layout, Rows, attention};
use crate::cpu::gemm::Mat;
use crate::cpu::ops::{layer_norm, rms_norm};
use crate::model::io::Futures;
use crate::model::ops::Epilogue;
use crate::model::weights::DecoderLayer;

impl CpuModel {
    /// The decoder (SPEC §4). Rows are **token-major** (row `i·N + b` is token `i` of candidate
    /// `b`), so the tokens that need work form contiguous row ranges: with causal masks, token 0
    /// attends to key 0 alone (its output is value 0 exactly), so neither attention computes
    /// queries for it, and with a shared context its cross-attention output is one vector for
    /// all candidates.
    pub(super) fn decode_traced(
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
        let rows = batch * p;
        let mut stream = std::mem::take(&mut s.stream);
        let x = &mut stream[..rows * d];
        self.decoder_query(f, batch, x, s);
        if let Some(tr) = trace.as_mut() {
            tr.query = to_candidate_major(x, batch, p, d);
        }
        for (l, memory) in self.w.decoder_layers.iter().zip(memories) {
            self.decoder_layer(x, batch, l, *memory, s);
        }
        if let Some(tr) = trace.as_mut() {
            tr.decoder_out = to_candidate_major(x, batch, p, d);
        }
        self.heads(x, batch, &mut s.norm[..rows * d], out);
        s.stream = stream;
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
            &mut s.att[..rows * d],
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
            let out = &mut s.att[later.start * d..rows * d];
            attention(causal, layout, batch, qr, kr(0), kr(d), out);
            let (att, rest) = (&s.att[later.start * d..], &mut x[later.start * d..]);
            self.linear(att, later.len(), &a.out_proj, rest, d, Epilogue::Accumulate);
        } else {
            attention(causal, layout, 0, qr, kr(0), kr(d), &mut s.att[..rows * d]);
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
