//! The GPU-resident MPPI cycle over VertiFormer: the `N/P` chunks (future rows, decode,
//! integration, window slide, patch cuts, encode), the built-in cost, the importance weights
//! and the weighted update recorded as one chain of dispatches in one submission, with a single
//! readback of the new nominal sequence and the `K` costs (and the `[K, N]` trajectories only
//! when asked for).
//!
//! Per cycle the host uploads only the candidates' controls (formed once, by the MPPI skeleton,
//! from [`crate::planner::mppi::sample_noise`], so both executors roll out the same controls)
//! and the robot's normalised batch-1 window; the start pose travels in the kernels' parameters
//! and the map lives on the device (`GpuMap`, uploaded once). The chain runs over the engine's
//! own scratch buffers (its lock is held for the cycle) with the window in the scratch's padded
//! row layout, as [`EngineRollout`] lays it out on the CPU: history slot `t` = (patch at pose
//! `t`, action into pose `t`, delta into pose `t`), chunk 0 encoded once at batch 1 and decoded
//! with the shared context, dead candidates kept out of the others' inputs.
//!
//! The files: `layout` (the cycle's sizes, the summary readback, the window parts), `kernels`
//! (the MPPI kernels), `patch` (the patch and clearance kernels), `steps` (the chain of one
//! cycle) and `chain` (its submission and readback).

mod chain;
pub(crate) mod kernels;
pub(crate) mod layout;
pub(crate) mod patch;
mod steps;

/// The planner's shaders (validated without a device by `tests/shaders_validate.rs`).
pub const SHADERS: &[Shader] = &[
    Shader {
        file: "sincos.wgsl",
        source: patch::SINCOS,
        entry_points: &[],
    },
    Shader {
        file: "patch.wgsl",
        source: patch::SOURCE,
        entry_points: &["cut_patches"],
    },
    Shader {
        file: "mppi.wgsl",
        source: kernels::SOURCE,
        entry_points: kernels::ENTRY_POINTS,
    },
];

use std::time::Instant;

use crate::error::{Error, Result};
use crate::gpu::Shader;
use crate::gpu::context::Gpu;
use crate::gpu::forward::GpuModel;
use crate::gpu::scratch::WindowLayout;
use crate::model::io::Futures;
use crate::planner::cost::Cost;
use crate::planner::engine_rollout::{EngineRollout, Windows};
use crate::planner::mppi::{Executor, Job, Mppi, Rolled, ms_since};
use crate::planner::problem::Problem;
use crate::planner::{RobotState, RolloutModel};
use crate::world::{POSE_DIM, Pose};
use chain::Chain;
use kernels::{MAX_TAPS, MppiKernels};
use layout::{CycleDims, STATE_VALUES};
use patch::{GpuMap, Patches};

/// What the decoder is given: the future actions (only which futures are given matters to the
/// recording; the rows are the scratch's, written by the `futures` kernel).
const ACTIONS_GIVEN: Futures<'static> = Futures {
    actions: Some(&[]),
    poses: None,
};

/// The planner's own device buffers, sized for its `K` and `N`.
#[derive(Debug)]
struct Buffers {
    /// `[K, N, 2]` candidate controls, uploaded per cycle.
    controls: wgpu::Buffer,
    /// The robot's normalised window, batch 1: `[T, ld_patch]` patches, `[T, 4]` actions,
    /// `[T, 8]` deltas (the scratch's padded rows), uploaded per cycle.
    window: wgpu::Buffer,
    /// `[K, 8]`: each candidate's current pose and dead flag.
    state: wgpu::Buffer,
    /// `[K·P, 6]`: the poses the next patches are cut at.
    cut_at: wgpu::Buffer,
    /// `[K, N, 6]` predicted poses.
    trajectories: wgpu::Buffer,
    /// `[K, N]`: how far the terrain rises into the chassis at each predicted pose.
    protrusion: wgpu::Buffer,
    /// `[K]` importance weights.
    weights: wgpu::Buffer,
    /// Header (best, its cost, effective samples, finite count), `[N, 2]` new nominal, `[K]`
    /// costs: what every cycle reads back.
    summary: wgpu::Buffer,
    /// The summary then the trajectories.
    staging: wgpu::Buffer,
}

