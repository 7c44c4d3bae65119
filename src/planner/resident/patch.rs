//! Terrain patches on the GPU (`shaders/patch.wgsl`): an elevation map uploaded once
//! ([`GpuMap`]) and one dispatch that cuts the patches of a batch of poses ([`Patches`]), with
//! the CPU's convention and formula ([`crate::planner::patch`]).
//!
//! The dispatch is *recorded* into a [`Recorder`], so a planner chains it with the model's
//! dispatches in one submission: it reads the poses from any storage buffer at an offset and
//! stride and writes the patches with their own offset and stride ([`Strided`]), for example
//! straight into time slot `t` of the encoder's `[B, T, ld]` history ([`Strided::slot`]).
//! [`Patches::cut`] is the one-shot form (upload, dispatch, read back).

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Access, BindCache, Kernel, Recorder, Uniforms, grid};
use crate::planner::patch::{PatchSpec, check_poses, half_and_step};
use crate::planner::{ElevationMap, Fill, Pose};

/// The WGSL source: `shaders/sincos.wgsl` (the portable rotation) then `shaders/patch.wgsl`.
pub const SOURCE: &str = concat!(
    include_str!("../../../shaders/sincos.wgsl"),
    include_str!("../../../shaders/patch.wgsl")
);

/// The portable `sincos` alone (`shaders/sincos.wgsl`), which every kernel that rotates by a
/// yaw is prefixed with.
pub const SINCOS: &str = include_str!("../../../shaders/sincos.wgsl");

/// Invocations per workgroup (`WG` in the shader).
const WG: u32 = 64;

/// What an unknown (NaN) cell is uploaded as: WGSL may assume there is no NaN, so the shader
/// tests for values below [`UNKNOWN_BELOW`] instead.
const UNKNOWN_SENTINEL: f32 = -3.0e38;

/// Known heights must lie above this (`UNKNOWN_BELOW` in the shader).
const UNKNOWN_BELOW: f32 = -1.0e30;

/// Values of a pose in a pose buffer (x, y, z, roll, pitch, yaw).
const POSE_VALUES: usize = 6;

/// Rows of a batch in a buffer of f32: row `b` starts at `offset + b·stride`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Strided {
    /// Index of the first value of row 0.
    pub offset: usize,
    /// Distance between the starts of consecutive rows.
    pub stride: usize,
}

impl Strided {
    /// Rows of `width` values one after the other from the start of the buffer.
    pub fn packed(width: usize) -> Strided {
        Strided {
            offset: 0,
            stride: width,
        }
    }

    /// Slot `t` of a `[B, slots, row]` buffer (each of `B` candidates holds `slots` rows of
    /// `row` values): row `b` is that candidate's row `t`.
    pub fn slot(t: usize, slots: usize, row: usize) -> Strided {
        Strided {
            offset: t * row,
            stride: slots * row,
        }
    }

    /// One past the last value of `rows ≥ 1` rows of `width` values (saturating, so absurd
    /// layouts fail the size checks instead of overflowing).
    fn end(&self, rows: usize, width: usize) -> usize {
        (rows - 1)
            .saturating_mul(self.stride)
            .saturating_add(self.offset)
            .saturating_add(width)
    }
}

/// An elevation map on the device: row-major heights with unknown cells as a sentinel, and
/// the grid and fill parameters, taken from the map at upload (a later change of the host map
/// needs a new upload).
#[derive(Debug)]
pub struct GpuMap {
    heights: wgpu::Buffer,
    rows: u32,
    cols: u32,
    origin: [f32; 2],
    resolution: f32,
    /// `None`: the robot's height; else the fill height.
    fill: Option<f32>,
}

