//! The input-embedding glue on the GPU (`shaders/embed.wgsl`): one row-moving kernel that
//! broadcasts the context tokens into every candidate's encoder sequence, substitutes mask
//! tokens for missing futures, and gathers the context rows of each candidate. (The history
//! tokens need no copy: their product writes them into the sequence through a row map, the
//! positional encoding in its bias; `gpu/gemm.rs`.)

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Access, Kernel, Recorder, groups_for, u32_of, values};
use crate::gpu::rows::RowLayout;

/// The WGSL source.
pub const SOURCE: &str = include_str!("../../shaders/embed.wgsl");

/// One row copy: `rows` rows in groups of `per`, `width` values each; copied row `i` of group
/// `g` is row `i` of group `g` of each side's [`RowLayout`].
#[derive(Debug, Clone, Copy)]
pub struct CopyShape {
    /// Rows copied.
    pub rows: usize,
    /// Values per row.
    pub width: usize,
    /// Rows per group.
    pub per: usize,
    /// Source rows.
    pub src: RowLayout,
    /// Destination rows.
    pub dst: RowLayout,
}

/// The buffers of one copy.
#[derive(Debug, Clone, Copy)]
pub struct CopyOperands<'a> {
    /// Source.
    pub src: &'a wgpu::Buffer,
    /// Destination (a different buffer from the source).
    pub dst: &'a wgpu::Buffer,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Rows {
    stride: u32,
    off: u32,
    group: u32,
    first: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Params {
    rows: u32,
    width: u32,
    per: u32,
    grid_x: u32,
    src: Rows,
    dst: Rows,
}

/// The row-copy pipeline.
#[derive(Debug)]
pub struct Embed {
    kernel: Kernel,
}

impl Embed {
    /// Compiles the kernel.
    pub fn new(gpu: &Gpu) -> Result<Embed> {
        use Access::{Read, ReadWrite};
        Ok(Embed {
            kernel: Kernel::new(
                gpu,
                "embed.wgsl",
                SOURCE,
                "copy_rows",
                &[Read, ReadWrite],
                std::mem::size_of::<Params>() as u64,
            )?,
        })
    }

    /// Records one row copy after checking it against the buffers' sizes.
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        ops: CopyOperands<'_>,
        s: &CopyShape,
    ) -> Result<()> {
        if s.rows == 0 || s.width == 0 {
            return Ok(());
        }
        if s.per == 0 {
            return Err(backend_error(format!("copy_rows: inconsistent {s:?}")));
        }
        let last = ((s.rows - 1) / s.per, (s.rows - 1) % s.per);
        if values(ops.src) < s.src.end(last, s.width) || values(ops.dst) < s.dst.end(last, s.width)
        {
            return Err(backend_error(format!(
                "copy_rows: a buffer is too small for {s:?}"
            )));
        }
        let wg = groups_for("copy_rows", s.rows * s.width)?;
        let map = |m: &RowLayout| -> Result<Rows> {
            Ok(Rows {
                stride: u32_of("copy_rows", m.stride)?,
                off: u32_of("copy_rows", m.offset)?,
                group: u32_of("copy_rows", m.group)?,
                first: u32_of("copy_rows", m.first)?,
            })
        };
        let params = Params {
            rows: s.rows as u32,
            width: s.width as u32,
            per: s.per as u32,
            grid_x: wg[0],
            src: map(&s.src)?,
            dst: map(&s.dst)?,
        };
        rec.dispatch(
            &self.kernel,
            bytemuck::bytes_of(&params),
            &[ops.src, ops.dst],
            wg,
        )
    }
}

#[cfg(test)]
mod tests {
    //! The uniform layouts against the WGSL, and the row copies checked value by value (they are
    //! exact copies).