/// The GPU-resident executor of an MPPI cycle ([`GpuPlanner`] = [`Mppi`]`<Resident>`): the
/// same skeleton as the host loop (warm-start shift, the nominal sequence kept on an error or
/// when no cost is finite), with the rollouts, and for the built-in cost the cost, weights and
/// update, chained on the device.
///
/// The built-in cost ([`Cost::Builtin`]) runs on the device and only the nominal sequence and
/// the `K` costs come back. A user's [`Cost::Custom`] cost cannot run there: it forces the
/// trajectories' readback (`K × N × 24` bytes, 432 KB at K = 1000, N = 18) and the cost,
/// weights and update on the CPU after the device's rollout.
#[derive(Debug)]
pub struct Resident {
    rollout: EngineRollout,
    gpu_map: GpuMap,
    patches: Patches,
    kernels: MppiKernels,
    dims: CycleDims,
    layout: WindowLayout,
    bufs: Buffers,
    profile: bool,
}

/// An MPPI planner whose whole cycle is resident on the GPU: one submission and one readback.
pub type GpuPlanner = Mppi<Resident>;

/// The engine's GPU model, or an error saying the rollout's engine is not on the GPU.
fn gpu_model(rollout: &EngineRollout) -> Result<&GpuModel> {
    rollout.engine().gpu_model().ok_or_else(|| {
        Error::input(
            "rollout",
            format!(
                "its engine runs on the {} backend; the GPU-resident cycle needs Backend::Gpu",
                rollout.engine().backend()
            ),
        )
    })
}

impl Mppi<Resident> {
    /// A planner over `rollout` (whose engine must run on the GPU with a maximum batch of at
    /// least `params.samples`), the nominal sequence at rest as [`crate::planner::Planner::new`]
    /// starts it. Uploads the map and allocates the cycle's buffers.
    pub fn new(rollout: EngineRollout, problem: Problem) -> Result<GpuPlanner> {
        let params = problem.params;
        params.validate(rollout.chunk())?;
        let model = gpu_model(&rollout)?;
        if rollout.taps().len() > MAX_TAPS {
            return Err(Error::config(
                crate::model::sampling::SAMPLING_KEY,
                format!(
                    "blends {} steps of commands into each action; the resident cycle blends at \
                     most {MAX_TAPS} (use --residency host)",
                    rollout.taps().len()
                ),
            ));
        }
        if params.samples > model.max_batch() {
            return Err(Error::input(
                "samples",
                format!(
                    "{} candidates exceed the engine's maximum batch of {}; the resident cycle \
                     runs all of them in one submission (Engine::with_max_batch)",
                    params.samples,
                    model.max_batch()
                ),
            ));
        }
        let gpu = model.gpu().clone();
        let cfg = rollout.engine().config();
        let dims = CycleDims {
            k: params.samples,
            n: params.horizon,
            t: cfg.history_len,
            p: cfg.pred_len,
        };
        let layout = model.window_layout();
        let bufs = Buffers::new(&gpu, dims, &layout)?;
        let exec = Resident {
            gpu_map: GpuMap::new(&gpu, &problem.map)?,
            patches: Patches::new(&gpu)?,
            kernels: MppiKernels::new(&gpu)?,
            rollout,
            dims,
            layout,
            bufs,
            profile: false,
        };
        Mppi::with_executor(exec, problem)
    }

