//! The VertiFormer forward on the GPU (SPEC §3–4), step for step the CPU path's
//! ([`crate::cpu::forward`]): **encode** (history → context) and **decode** (context + futures →
//! predictions), with the shared-context decode (cross-attention keys and values of a batch-1
//! context read with candidate stride 0).
//!
//! Weights are uploaded once; activation buffers are sized for a maximum batch and reused (a
//! larger batch is run in slices of that size). Each forward, encode or decode slice is one
//! command encoder, one compute pass, one submit and (for predictions) one readback.

use std::sync::{Arc, Mutex};

use crate::cpu::gemm::linear as cpu_linear;
use crate::cpu::ops::rms_norm as cpu_rms_norm;
use crate::error::{Error, Result};
use crate::gpu::attention::{Attention, AttnOperands, AttnPlaces, AttnShape, Place};
use crate::gpu::context::{Gpu, Needs, backend_error};
use crate::gpu::embed::{CopyOperands, CopyShape, Embed, RowMap};
use crate::gpu::gemm::{Epilogue, Gemm, GemmOperands, GemmShape, pad4};
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};
use crate::gpu::norm::{Norm, NormKind, NormOperands, NormShape};
use crate::model::io::{Futures, History, Prediction};
use crate::model::weights::{self, Weights};

/// Dispatches one submission may hold (a forward of the paper model records about 150).
const MAX_DISPATCHES: usize = 1024;

/// A Linear layer on the device, rows padded to a multiple of 4 for the vec4 reads.
#[derive(Debug)]
struct GLinear {
    w: wgpu::Buffer,
    b: Option<wgpu::Buffer>,
    out: usize,
    inp: usize,
}

impl GLinear {
    fn new(gpu: &Gpu, name: &str, l: &weights::Linear) -> GLinear {
        let ld = pad4(l.in_features);
        let mut padded = vec![0f32; l.out_features * ld];
        for (dst, src) in padded
            .chunks_mut(ld)
            .zip(l.weight.chunks(l.in_features.max(1)))
        {
            dst[..l.in_features].copy_from_slice(src);
        }
        GLinear {
            w: gpu.upload(name, &padded),
            b: l.bias.as_ref().map(|b| gpu.upload(name, b)),
            out: l.out_features,
            inp: l.in_features,
        }
    }
}

/// A norm's scale (and shift) on the device.
#[derive(Debug)]
struct GNorm {
    w: wgpu::Buffer,
    b: Option<wgpu::Buffer>,
    width: usize,
}

impl GNorm {
    fn new(gpu: &Gpu, name: &str, n: &weights::Norm) -> GNorm {
        GNorm {
            w: gpu.upload(name, &n.weight),
            b: n.bias.as_ref().map(|b| gpu.upload(name, b)),
            width: n.weight.len(),
        }
    }
}

#[derive(Debug)]
struct GAttn {
    in_proj: GLinear,
    out_proj: GLinear,
}

impl GAttn {
    fn new(gpu: &Gpu, name: &str, a: &weights::Attention) -> GAttn {
        GAttn {
            in_proj: GLinear::new(gpu, name, &a.in_proj),
            out_proj: GLinear::new(gpu, name, &a.out_proj),
        }
    }
}

#[derive(Debug)]
struct GEncLayer {
    attn: GAttn,
    l1: GLinear,
    l2: GLinear,
    n1: GNorm,
    n2: GNorm,
}

#[derive(Debug)]
struct GDecLayer {
    self_attn: GAttn,
    cross_attn: GAttn,
    l1: GLinear,
    l2: GLinear,
    n1: GNorm,
    n2: GNorm,
    n3: GNorm,
}

