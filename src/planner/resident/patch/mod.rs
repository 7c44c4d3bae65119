//! Terrain patches on the GPU (`shaders/patch.wgsl`): an elevation map uploaded once
//! ([`GpuMap`]) and one dispatch that cuts the patches of a batch of poses ([`Patches`]), with
//! the CPU's convention and formula ([`crate::world::patch`]); and, over the same map, the
//! chassis clearance of a batch of poses ([`Patches::record_clearance`], the twin of
//! [`crate::world::clearance::protrusion`]).
//!
//! The dispatch is *recorded* into a [`Recorder`], so a planner chains it with the model's
//! dispatches in one submission: it reads the poses from any storage buffer laid out as a
//! [`RowLayout`] says (pose `b` is group `b`'s row 0) and writes the patches with their own
//! layout, for example straight into time slot `t` of the encoder's `[B, T, ld]` history
//! ([`RowLayout::slot`]). [`Patches::cut`] is the one-shot form (upload, dispatch, read back).
//! The map's upload is in `map`, the tests against the CPU in `tests`.

mod map;
#[cfg(test)]
mod tests;

pub use map::GpuMap;

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{
    Access, BindCache, Kernel, Recorder, Uniforms, WG, groups_for, u32_of, values,
};
use crate::gpu::rows::RowLayout;
use crate::world::clearance::{Body, Grid};
use crate::world::patch::{PatchAxes, PatchSpec, check_poses};
use crate::world::{POSE_DIM, Pose};
use map::max_binding;

/// The WGSL source: `shaders/sincos.wgsl` (the portable rotation) then `shaders/patch.wgsl`.
pub const SOURCE: &str = concat!(
    include_str!("../../../../shaders/sincos.wgsl"),
    include_str!("../../../../shaders/patch.wgsl")
);

/// The portable `sincos` alone (`shaders/sincos.wgsl`), which every kernel that rotates by a
/// yaw is prefixed with.
pub const SINCOS: &str = include_str!("../../../../shaders/sincos.wgsl");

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
    /// Where pose `j` of group `b` (its row `j`) is in the pose buffer (rows at least 6 apart).
    pub poses: RowLayout,
    /// Where patch `j` of group `b` (`S²` values, its row `j`) is in the output buffer (rows
    /// at least `S²` apart).
    pub out: RowLayout,
    /// Poses (and patches) per group: rows `0..steps` of each (at least 1).
    pub steps: usize,
    /// `(mean, std)`: the patches written in the model's units, `(p − mean)/std` (SPEC §6, the
    /// twin of the rollout's `Normaliser::patch`); `None`: as cut, in `[-1, 1]`.
    pub model_units: Option<(f32, f32)>,
}

impl PatchShape {
    /// `batch` poses packed as `[B, 6]`, patches packed as `[B, S, S]`, as cut.
    pub fn packed(batch: usize, spec: PatchSpec) -> PatchShape {
        PatchShape {
            batch,
            spec,
            poses: RowLayout::packed(POSE_DIM),
            out: RowLayout::packed(spec.values()),
            steps: 1,
            model_units: None,
        }
    }
}

/// What one clearance pass reads and writes.
#[derive(Debug, Clone, Copy)]
pub struct ClearanceShape<'a> {
    /// Poses (and values) in the batch.
    pub batch: usize,
    /// The chassis.
    pub body: &'a Body,
    /// Where pose `b` is in the pose buffer (groups at least 6 apart).
    pub poses: RowLayout,
    /// Where value `b` goes in the output buffer.
    pub out: RowLayout,
}

/// The uniform of both entry points (each sets its own fields, the others zero).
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
    half_wheelbase: f32,
    half_track: f32,
    steps: u32,
    pose_row: u32,
    out_row: u32,
    mean: f32,
    deviation: f32,
    columns_forward: u32,
    _pad: u32,
}

/// The patch-cutting pipeline, and the chassis-clearance one over the same map.
#[derive(Debug)]
pub struct Patches {
    kernel: Kernel,
    clearance: Kernel,
}

