//! The VertiFormer forward on the GPU (SPEC §3–4), step for step the CPU path's
//! (`cpu/forward.rs`): **encode** (history → context) and **decode** (context + futures →
//! predictions), with the shared-context decode (cross-attention keys and values of a batch-1
//! context read with candidate stride 0).
//!
//! Weights are uploaded once; activation buffers are sized for a maximum batch and reused (a
//! larger batch is run in slices of that size). Each forward, encode or decode slice is one
//! command encoder, one compute pass, one submit and (for predictions) one readback.
//!
//! This module holds the public model and its submissions; the device weights are in
//! `gpu/weights.rs`, the activation buffers in `gpu/scratch.rs` and the recording of the
//! encoder's and decoder's dispatches in `gpu/record.rs`.

use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::gpu::attention::Attention;
use crate::gpu::context::{Gpu, Needs, backend_error};
use crate::gpu::embed::Embed;
use crate::gpu::gemm::Gemm;
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};
use crate::gpu::norm::Norm;
use crate::gpu::scratch::{
    ACTION_DIM, ACTION_LD, Dims, OutputLayout, POSE_LD, Scratch, WindowLayout,
};
use crate::gpu::weights::GWeights;
use crate::model::Precision;
use crate::model::io::{Futures, History, Prediction};
use crate::model::weights::Weights;
use crate::world::POSE_DIM;