/// Every weight the forward reads, on the device.
#[derive(Debug)]
struct GWeights {
    /// `[P, D]`: `patch_encoder(pre_norm(ctx_token)) + pe[0..P]`, the context tokens' input to
    /// `mid_norm` (candidate-independent, computed on the host once).
    ctx_pre: wgpu::Buffer,
    pos: wgpu::Buffer,
    img: GLinear,
    enc_action: GLinear,
    enc_pose: GLinear,
    enc_pre_norm: GNorm,
    enc_patch_encoder: GLinear,
    enc_mid_norm: GNorm,
    enc_layers: Vec<GEncLayer>,
    enc_post_norm: GNorm,
    enc_patch_decoder: GLinear,
    action_encoder: GLinear,
    pose_encoder: GLinear,
    pre_norm: GNorm,
    patch_encoder: GLinear,
    patch_decoder: GLinear,
    mid_norm: GNorm,
    post_norm: GNorm,
    mask_actions: wgpu::Buffer,
    mask_poses: wgpu::Buffer,
    dec_layers: Vec<GDecLayer>,
    pose_decoder: GLinear,
    action_decoder: GLinear,
}

impl GWeights {
    fn new(gpu: &Gpu, w: &Weights) -> GWeights {
        let (d, p) = (w.config.d_model, w.config.pred_len);
        let e = &w.encoder;
        let mut normed = e.ctx_token.clone();
        cpu_rms_norm(&mut normed, d, &e.pre_norm);
        let mut ctx_pre = vec![0f32; p * d];
        cpu_linear(
            &normed,
            p,
            &e.patch_encoder,
            &mut ctx_pre,
            d,
            Epilogue::Store,
        );
        ctx_pre.iter_mut().zip(&e.pos).for_each(|(x, pe)| *x += pe);
        let lin = |name: &str, l| GLinear::new(gpu, name, l);
        let norm = |name: &str, n| GNorm::new(gpu, name, n);
        GWeights {
            ctx_pre: gpu.upload("ctx_pre", &ctx_pre),
            pos: gpu.upload("encoder.pos", &e.pos),
            img: lin("encoder.img_encoder", &e.img_encoder),
            enc_action: lin("encoder.action_encoder", &e.action_encoder),
            enc_pose: lin("encoder.pose_encoder", &e.pose_encoder),
            enc_pre_norm: norm("encoder.pre_norm", &e.pre_norm),
            enc_patch_encoder: lin("encoder.patch_encoder", &e.patch_encoder),
            enc_mid_norm: norm("encoder.mid_norm", &e.mid_norm),
            enc_layers: e
                .layers
                .iter()
                .map(|l| GEncLayer {
                    attn: GAttn::new(gpu, "encoder.self_attn", &l.self_attn),
                    l1: lin("encoder.linear1", &l.linear1),
                    l2: lin("encoder.linear2", &l.linear2),
                    n1: norm("encoder.norm1", &l.norm1),
                    n2: norm("encoder.norm2", &l.norm2),
                })
                .collect(),
            enc_post_norm: norm("encoder.post_norm", &e.post_norm),
            enc_patch_decoder: lin("encoder.patch_decoder", &e.patch_decoder),
            action_encoder: lin("action_encoder", &w.action_encoder),
            pose_encoder: lin("pose_encoder", &w.pose_encoder),
            pre_norm: norm("pre_norm", &w.pre_norm),
            patch_encoder: lin("patch_encoder", &w.patch_encoder),
            patch_decoder: lin("patch_decoder", &w.patch_decoder),
            mid_norm: norm("mid_norm", &w.mid_norm),
            post_norm: norm("post_norm", &w.post_norm),
            mask_actions: gpu.upload("input_mask_actions", &w.input_mask_actions),
            mask_poses: gpu.upload("input_mask_poses", &w.input_mask_poses),
            dec_layers: w
                .decoder_layers
                .iter()
                .map(|l| GDecLayer {
                    self_attn: GAttn::new(gpu, "decoder.self_attn", &l.self_attn),
                    cross_attn: GAttn::new(gpu, "decoder.multihead_attn", &l.cross_attn),
                    l1: lin("decoder.linear1", &l.linear1),
                    l2: lin("decoder.linear2", &l.linear2),
                    n1: norm("decoder.norm1", &l.norm1),
                    n2: norm("decoder.norm2", &l.norm2),
                    n3: norm("decoder.norm3", &l.norm3),
                })
                .collect(),
            pose_decoder: lin("pose_decoder", &w.pose_decoder),
            action_decoder: lin("action_decoder", &w.action_decoder),
        }
    }
}

