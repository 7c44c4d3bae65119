//! Activation buffers of the GPU forward, allocated once for a maximum batch and reused by every
//! submission, and the configuration-dependent row strides that size them.

use crate::error::Result;
use crate::gpu::context::Gpu;
use crate::gpu::gemm::pad4;
use crate::model::weights::Weights;

/// Activation buffers for `max_batch` candidates, reused by every forward.
#[derive(Debug)]
pub(crate) struct Scratch {
    pub(crate) patches: wgpu::Buffer,
    pub(crate) actions: wgpu::Buffer,
    pub(crate) poses: wgpu::Buffer,
    pub(crate) future_actions: wgpu::Buffer,
    pub(super) future_poses: wgpu::Buffer,
    pub(super) emb: wgpu::Buffer,
    pub(super) emb_n: wgpu::Buffer,
    pub(super) tok: wgpu::Buffer,
    pub(super) x_pre: wgpu::Buffer,
    pub(super) x: wgpu::Buffer,
    pub(super) h: wgpu::Buffer,
    pub(super) qkv: wgpu::Buffer,
    pub(super) att: wgpu::Buffer,
    pub(super) ff: wgpu::Buffer,
    pub(super) xc: wgpu::Buffer,
    pub(super) hq: wgpu::Buffer,
    pub(super) q: wgpu::Buffer,
    pub(super) encoded: wgpu::Buffer,
    pub(super) memory: wgpu::Buffer,
    pub(super) cross_kv: Vec<wgpu::Buffer>,
    pub(super) qtmp: wgpu::Buffer,
    pub(super) qcat: wgpu::Buffer,
    pub(super) xd: wgpu::Buffer,
    /// `[B·P, 8]`: predicted poses (`B·P·6` values) then actions (`B·P·2`).
    pub(crate) out: wgpu::Buffer,
    pub(super) staging: wgpu::Buffer,
}

/// Row strides that depend on the configuration.
#[derive(Debug, Clone, Copy)]
pub(super) struct Dims {
    pub(super) d: usize,
    pub(super) p: usize,
    pub(super) t: usize,
    pub(super) n: usize,
    pub(super) heads: usize,
    /// Row stride of the patches (`S²` padded to 4).
    pub(super) ld_patch: usize,
    /// Row stride of the feed-forward activations (`F` padded to 4).
    pub(super) ld_ff: usize,
}

impl Dims {
    pub(super) fn of(w: &Weights) -> Dims {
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
    pub(super) fn new(gpu: &Gpu, dm: &Dims, layers: usize, b: usize) -> Result<Scratch> {
        let (d, rows_t, rows_e, rows_c) = (dm.d, b * dm.t, b * dm.n, b * dm.p);
        let z = |name: &str, len: usize| gpu.zeroed(name, len);
        Ok(Scratch {
            patches: z("patches", rows_t * dm.ld_patch)?,
            actions: z("actions", rows_t * 4)?,
            poses: z("poses", rows_t * 8)?,
            future_actions: z("future_actions", rows_c * 4)?,
            future_poses: z("future_poses", rows_c * 8)?,
            emb: z("emb", rows_t * d)?,
            emb_n: z("emb_n", rows_t * d)?,
            tok: z("tok", rows_t * d)?,
            x_pre: z("x_pre", rows_e * d)?,
            x: z("x", rows_e * d)?,
            h: z("h", rows_e * d)?,
            qkv: z("qkv", rows_e * 3 * d)?,
            att: z("att", rows_e * d)?,
            ff: z("ff", rows_e * dm.ld_ff)?,
            xc: z("xc", rows_c * d)?,
            hq: z("hq", rows_c * d)?,
            q: z("q", rows_c * d)?,
            encoded: z("encoded", rows_c * d)?,
            memory: z("memory", rows_c * d)?,
            cross_kv: (0..layers)
                .map(|_| z("cross_kv", rows_c * 2 * d))
                .collect::<Result<_>>()?,
            qtmp: z("qtmp", rows_c * d)?,
            qcat: z("qcat", rows_c * d)?,
            xd: z("xd", rows_c * d)?,
            out: z("out", rows_c * 8)?,
            staging: gpu.staging(rows_c * 8)?,
        })
    }

    /// Bytes of the largest buffer a kernel binds.
    pub(super) fn largest_binding(dm: &Dims, b: usize) -> u64 {
        let rows_e = b * dm.n;
        let widest = (3 * dm.d).max(dm.ld_ff);
        4 * (rows_e * widest).max(b * dm.t * dm.ld_patch) as u64
    }
}
