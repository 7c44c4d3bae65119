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

/// Row stride of an action row in the scratch's windows: 2 values padded to 4.
pub(crate) const ACTION_LD: usize = 4;
/// Row stride of a pose or pose-delta row: 6 values padded to 8.
pub(crate) const POSE_LD: usize = 8;

/// The one definition of the scratch's padded history window: for `T` slots, patch rows
/// `ld_patch` apart, action rows [`ACTION_LD`] apart and delta rows [`POSE_LD`] apart. The
/// forward writes a batch's windows row by row in it; the resident planner packs one window
/// (patches, then actions, then deltas) into a single upload and copies its parts out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct WindowLayout {
    /// History slots `T`.
    pub(crate) t: usize,
    /// Patch row stride (`S²` padded to 4).
    pub(crate) ld_patch: usize,
}

/// One part of a packed window: its offset (values), row stride and values used per row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct WindowRows {
    /// Offset of the part's first row in the packed window.
    pub(crate) offset: usize,
    /// Row stride.
    pub(crate) ld: usize,
    /// Values used per row.
    pub(crate) width: usize,
}

impl WindowLayout {
    /// The patches, actions and deltas of one packed window, in that order.
    pub(crate) fn parts(&self, patch_values: usize) -> [WindowRows; 3] {
        let (t, ld) = (self.t, self.ld_patch);
        [
            WindowRows {
                offset: 0,
                ld,
                width: patch_values,
            },
            WindowRows {
                offset: t * ld,
                ld: ACTION_LD,
                width: 2,
            },
            WindowRows {
                offset: t * (ld + ACTION_LD),
                ld: POSE_LD,
                width: 6,
            },
        ]
    }

    /// Values of one packed window.
    pub(crate) fn len(&self) -> usize {
        self.t * (self.ld_patch + ACTION_LD + POSE_LD)
    }

    /// One window (`[T, S²]` patches, `[T, 2]` actions, `[T, 6]` deltas, unpadded) packed into
    /// this layout, padding zero.
    pub(crate) fn pack(&self, patches: &[f32], actions: &[f32], deltas: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0f32; self.len()];
        let parts = self.parts(patches.len() / self.t.max(1));
        for (part, src) in parts.iter().zip([patches, actions, deltas]) {
            let rows = out[part.offset..].chunks_mut(part.ld);
            for (d, s) in rows.zip(src.chunks(part.width)).take(self.t) {
                d[..part.width].copy_from_slice(s);
            }
        }
        out
    }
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
    /// The history-window layout of these sizes.
    pub(super) fn window(&self) -> WindowLayout {
        WindowLayout {
            t: self.t,
            ld_patch: self.ld_patch,
        }
    }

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_packed_window_puts_each_row_at_its_part_offset_with_zero_padding() {
        let layout = WindowLayout { t: 2, ld_patch: 4 };
        let patches = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]; // S² = 3, padded to 4
        let actions = [7.0, 8.0, 9.0, 10.0];
        let deltas: Vec<f32> = (11..23).map(|v| v as f32).collect();
        let w = layout.pack(&patches, &actions, &deltas);
        assert_eq!(w.len(), 2 * (4 + ACTION_LD + POSE_LD));
        let [p, a, d] = layout.parts(3);
        assert_eq!((p.offset, a.offset, d.offset), (0, 8, 16));
        assert_eq!(
            &w[p.offset..a.offset],
            &[1.0, 2.0, 3.0, 0.0, 4.0, 5.0, 6.0, 0.0]
        );
        assert_eq!(
            &w[a.offset..d.offset],
            &[7.0, 8.0, 0.0, 0.0, 9.0, 10.0, 0.0, 0.0]
        );
        assert_eq!(
            &w[d.offset..d.offset + 8],
            &[11.0, 12.0, 13.0, 14.0, 15.0, 16.0, 0.0, 0.0]
        );
        assert_eq!(
            &w[d.offset + 8..],
            &[17.0, 18.0, 19.0, 20.0, 21.0, 22.0, 0.0, 0.0]
        );
    }
}