/// Activation buffers for `max_batch` candidates, reused by every forward.
#[derive(Debug)]
struct Scratch {
    patches: wgpu::Buffer,
    actions: wgpu::Buffer,
    poses: wgpu::Buffer,
    future_actions: wgpu::Buffer,
    future_poses: wgpu::Buffer,
    emb: wgpu::Buffer,
    emb_n: wgpu::Buffer,
    tok: wgpu::Buffer,
    x_pre: wgpu::Buffer,
    x: wgpu::Buffer,
    h: wgpu::Buffer,
    qkv: wgpu::Buffer,
    att: wgpu::Buffer,
    ff: wgpu::Buffer,
    xc: wgpu::Buffer,
    hq: wgpu::Buffer,
    q: wgpu::Buffer,
    encoded: wgpu::Buffer,
    memory: wgpu::Buffer,
    cross_kv: Vec<wgpu::Buffer>,
    qtmp: wgpu::Buffer,
    qcat: wgpu::Buffer,
    xd: wgpu::Buffer,
    /// `[B·P, 8]`: predicted poses (`B·P·6` values) then actions (`B·P·2`).
    out: wgpu::Buffer,
    staging: wgpu::Buffer,
}

/// Row strides that depend on the configuration.
#[derive(Debug, Clone, Copy)]
struct Dims {
    d: usize,
    p: usize,
    t: usize,
    n: usize,
    heads: usize,
    /// Row stride of the patches (`S²` padded to 4).
    ld_patch: usize,
    /// Row stride of the feed-forward activations (`F` padded to 4).
    ld_ff: usize,
}

impl Dims {
    fn of(w: &Weights) -> Dims {
        let c = w.config;
        Dims {
            d: c.d_model,
            p: c.pred_len,
            t: c.history_len,
            n: c.enc_tokens(),
            heads: c.nhead,
            ld_patch: pad4(c.patch_len()),
            ld_ff: pad4(c.dim_feedforward),
        }
    }
}

impl Scratch {
    fn new(gpu: &Gpu, dm: &Dims, layers: usize, b: usize) -> Scratch {
        let (d, rows_t, rows_e, rows_c) = (dm.d, b * dm.t, b * dm.n, b * dm.p);
        let z = |name: &str, len: usize| gpu.zeroed(name, len);
        Scratch {
            patches: z("patches", rows_t * dm.ld_patch),
            actions: z("actions", rows_t * 4),
            poses: z("poses", rows_t * 8),
            future_actions: z("future_actions", rows_c * 4),
            future_poses: z("future_poses", rows_c * 8),
            emb: z("emb", rows_t * d),
            emb_n: z("emb_n", rows_t * d),
            tok: z("tok", rows_t * d),
            x_pre: z("x_pre", rows_e * d),
            x: z("x", rows_e * d),
            h: z("h", rows_e * d),
            qkv: z("qkv", rows_e * 3 * d),
            att: z("att", rows_e * d),
            ff: z("ff", rows_e * dm.ld_ff),
            xc: z("xc", rows_c * d),
            hq: z("hq", rows_c * d),
            q: z("q", rows_c * d),
            encoded: z("encoded", rows_c * d),
            memory: z("memory", rows_c * d),
            cross_kv: (0..layers).map(|_| z("cross_kv", rows_c * 2 * d)).collect(),
            qtmp: z("qtmp", rows_c * d),
            qcat: z("qcat", rows_c * d),
            xd: z("xd", rows_c * d),
            out: z("out", rows_c * 8),
            staging: gpu.staging(rows_c * 8),
        }
    }

