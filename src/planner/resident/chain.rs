//! One cycle's submission: the recorded steps, each tagged with the phase its time goes to in
//! profiling mode, run as one submission (or, profiling, timed step by step) with the window
//! copy before them and the one readback after.

use std::time::Instant;

use super::Buffers;
use crate::error::Result;
use crate::gpu::context::Gpu;
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};
use crate::gpu::scratch::{Scratch, WindowLayout};
use crate::planner::mppi::{KERNEL_CLASSES, ms_since};
use crate::planner::{CycleTiming, TimingSource};

/// Where a recorded step's time goes in profiling mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Phase {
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
pub(super) type Step<'a> = (Phase, Box<dyn Fn(&mut Recorder<'_>) -> Result<()> + 'a>);

/// What a cycle's submission needs beside its steps.
pub(super) struct Chain<'a> {
    pub(super) gpu: &'a Gpu,
    pub(super) sc: &'a Scratch,
    pub(super) bufs: &'a Buffers,
    pub(super) layout: &'a WindowLayout,
}

impl Chain<'_> {
    /// The batch-1 window into the scratch's first rows, where the chunk-0 encode reads it.
    fn copy_window(&self, enc: &mut wgpu::CommandEncoder) {
        let t = self.layout.t;
        let parts = self.layout.parts();
        let dsts = [&self.sc.patches, &self.sc.actions, &self.sc.poses];
        for (part, dst) in parts.iter().zip(dsts) {
            let (at, values) = (part.offset as u64, (t * part.stride) as u64);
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
    pub(super) fn run(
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
            // Every dispatch in the one submission timed on the device: summed by step and by
            // kernel class.
            let mut rec = Recorder::new(self.gpu, cache, uniforms);
            let mut firsts = Vec::with_capacity(steps.len());
            for (_, step) in steps {
                firsts.push(rec.dispatches());
                step(&mut rec)?;
            }
            timing.dispatches = rec.dispatches();
            stamps = rec.finish_each_timed(&mut enc)?.map(|s| (s, firsts));
            timing.source = TimingSource::DeviceTimestamps;
        } else if profile {
            self.gpu.submit("the cycle's window copy", enc)?;
            for (phase, step) in steps {
                let t = Instant::now();
                let mut rec = Recorder::new(self.gpu, cache, uniforms);
                step(&mut rec)?;
                timing.dispatches += rec.dispatches();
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
            timing.dispatches = rec.dispatches();
            rec.finish(&mut enc);
        }
        let t_read = Instant::now();
        let len = self.copy_out(&mut enc, trajectories);
        self.gpu.submit("the MPPI cycle", enc)?;
        let values = self.gpu.map_read(&self.bufs.staging, len)?;
        match stamps {
            Some(((stamps, names), firsts)) => {
                let ms = stamps.read_ms(self.gpu)?;
                for (i, ((phase, _), &first)) in steps.iter().zip(&firsts).enumerate() {
                    let end = firsts.get(i + 1).copied().unwrap_or(ms.len());
                    *phase.slot(&mut timing) += ms[first..end].iter().sum::<f64>();
                }
                for (name, t) in names.iter().zip(&ms) {
                    let class = crate::gpu::kernel_class(name);
                    let at = KERNEL_CLASSES.iter().position(|c| *c == class);
                    timing.gpu_kernels[at.unwrap_or(KERNEL_CLASSES.len() - 1)] += t;
                }
            }
            None => timing.rollout.other_ms += ms_since(if profile { t_read } else { t0 }),
        }
        Ok((values, timing))
    }
}
