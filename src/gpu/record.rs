//! Recording of the GPU forward's dispatches, layer by layer: the encoder (SPEC §3) and the
//! decoder (SPEC §4) of [`GpuModel`], each as a sequence of GEMM, norm, attention and row-copy
//! kernels into one [`Recorder`], over the weights and scratch buffers already on the device.

use crate::error::Result;
use crate::gpu::attention::{AttnOperands, AttnPlaces, AttnShape};
use crate::gpu::embed::{CopyOperands, CopyShape};
use crate::gpu::forward::GpuModel;
use crate::gpu::gemm::{GemmOperands, GemmShape, pad4};
use crate::gpu::kernel::Recorder;
use crate::gpu::norm::{NormKind, NormOperands, NormShape};
use crate::gpu::rows::RowLayout;
use crate::gpu::scratch::{Dims, OutputLayout, Scratch};
use crate::gpu::weights::{GAttn, GEncLayer, GLinear, GNorm};
use crate::model::io::Futures;
use crate::model::ops::Epilogue;

impl GpuModel {
    /// `y[:, y_off..] = epilogue(x·Wᵀ + b)` over `m` rows of `x` (row stride `ldx`).
    #[allow(clippy::too_many_arguments)]
    fn linear(
        &self,
        rec: &mut Recorder<'_>,
        x: &wgpu::Buffer,
        ldx: usize,
        m: usize,
        l: &GLinear,
        y: &wgpu::Buffer,
        ldy: usize,
        y_off: usize,
        epilogue: Epilogue,
    ) -> Result<()> {
        let shape = GemmShape {
            m,
            n: l.out,
            k: l.inp,
            ldx,
            x_off: 0,
            ldw: pad4(l.inp),
            w_off: 0,
            ldy,
            y_off,
            b_off: 0,
            epilogue,
        };
        let ops = GemmOperands {
            x,
            w: &l.w,
            bias: l.b.as_ref(),
            y,
        };
        self.kernels.gemm.record(rec, ops, &shape)
    }

    /// Rows `[0, D)` (queries, `part = 0`) or `[D, 3D)` (keys and values, `part = 1`) of an
    /// attention's input projection over `m` contiguous rows of width `D`.
    fn projection(
        &self,
        rec: &mut Recorder<'_>,
        x: &wgpu::Buffer,
        m: usize,
        a: &GAttn,
        part: usize,
        y: &wgpu::Buffer,
    ) -> Result<()> {
        let d = self.dims.d;
        let (n, first) = if part == 0 { (d, 0) } else { (2 * d, d) };
        let shape = GemmShape {
            m,
            n,
            k: d,
            ldx: d,
            x_off: 0,
            ldw: d,
            w_off: first * d,
            ldy: n,
            y_off: 0,
            b_off: first,
            epilogue: Epilogue::Store,
        };
        let ops = GemmOperands {
            x,
            w: &a.in_proj.w,
            bias: a.in_proj.b.as_ref(),
            y,
        };
        self.kernels.gemm.record(rec, ops, &shape)
    }

    /// A norm over `rows` rows: `x` (stride `ldx`, from `x_off`) into `y` (stride `ldy`).
    #[allow(clippy::too_many_arguments)]
    fn norm(
        &self,
        rec: &mut Recorder<'_>,
        kind: NormKind,
        x: &wgpu::Buffer,
        (ldx, x_off): (usize, usize),
        rows: usize,
        n: &GNorm,
        y: &wgpu::Buffer,
        (ldy, y_off): (usize, usize),
    ) -> Result<()> {
        let shape = NormShape {
            kind,
            rows,
            width: n.width,
            ldx,
            x_off,
            ldy,
            y_off,
        };
        let ops = NormOperands {
            x,
            weight: &n.w,
            bias: n.b.as_ref(),
            y,
        };
        self.kernels.norm.record(rec, ops, &shape)
    }

    /// `out = attention(q, k, v)` for `batch` candidates; every operand row is `stride` wide.
    #[allow(clippy::too_many_arguments)]
    fn attention(
        &self,
        rec: &mut Recorder<'_>,
        shape: AttnShape,
        batch: usize,
        q: (&wgpu::Buffer, RowLayout),
        kv: (&wgpu::Buffer, RowLayout, RowLayout),
        out: &wgpu::Buffer,
    ) -> Result<()> {
        let ops = AttnOperands {
            q: q.0,
            k: kv.0,
            v: kv.0,
            out,
        };
        let at = AttnPlaces {
            q: q.1,
            k: kv.1,
            v: kv.2,
            out: place(self.dims.d, 0, shape.queries),
        };
        self.kernels.attn.record(rec, shape, batch, ops, &at)
    }