impl GpuMap {
    /// Uploads `map` after checking that its heights fit one storage binding of the device and
    /// lie above the unknown sentinel.
    pub fn new(gpu: &Gpu, map: &ElevationMap) -> Result<GpuMap> {
        let bytes = 4 * map.heights().len() as u64;
        let limit = max_binding(gpu);
        if bytes > limit {
            return Err(backend_error(format!(
                "the {}×{} elevation map needs {bytes} bytes, adapter `{}` binds at most \
                 {limit} per storage buffer",
                map.rows(),
                map.cols(),
                gpu.info().name
            )));
        }
        let (rows, cols) = (u32::try_from(map.rows()), u32::try_from(map.cols()));
        let (Ok(rows), Ok(cols)) = (rows, cols) else {
            return Err(Error::input(
                "heights",
                "too many rows or columns for the GPU",
            ));
        };
        if let Some(i) = map.heights().iter().position(|&h| h < UNKNOWN_BELOW) {
            return Err(Error::input(
                "heights",
                format!(
                    "cell [{}, {}] holds {}, below the GPU's unknown marker {UNKNOWN_BELOW:e}",
                    i / map.cols(),
                    i % map.cols(),
                    map.heights()[i]
                ),
            ));
        }
        let data: Vec<f32> = map
            .heights()
            .iter()
            .map(|&h| if h.is_nan() { UNKNOWN_SENTINEL } else { h })
            .collect();
        Ok(GpuMap {
            heights: gpu.upload("elevation map", &data)?,
            rows,
            cols,
            origin: map.origin(),
            resolution: map.resolution(),
            fill: match map.fill() {
                Fill::RobotHeight => None,
                _ => Some(map.fill_value(0.0)),
            },
        })
    }

    /// The device buffer of heights (`rows × cols`, unknown cells as a sentinel).
    pub fn heights(&self) -> &wgpu::Buffer {
        &self.heights
    }
}

/// The buffers of one patch cut.
#[derive(Debug, Clone, Copy)]
pub struct PatchOperands<'a> {
    /// The map.
    pub map: &'a GpuMap,
    /// Poses, six f32 each (x, y, z, roll, pitch, yaw), laid out as [`PatchShape::poses`] says.
    pub poses: &'a wgpu::Buffer,
    /// Where the patches go (a buffer other than `poses`).
    pub out: &'a wgpu::Buffer,
}

/// What one cut reads and writes.
#[derive(Debug, Clone, Copy)]
pub struct PatchShape {
    /// Poses (and patches) in the batch.
    pub batch: usize,
    /// Patch size, extent and clip.
    pub spec: PatchSpec,
    /// Where pose `b` starts in the pose buffer (stride at least 6).
    pub poses: Strided,
    /// Where patch `b` (`S²` values) starts in the output buffer (stride at least `S²`).
    pub out: Strided,
}

impl PatchShape {
    /// `batch` poses packed as `[B, 6]`, patches packed as `[B, S, S]`.
    pub fn packed(batch: usize, spec: PatchSpec) -> PatchShape {
        PatchShape {
            batch,
            spec,
            poses: Strided::packed(POSE_VALUES),
            out: Strided::packed(spec.values()),
        }
    }
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Params {
    count: u32,
    size: u32,
    rows: u32,
    cols: u32,
    pose_off: u32,
    pose_stride: u32,
    out_off: u32,
    out_stride: u32,
    origin: [f32; 2],
    resolution: f32,
    fill_robot: u32,
    fill: f32,
    half_length: f32,
    step_length: f32,
    half_width: f32,
    step_width: f32,
    clip: f32,
    grid_x: u32,
    _pad: u32,
}

/// The patch-cutting pipeline.
#[derive(Debug)]
pub struct Patches {
    kernel: Kernel,
}

/// Largest storage binding of the device, in bytes.
fn max_binding(gpu: &Gpu) -> u64 {
    let l = gpu.limits();
    l.max_storage_buffer_binding_size.min(l.max_buffer_size)
}

impl Patches {
    /// Compiles the kernel after checking the device's compute limits against its needs (64
    /// invocations per workgroup, 3 storage buffers).
    pub fn new(gpu: &Gpu) -> Result<Patches> {
        let l = gpu.limits();
        if l.max_compute_invocations_per_workgroup < WG
            || l.max_compute_workgroup_size_x < WG
            || l.max_storage_buffers_per_shader_stage < 3
        {
            return Err(backend_error(format!(
                "adapter `{}` lacks the patch kernel's limits ({WG} invocations along x, 3 \
                 storage buffers per stage)",
                gpu.info().name
            )));
        }
        use Access::{Read, ReadWrite};
        Ok(Patches {
            kernel: Kernel::new(
                gpu,
                "patch.wgsl",
                SOURCE,
                "cut_patches",
                &[Read, Read, ReadWrite],
                std::mem::size_of::<Params>() as u64,
            )?,
        })
    }

