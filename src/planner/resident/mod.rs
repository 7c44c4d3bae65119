//! The GPU-resident MPPI cycle over VertiFormer: the candidate controls, the six chunks (future
//! rows, decode, integration, window slide, patch cuts, encode), the built-in cost, the
//! importance weights and the weighted update recorded as one chain of dispatches in one
//! submission, with a single readback of the new nominal sequence and the `K` costs (and the
//! `[K, N]` trajectories only when asked for).
//!
//! Per cycle the host uploads only the noise (from [`crate::planner::mppi::sample_noise`], so both backends see the
//! same), the nominal sequence and the robot's normalised batch-1 window; the start pose travels
//! in the kernels' parameters and the map lives on the device (`GpuMap`, uploaded once).
//! The chain runs over the engine's own scratch buffers (its lock is held for the cycle) with
//! the window in the scratch's padded row layout, as [`EngineRollout`] lays it out on the CPU:
//! history slot `t` = (patch at pose `t`, action into pose `t`, delta into pose `t`), chunk 0
//! encoded once at batch 1 and decoded with the shared context, dead candidates kept out of the
//! others' inputs.

pub(crate) mod kernels;
pub(crate) mod patch;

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
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};
use crate::gpu::scratch::{ACTION_LD, Scratch, WindowLayout};
use crate::model::io::Futures;
use crate::planner::cost::{Cost, CostWeights};
use crate::planner::engine_rollout::{EngineRollout, Windows};
use crate::planner::mppi::{Executor, Job, Mppi, Rolled, ms_since};
use crate::planner::problem::Problem;
use crate::planner::{CycleTiming, RobotState, RolloutModel, TimingSource};
use crate::world::Pose;
use kernels::{CycleDims, MppiKernels, STATE_VALUES, WindowPart};
use patch::{GpuMap, PatchOperands, PatchShape, Patches, Strided};

/// What the decoder is given: the future actions (only which futures are given matters to the
/// recording; the rows are the scratch's, written by the `futures` kernel).
const ACTIONS_GIVEN: Futures<'static> = Futures {
    actions: Some(&[]),
    poses: None,
};

/// Where a recorded step's time goes in profiling mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Sample,
    Encode,
    Decode,
    Patches,
    Other,
    Cost,
    Update,
}

impl Phase {
    /// Where this phase's time goes in a cycle's timing.
    fn slot(self, t: &mut CycleTiming) -> &mut f64 {
        match self {
            Phase::Sample => &mut t.sample_ms,
            Phase::Encode => &mut t.rollout.encode_ms,
            Phase::Decode => &mut t.rollout.decode_ms,
            Phase::Patches => &mut t.rollout.patches_ms,
            Phase::Other => &mut t.rollout.other_ms,
            Phase::Cost => &mut t.cost_ms,
            Phase::Update => &mut t.update_ms,
        }
    }
}

/// One recorded step of the chain.
type Step<'a> = (Phase, Box<dyn Fn(&mut Recorder<'_>) -> Result<()> + 'a>);