/// The uniform of a dispatch of `kernel` over `batch ≥ 1` groups of `steps ≥ 1` poses laid out
/// as `poses`, writing `width` values per pose laid out as `out`, and its workgroups for
/// `invocations` invocations, after checking the layout against the buffers and the device:
/// the map's grid and fill, the layout and `grid_x` set, the kernel's own fields zero.
fn checked_params(
    rec: &Recorder<'_>,
    ops: PatchOperands<'_>,
    kernel: &str,
    (batch, steps, width, poses, out): (usize, usize, usize, RowLayout, RowLayout),
    invocations: usize,
) -> Result<(Params, [u32; 3])> {
    let (pose_at, out_at) = (poses.groups(), out.groups());
    let rows_ok = steps == 1 || (poses.stride >= POSE_DIM && out.stride >= width);
    if steps == 0 || pose_at.stride < POSE_DIM || out_at.stride < width || !rows_ok {
        return Err(backend_error(format!(
            "{kernel}: {steps} steps per group, or strides below a pose (6) or an output row \
             ({width}): poses {poses:?}, out {out:?}"
        )));
    }
    let last = (batch - 1, steps - 1);
    if values(ops.poses) < poses.end(last, POSE_DIM) || values(ops.out) < out.end(last, width) {
        return Err(backend_error(format!(
            "{kernel}: {batch} poses at {poses:?} into {out:?} do not fit the buffers (poses \
             hold {}, out {} values)",
            values(ops.poses),
            values(ops.out)
        )));
    }
    if ops.out == ops.poses || ops.out == &ops.map.heights {
        return Err(backend_error(format!(
            "{kernel}: the output buffer is also an input"
        )));
    }
    let limit = max_binding(rec.gpu());
    if ops.poses.size().max(ops.out.size()) > limit {
        return Err(backend_error(format!(
            "{kernel}: a buffer exceeds the adapter's {limit}-byte storage binding"
        )));
    }
    let groups = groups_for(kernel, invocations)?;
    let m = ops.map;
    let params = Params {
        count: u32_of(kernel, batch)?,
        rows: m.rows,
        cols: m.cols,
        pose_off: u32_of(kernel, pose_at.offset)?,
        pose_stride: u32_of(kernel, pose_at.stride)?,
        out_off: u32_of(kernel, out_at.offset)?,
        out_stride: u32_of(kernel, out_at.stride)?,
        origin: m.origin,
        resolution: m.resolution,
        fill_robot: m.fill.is_none().into(),
        fill: m.fill.unwrap_or(0.0),
        grid_x: groups[0],
        steps: u32_of(kernel, steps)?,
        pose_row: u32_of(kernel, poses.stride)?,
        out_row: u32_of(kernel, out.stride)?,
        deviation: 1.0,
        ..Params::zeroed()
    };
    Ok((params, groups))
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
        let kernel = |entry| {
            Kernel::new(
                gpu,
                "patch.wgsl",
                SOURCE,
                entry,
                &[Read, Read, ReadWrite],
                std::mem::size_of::<Params>() as u64,
            )
        };
        Ok(Patches {
            kernel: kernel("cut_patches")?,
            clearance: kernel("clearance")?,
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
        let layout = (s.batch, s.steps, n, s.poses, s.out);
        let invocations = s.batch.saturating_mul(s.steps).saturating_mul(n);
        let (mut params, groups) = checked_params(rec, ops, "cut_patches", layout, invocations)?;
        if let Some((mean, std)) = s.model_units {
            if !(mean.is_finite() && std.is_finite() && std > 0.0) {
                return Err(Error::input(
                    "patch statistics",
                    format!("mean {mean} and std {std}: both finite, the std positive"),
                ));
            }
            (params.mean, params.deviation) = (mean, std);
        }
        let (forward, lateral) = (s.spec.forward(), s.spec.lateral());
        params.size = u32_of("cut_patches", s.spec.size)?;
        (params.half_length, params.step_length) = (forward.half, forward.step);
        (params.half_width, params.step_width) = (lateral.half, lateral.step);
        params.columns_forward = u32::from(s.spec.axes == PatchAxes::ColumnsForward);
        params.clip = s.spec.clip;
        let buffers = [&ops.map.heights, ops.poses, ops.out];
        rec.dispatch(&self.kernel, bytemuck::bytes_of(&params), &buffers, groups)
    }

    /// Records the chassis clearance of `s.batch` poses (laid out as `s.poses` says) into one
    /// value per pose at `s.out` ([`crate::world::clearance::protrusion`] of `s.body`). The
    /// poses are not checked for finiteness (a non-finite pose gives an unspecified value).
    pub fn record_clearance(
        &self,
        rec: &mut Recorder<'_>,
        ops: PatchOperands<'_>,
        s: &ClearanceShape<'_>,
    ) -> Result<()> {
        let ClearanceShape {
            batch,
            body,
            poses,
            out,
        } = *s;
        if !body.is_valid() {
            return Err(Error::input(
                "body",
                format!("{body:?}: every dimension must be finite and positive"),
            ));
        }
        if batch == 0 {
            return Ok(());
        }
        let layout = (batch, 1, 1, poses, out);
        let (mut params, groups) = checked_params(rec, ops, "clearance", layout, batch)?;
        let g = Grid::of(body);
        (params.half_length, params.step_length) = (g.half_length, g.step_length);
        (params.half_width, params.step_width) = (g.half_width, g.step_width);
        (params.half_wheelbase, params.half_track) = (g.half_wheelbase, g.half_track);
        let buffers = [&ops.map.heights, ops.poses, ops.out];
        rec.dispatch(
            &self.clearance,
            bytemuck::bytes_of(&params),
            &buffers,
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