    /// `x += linear2(GELU(linear1(LN(x))))` over `rows` contiguous rows of width `D`.
    #[allow(clippy::too_many_arguments)]
    fn feed_forward(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        x: &wgpu::Buffer,
        rows: usize,
        (l1, l2): (&GLinear, &GLinear),
        norm: &GNorm,
    ) -> Result<()> {
        let (d, ld_ff) = (self.dims.d, self.dims.ld_ff);
        self.norm(rec, NormKind::Layer, x, (d, 0), rows, norm, &sc.h, (d, 0))?;
        self.linear(rec, &sc.h, d, rows, l1, &sc.ff, ld_ff, 0, Epilogue::Gelu)?;
        self.linear(rec, &sc.ff, ld_ff, rows, l2, x, d, 0, Epilogue::Accumulate)
    }

    /// A row copy (see [`crate::gpu::embed`]).
    fn copy(
        &self,
        rec: &mut Recorder<'_>,
        src: &wgpu::Buffer,
        add: Option<&wgpu::Buffer>,
        dst: &wgpu::Buffer,
        shape: CopyShape,
    ) -> Result<()> {
        self.kernels
            .embed
            .record(rec, CopyOperands { src, add, dst }, &shape)
    }

    /// The encoder for `b` candidates (SPEC §3): scratch inputs → `encoded`, `memory` and the
    /// cross-attention keys and values, all in the scratch.
    pub(crate) fn record_encode(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        b: usize,
    ) -> Result<()> {
        self.encoder_input(rec, sc, b)?;
        let layers = &self.device_weights.enc_layers;
        let (last, body) = match layers.split_last() {
            Some((last, body)) => (Some(last), body),
            None => (None, &layers[..]),
        };
        for l in body {
            self.encoder_layer(rec, sc, b, l)?;
        }
        // Context rows only from here on.
        let Dims { d, p, n, .. } = self.dims;
        let gather = CopyShape {
            rows: b * p,
            width: d,
            per: p,
            src: rows_of(d, 0, n, 0),
            dst: rows_of(d, 0, p, 0),
            add: None,
        };
        self.copy(rec, &sc.x, None, &sc.xc, gather)?;
        if let Some(l) = last {
            self.last_encoder_layer(rec, sc, b, l, gather)?;
        }
        self.encoder_output(rec, sc, b)
    }

    /// The encoder's input sequence `x`: token embeddings `[pa | aa | po]`, pre_norm,
    /// patch_encoder, then `[context tokens; history tokens + positions]` and mid_norm.
    fn encoder_input(&self, rec: &mut Recorder<'_>, sc: &Scratch, b: usize) -> Result<()> {
        let g = &self.device_weights;
        let Dims { d, p, t, n, .. } = self.dims;
        let (rows_t, rows, crows) = (b * t, b * n, b * p);
        let st = Epilogue::Store;
        let embed = [
            (&sc.patches, self.dims.ld_patch, &g.img, 0),
            (&sc.actions, 4, &g.enc_action, d / 2),
            (&sc.poses, 8, &g.enc_pose, 3 * d / 4),
        ];
        for (x, ldx, w, offset) in embed {
            self.linear(rec, x, ldx, rows_t, w, &sc.emb, d, offset, st)?;
        }
        let contiguous = (d, 0);
        let rms = NormKind::Rms;
        let (emb, emb_n, pre) = (&sc.emb, &sc.emb_n, &g.enc_pre_norm);
        self.norm(rec, rms, emb, contiguous, rows_t, pre, emb_n, contiguous)?;
        let pe = &g.enc_patch_encoder;
        self.linear(rec, &sc.emb_n, d, rows_t, pe, &sc.tok, d, 0, st)?;
        let history = CopyShape {
            rows: rows_t,
            width: d,
            per: t,
            src: rows_of(d, 0, t, 0),
            dst: rows_of(d, 0, n, p),
            add: Some((d, p)),
        };
        self.copy(rec, &sc.tok, Some(&g.pos), &sc.x_pre, history)?;
        let context = CopyShape {
            rows: crows,
            width: d,
            per: p,
            src: rows_of(d, 0, 0, 0),
            dst: rows_of(d, 0, n, 0),
            add: None,
        };
        self.copy(rec, &g.ctx_pre, None, &sc.x_pre, context)?;
        let mid = &g.enc_mid_norm;
        self.norm(
            rec, rms, &sc.x_pre, contiguous, rows, mid, &sc.x, contiguous,
        )
    }

