//! Recording of the GPU forward's dispatches, layer by layer: the encoder (SPEC §3) and the
//! decoder (SPEC §4) of [`GpuModel`], each as a sequence of GEMM, norm, attention and row-copy
//! kernels into one [`Recorder`], over the weights and scratch buffers already on the device.
//! A norm whose output only a Linear layer reads is folded into that product where the GEMM
//! can ([`GNormLinear`]); elsewhere it runs on its own into the scratch's `h`.

use crate::error::Result;
use crate::gpu::attention::{AttnOperands, AttnPlaces, AttnShape};
use crate::gpu::embed::{CopyOperands, CopyShape};
use crate::gpu::forward::GpuModel;
use crate::gpu::gemm::{FoldedNorm, GemmOperands, GemmShape, RowMap, pad4};
use crate::gpu::kernel::Recorder;
use crate::gpu::norm::{NormKind, NormOperands, NormShape};
use crate::gpu::rows::RowLayout;
use crate::gpu::scratch::{Dims, OutputLayout, Scratch};
use crate::gpu::weights::{GEncLayer, GLinear, GNorm, GNormLinear};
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
            norm: None,
            rows: None,
        };
        let ops = GemmOperands {
            x,
            w: &l.w,
            bias: l.b.as_ref(),
            y,
        };
        self.kernels.gemm.record(rec, ops, &shape)
    }

    /// `y[:, y_off..] = epilogue(norm(x)·Wᵀ + b)` over `m` contiguous rows of `x` (width `D`),
    /// for the output rows `blocks` of `nl`'s weight in blocks of `D` (an attention's input
    /// projection is three: queries, keys, values; `None`: all of them). One product where the
    /// norm is folded, else the norm into `sc.h` and the product over it.
    #[allow(clippy::too_many_arguments)]
    fn normed(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        x: &wgpu::Buffer,
        m: usize,
        nl: &GNormLinear,
        blocks: Option<std::ops::Range<usize>>,
        y: (&wgpu::Buffer, usize, usize),
        epilogue: Epilogue,
    ) -> Result<()> {
        self.normed_into(rec, sc, (x, m), nl, blocks, y, None, epilogue)
    }

    /// [`GpuModel::normed`] with the product's rows written through `rows` (each group's
    /// bias row taken from `nl`'s per-position bias table).
    #[allow(clippy::too_many_arguments)]
    fn normed_into(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        (x, m): (&wgpu::Buffer, usize),
        nl: &GNormLinear,
        blocks: Option<std::ops::Range<usize>>,
        (y, ldy, y_off): (&wgpu::Buffer, usize, usize),
        rows: Option<RowMap>,
        epilogue: Epilogue,
    ) -> Result<()> {
        let d = self.dims.d;
        let l = &nl.lin;
        let (first, n) = match blocks {
            Some(b) => (b.start * d, b.len() * d),
            None => (0, l.out),
        };
        let x = match &nl.norm {
            Some(norm) => {
                let c = (d, 0);
                self.norm(rec, nl.kind, x, c, m, norm, &sc.h, c)?;
                &sc.h
            }
            None => x,
        };
        let ldw = pad4(l.inp);
        let shape = GemmShape {
            m,
            n,
            k: l.inp,
            ldx: d,
            x_off: 0,
            ldw,
            w_off: first * ldw,
            ldy,
            y_off,
            b_off: first,
            epilogue,
            norm: nl.norm.is_none().then_some(FoldedNorm {
                kind: nl.kind,
                c1_off: nl.bias_rows * l.out + first,
            }),
            rows,
        };
        let ops = GemmOperands {
            x,
            w: &l.w,
            bias: l.b.as_ref(),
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
    fn feed_forward(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        x: &wgpu::Buffer,
        rows: usize,
        (l1, l2): (&GNormLinear, &GLinear),
    ) -> Result<()> {
        let (d, ld_ff) = (self.dims.d, self.dims.ld_ff);
        let ff = (&sc.ff, ld_ff, 0);
        self.normed(rec, sc, x, rows, l1, None, ff, Epilogue::Gelu)?;
        self.linear(rec, &sc.ff, ld_ff, rows, l2, x, d, 0, Epilogue::Accumulate)
    }

    /// A row copy (see [`crate::gpu::embed`]).
    fn copy(
        &self,
        rec: &mut Recorder<'_>,
        src: &wgpu::Buffer,
        dst: &wgpu::Buffer,
        shape: CopyShape,
    ) -> Result<()> {
        self.kernels
            .embed
            .record(rec, CopyOperands { src, dst }, &shape)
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
        };
        self.copy(rec, &sc.x, &sc.xc, gather)?;
        if let Some(l) = last {
            self.last_encoder_layer(rec, sc, b, l)?;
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
        // The history tokens straight into their rows of each candidate's sequence, the
        // positional encoding in the bias.
        let history = RowMap {
            per: t,
            group: n,
            first: p,
            bias_ld: d,
        };
        let (pe, x_pre) = (&g.enc_patch_encoder, (&sc.x_pre, d, 0));
        self.normed_into(
            rec,
            sc,
            (&sc.emb, rows_t),
            pe,
            None,
            x_pre,
            Some(history),
            st,
        )?;
        let context = CopyShape {
            rows: crows,
            width: d,
            per: p,
            src: rows_of(d, 0, 0, 0),
            dst: rows_of(d, 0, n, 0),
        };
        self.copy(rec, &g.ctx_pre, &sc.x_pre, context)?;
        let (mid, c) = (&g.enc_mid_norm, (d, 0));
        self.norm(rec, NormKind::Rms, &sc.x_pre, c, rows, mid, &sc.x, c)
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
        let qkv = (&sc.qkv, 3 * d, 0);
        self.normed(rec, sc, &sc.x, rows, &l.qkv, None, qkv, Epilogue::Store)?;
        let r = |offset| place(3 * d, offset, n);
        let kv = (&sc.qkv, r(d), r(2 * d));
        self.attention(rec, self.full_attention(), b, (&sc.qkv, r(0)), kv, &sc.att)?;
        let acc = Epilogue::Accumulate;
        self.linear(rec, &sc.att, d, rows, &l.out_proj, &sc.x, d, 0, acc)?;
        self.feed_forward(rec, sc, &sc.x, rows, (&l.l1, &l.l2))
    }

    /// The last encoder layer: keys and values over all tokens of `x`; queries, residual and
    /// feed-forward for the `P` context tokens only (their rows gathered into `xc`).
    fn last_encoder_layer(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        b: usize,
        l: &GEncLayer,
    ) -> Result<()> {
        let Dims { d, p, n, .. } = self.dims;
        let (rows, crows, st) = (b * n, b * p, Epilogue::Store);
        let kv_out = (&sc.qkv, 2 * d, 0);
        self.normed(rec, sc, &sc.x, rows, &l.qkv, Some(1..3), kv_out, st)?;
        let q_out = (&sc.q, d, 0);
        self.normed(rec, sc, &sc.xc, crows, &l.qkv, Some(0..1), q_out, st)?;
        let shape = AttnShape {
            queries: p,
            ..self.full_attention()
        };
        let kv = (&sc.qkv, place(2 * d, 0, n), place(2 * d, d, n));
        self.attention(rec, shape, b, (&sc.q, place(d, 0, p)), kv, &sc.att)?;
        let acc = Epilogue::Accumulate;
        self.linear(rec, &sc.att, d, crows, &l.out_proj, &sc.xc, d, 0, acc)?;
        self.feed_forward(rec, sc, &sc.xc, crows, (&l.l1, &l.l2))
    }

    /// The context rows `xc` → post_norm, patch_decoder (`encoded`), patch_encoder (`memory`)
    /// and every decoder layer's cross-attention keys and values.
    fn encoder_output(&self, rec: &mut Recorder<'_>, sc: &Scratch, b: usize) -> Result<()> {
        let g = &self.device_weights;
        let Dims { d, p, .. } = self.dims;
        let (crows, st) = (b * p, Epilogue::Store);
        let pd = &g.enc_patch_decoder;
        self.normed(rec, sc, &sc.xc, crows, pd, None, (&sc.encoded, d, 0), st)?;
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
                };
                self.copy(rec, mask, &sc.qcat, substitute)?;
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
        let acc = Epilogue::Accumulate;
        let kv_ld = g.cross_kv.out;
        for (li, l) in g.dec_layers.iter().enumerate() {
            let qkv = (&sc.qkv, 3 * d, 0);
            self.normed(rec, sc, &sc.xd, rows, &l.qkv, None, qkv, st)?;
            let r = |offset| place(3 * d, offset, p);
            let self_kv = (&sc.qkv, r(d), r(2 * d));
            self.attention(rec, causal, b, (&sc.qkv, r(0)), self_kv, &sc.att)?;
            self.linear(rec, &sc.att, d, rows, &l.out_proj, &sc.xd, d, 0, acc)?;

            self.normed(rec, sc, &sc.xd, rows, &l.cross_q, None, (&sc.q, d, 0), st)?;
            let k = place(kv_ld, li * 2 * d, ctx_rows);
            let v = place(kv_ld, li * 2 * d + d, ctx_rows);
            let cross_kv = (&sc.cross_kv, k, v);
            self.attention(rec, causal, b, (&sc.q, place(d, 0, p)), cross_kv, &sc.att)?;
            self.linear(rec, &sc.att, d, rows, &l.cross_out, &sc.xd, d, 0, acc)?;

            self.feed_forward(rec, sc, &sc.xd, rows, (&l.l1, &l.l2))?;
        }
        let pd = &g.patch_decoder;
        self.normed(rec, sc, &sc.xd, rows, pd, None, (&sc.att, d, 0), st)?;
        // Poses then actions in each row of the output, one product.
        let out = OutputLayout { rows };
        let heads = (&sc.out, out.poses().stride, 0);
        self.normed(rec, sc, &sc.att, rows, &g.heads, None, heads, st)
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