/// The planner's own device buffers, sized for its `K` and `N`.
#[derive(Debug)]
struct Buffers {
    /// `[K, N, 2]`, uploaded per cycle.
    noise: wgpu::Buffer,
    /// `[N, 2]`, uploaded per cycle.
    nominal: wgpu::Buffer,
    /// `[K, N, 2]` candidate controls.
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
        self.upload(model.gpu(), job, &windows)?;
        let host_ms = ms_since(t0);
        let (values, mut timing) = model.with_state(|sc, cache, uniforms| {
            let steps = self.steps(model, sc, job, builtin)?;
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
    /// The per-cycle uploads: noise, nominal, the padded batch-1 window.
    fn upload(&self, gpu: &Gpu, job: &Job<'_>, w: &Windows) -> Result<()> {
        let window = self.layout.pack(&w.patches, &w.actions, &w.deltas);
        let q = &gpu.queue;
        q.write_buffer(&self.bufs.noise, 0, bytemuck::cast_slice(job.noise));
        q.write_buffer(&self.bufs.nominal, 0, bytemuck::cast_slice(job.nominal));
        q.write_buffer(&self.bufs.window, 0, bytemuck::cast_slice(&window));
        Ok(())
    }

    /// The chain of one cycle, in order.
    fn steps<'a>(
        &'a self,
        m: &'a GpuModel,
        sc: &'a Scratch,
        job: &'a Job<'_>,
        builtin: Option<CostWeights>,
    ) -> Result<Vec<Step<'a>>> {
        let d = self.dims;
        let (b, kn) = (&self.bufs, &self.kernels);
        let norm = *self.rollout.normaliser();
        let (frame, spec) = (self.rollout.frame(), *self.rollout.spec());
        let [pp, pa, pd] = self.layout.parts(spec.values());
        let (keep, fresh) = (d.keep(), d.fresh());
        let mut steps: Vec<Step<'a>> = Vec::new();
        steps.push((
            Phase::Sample,
            Box::new(move |rec| {
                kn.controls(rec, d, job.params, (&b.noise, &b.nominal, &b.controls))
            }),
        ));
        steps.push((
            Phase::Encode,
            Box::new(move |rec| m.record_encode(rec, sc, 1)),
        ));
        let parts = [
            WindowPart {
                window: &sc.patches,
                ld: pp.ld,
                width: pp.width,
                shared_off: pp.offset,
                incoming: None,
                zero_dead: false,
            },
            WindowPart {
                window: &sc.actions,
                ld: pa.ld,
                width: pa.width,
                shared_off: pa.offset,
                incoming: Some((&sc.future_actions, ACTION_LD)),
                zero_dead: false,
            },
            WindowPart {
                window: &sc.poses,
                ld: pd.ld,
                width: pd.width,
                // The decoder's output rows: `[K·P, 6]` poses first.
                shared_off: pd.offset,
                incoming: Some((&sc.out, 6)),
                zero_dead: true,
            },
        ];
        let chunks = d.n / d.p;
        for c in 0..chunks {
            let action_norm = (norm.action_mean, norm.action_std);
            steps.push((
                Phase::Other,
                Box::new(move |rec| {
                    kn.futures(rec, d, c, action_norm, (&b.controls, &sc.future_actions))
                }),
            ));
            steps.push((
                Phase::Decode,
                Box::new(move |rec| m.record_decode(rec, sc, &ACTIONS_GIVEN, d.k, c == 0)),
            ));
            steps.push((
                Phase::Other,
                Box::new(move |rec| {
                    let outs = (&b.state, &b.trajectories, &b.cut_at);
                    kn.integrate(
                        rec,
                        d,
                        c,
                        (norm.pose_scale, frame, job.state.pose),
                        &sc.out,
                        outs,
                    )
                }),
            ));
            if c + 1 == chunks {
                break;
            }
            steps.push((
                Phase::Other,
                Box::new(move |rec| {
                    parts
                        .iter()
                        .try_for_each(|part| kn.slide(rec, d, part, (&b.window, c == 0, &b.state)))
                }),
            ));
            steps.push((
                Phase::Patches,
                Box::new(move |rec| {
                    // Step j of the chunk goes to slot keep + j − (P − fresh) of the window.
                    (d.p - fresh..d.p).try_for_each(|j| {
                        let shape = PatchShape {
                            batch: d.k,
                            spec,
                            poses: Strided {
                                offset: 6 * j,
                                stride: 6 * d.p,
                            },
                            out: Strided::slot(keep + j - (d.p - fresh), d.t, pp.ld),
                        };
                        let ops = PatchOperands {
                            map: &self.gpu_map,
                            poses: &b.cut_at,
                            out: &sc.patches,
                        };
                        self.patches.record(rec, ops, &shape)
                    })?;
                    let stats = (norm.patch_mean, norm.patch_std);
                    kn.normalise(rec, d, (pp.width, pp.ld), stats, &sc.patches)
                }),
            ));
            steps.push((
                Phase::Encode,
                Box::new(move |rec| m.record_encode(rec, sc, d.k)),
            ));
        }
        if let Some(w) = builtin {
            let (goal, bounds) = (job.goal, job.map.bounds());
            let costs_off = d.summary().costs_off();
            steps.push((
                Phase::Cost,
                Box::new(move |rec| {
                    if w.clearance != 0.0 {
                        let ops = PatchOperands {
                            map: &self.gpu_map,
                            poses: &b.trajectories,
                            out: &b.protrusion,
                        };
                        let layout = (Strided::packed(6), Strided::packed(1));
                        self.patches
                            .record_clearance(rec, ops, (d.k * d.n, &w.body), layout)?;
                    }
                    kn.cost(
                        rec,
                        d,
                        (&w, goal, bounds),
                        (&b.trajectories, &b.protrusion),
                        (&b.summary, costs_off),
                    )
                }),
            ));
            steps.push((
                Phase::Update,
                Box::new(move |rec| {
                    let lambda = job.params.lambda;
                    kn.weights(rec, d, lambda, (&b.summary, costs_off), &b.weights)?;
                    let inputs = (&b.controls, &b.weights);
                    kn.update(
                        rec,
                        d,
                        job.params,
                        inputs,
                        (&b.summary, d.summary().nominal_off()),
                    )
                }),
            ));
        }
        Ok(steps)
    }
}

/// What a cycle's submission needs beside its steps.
struct Chain<'a> {
    gpu: &'a Gpu,
    sc: &'a Scratch,
    bufs: &'a Buffers,
    layout: &'a WindowLayout,
}