    use super::*;
    use crate::gpu::layout::assert_wgsl_layout;
    use crate::gpu::testing::{gpu_or_skip, random, run};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// `Rows`, nested in `Params`, matches the WGSL `Rows`.
    #[test]
    fn rows_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            Rows {
                stride,
                off,
                group,
                first
            }
        );
    }

    /// The uniform `Params` matches the WGSL `Params`.
    #[test]
    fn params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            Params {
                rows,
                width,
                per,
                grid_x,
                src,
                dst
            }
        );
    }

    #[test]
    fn copy_rows_assembles_broadcasts_and_gathers_exactly() {
        let Some(gpu) = gpu_or_skip("copy_rows_assembles_broadcasts_and_gathers_exactly") else {
            return;
        };
        let embed = Embed::new(&gpu).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let (batch, p, t, d) = (7, 3, 6, 20);
        let n = p + t;
        let tok = random(&mut rng, batch * t * d);
        let ctx = random(&mut rng, p * d);
        let mask = random(&mut rng, p * d / 2);
        let (tb, cb, mb) = (
            gpu.upload("tok", &tok).unwrap(),
            gpu.upload("ctx", &ctx).unwrap(),
            gpu.upload("mask", &mask).unwrap(),
        );
        let seq = gpu.upload("seq", &vec![f32::NAN; batch * n * d]).unwrap();
        let gathered = gpu
            .upload("gathered", &vec![f32::NAN; batch * p * d])
            .unwrap();
        let masked = gpu
            .upload("masked", &vec![f32::NAN; batch * p * d])
            .unwrap();
        let map = |stride, offset, group, first| RowLayout {
            stride,
            offset,
            group,
            first,
        };
        run(&gpu, |rec| {
            // History tokens into rows P.. of each sequence, then the context tokens broadcast.
            let history = CopyShape {
                rows: batch * t,
                width: d,
                per: t,
                src: map(d, 0, t, 0),
                dst: map(d, 0, n, p),
            };
            let ops = CopyOperands {
                src: &tb,
                dst: &seq,
            };
            embed.record(rec, ops, &history).unwrap();
            let context = CopyShape {
                rows: batch * p,
                width: d,
                per: p,
                src: map(d, 0, 0, 0),
                dst: map(d, 0, n, 0),
            };
            let ops = CopyOperands {
                src: &cb,
                dst: &seq,
            };
            embed.record(rec, ops, &context).unwrap();
            // A mask token broadcast into the right half of every query row.
            let mask_shape = CopyShape {
                rows: batch * p,
                width: d / 2,
                per: p,
                src: map(d / 2, 0, 0, 0),
                dst: map(d, d / 2, p, 0),
            };
            let ops = CopyOperands {
                src: &mb,
                dst: &masked,
            };
            embed.record(rec, ops, &mask_shape).unwrap();
        });
        // Gather the context rows back out of the sequence (a second submission reads the first).
        run(&gpu, |rec| {
            let gather = CopyShape {
                rows: batch * p,
                width: d,
                per: p,
                src: map(d, 0, n, 0),
                dst: map(d, 0, p, 0),
            };
            let ops = CopyOperands {
                src: &seq,
                dst: &gathered,
            };
            embed.record(rec, ops, &gather).unwrap();
        });
        let got_seq = gpu.read(&seq, batch * n * d).unwrap();
        for b in 0..batch {
            for i in 0..n {
                for c in 0..d {
                    let want = if i < p {
                        ctx[i * d + c]
                    } else {
                        tok[(b * t + i - p) * d + c]
                    };
                    assert_eq!(got_seq[(b * n + i) * d + c], want, "seq ({b}, {i}, {c})");
                }
            }
        }
        let got_gathered = gpu.read(&gathered, batch * p * d).unwrap();
        for b in 0..batch {
            assert_eq!(
                &got_gathered[b * p * d..(b + 1) * p * d],
                &ctx[..],
                "gathered {b}"
            );
        }
        let got_masked = gpu.read(&masked, batch * p * d).unwrap();
        for r in 0..batch * p {
            let row = &got_masked[r * d..(r + 1) * d];
            assert!(
                row[..d / 2].iter().all(|v| v.is_nan()),
                "left half {r} written"
            );
            assert_eq!(&row[d / 2..], &mask[(r % p) * d / 2..(r % p + 1) * d / 2]);
        }
    }
}
