//! The MPPI cycle's own kernels (`shaders/mppi.wgsl`): the decoder's future rows, pose
//! integration into trajectories, the history-window slide, patch normalisation, the built-in
//! cost, the importance weights and the weighted update, each recorded into a [`Recorder`] so
//! [`crate::planner::resident`] chains them with the model's dispatches.
//!
//! Like the model's kernels, each takes its sizes ([`CycleDims`] and a `*Shape`) and its buffers
//! (a `*Operands`) by name, and checks the buffers' sizes against the shape; the values are the
//! device's (nothing is read back here). The uniforms are in `params`, the twin tests in
//! `tests`.

mod params;
#[cfg(test)]
mod tests;

use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Access, Kernel, Recorder, grid, groups_for, values};
use crate::planner::CostWeights;
use crate::planner::resident::layout::{CycleDims, STATE_VALUES, SUMMARY_HEADER, WindowPart};
use crate::world::{DeltaFrame, POSE_DIM, Pose};
use params::{CostParams, FutureParams, IntegrateParams, SlideParams, UpdateParams, WeightParams};

/// The WGSL source: `shaders/sincos.wgsl` (the portable rotation) then `shaders/mppi.wgsl`.
pub const SOURCE: &str = concat!(
    include_str!("../../../../shaders/sincos.wgsl"),
    include_str!("../../../../shaders/mppi.wgsl")
);

/// Entry points of the shader.
pub const ENTRY_POINTS: &[&str] = &["futures", "integrate", "slide", "cost", "weights", "update"];

/// The most steps of commands a step's action blends ([`FuturesShape::taps`]).
pub const MAX_TAPS: usize = 4;

/// Chunk `chunk`'s controls blended as the checkpoint's sampling blends commands
/// ([`crate::model::Sampling::action_taps`]) and normalised with the action statistics.
#[derive(Debug, Clone, Copy)]
pub struct FuturesShape {
    /// The chunk.
    pub chunk: usize,
    /// The actions' mean.
    pub mean: [f32; 2],
    /// The actions' standard deviation.
    pub deviation: [f32; 2],
    /// The weight of the command `j` steps back (`[1, 0, 0, 0]`: the controls as they are).
    pub taps: [f32; MAX_TAPS],
    /// The executed commands `j + 1` steps back, for the taps that reach before the plan.
    pub past: [[f32; 2]; MAX_TAPS],
}

/// The buffers of [`MppiKernels::futures`].
#[derive(Debug, Clone, Copy)]
pub struct FuturesOperands<'a> {
    /// `[K, N, 2]` candidate controls.
    pub controls: &'a wgpu::Buffer,
    /// The decoder's `[K·P, 4]` future-action rows.
    pub future: &'a wgpu::Buffer,
}

/// One chunk's integration: the deltas' scale and frame, and the start pose of chunk 0.
#[derive(Debug, Clone, Copy)]
pub struct IntegrateShape {
    /// The chunk.
    pub chunk: usize,
    /// Model units to metres and radians, per pose value.
    pub scale: [f32; POSE_DIM],
    /// The frame the deltas are in.
    pub frame: DeltaFrame,
    /// The robot's pose, where every candidate starts.
    pub start: Pose,
    /// Values from one prediction's deltas to the next in `predicted` (at least 6).
    pub predicted_ld: usize,
}

/// The buffers of [`MppiKernels::integrate`].
#[derive(Debug, Clone, Copy)]
pub struct IntegrateOperands<'a> {
    /// The decoder's output: `[K·P, 6]` deltas at its start.
    pub predicted: &'a wgpu::Buffer,
    /// `[K, STATE_VALUES]` each candidate's pose and dead flag.
    pub state: &'a wgpu::Buffer,
    /// `[K, N, 6]` the trajectories.
    pub trajectories: &'a wgpu::Buffer,
    /// `[K·P, 6]` the poses the next patches are cut at.
    pub cut_at: &'a wgpu::Buffer,
}

/// Where a slide takes the kept slots from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlideFrom {
    /// The shared batch-1 window (candidate stride 0): chunk 0's slide.
    Shared,
    /// Each candidate's own window, in place.
    InPlace,
}