    /// Records one cut after checking the shape against the buffers' sizes and the device's
    /// limits. The poses are not checked for finiteness here (they may be computed on the
    /// device); a non-finite pose gives unspecified values in its own patch only.
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        ops: PatchOperands<'_>,
        s: &PatchShape,
    ) -> Result<()> {
        s.spec.validate()?;
        if s.batch == 0 {
            return Ok(());
        }
        let n = s.spec.values();
        let len = |b: &wgpu::Buffer| b.size() as usize / 4;
        if s.poses.stride < POSE_VALUES || s.out.stride < n {
            return Err(backend_error(format!(
                "cut_patches: strides below a pose (6) or a patch ({n}) in {s:?}"
            )));
        }
        if len(ops.poses) < s.poses.end(s.batch, POSE_VALUES)
            || len(ops.out) < s.out.end(s.batch, n)
        {
            return Err(backend_error(format!(
                "cut_patches: a buffer is too small for {s:?} (poses hold {}, out {} values)",
                len(ops.poses),
                len(ops.out)
            )));
        }
        if ops.out == ops.poses || ops.out == &ops.map.heights {
            return Err(backend_error(
                "cut_patches: the output buffer is also an input",
            ));
        }
        let limit = max_binding(rec.gpu());
        if ops.poses.size().max(ops.out.size()) > limit {
            return Err(backend_error(format!(
                "cut_patches: a buffer exceeds the adapter's {limit}-byte storage binding"
            )));
        }
        let u32_of = |v: usize| {
            u32::try_from(v).map_err(|_| backend_error("cut_patches: too many values for u32"))
        };
        let samples = u32_of(s.batch * n)?;
        let groups = grid(samples.div_ceil(WG));
        let (half_length, step_length) = half_and_step(s.spec.length, s.spec.size);
        let (half_width, step_width) = half_and_step(s.spec.width, s.spec.size);
        let m = ops.map;
        let params = Params {
            count: u32_of(s.batch)?,
            size: u32_of(s.spec.size)?,
            rows: m.rows,
            cols: m.cols,
            pose_off: u32_of(s.poses.offset)?,
            pose_stride: u32_of(s.poses.stride)?,
            out_off: u32_of(s.out.offset)?,
            out_stride: u32_of(s.out.stride)?,
            origin: m.origin,
            resolution: m.resolution,
            fill_robot: m.fill.is_none().into(),
            fill: m.fill.unwrap_or(0.0),
            half_length,
            step_length,
            half_width,
            step_width,
            clip: s.spec.clip,
            grid_x: groups[0],
            _pad: 0,
        };
        rec.dispatch(
            &self.kernel,
            bytemuck::bytes_of(&params),
            &[&m.heights, ops.poses, ops.out],
            groups,
        )
    }

    /// One-shot cut: checks and uploads the poses, records and submits one dispatch and reads
    /// the `[B, S, S]` patches back. Each call allocates its buffers; a planning loop records
    /// into its own buffers with [`Patches::record`] instead.
    pub fn cut(
        &self,
        gpu: &Gpu,
        map: &GpuMap,
        poses: &[Pose],
        spec: &PatchSpec,
    ) -> Result<Vec<f32>> {
        spec.validate()?;
        check_poses(poses)?;
        if poses.is_empty() {
            return Ok(Vec::new());
        }
        let shape = PatchShape::packed(poses.len(), *spec);
        let pose_buf = gpu.upload("poses", bytemuck::cast_slice(poses))?;
        let len = poses.len() * spec.values();
        let out = gpu.zeroed("patches", len)?;
        let mut cache = BindCache::default();
        let mut uniforms = Uniforms::new(gpu, 1)?;
        let mut rec = Recorder::new(gpu, &mut cache, &mut uniforms);
        let ops = PatchOperands {
            map,
            poses: &pose_buf,
            out: &out,
        };
        self.record(&mut rec, ops, &shape)?;
        rec.submit_and_wait()?;
        gpu.read(&out, len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::layout::assert_wgsl_layout;

    /// The uniform `Params` of the patch-cutting kernel.
    #[test]
    fn params_match_the_wgsl_layout() {
        // The Rust side keeps the map origin as one `[f32; 2]`; the WGSL has two scalars.
        assert_wgsl_layout!(
            SOURCE,
            Params {
                count,
                size,
                rows,
                cols,
                pose_off,
                pose_stride,
                out_off,
                out_stride,
                origin_x: origin[0],
                origin_y: origin[1],
                resolution,
                fill_robot,
                fill,
                half_length,
                step_length,
                half_width,
                step_width,
                clip,
                grid_x,
                _pad,
            }
        );
    }
}