    /// Bytes of the largest buffer a kernel binds.
    fn largest_binding(dm: &Dims, b: usize) -> u64 {
        let rows_e = b * dm.n;
        let widest = (3 * dm.d).max(dm.ld_ff);
        4 * (rows_e * widest).max(b * dm.t * dm.ld_patch) as u64
    }
}

/// The mutable half of the model: scratch, parameter arena and bind groups, one forward at a
/// time.
#[derive(Debug)]
struct State {
    scratch: Scratch,
    uniforms: Uniforms,
    cache: BindCache,
}

/// The four kernel families' pipelines.
#[derive(Debug)]
struct Kernels {
    gemm: Gemm,
    norm: Norm,
    attn: Attention,
    embed: Embed,
}

/// The encoder's output for a batch of histories, on the device, ready for any number of
/// decodes. A context of batch 1 serves a decode of any batch (shared keys and values).
#[derive(Debug)]
pub struct GpuContext {
    batch: usize,
    /// `[B, P, D]` encoder output.
    encoded: wgpu::Buffer,
    /// `[B, P, D]` decoder memory.
    memory: wgpu::Buffer,
    /// Per decoder layer, `[B·P, 2D]`: the cross-attention keys and values of the memory.
    cross_kv: Vec<wgpu::Buffer>,
}

impl GpuContext {
    /// Number of candidates the context was encoded for.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

/// The GPU implementation of the model over shared weights.
#[derive(Debug)]
pub struct GpuModel {
    w: Arc<Weights>,
    gpu: Arc<Gpu>,
    k: Kernels,
    g: GWeights,
    dims: Dims,
    max_batch: usize,
    state: Mutex<State>,
}

/// Candidate range of one slice of a larger batch.
#[derive(Debug, Clone, Copy)]
struct Slice {
    start: usize,
    len: usize,
}

impl GpuModel {
    /// Uploads the weights and allocates activations for `max_batch` candidates per
    /// submission, after checking the device's limits.
    pub fn new(w: Arc<Weights>, gpu: Arc<Gpu>, max_batch: usize) -> Result<GpuModel> {
        if max_batch == 0 {
            return Err(Error::input("max_batch", "must be at least 1"));
        }
        let dims = Dims::of(&w);
        if dims.n > crate::gpu::attention::MAX_KEYS {
            return Err(backend_error(format!(
                "the encoder's {} tokens exceed the attention kernel's {} keys",
                dims.n,
                crate::gpu::attention::MAX_KEYS
            )));
        }
        gpu.check(&Needs {
            max_binding_bytes: Scratch::largest_binding(&dims, max_batch),
            max_workgroups_per_dimension: (max_batch * dims.n).div_ceil(32) as u32,
        })?;
        let k = Kernels {
            gemm: Gemm::new(&gpu),
            norm: Norm::new(&gpu),
            attn: Attention::new(&gpu),
            embed: Embed::new(&gpu),
        };
        let g = GWeights::new(&gpu, &w);
        let state = State {
            scratch: Scratch::new(&gpu, &dims, w.decoder_layers.len(), max_batch),
            uniforms: Uniforms::new(&gpu, MAX_DISPATCHES),
            cache: BindCache::default(),
        };
        Ok(GpuModel {
            w,
            gpu,
            k,
            g,
            dims,
            max_batch,
            state: Mutex::new(state),
        })
    }

    /// The weights this model runs.
    pub fn weights(&self) -> &Arc<Weights> {
        &self.w
    }

    /// The device.
    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }

    /// Candidates per submission (larger batches run in slices of this size).
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    fn slices(&self, batch: usize) -> impl Iterator<Item = Slice> + use<> {
        let max = self.max_batch;
        (0..batch).step_by(max).map(move |start| Slice {
            start,
            len: max.min(batch - start),
        })
    }