/// The buffers of [`MppiKernels::slide`] beside the part's own.
#[derive(Debug, Clone, Copy)]
pub struct SlideOperands<'a> {
    /// The shared batch-1 window.
    pub shared: &'a wgpu::Buffer,
    /// `[K, STATE_VALUES]` each candidate's pose and dead flag.
    pub state: &'a wgpu::Buffer,
}

/// The built-in cost's problem and where its costs go.
#[derive(Debug, Clone, Copy)]
pub struct CostShape<'a> {
    /// The cost's weights.
    pub weights: &'a CostWeights,
    /// The goal.
    pub goal: [f32; 2],
    /// The map's `[x0, y0, x1, y1]`.
    pub bounds: [f32; 4],
    /// Where the `K` costs start in the output.
    pub out_off: usize,
}

/// The buffers of [`MppiKernels::cost`].
#[derive(Debug, Clone, Copy)]
pub struct CostOperands<'a> {
    /// `[K, N, 6]` the trajectories.
    pub trajectories: &'a wgpu::Buffer,
    /// `[K, N]` the terrain's rise into the chassis at each pose (unread when the clearance
    /// weight is 0).
    pub protrusion: &'a wgpu::Buffer,
    /// The output (the summary).
    pub out: &'a wgpu::Buffer,
}

/// The importance weights' temperature and where the costs are.
#[derive(Debug, Clone, Copy)]
pub struct WeightsShape {
    /// The temperature λ (0: all weight on the best).
    pub lambda: f32,
    /// Where the `K` costs start in the summary (after its header).
    pub costs_off: usize,
}

/// The buffers of [`MppiKernels::weights`].
#[derive(Debug, Clone, Copy)]
pub struct WeightsOperands<'a> {
    /// The summary: the costs at `costs_off`, the header written at its start.
    pub summary: &'a wgpu::Buffer,
    /// `[K]` the importance weights.
    pub weights: &'a wgpu::Buffer,
}

/// The update's control limits and where the new nominal sequence goes.
#[derive(Debug, Clone, Copy)]
pub struct UpdateShape {
    /// Lower control limits.
    pub u_min: [f32; 2],
    /// Upper control limits.
    pub u_max: [f32; 2],
    /// Where the `[N, 2]` update starts in the output.
    pub out_off: usize,
}

/// The buffers of [`MppiKernels::update`].
#[derive(Debug, Clone, Copy)]
pub struct UpdateOperands<'a> {
    /// `[K, N, 2]` candidate controls.
    pub controls: &'a wgpu::Buffer,
    /// `[K]` the importance weights.
    pub weights: &'a wgpu::Buffer,
    /// The output (the summary).
    pub out: &'a wgpu::Buffer,
}

/// The MPPI kernels' pipelines.
#[derive(Debug)]
pub struct MppiKernels {
    futures: Kernel,
    integrate: Kernel,
    slide: Kernel,
    cost: Kernel,
    weights: Kernel,
    update: Kernel,
}

/// Errors unless every `(buffer, values needed)` pair fits, naming the kernel.
fn check(kernel: &str, needs: &[(&wgpu::Buffer, usize)]) -> Result<()> {
    match needs.iter().find(|(b, n)| values(b) < *n) {
        Some((b, n)) => Err(backend_error(format!(
            "{kernel}: a buffer holds {} values, the cycle needs {n}",
            values(b)
        ))),
        None => Ok(()),
    }
}

/// `v` as a u32 for a uniform of the MPPI kernels.
fn u32_of(v: usize) -> Result<u32> {
    crate::gpu::kernel::u32_of("mppi kernels", v)
}

/// A pose padded to the uniforms' 8 values.
fn pad8(a: [f32; POSE_DIM]) -> [f32; 8] {
    let mut out = [0.0; 8];
    out[..POSE_DIM].copy_from_slice(&a);
    out
}