    /// Profiling mode: [`crate::planner::Plan::timing`] splits the device time into encode,
    /// decode, patches, the rest of the rollout, cost and update. Where the adapter has
    /// timestamp queries they are written around each step inside the cycle's one submission
    /// ([`crate::planner::TimingSource::DeviceTimestamps`]); elsewhere each step is submitted
    /// and waited for on its own, an approximation
    /// ([`crate::planner::TimingSource::DeviceSubmissions`]). Off by default.
    pub fn set_profiling(&mut self, on: bool) {
        self.executor().profile = on;
    }
}

impl Executor for Resident {
    type Model = EngineRollout;

    fn model(&mut self) -> &mut EngineRollout {
        &mut self.rollout
    }

    fn kind(&self) -> crate::planner::Residency {
        crate::planner::Residency::Resident
    }

    fn check(&self, state: &RobotState) -> Result<()> {
        self.rollout.check_window(state)
    }

    /// One cycle as one submission with one readback. Timing: without profiling
    /// ([`GpuPlanner::set_profiling`]) the chain from submission to readback is all in
    /// `rollout.other_ms`, with profiling it is split by phase; the uploads count as sampling.
    fn run(&mut self, job: &Job<'_>, poses: &mut Vec<Pose>) -> Result<Rolled> {
        let t0 = Instant::now();
        let k = self.dims.k;
        let windows = Windows::of(&job.state.history, self.rollout.normaliser());
        let builtin = match job.cost {
            Cost::Builtin(w) => Some(*w),
            Cost::Custom(_) => None,
        };
        let read_trajectories = job.params.keep_trajectories || builtin.is_none();
        let model = gpu_model(&self.rollout)?;
        self.upload(model.gpu(), job, &windows);
        let host_ms = ms_since(t0);
        let (values, mut timing) = model.with_state(|sc, cache, uniforms| {
            let steps = self.steps(model, sc, job, builtin);
            let chain = Chain {
                gpu: model.gpu(),
                sc,
                bufs: &self.bufs,
                layout: &self.layout,
            };
            chain.run(cache, uniforms, &steps, read_trajectories, self.profile)
        })?;
        timing.sample_ms += host_ms;
        let layout = self.dims.summary();
        poses.clear();
        if read_trajectories {
            poses.extend_from_slice(bytemuck::cast_slice(&values[layout.values()..]));
        }
        if builtin.is_none() {
            return Ok(Rolled::Trajectories(timing));
        }
        let summary = layout.read(&values);
        if summary.finite == 0 {
            return Err(Error::NoFiniteCost { candidates: k });
        }
        Ok(Rolled::Updated {
            costs: summary.costs,
            best: summary.best,
            nominal: summary.nominal,
            effective_samples: summary.effective_samples,
            timing,
        })
    }
}

impl Resident {
    /// The per-cycle uploads: the candidates' controls, the padded batch-1 window.
    fn upload(&self, gpu: &Gpu, job: &Job<'_>, w: &Windows) {
        let window = self.layout.pack(&w.patches, &w.actions, &w.deltas);
        let q = &gpu.queue;
        q.write_buffer(&self.bufs.controls, 0, bytemuck::cast_slice(job.controls));
        q.write_buffer(&self.bufs.window, 0, bytemuck::cast_slice(&window));
    }
}

impl Buffers {
    fn new(gpu: &Gpu, d: CycleDims, layout: &WindowLayout) -> Result<Buffers> {
        let z = |name: &str, len: usize| gpu.zeroed(name, len);
        let summary = d.summary().values();
        Ok(Buffers {
            controls: z("mppi controls", d.k * d.n * 2)?,
            window: z("mppi window", layout.len())?,
            state: z("mppi state", d.k * STATE_VALUES)?,
            cut_at: z("mppi cut poses", d.k * d.p * POSE_DIM)?,
            trajectories: z("mppi trajectories", d.k * d.n * POSE_DIM)?,
            protrusion: z("mppi protrusion", d.k * d.n)?,
            weights: z("mppi weights", d.k)?,
            summary: z("mppi summary", summary)?,
            staging: gpu.staging(summary + d.k * d.n * POSE_DIM)?,
        })
    }
}