/// Dispatches one submission may hold: a forward of the paper model records about 150, the
/// resident MPPI cycle (`planner/resident/`) six encodes and six decodes plus its own kernels.
const MAX_DISPATCHES: usize = 4096;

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
pub(super) struct Kernels {
    pub(super) gemm: Gemm,
    pub(super) norm: Norm,
    pub(super) attn: Attention,
    pub(super) embed: Embed,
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
    /// `[B·P, L·2D]`: every decoder layer's cross-attention keys and values of the memory.
    cross_kv: wgpu::Buffer,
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
    /// The host weights (the configuration and the statistics are read from them).
    pub(super) weights: Arc<Weights>,
    gpu: Arc<Gpu>,
    /// The kernels' pipelines.
    pub(super) kernels: Kernels,
    /// The weights on the device.
    pub(super) device_weights: GWeights,
    /// The configuration's sizes and row strides.
    pub(super) dims: Dims,
    max_batch: usize,
    /// f32, or f16 weights.
    precision: Precision,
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
        GpuModel::with_precision(w, gpu, max_batch, Precision::F32)
    }

    /// [`GpuModel::new`] in `precision`: f32, or f16 weights (stored in half precision, read
    /// into f32 arithmetic) where the adapter has `shader-f16`; bf16 is an error naming
    /// `--precision` (a CPU precision).
    pub fn with_precision(
        w: Arc<Weights>,
        gpu: Arc<Gpu>,
        max_batch: usize,
        precision: Precision,
    ) -> Result<GpuModel> {
        let half = gpu.half_weights(precision)?;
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
            max_binding_bytes: Scratch::largest_binding(&dims, w.decoder_layers.len(), max_batch),
            max_workgroups_per_dimension: (max_batch * dims.n).div_ceil(32) as u32,
        })?;
        let k = Kernels {
            gemm: Gemm::with_weights(&gpu, gpu.style(), half)?,
            norm: Norm::new(&gpu)?,
            attn: Attention::new(&gpu)?,
            embed: Embed::new(&gpu)?,
        };
        let g = GWeights::new(&gpu, &w, half, k.gemm.folds_norms())?;
        let state = State {
            scratch: Scratch::new(&gpu, &dims, w.decoder_layers.len(), max_batch)?,
            uniforms: Uniforms::new(&gpu, MAX_DISPATCHES)?,
            cache: BindCache::default(),
        };
        Ok(GpuModel {
            precision,
            weights: w,
            gpu,
            kernels: k,
            device_weights: g,
            dims,
            max_batch,
            state: Mutex::new(state),
        })
    }

    /// The weights this model runs.
    pub fn weights(&self) -> &Arc<Weights> {
        &self.weights
    }

    /// The device.
    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }

    /// The precision of the weights ([`GpuModel::with_precision`]).
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Decoder layers.
    fn layers(&self) -> usize {
        self.weights.decoder_layers.len()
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
        h.validate(&self.weights.config)?;
        let dm = self.dims;
        let rows_c = h.batch * dm.p;
        let ctx = GpuContext {
            batch: h.batch,
            encoded: self.gpu.zeroed("context.encoded", rows_c * dm.d)?,
            memory: self.gpu.zeroed("context.memory", rows_c * dm.d)?,
            cross_kv: self
                .gpu
                .zeroed("context.cross_kv", rows_c * 2 * dm.d * self.layers())?,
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
            let kv = 2 * self.layers() as u64;
            encoder.copy_buffer_to_buffer(&scratch.cross_kv, 0, &ctx.cross_kv, kv * at, kv * len);
            self.gpu.submit("the encode", encoder)?;
        }
        Ok(ctx)
    }

    /// Decodes `batch` candidates against a context of batch 1 (shared) or `batch`.
    pub fn decode(&self, ctx: &GpuContext, f: &Futures<'_>, batch: usize) -> Result<Prediction> {
        f.validate_decode(&self.weights.config, ctx.batch, batch)?;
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
            let row = (4 * dm.p * 2 * dm.d * self.layers()) as u64;
            let (at, len) = if shared {
                (0, row)
            } else {
                (row * s.start as u64, row * s.len as u64)
            };
            encoder.copy_buffer_to_buffer(&ctx.cross_kv, at, &scratch.cross_kv, 0, len);
            let mut rec = Recorder::new(&self.gpu, cache, uniforms);
            self.record_decode(&mut rec, scratch, f, s.len, shared)?;
            rec.finish(&mut encoder);
            self.read_prediction(encoder, scratch, s, &mut pred)?;
        }
        Ok(pred)
    }

    /// Encode and decode in one submission per slice (the context is per candidate).
    pub fn forward(&self, h: &History<'_>, f: &Futures<'_>) -> Result<Prediction> {
        let mut pred = empty_prediction(h.batch, self.dims.p);
        self.each_forward_slice(h, f, |rec, scratch, s| {
            let mut encoder = self.encoder();
            rec.finish(&mut encoder);
            self.read_prediction(encoder, scratch, s, &mut pred)
        })?;
        Ok(pred)
    }

    /// Validates the inputs, then for each slice uploads its inputs, records its encode and
    /// decode into a recorder and hands that to `submit` (which finishes, submits and reads).
    fn each_forward_slice(
        &self,
        h: &History<'_>,
        f: &Futures<'_>,
        mut submit: impl FnMut(Recorder<'_>, &Scratch, Slice) -> Result<()>,
    ) -> Result<()> {
        h.validate(&self.weights.config)?;
        f.validate(&self.weights.config, h.batch)?;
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
            submit(rec, scratch, s)?;
        }
        Ok(())
    }

    /// [`GpuModel::forward`] with every dispatch timed on the device (each in a compute pass of
    /// its own, so the sum exceeds an untimed forward by the passes' overhead): the dispatch
    /// count and, where the adapter has timestamp queries, the device time by kernel class
    /// ([`crate::gpu::kernel_class`]), summed over the slices.
    pub fn profile_forward(&self, h: &History<'_>, f: &Futures<'_>) -> Result<ForwardProfile> {
        let mut pred = empty_prediction(h.batch, self.dims.p);
        let mut profile = ForwardProfile {
            dispatches: 0,
            by_class: self.gpu.has_timestamps().then(Vec::new),
        };
        self.each_forward_slice(h, f, |rec, scratch, s| {
            profile.dispatches += rec.dispatches();
            let mut encoder = self.encoder();
            let timed = rec.finish_each_timed(&mut encoder)?;
            self.read_prediction(encoder, scratch, s, &mut pred)?;
            if let (Some((t, names)), Some(by)) = (timed, profile.by_class.as_mut()) {
                for (name, ms) in names.iter().zip(t.read_ms(&self.gpu)?) {
                    let class = crate::gpu::kernel::class_of(name);
                    match by.iter_mut().find(|(c, _)| *c == class) {
                        Some((_, total)) => *total += ms,
                        None => by.push((class, ms)),
                    }
                }
            }
            Ok(())
        })?;
        Ok(profile)
    }

    /// The scratch's history-window layout, which the resident planner writes its window in.
    pub(crate) fn window_layout(&self) -> WindowLayout {
        self.dims.window()
    }

    /// Runs `f` over the scratch buffers, the bind-group cache and the uniform arena while
    /// holding the model's lock: for recorders in `gpu` that chain their own dispatches with
    /// the forward's in one submission (the resident planner).
    pub(crate) fn with_state<R>(
        &self,
        f: impl FnOnce(&Scratch, &mut BindCache, &mut Uniforms) -> Result<R>,
    ) -> Result<R> {
        let mut st = self.lock()?;
        let State {
            scratch,
            uniforms,
            cache,
        } = &mut *st;
        f(scratch, cache, uniforms)
    }

    /// Reads a context's `[B, P, D]` decoder memory back to the host (the tests' view of the
    /// encoder; see [`crate::gpu::test_support`]).
    pub(crate) fn read_memory(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
        self.gpu
            .read(&ctx.memory, ctx.batch * self.dims.p * self.dims.d)
    }

    /// Reads a context's `[B, P, D]` encoder output back to the host (tests only, as
    /// [`GpuModel::read_memory`]).
    pub(crate) fn read_encoded(&self, ctx: &GpuContext) -> Result<Vec<f32>> {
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
        let (t, s2) = (self.dims.t, self.weights.config.patch_len());
        let rows = s.start * t..(s.start + s.len) * t;
        let [pp, pa, pd] = self.dims.window().parts();
        let [wp, wa, wd] = WindowLayout::widths(s2);
        self.write_rows(&sc.patches, h.patches, wp, pp.stride, rows.clone());
        self.write_rows(&sc.actions, h.actions, wa, pa.stride, rows.clone());
        self.write_rows(&sc.poses, h.poses, wd, pd.stride, rows);
    }

    /// Writes slice `s` of the given futures into the scratch inputs, rows padded to 4.
    fn upload_futures(&self, sc: &Scratch, f: &Futures<'_>, s: Slice) {
        let p = self.dims.p;
        let rows = s.start * p..(s.start + s.len) * p;
        if let Some(a) = f.actions {
            self.write_rows(&sc.future_actions, a, ACTION_DIM, ACTION_LD, rows.clone());
        }
        if let Some(po) = f.poses {
            self.write_rows(&sc.future_poses, po, POSE_DIM, POSE_LD, rows);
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
        let out = OutputLayout { rows };
        encoder.copy_buffer_to_buffer(&sc.out, 0, &sc.staging, 0, 4 * out.len() as u64);
        self.gpu.submit("a forward or decode", encoder)?;
        let values = self.gpu.map_read(&sc.staging, out.len())?;
        let r0 = s.start * self.dims.p;
        let (poses, actions) = (out.poses(), out.actions());
        let rows_out = values.chunks_exact(poses.stride).take(rows);
        let dst = pred.poses[POSE_DIM * r0..]
            .chunks_exact_mut(POSE_DIM)
            .zip(pred.actions[ACTION_DIM * r0..].chunks_exact_mut(ACTION_DIM));
        for (row, (pose, action)) in rows_out.zip(dst) {
            pose.copy_from_slice(&row[poses.offset..][..POSE_DIM]);
            action.copy_from_slice(&row[actions.offset..][..ACTION_DIM]);
        }
        Ok(())
    }
}

/// What [`GpuModel::profile_forward`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardProfile {
    /// Dispatches in the forward's one submission.
    pub dispatches: usize,
    /// Device milliseconds per kernel class, in the order each class first ran; `None` where
    /// the adapter has no timestamp queries.
    pub by_class: Option<Vec<(&'static str, f64)>>,
}

fn empty_prediction(batch: usize, p: usize) -> Prediction {
    Prediction {
        batch,
        poses: vec![0.0; batch * p * POSE_DIM],
        actions: vec![0.0; batch * p * ACTION_DIM],
    }
}