    /// Self-attention over all `N` tokens of the `b` candidates.
    fn full_attention(&self) -> AttnShape {
        let Dims { d, n, .. } = self.dims;
        AttnShape {
            queries: n,
            keys: n,
            d_model: d,
            heads: self.dims.heads,
            causal: false,
        }
    }

    /// `h = LN1(x)` over the first `rows` rows: an encoder layer's attention input.
    fn first_layer_norm(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        rows: usize,
        l: &GEncLayer,
    ) -> Result<()> {
        let c = (self.dims.d, 0);
        self.norm(rec, NormKind::Layer, &sc.x, c, rows, &l.n1, &sc.h, c)
    }

    /// One encoder layer (all but the last) over every token of `x`, in place.
    fn encoder_layer(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        b: usize,
        l: &GEncLayer,
    ) -> Result<()> {
        let Dims { d, n, .. } = self.dims;
        let rows = b * n;
        self.first_layer_norm(rec, sc, rows, l)?;
        let (qkv, op) = (&l.attn.in_proj, &l.attn.out_proj);
        self.linear(rec, &sc.h, d, rows, qkv, &sc.qkv, 3 * d, 0, Epilogue::Store)?;
        let r = |offset| place(3 * d, offset, n);
        let kv = (&sc.qkv, r(d), r(2 * d));
        self.attention(rec, self.full_attention(), b, (&sc.qkv, r(0)), kv, &sc.att)?;
        let acc = Epilogue::Accumulate;
        self.linear(rec, &sc.att, d, rows, op, &sc.x, d, 0, acc)?;
        self.feed_forward(rec, sc, &sc.x, rows, (&l.l1, &l.l2), &l.n2)
    }

    /// The last encoder layer: keys and values over all tokens; queries, residual and
    /// feed-forward for the `P` context tokens only (their rows in `xc`, gathered by `gather`).
    fn last_encoder_layer(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        b: usize,
        l: &GEncLayer,
        gather: CopyShape,
    ) -> Result<()> {
        let Dims { d, p, n, .. } = self.dims;
        let (rows, crows) = (b * n, b * p);
        self.first_layer_norm(rec, sc, rows, l)?;
        self.projection(rec, &sc.h, rows, &l.attn, 1, &sc.qkv)?;
        self.copy(rec, &sc.h, None, &sc.hq, gather)?;
        self.projection(rec, &sc.hq, crows, &l.attn, 0, &sc.q)?;
        let shape = AttnShape {
            queries: p,
            ..self.full_attention()
        };
        let kv = (&sc.qkv, place(2 * d, 0, n), place(2 * d, d, n));
        self.attention(rec, shape, b, (&sc.q, place(d, 0, p)), kv, &sc.att)?;
        let (op, acc) = (&l.attn.out_proj, Epilogue::Accumulate);
        self.linear(rec, &sc.att, d, crows, op, &sc.xc, d, 0, acc)?;
        self.feed_forward(rec, sc, &sc.xc, crows, (&l.l1, &l.l2), &l.n2)
    }

    /// The context rows `xc` → post_norm, patch_decoder (`encoded`), patch_encoder (`memory`)
    /// and every decoder layer's cross-attention keys and values.
    fn encoder_output(&self, rec: &mut Recorder<'_>, sc: &Scratch, b: usize) -> Result<()> {
        let g = &self.device_weights;
        let Dims { d, p, .. } = self.dims;
        let (crows, contiguous, st) = (b * p, (d, 0), Epilogue::Store);
        let post = &g.enc_post_norm;
        self.norm(
            rec,
            NormKind::Rms,
            &sc.xc,
            contiguous,
            crows,
            post,
            &sc.h,
            contiguous,
        )?;
        let pd = &g.enc_patch_decoder;
        self.linear(rec, &sc.h, d, crows, pd, &sc.encoded, d, 0, st)?;
        let pe = &g.patch_encoder;
        self.linear(rec, &sc.encoded, d, crows, pe, &sc.memory, d, 0, st)?;
        // Every decoder layer's keys and values of the memory in one product.
        let kv = &g.cross_kv;
        self.linear(rec, &sc.memory, d, crows, kv, &sc.cross_kv, kv.out, 0, st)
    }