impl MppiKernels {
    /// Compiles the seven pipelines.
    pub fn new(gpu: &Gpu) -> Result<MppiKernels> {
        use Access::{Read, ReadWrite};
        use std::mem::size_of;
        let k = |name: &'static str, access: &[Access], size: usize| {
            Kernel::new(gpu, "mppi.wgsl", SOURCE, name, access, size as u64)
        };
        let rw = [Read, ReadWrite, ReadWrite, ReadWrite];
        Ok(MppiKernels {
            futures: k("futures", &[Read, ReadWrite], size_of::<FutureParams>())?,
            integrate: k("integrate", &rw, size_of::<IntegrateParams>())?,
            slide: k(
                "slide",
                &[Read, Read, Read, ReadWrite],
                size_of::<SlideParams>(),
            )?,
            cost: k("cost", &[Read, ReadWrite, Read], size_of::<CostParams>())?,
            weights: k(
                "weights",
                &[ReadWrite, ReadWrite],
                size_of::<WeightParams>(),
            )?,
            update: k(
                "update",
                &[Read, Read, ReadWrite],
                size_of::<UpdateParams>(),
            )?,
        })
    }

    /// Chunk `s.chunk`'s controls normalised (`(u − mean) / std`) into the decoder's `[K·P, 4]`
    /// future-action rows.
    pub fn futures(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        s: &FuturesShape,
        ops: FuturesOperands<'_>,
    ) -> Result<()> {
        let FuturesOperands { controls, future } = ops;
        check(
            "futures",
            &[(controls, 2 * d.k * d.n), (future, 4 * d.k * d.p)],
        )?;
        let g = groups_for("futures", 2 * d.k * d.p)?;
        let p = FutureParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            p: u32_of(d.p)?,
            chunk: u32_of(s.chunk)?,
            grid_x: g[0],
            _pad: [0; 3],
            mean: s.mean,
            deviation: s.deviation,
            taps: s.taps,
            past: std::array::from_fn(|i| s.past[i / 2][i % 2]),
        };
        rec.dispatch(
            &self.futures,
            bytemuck::bytes_of(&p),
            &[controls, future],
            g,
        )
    }

    /// Chunk `s.chunk`'s predicted deltas (`K·P` rows of `s.predicted_ld` values from the start
    /// of `predicted`, the first 6 of each used; model units,
    /// times `scale`) integrated from each candidate's pose (`start` for chunk 0) into the
    /// `[K, N, 6]` trajectories, the per-candidate `state` (pose and dead flag) and the `[K·P,
    /// 6]` poses the next patches are cut at.
    pub fn integrate(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        s: &IntegrateShape,
        ops: IntegrateOperands<'_>,
    ) -> Result<()> {
        let IntegrateOperands {
            predicted,
            state,
            trajectories,
            cut_at,
        } = ops;
        if s.predicted_ld < POSE_DIM {
            return Err(crate::gpu::context::backend_error(format!(
                "integrate: prediction rows of {} values, shorter than a pose's {POSE_DIM}",
                s.predicted_ld
            )));
        }
        check(
            "integrate",
            &[
                (predicted, s.predicted_ld * (d.k * d.p - 1) + POSE_DIM),
                (state, STATE_VALUES * d.k),
                (trajectories, POSE_DIM * d.k * d.n),
                (cut_at, POSE_DIM * d.k * d.p),
            ],
        )?;
        let g = groups_for("integrate", d.k)?;
        let p = IntegrateParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            p: u32_of(d.p)?,
            chunk: u32_of(s.chunk)?,
            body: (s.frame == DeltaFrame::Body).into(),
            grid_x: g[0],
            predicted_ld: u32_of(s.predicted_ld)?,
            _pad: 0,
            scale: pad8(s.scale),
            start: pad8(s.start.to_array()),
        };
        let buffers = [predicted, state, trajectories, cut_at];
        rec.dispatch(&self.integrate, bytemuck::bytes_of(&p), &buffers, g)
    }

    /// Slides one part of every candidate's window by `P`: from the shared batch-1 window
    /// (candidate stride 0) or in place, as `from` says; then appends the incoming rows and
    /// zeroes dead candidates as `part` says.
    pub fn slide(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        part: &WindowPart<'_>,
        from: SlideFrom,
        ops: SlideOperands<'_>,
    ) -> Result<()> {
        let SlideOperands { shared, state } = ops;
        let ld = part.shared.stride;
        let rows_end = |rows: usize, ld: usize| rows.saturating_sub(1) * ld + part.width;
        let (incoming, incoming_ld) = part.incoming.map_or((state, 0), |i| (i.rows, i.stride));
        let mut needs = vec![
            (part.window, rows_end(d.k * d.t, ld)),
            (state, STATE_VALUES * d.k),
        ];
        let from_shared = from == SlideFrom::Shared;
        if from_shared {
            needs.push((shared, part.shared.offset + rows_end(d.t, ld)));
        }
        if part.incoming.is_some() {
            needs.push((incoming, rows_end(d.k * d.p, incoming_ld)));
        }
        check("slide", &needs)?;
        if part.window == shared || part.window == incoming || part.window == state {
            return Err(backend_error("slide: the window is also an input"));
        }
        let g = groups_for("slide", d.k * part.width)?;
        let p = SlideParams {
            k: u32_of(d.k)?,
            t: u32_of(d.t)?,
            keep: u32_of(d.keep())?,
            p: u32_of(d.p)?,
            fresh: u32_of(d.fresh())?,
            ld: u32_of(ld)?,
            width: u32_of(part.width)?,
            from_shared: from_shared.into(),
            shared_off: u32_of(part.shared.offset)?,
            append: part.incoming.is_some().into(),
            incoming_ld: u32_of(incoming_ld)?,
            zero_dead: part.zero_dead.into(),
            grid_x: g[0],
            _pad: [0; 3],
        };
        let buffers = [shared, incoming, state, part.window];
        rec.dispatch(&self.slide, bytemuck::bytes_of(&p), &buffers, g)
    }

    /// The built-in cost of every candidate's `[N, 6]` trajectory into
    /// `out[out_off..][..K]` (NaN for a non-finite trajectory), with the `[K, N]` clearance of
    /// the trajectories' poses
    /// ([`Patches::record_clearance`](super::patch::Patches::record_clearance)).
    pub fn cost(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        s: &CostShape<'_>,
        ops: CostOperands<'_>,
    ) -> Result<()> {
        let CostOperands {
            trajectories,
            protrusion,
            out,
        } = ops;
        check(
            "cost",
            &[
                (trajectories, POSE_DIM * d.k * d.n),
                (protrusion, d.k * d.n),
                (out, s.out_off + d.k),
            ],
        )?;
        let g = groups_for("cost", d.k)?;
        let w = s.weights;
        let p = CostParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            out_off: u32_of(s.out_off)?,
            grid_x: g[0],
            w: [w.goal, w.terminal, w.roll, w.pitch],
            off_map: w.off_map,
            goal: s.goal,
            clearance: w.clearance,
            bounds: s.bounds,
            free_height: w.free_height,
            _pad: [0.0; 3],
        };
        let buffers = [trajectories, out, protrusion];
        rec.dispatch(&self.cost, bytemuck::bytes_of(&p), &buffers, g)
    }

    /// The importance weights (temperature `lambda`) of the `K` costs at
    /// `summary[costs_off..]` into `weights`, and the summary header (best, its cost, effective
    /// samples, finite count) into `summary[..4]`.
    pub fn weights(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        s: &WeightsShape,
        ops: WeightsOperands<'_>,
    ) -> Result<()> {
        let WeightsOperands { summary, weights } = ops;
        let WeightsShape { lambda, costs_off } = *s;
        check("weights", &[(summary, costs_off + d.k), (weights, d.k)])?;
        if costs_off < SUMMARY_HEADER {
            return Err(backend_error(
                "weights: the costs overlap the summary header",
            ));
        }
        let p = WeightParams {
            k: u32_of(d.k)?,
            costs_off: u32_of(costs_off)?,
            lambda,
            _pad: 0,
        };
        let buffers = [summary, weights];
        rec.dispatch(&self.weights, bytemuck::bytes_of(&p), &buffers, [1, 1, 1])
    }

    /// `U_new[j] = clamp(Σ_k w_k u_k[j])` into `out[out_off..][..2N]`.
    pub fn update(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        s: &UpdateShape,
        ops: UpdateOperands<'_>,
    ) -> Result<()> {
        let UpdateOperands {
            controls,
            weights,
            out,
        } = ops;
        check(
            "update",
            &[
                (controls, 2 * d.k * d.n),
                (weights, d.k),
                (out, s.out_off + 2 * d.n),
            ],
        )?;
        // One workgroup per output value.
        let g = grid(u32_of(2 * d.n)?);
        let p = UpdateParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            out_off: u32_of(s.out_off)?,
            grid_x: g[0],
            u_min: s.u_min,
            u_max: s.u_max,
        };
        let buffers = [controls, weights, out];
        rec.dispatch(&self.update, bytemuck::bytes_of(&p), &buffers, g)
    }
}