impl Chain<'_> {
    /// The batch-1 window into the scratch's first rows, where the chunk-0 encode reads it.
    fn copy_window(&self, enc: &mut wgpu::CommandEncoder) {
        let t = self.layout.t;
        let parts = self.layout.parts(0);
        let dsts = [&self.sc.patches, &self.sc.actions, &self.sc.poses];
        for (part, dst) in parts.iter().zip(dsts) {
            let (at, values) = (part.offset as u64, (t * part.ld) as u64);
            enc.copy_buffer_to_buffer(&self.bufs.window, 4 * at, dst, 0, 4 * values);
        }
    }

    /// Values read back: the summary, then the trajectories when asked for.
    fn readback_len(&self, trajectories: bool) -> (u64, u64) {
        let summary = self.bufs.summary.size();
        let traj = if trajectories {
            self.bufs.trajectories.size()
        } else {
            0
        };
        (summary, traj)
    }

    fn copy_out(&self, enc: &mut wgpu::CommandEncoder, trajectories: bool) -> usize {
        let (summary, traj) = self.readback_len(trajectories);
        let b = self.bufs;
        enc.copy_buffer_to_buffer(&b.summary, 0, &b.staging, 0, summary);
        if traj > 0 {
            enc.copy_buffer_to_buffer(&b.trajectories, 0, &b.staging, summary, traj);
        }
        ((summary + traj) / 4) as usize
    }

    fn encoder(&self) -> wgpu::CommandEncoder {
        self.gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("mppi cycle"),
            })
    }

    /// Records and runs the steps: one submission (or, profiling, one per step, timed) and one
    /// readback. Returns the values read back and where the time went.
    fn run(
        &self,
        cache: &mut BindCache,
        uniforms: &mut Uniforms,
        steps: &[Step<'_>],
        trajectories: bool,
        profile: bool,
    ) -> Result<(Vec<f32>, CycleTiming)> {
        let t0 = Instant::now();
        let mut timing = CycleTiming {
            source: TimingSource::Device,
            ..CycleTiming::default()
        };
        let mut enc = self.encoder();
        self.copy_window(&mut enc);
        let mut stamps = None;
        if profile && self.gpu.has_timestamps() {
            // Every step in the one submission, timed on the device.
            let mut rec = Recorder::new(self.gpu, cache, uniforms);
            for (_, step) in steps {
                rec.segment();
                step(&mut rec)?;
            }
            stamps = rec.finish_timed(&mut enc)?;
            timing.source = TimingSource::DeviceTimestamps;
        } else if profile {
            self.gpu.submit("the cycle's window copy", enc)?;
            for (phase, step) in steps {
                let t = Instant::now();
                let mut rec = Recorder::new(self.gpu, cache, uniforms);
                step(&mut rec)?;
                rec.submit_and_wait()?;
                *phase.slot(&mut timing) += ms_since(t);
            }
            enc = self.encoder();
            timing.source = TimingSource::DeviceSubmissions;
        } else {
            let mut rec = Recorder::new(self.gpu, cache, uniforms);
            for (_, step) in steps {
                step(&mut rec)?;
            }
            rec.finish(&mut enc);
        }
        let t_read = Instant::now();
        let len = self.copy_out(&mut enc, trajectories);
        self.gpu.submit("the MPPI cycle", enc)?;
        let values = self.gpu.map_read(&self.bufs.staging, len)?;
        match stamps {
            Some(stamps) => {
                for ((phase, _), ms) in steps.iter().zip(stamps.read_ms(self.gpu)?) {
                    *phase.slot(&mut timing) += ms;
                }
            }
            None => timing.rollout.other_ms += ms_since(if profile { t_read } else { t0 }),
        }
        Ok((values, timing))
    }
}

impl Buffers {
    fn new(gpu: &Gpu, d: CycleDims, layout: &WindowLayout) -> Result<Buffers> {
        let z = |name: &str, len: usize| gpu.zeroed(name, len);
        let summary = d.summary().values();
        Ok(Buffers {
            noise: z("mppi noise", d.k * d.n * 2)?,
            nominal: z("mppi nominal", d.n * 2)?,
            controls: z("mppi controls", d.k * d.n * 2)?,
            window: z("mppi window", layout.len())?,
            state: z("mppi state", d.k * STATE_VALUES)?,
            cut_at: z("mppi cut poses", d.k * d.p * 6)?,
            trajectories: z("mppi trajectories", d.k * d.n * 6)?,
            protrusion: z("mppi protrusion", d.k * d.n)?,
            weights: z("mppi weights", d.k)?,
            summary: z("mppi summary", summary)?,
            staging: gpu.staging(summary + d.k * d.n * 6)?,
        })
    }
}