    /// The decoder for `b` candidates (SPEC §4) against the scratch's cross-attention keys and
    /// values (`shared`: one context row block for all candidates) → `out`.
    pub(crate) fn record_decode(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        f: &Futures<'_>,
        b: usize,
        shared: bool,
    ) -> Result<()> {
        let g = &self.device_weights;
        let Dims { d, p, .. } = self.dims;
        let rows = b * p;
        let st = Epilogue::Store;
        let contiguous = (d, 0);

        // Query halves [actions | poses]: pre_norm(encoder(future)) or the mask token.
        let halves = [
            (
                f.actions.is_some(),
                &sc.future_actions,
                4,
                &g.action_encoder,
                &g.mask_actions,
                0,
            ),
            (
                f.poses.is_some(),
                &sc.future_poses,
                8,
                &g.pose_encoder,
                &g.mask_poses,
                d / 2,
            ),
        ];
        for (given, future, ld, enc, mask, col) in halves {
            if given {
                self.linear(rec, future, ld, rows, enc, &sc.qtmp, d, col, st)?;
                let (pre, qcat) = (&g.pre_norm, &sc.qcat);
                self.norm(
                    rec,
                    NormKind::Rms,
                    &sc.qtmp,
                    (d, col),
                    rows,
                    pre,
                    qcat,
                    (d, col),
                )?;
            } else {
                let substitute = CopyShape {
                    rows,
                    width: d / 2,
                    per: p,
                    src: rows_of(d / 2, 0, 0, 0),
                    dst: rows_of(d, col, p, 0),
                    add: None,
                };
                self.copy(rec, mask, None, &sc.qcat, substitute)?;
            }
        }
        self.linear(rec, &sc.qcat, d, rows, &g.patch_encoder, &sc.xd, d, 0, st)?;

        let causal = AttnShape {
            queries: p,
            keys: p,
            d_model: d,
            heads: self.dims.heads,
            causal: true,
        };
        let ctx_rows = if shared { 0 } else { p };
        let (ln, acc) = (NormKind::Layer, Epilogue::Accumulate);
        let kv_ld = g.cross_kv.out;
        for (li, l) in g.dec_layers.iter().enumerate() {
            self.norm(rec, ln, &sc.xd, contiguous, rows, &l.n1, &sc.h, contiguous)?;
            let (qkv, op) = (&l.self_attn.in_proj, &l.self_attn.out_proj);
            self.linear(rec, &sc.h, d, rows, qkv, &sc.qkv, 3 * d, 0, st)?;
            let r = |offset| place(3 * d, offset, p);
            let self_kv = (&sc.qkv, r(d), r(2 * d));
            self.attention(rec, causal, b, (&sc.qkv, r(0)), self_kv, &sc.att)?;
            self.linear(rec, &sc.att, d, rows, op, &sc.xd, d, 0, acc)?;

            self.norm(rec, ln, &sc.xd, contiguous, rows, &l.n2, &sc.h, contiguous)?;
            self.linear(rec, &sc.h, d, rows, &l.cross_q, &sc.q, d, 0, st)?;
            let k = place(kv_ld, li * 2 * d, ctx_rows);
            let v = place(kv_ld, li * 2 * d + d, ctx_rows);
            let cross_kv = (&sc.cross_kv, k, v);
            self.attention(rec, causal, b, (&sc.q, place(d, 0, p)), cross_kv, &sc.att)?;
            self.linear(rec, &sc.att, d, rows, &l.cross_out, &sc.xd, d, 0, acc)?;

            self.feed_forward(rec, sc, &sc.xd, rows, (&l.l1, &l.l2), &l.n3)?;
        }
        let rms = NormKind::Rms;
        self.norm(
            rec,
            rms,
            &sc.xd,
            contiguous,
            rows,
            &g.mid_norm,
            &sc.h,
            contiguous,
        )?;
        self.linear(rec, &sc.h, d, rows, &g.patch_decoder, &sc.att, d, 0, st)?;
        self.norm(
            rec,
            rms,
            &sc.att,
            contiguous,
            rows,
            &g.post_norm,
            &sc.qtmp,
            contiguous,
        )?;
        // Poses then actions in one output buffer, so one copy reads both back.
        let (pd, ad) = (&g.pose_decoder, &g.action_decoder);
        let out = OutputLayout { rows };
        let (po, ao) = (out.poses(), out.actions());
        self.linear(
            rec, &sc.qtmp, d, rows, pd, &sc.out, po.stride, po.offset, st,
        )?;
        self.linear(
            rec, &sc.qtmp, d, rows, ad, &sc.out, ao.stride, ao.offset, st,
        )
    }
}

/// Operand rows for attention: `rows_per_candidate` rows per candidate (0: shared).
fn place(stride: usize, offset: usize, rows_per_candidate: usize) -> RowLayout {
    RowLayout::grouped(stride, offset, rows_per_candidate)
}

/// Rows of a copy: group `g`'s row `i` is row `g·group + first + i`.
fn rows_of(stride: usize, offset: usize, group: usize, first: usize) -> RowLayout {
    RowLayout {
        stride,
        offset,
        group,
        first,
    }
}
