//! Activation buffers of the GPU forward, allocated once for a maximum batch and reused by every
//! submission, and the configuration-dependent row strides that size them.

use crate::error::Result;
use crate::gpu::context::Gpu;
use crate::gpu::gemm::pad4;
use crate::gpu::rows::RowLayout;
use crate::model::weights::Weights;
use crate::world::POSE_DIM;

/// Activation buffers for `max_batch` candidates, reused by every forward. `B` is the batch,
/// `T` the history, `N = P + T` the encoder's tokens, `P` the context (and query) tokens, `D`
/// the model width; rows are `D` wide unless said.
#[derive(Debug)]
pub(crate) struct Scratch {
    /// `[B·T, ld_patch]` history patches ([`WindowLayout`]'s patch rows).
    pub(crate) patches: wgpu::Buffer,
    /// `[B·T, ACTION_LD]` history actions.
    pub(crate) actions: wgpu::Buffer,
    /// `[B·T, POSE_LD]` history pose deltas.
    pub(crate) poses: wgpu::Buffer,
    /// `[B·P, ACTION_LD]` future actions (FKD).
    pub(crate) future_actions: wgpu::Buffer,
    /// `[B·P, POSE_LD]` future poses (IKD).
    pub(super) future_poses: wgpu::Buffer,
    /// `[B·T]` patch embeddings.
    pub(super) emb: wgpu::Buffer,
    /// `[B·N]` encoder input before its norm.
    pub(super) x_pre: wgpu::Buffer,
    /// `[B·N]` encoder residual stream.
    pub(super) x: wgpu::Buffer,
    /// `[B·N]` a normalised stream (a norm's output where it is not folded into the product
    /// that reads it).
    pub(super) h: wgpu::Buffer,
    /// `[B·N, 3D]` self-attention queries, keys and values.
    pub(super) qkv: wgpu::Buffer,
    /// `[B·N]` attention output.
    pub(super) att: wgpu::Buffer,
    /// `[B·N, ld_ff]` feed-forward hidden activations.
    pub(super) ff: wgpu::Buffer,
    /// `[B·P]` the encoder's residual stream of the context rows alone (the last layer runs
    /// only them).
    pub(super) xc: wgpu::Buffer,
    /// `[B·P]` the last encoder layer's projected queries, and the decoder's cross-attention
    /// queries.
    pub(super) q: wgpu::Buffer,
    /// `[B·P]` encoder output.
    pub(super) encoded: wgpu::Buffer,
    /// `[B·P]` decoder memory.
    pub(super) memory: wgpu::Buffer,
    /// `[B·P, L·2D]`: every decoder layer's cross-attention keys and values of the memory,
    /// layer `l` in columns `l·2D..(l + 1)·2D` (keys, then values).
    pub(super) cross_kv: wgpu::Buffer,
    /// `[B·P]` a query scratch: an embedded future half before its norm, and the decoder's
    /// output after its post-norm.
    pub(super) qtmp: wgpu::Buffer,
    /// `[B·P]` the decoder's query tokens: `[action half | pose half]`, each a normalised
    /// embedded future or the mask token.
    pub(super) qcat: wgpu::Buffer,
    /// `[B·P]` decoder residual stream.
    pub(super) xd: wgpu::Buffer,
    /// The decoder's predictions, laid out as [`OutputLayout`] says.
    pub(crate) out: wgpu::Buffer,
    /// Mappable copy of `out` for the readback.
    pub(super) staging: wgpu::Buffer,
}

/// Values of an action (speed, curvature).
pub(crate) const ACTION_DIM: usize = 2;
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

impl WindowLayout {
    /// The rows of the patches, actions and deltas of one packed window, in that order (each
    /// part's row 0 at its offset, its rows the part's row stride apart); a batch's window
    /// parts in the scratch have the same strides from offset 0.
    pub(crate) fn parts(&self) -> [RowLayout; 3] {
        let (t, ld) = (self.t, self.ld_patch);
        [
            RowLayout::new(ld, 0),
            RowLayout::new(ACTION_LD, t * ld),
            RowLayout::new(POSE_LD, t * (ld + ACTION_LD)),
        ]
    }