    fn lock(&self) -> Result<std::sync::MutexGuard<'_, State>> {
        self.state
            .lock()
            .map_err(|_| backend_error("an earlier forward panicked; the GPU model is unusable"))
    }

    /// Encodes a batch of histories into a context on the device (one submit per slice).
    pub fn encode(&self, h: &History<'_>) -> Result<GpuContext> {
        h.validate(&self.w.config)?;
        let dm = self.dims;
        let rows_c = h.batch * dm.p;
        let ctx = GpuContext {
            batch: h.batch,
            encoded: self.gpu.zeroed("context.encoded", rows_c * dm.d),
            memory: self.gpu.zeroed("context.memory", rows_c * dm.d),
            cross_kv: (0..self.w.decoder_layers.len())
                .map(|_| self.gpu.zeroed("context.cross_kv", rows_c * 2 * dm.d))
                .collect(),
        };
        let mut st = self.lock()?;
        for s in self.slices(h.batch) {
            self.upload_history(&st.scratch, h, s);
            let State {
                scratch,
                uniforms,
                cache,
            } = &mut *st;
            let mut rec = Recorder::new(&self.gpu, cache, uniforms);
            self.record_encode(&mut rec, scratch, s.len)?;
            let mut encoder = self.encoder();
            rec.finish(&mut encoder);
            // Out of the scratch into this slice's rows of the context.
            let row = (4 * dm.p * dm.d) as u64;
            let (at, len) = (row * s.start as u64, row * s.len as u64);
            encoder.copy_buffer_to_buffer(&scratch.encoded, 0, &ctx.encoded, at, len);
            encoder.copy_buffer_to_buffer(&scratch.memory, 0, &ctx.memory, at, len);
            for (src, dst) in scratch.cross_kv.iter().zip(&ctx.cross_kv) {
                encoder.copy_buffer_to_buffer(src, 0, dst, 2 * at, 2 * len);
            }
            self.gpu.queue.submit([encoder.finish()]);
        }
        Ok(ctx)
    }

    /// Decodes `batch` candidates against a context of batch 1 (shared) or `batch`.
    pub fn decode(&self, ctx: &GpuContext, f: &Futures<'_>, batch: usize) -> Result<Prediction> {
        if ctx.batch != 1 && ctx.batch != batch {
            return Err(Error::input(
                "context",
                format!(
                    "encoded for {} candidates, cannot serve a decode of {batch}",
                    ctx.batch
                ),
            ));
        }
        if batch == 0 {
            return Err(Error::input("batch", "must hold at least one candidate"));
        }
        f.validate(&self.w.config, batch)?;
        let dm = self.dims;
        let shared = ctx.batch == 1;
        let mut pred = empty_prediction(batch, dm.p);
        let mut st = self.lock()?;
        for s in self.slices(batch) {
            self.upload_futures(&st.scratch, f, s);
            let State {
                scratch,
                uniforms,
                cache,
            } = &mut *st;
            let mut encoder = self.encoder();
            // This slice's cross-attention keys and values into the scratch (all of them for a
            // shared context).
            let row = (4 * dm.p * 2 * dm.d) as u64;
            let (at, len) = if shared {
                (0, row)
            } else {
                (row * s.start as u64, row * s.len as u64)
            };
            for (src, dst) in ctx.cross_kv.iter().zip(&scratch.cross_kv) {
                encoder.copy_buffer_to_buffer(src, at, dst, 0, len);
            }
            let mut rec = Recorder::new(&self.gpu, cache, uniforms);
            self.record_decode(&mut rec, scratch, f, s.len, shared)?;
            rec.finish(&mut encoder);
            self.read_prediction(encoder, scratch, s, &mut pred)?;
        }
        Ok(pred)
    }

    /// Encode and decode in one submission per slice (the context is per candidate).
    pub fn forward(&self, h: &History<'_>, f: &Futures<'_>) -> Result<Prediction> {
        h.validate(&self.w.config)?;
        f.validate(&self.w.config, h.batch)?;
        let mut pred = empty_prediction(h.batch, self.dims.p);
        let mut st = self.lock()?;
        for s in self.slices(h.batch) {
            self.upload_history(&st.scratch, h, s);
            self.upload_futures(&st.scratch, f, s);
            let State {
                scratch,
                uniforms,
                cache,
            } = &mut *st;
            let mut rec = Recorder::new(&self.gpu, cache, uniforms);
            self.record_encode(&mut rec, scratch, s.len)?;
            self.record_decode(&mut rec, scratch, f, s.len, false)?;
            let mut encoder = self.encoder();
            rec.finish(&mut encoder);
            self.read_prediction(encoder, scratch, s, &mut pred)?;
        }
        Ok(pred)
    }

    /// Reads a context's `[B, P, D]` decoder memory back to the host.
    pub fn read_memory(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        self.gpu
            .read(&ctx.memory, ctx.batch * self.dims.p * self.dims.d)
    }

    /// Reads a context's `[B, P, D]` encoder output back to the host.
    pub fn read_encoded(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        self.gpu
            .read(&ctx.encoded, ctx.batch * self.dims.p * self.dims.d)
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("vertiformer forward"),
            })
    }

    /// Writes slice `s` of the history into the scratch inputs, rows padded to 4.
    fn upload_history(&self, sc: &Scratch, h: &History<'_>, s: Slice) {
        let (t, s2) = (self.dims.t, self.w.config.patch_len());
        let rows = s.start * t..(s.start + s.len) * t;
        self.write_rows(&sc.patches, h.patches, s2, self.dims.ld_patch, rows.clone());
        self.write_rows(&sc.actions, h.actions, 2, 4, rows.clone());
        self.write_rows(&sc.poses, h.poses, 6, 8, rows);
    }

    /// Writes slice `s` of the given futures into the scratch inputs, rows padded to 4.
    fn upload_futures(&self, sc: &Scratch, f: &Futures<'_>, s: Slice) {
        let p = self.dims.p;
        let rows = s.start * p..(s.start + s.len) * p;
        if let Some(a) = f.actions {
            self.write_rows(&sc.future_actions, a, 2, 4, rows.clone());
        }
        if let Some(po) = f.poses {
            self.write_rows(&sc.future_poses, po, 6, 8, rows);
        }
    }

    fn write_rows(
        &self,
        dst: &wgpu::Buffer,
        src: &[f32],
        width: usize,
        ld: usize,
        rows: std::ops::Range<usize>,
    ) {
        let src = &src[rows.start * width..rows.end * width];
        let data: Vec<f32> = if width == ld {
            src.to_vec()
        } else {
            let mut out = vec![0f32; rows.len() * ld];
            for (o, i) in out.chunks_mut(ld).zip(src.chunks(width)) {
                o[..width].copy_from_slice(i);
            }
            out
        };
        self.gpu
            .queue
            .write_buffer(dst, 0, bytemuck::cast_slice(&data));
    }

    /// Copies the predictions to the staging buffer, submits, waits and reads them into
    /// rows `s` of `pred`.
    fn read_prediction(
        &self,
        mut encoder: wgpu::CommandEncoder,
        sc: &Scratch,
        s: Slice,
        pred: &mut Prediction,
    ) -> Result<()> {
        let rows = s.len * self.dims.p;
        encoder.copy_buffer_to_buffer(&sc.out, 0, &sc.staging, 0, 4 * 8 * rows as u64);
        self.gpu.queue.submit([encoder.finish()]);
        let values = self.gpu.map_read(&sc.staging, 8 * rows)?;
        let r0 = s.start * self.dims.p;
        pred.poses[6 * r0..6 * (r0 + rows)].copy_from_slice(&values[..6 * rows]);
        pred.actions[2 * r0..2 * (r0 + rows)].copy_from_slice(&values[6 * rows..]);
        Ok(())
    }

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
        self.k.gemm.record(rec, ops, &shape)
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
        self.k.gemm.record(rec, ops, &shape)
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
        self.k.norm.record(rec, ops, &shape)
    }

    /// `out = attention(q, k, v)` for `batch` candidates; every operand row is `stride` wide.
    #[allow(clippy::too_many_arguments)]
    fn attention(
        &self,
        rec: &mut Recorder<'_>,
        shape: AttnShape,
        batch: usize,
        q: (&wgpu::Buffer, Place),
        kv: (&wgpu::Buffer, Place, Place),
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
        self.k.attn.record(rec, shape, batch, ops, &at)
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
        self.k
            .embed
            .record(rec, CopyOperands { src, add, dst }, &shape)
    }

    /// The encoder for `b` candidates (SPEC §3): scratch inputs → `encoded`, `memory` and the
    /// cross-attention keys and values, all in the scratch.
    fn record_encode(&self, rec: &mut Recorder<'_>, sc: &Scratch, b: usize) -> Result<()> {
        let g = &self.g;
        let Dims { d, p, t, n, .. } = self.dims;
        let (rows_t, rows, crows) = (b * t, b * n, b * p);

        // Token embeddings [pa | aa | po], pre_norm, patch_encoder.
        let st = Epilogue::Store;
        self.linear(
            rec,
            &sc.patches,
            self.dims.ld_patch,
            rows_t,
            &g.img,
            &sc.emb,
            d,
            0,
            st,
        )?;
        self.linear(
            rec,
            &sc.actions,
            4,
            rows_t,
            &g.enc_action,
            &sc.emb,
            d,
            d / 2,
            st,
        )?;
        self.linear(
            rec,
            &sc.poses,
            8,
            rows_t,
            &g.enc_pose,
            &sc.emb,
            d,
            3 * d / 4,
            st,
        )?;
        let contiguous = (d, 0);
        let rms = NormKind::Rms;
        let emb_n = &sc.emb_n;
        self.norm(
            rec,
            rms,
            &sc.emb,
            contiguous,
            rows_t,
            &g.enc_pre_norm,
            emb_n,
            contiguous,
        )?;
        let pe = &g.enc_patch_encoder;
        self.linear(rec, &sc.emb_n, d, rows_t, pe, &sc.tok, d, 0, st)?;

        // Sequence [context tokens; history tokens + positions], then mid_norm.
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
        )?;

        let full = AttnShape {
            queries: n,
            keys: n,
            d_model: d,
            heads: self.dims.heads,
            causal: false,
        };
        let layers = &g.enc_layers;
        let (last, body) = match layers.split_last() {
            Some((last, body)) => (Some(last), body),
            None => (None, &layers[..]),
        };
        let ln = NormKind::Layer;
        for l in body {
            self.norm(rec, ln, &sc.x, contiguous, rows, &l.n1, &sc.h, contiguous)?;
            let (qkv, op) = (&l.attn.in_proj, &l.attn.out_proj);
            self.linear(rec, &sc.h, d, rows, qkv, &sc.qkv, 3 * d, 0, st)?;
            let r = |offset| place(3 * d, offset, n);
            let kv = (&sc.qkv, r(d), r(2 * d));
            self.attention(rec, full, b, (&sc.qkv, r(0)), kv, &sc.att)?;
            let acc = Epilogue::Accumulate;
            self.linear(rec, &sc.att, d, rows, op, &sc.x, d, 0, acc)?;
            self.feed_forward(rec, sc, &sc.x, rows, (&l.l1, &l.l2), &l.n2)?;
        }

        // Context rows only from here on.
        let gather = CopyShape {
            rows: crows,
            width: d,
            per: p,
            src: rows_of(d, 0, n, 0),
            dst: rows_of(d, 0, p, 0),
            add: None,
        };
        self.copy(rec, &sc.x, None, &sc.xc, gather)?;
        if let Some(l) = last {
            // Keys and values over all tokens; queries, residual and feed-forward for the P
            // context tokens only.
            self.norm(rec, ln, &sc.x, contiguous, rows, &l.n1, &sc.h, contiguous)?;
            self.projection(rec, &sc.h, rows, &l.attn, 1, &sc.qkv)?;
            self.copy(rec, &sc.h, None, &sc.hq, gather)?;
            self.projection(rec, &sc.hq, crows, &l.attn, 0, &sc.q)?;
            let shape = AttnShape { queries: p, ..full };
            let kv = (&sc.qkv, place(2 * d, 0, n), place(2 * d, d, n));
            self.attention(rec, shape, b, (&sc.q, place(d, 0, p)), kv, &sc.att)?;
            let (op, acc) = (&l.attn.out_proj, Epilogue::Accumulate);
            self.linear(rec, &sc.att, d, crows, op, &sc.xc, d, 0, acc)?;
            self.feed_forward(rec, sc, &sc.xc, crows, (&l.l1, &l.l2), &l.n2)?;
        }
        let post = &g.enc_post_norm;
        self.norm(rec, rms, &sc.xc, contiguous, crows, post, &sc.h, contiguous)?;
        let pd = &g.enc_patch_decoder;
        self.linear(rec, &sc.h, d, crows, pd, &sc.encoded, d, 0, st)?;
        let pe = &g.patch_encoder;
        self.linear(rec, &sc.encoded, d, crows, pe, &sc.memory, d, 0, st)?;
        for (l, kv) in g.dec_layers.iter().zip(&sc.cross_kv) {
            self.projection(rec, &sc.memory, crows, &l.cross_attn, 1, kv)?;
        }
        Ok(())
    }

    /// The decoder for `b` candidates (SPEC §4) against the scratch's cross-attention keys and
    /// values (`shared`: one context row block for all candidates) → `out`.
    fn record_decode(
        &self,
        rec: &mut Recorder<'_>,
        sc: &Scratch,
        f: &Futures<'_>,
        b: usize,
        shared: bool,
    ) -> Result<()> {
        let g = &self.g;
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
        for (l, kv) in g.dec_layers.iter().zip(&sc.cross_kv) {
            self.norm(rec, ln, &sc.xd, contiguous, rows, &l.n1, &sc.h, contiguous)?;
            let (qkv, op) = (&l.self_attn.in_proj, &l.self_attn.out_proj);
            self.linear(rec, &sc.h, d, rows, qkv, &sc.qkv, 3 * d, 0, st)?;
            let r = |offset| place(3 * d, offset, p);
            let self_kv = (&sc.qkv, r(d), r(2 * d));
            self.attention(rec, causal, b, (&sc.qkv, r(0)), self_kv, &sc.att)?;
            self.linear(rec, &sc.att, d, rows, op, &sc.xd, d, 0, acc)?;

            self.norm(rec, ln, &sc.xd, contiguous, rows, &l.n2, &sc.h, contiguous)?;
            self.projection(rec, &sc.h, rows, &l.cross_attn, 0, &sc.q)?;
            let cross_kv = (kv, place(2 * d, 0, ctx_rows), place(2 * d, d, ctx_rows));
            self.attention(rec, causal, b, (&sc.q, place(d, 0, p)), cross_kv, &sc.att)?;
            let op = &l.cross_attn.out_proj;
            self.linear(rec, &sc.att, d, rows, op, &sc.xd, d, 0, acc)?;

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
        self.linear(rec, &sc.qtmp, d, rows, pd, &sc.out, 6, 0, st)?;
        self.linear(rec, &sc.qtmp, d, rows, ad, &sc.out, 2, 6 * rows, st)
    }
}

fn place(stride: usize, offset: usize, rows_per_candidate: usize) -> Place {
    Place {
        stride,
        offset,
        rows_per_candidate,
    }
}

fn rows_of(stride: usize, offset: usize, group: usize, first: usize) -> RowMap {
    RowMap {
        stride,
        offset,
        group,
        first,
    }
}

fn empty_prediction(batch: usize, p: usize) -> Prediction {
    Prediction {
        batch,
        poses: vec![0.0; batch * p * 6],
        actions: vec![0.0; batch * p * 2],
    }
}