    /// Values used per row of each part: `patch_values` (`S²`), 2, [`POSE_DIM`].
    pub(crate) fn widths(patch_values: usize) -> [usize; 3] {
        [patch_values, ACTION_DIM, POSE_DIM]
    }

    /// Values of one packed window.
    pub(crate) fn len(&self) -> usize {
        self.t * (self.ld_patch + ACTION_LD + POSE_LD)
    }

    /// One window (`[T, S²]` patches, `[T, 2]` actions, `[T, 6]` deltas, unpadded) packed into
    /// this layout, padding zero.
    pub(crate) fn pack(&self, patches: &[f32], actions: &[f32], deltas: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0f32; self.len()];
        let widths = WindowLayout::widths(patches.len() / self.t.max(1));
        let parts = self.parts().into_iter().zip(widths);
        for ((part, width), src) in parts.zip([patches, actions, deltas]) {
            let rows = out[part.offset..].chunks_mut(part.stride);
            for (d, s) in rows.zip(src.chunks(width)).take(self.t) {
                d[..width].copy_from_slice(s);
            }
        }
        out
    }
}

/// The decoder's output for `rows = B·P` predictions ([`Scratch::out`]): a row of
/// [`OUTPUT_LD`] values per prediction, the 6 pose deltas then the 2 actions (the output
/// heads are one product), in one buffer so one copy reads both back. The decoder writes it;
/// the forward's readback and the resident cycle's integrate and slide read it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct OutputLayout {
    /// Predictions `B·P`.
    pub(crate) rows: usize,
}

/// Values per prediction in [`OutputLayout`]: the pose deltas, then the actions.
pub(crate) const OUTPUT_LD: usize = POSE_DIM + ACTION_DIM;

impl OutputLayout {
    /// The pose deltas: the first values of each row.
    pub(crate) fn poses(&self) -> RowLayout {
        RowLayout::new(OUTPUT_LD, 0)
    }

    /// The actions: after the pose deltas in each row.
    pub(crate) fn actions(&self) -> RowLayout {
        RowLayout::new(OUTPUT_LD, POSE_DIM)
    }

    /// Values of the whole output.
    pub(crate) fn len(&self) -> usize {
        OUTPUT_LD * self.rows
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
            actions: z("actions", rows_t * ACTION_LD)?,
            poses: z("poses", rows_t * POSE_LD)?,
            future_actions: z("future_actions", rows_c * ACTION_LD)?,
            future_poses: z("future_poses", rows_c * POSE_LD)?,
            emb: z("emb", rows_t * d)?,
            x_pre: z("x_pre", rows_e * d)?,
            x: z("x", rows_e * d)?,
            h: z("h", rows_e * d)?,
            qkv: z("qkv", rows_e * 3 * d)?,
            att: z("att", rows_e * d)?,
            ff: z("ff", rows_e * dm.ld_ff)?,
            xc: z("xc", rows_c * d)?,
            q: z("q", rows_c * d)?,
            encoded: z("encoded", rows_c * d)?,
            memory: z("memory", rows_c * d)?,
            cross_kv: z("cross_kv", rows_c * 2 * d * layers)?,
            qtmp: z("qtmp", rows_c * d)?,
            qcat: z("qcat", rows_c * d)?,
            xd: z("xd", rows_c * d)?,
            out: z("out", OutputLayout { rows: rows_c }.len())?,
            staging: gpu.staging(OutputLayout { rows: rows_c }.len())?,
        })
    }

    /// Bytes of the largest buffer a kernel binds, for `layers` decoder layers.
    pub(super) fn largest_binding(dm: &Dims, layers: usize, b: usize) -> u64 {
        let rows_e = b * dm.n;
        let widest = (3 * dm.d).max(dm.ld_ff);
        let cross_kv = b * dm.p * 2 * dm.d * layers;
        4 * (rows_e * widest).max(b * dm.t * dm.ld_patch).max(cross_kv) as u64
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
        let [p, a, d] = layout.parts();
        assert_eq!(WindowLayout::widths(3), [3, 2, 6]);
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
