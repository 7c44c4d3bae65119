//! The steps of one resident cycle, in order: the chunk-0 encode at batch 1; per chunk the
//! future rows, the decode (shared context first), the integration and, before the next
//! chunk, the window slide, the patch cuts with their normalisation and the encode; then, for
//! the built-in cost, the clearance and cost, the weights and the update.

use super::chain::{Phase, Step};
use super::kernels::{
    CostOperands, CostShape, FuturesOperands, FuturesShape, IntegrateOperands, IntegrateShape,
    SlideFrom, SlideOperands, UpdateOperands, UpdateShape, WeightsOperands, WeightsShape,
};
use super::layout::{Incoming, WindowPart};
use super::patch::{ClearanceShape, PatchOperands, PatchShape};
use super::{ACTIONS_GIVEN, Resident};
use crate::gpu::forward::GpuModel;
use crate::gpu::rows::RowLayout;
use crate::gpu::scratch::{ACTION_LD, OutputLayout, Scratch, WindowLayout};
use crate::planner::cost::CostWeights;
use crate::planner::mppi::Job;
use crate::world::POSE_DIM;

impl Resident {
    /// The chain of one cycle, in order.
    pub(super) fn steps<'a>(
        &'a self,
        m: &'a GpuModel,
        sc: &'a Scratch,
        job: &'a Job<'_>,
        builtin: Option<CostWeights>,
    ) -> Vec<Step<'a>> {
        let d = self.dims;
        let mut steps: Vec<Step<'a>> = vec![(
            Phase::Encode,
            Box::new(move |rec| m.record_encode(rec, sc, 1)),
        )];
        let chunks = d.chunks();
        for c in 0..chunks {
            self.chunk(m, sc, job, c, &mut steps);
            if c + 1 < chunks {
                self.next_window(m, sc, c, &mut steps);
            }
        }
        if let Some(w) = builtin {
            self.cost_and_update(job, w, &mut steps);
        }
        steps
    }

    /// The window parts as the scratch holds them, with the rows each slide appends: the
    /// chunk's future actions and the decoder's predicted deltas.
    fn parts<'a>(&self, sc: &'a Scratch) -> [WindowPart<'a>; 3] {
        let [pp, pa, pd] = self.layout.parts();
        let [wp, wa, wd] = WindowLayout::widths(self.rollout.spec().values());
        let predicted = OutputLayout {
            rows: self.dims.k * self.dims.p,
        }
        .poses();
        debug_assert_eq!(
            predicted.offset, 0,
            "the slide reads the poses from the start"
        );
        [
            WindowPart {
                window: &sc.patches,
                shared: pp,
                width: wp,
                incoming: None,
                zero_dead: false,
            },
            WindowPart {
                window: &sc.actions,
                shared: pa,
                width: wa,
                incoming: Some(Incoming {
                    rows: &sc.future_actions,
                    stride: ACTION_LD,
                }),
                zero_dead: false,
            },
            WindowPart {
                window: &sc.poses,
                shared: pd,
                width: wd,
                incoming: Some(Incoming {
                    rows: &sc.out,
                    stride: predicted.stride,
                }),
                zero_dead: true,
            },
        ]
    }

    /// Chunk `c`'s future rows, decode and integration.
    fn chunk<'a>(
        &'a self,
        m: &'a GpuModel,
        sc: &'a Scratch,
        job: &'a Job<'_>,
        c: usize,
        steps: &mut Vec<Step<'a>>,
    ) {
        let (d, b, kn) = (self.dims, &self.bufs, &self.kernels);
        let norm = self.rollout.normaliser();
        let history = &job.state.history;
        let taps = self.rollout.taps();
        let futures = FuturesShape {
            chunk: c,
            mean: norm.action_mean,
            deviation: norm.action_std,
            taps: std::array::from_fn(|j| taps.get(j).copied().unwrap_or(0.0)),
            past: std::array::from_fn(|j| {
                history
                    .len
                    .checked_sub(j + 1)
                    .map_or([0.0; 2], |i| history.commands[i])
            }),
        };
        steps.push((
            Phase::Other,
            Box::new(move |rec| {
                let ops = FuturesOperands {
                    controls: &b.controls,
                    future: &sc.future_actions,
                };
                kn.futures(rec, d, &futures, ops)
            }),
        ));
        steps.push((
            Phase::Decode,
            Box::new(move |rec| m.record_decode(rec, sc, &ACTIONS_GIVEN, d.k, c == 0)),
        ));
        let integrate = IntegrateShape {
            chunk: c,
            scale: self.rollout.prediction_scale(),
            frame: self.rollout.frame(),
            start: job.state.pose,
            predicted_ld: OutputLayout {
                rows: self.dims.k * self.dims.p,
            }
            .poses()
            .stride,
        };
        steps.push((
            Phase::Other,
            Box::new(move |rec| {
                let ops = IntegrateOperands {
                    // The decoder's pose rows, at the start of its output.
                    predicted: &sc.out,
                    state: &b.state,
                    trajectories: &b.trajectories,
                    cut_at: &b.cut_at,
                };
                kn.integrate(rec, d, &integrate, ops)
            }),
        ));
    }

    /// After chunk `c`: the window slid, the fresh slots' patches cut and normalised, the
    /// window encoded at batch `K`.
    fn next_window<'a>(
        &'a self,
        m: &'a GpuModel,
        sc: &'a Scratch,
        c: usize,
        steps: &mut Vec<Step<'a>>,
    ) {
        let (d, b, kn) = (self.dims, &self.bufs, &self.kernels);
        let parts = self.parts(sc);
        let from = if c == 0 {
            SlideFrom::Shared
        } else {
            SlideFrom::InPlace
        };
        steps.push((
            Phase::Other,
            Box::new(move |rec| {
                let ops = SlideOperands {
                    shared: &b.window,
                    state: &b.state,
                };
                parts
                    .iter()
                    .try_for_each(|part| kn.slide(rec, d, part, from, ops))
            }),
        ));
        let norm = self.rollout.normaliser();
        let [pp, _, _] = self.layout.parts();
        let (keep, fresh) = (d.keep(), d.fresh());
        // Steps P − fresh.. of the chunk into slots keep.. of the window, in model units.
        let shape = PatchShape {
            batch: d.k,
            spec: *self.rollout.spec(),
            // Candidate b's steps in the `[K·P, 6]` poses to cut at.
            poses: RowLayout {
                first: d.p - fresh,
                ..RowLayout::grouped(POSE_DIM, 0, d.p)
            },
            out: RowLayout {
                first: keep,
                ..RowLayout::grouped(pp.stride, 0, d.t)
            },
            steps: fresh,
            model_units: Some((norm.patch_mean, norm.patch_std)),
        };
        steps.push((
            Phase::Patches,
            Box::new(move |rec| {
                let ops = PatchOperands {
                    map: &self.gpu_map,
                    poses: &b.cut_at,
                    out: &sc.patches,
                };
                self.patches.record(rec, ops, &shape)
            }),
        ));
        steps.push((
            Phase::Encode,
            Box::new(move |rec| m.record_encode(rec, sc, d.k)),
        ));
    }

    /// The built-in cost (with the clearance when it weighs), the weights and the update, into
    /// the summary.
    fn cost_and_update<'a>(&'a self, job: &'a Job<'_>, w: CostWeights, steps: &mut Vec<Step<'a>>) {
        let (d, b, kn) = (self.dims, &self.bufs, &self.kernels);
        let summary = d.summary();
        let (goal, bounds) = (job.goal, job.map.bounds());
        steps.push((
            Phase::Cost,
            Box::new(move |rec| {
                if w.clearance != 0.0 {
                    let ops = PatchOperands {
                        map: &self.gpu_map,
                        poses: &b.trajectories,
                        out: &b.protrusion,
                    };
                    let shape = ClearanceShape {
                        batch: d.k * d.n,
                        body: &w.body,
                        poses: RowLayout::packed(POSE_DIM),
                        out: RowLayout::packed(1),
                    };
                    self.patches.record_clearance(rec, ops, &shape)?;
                }
                let shape = CostShape {
                    weights: &w,
                    goal,
                    bounds,
                    out_off: summary.costs_off(),
                };
                let ops = CostOperands {
                    trajectories: &b.trajectories,
                    protrusion: &b.protrusion,
                    out: &b.summary,
                };
                kn.cost(rec, d, &shape, ops)
            }),
        ));
        let weights = WeightsShape {
            lambda: job.params.lambda,
            costs_off: summary.costs_off(),
        };
        let update = UpdateShape {
            u_min: job.params.u_min,
            u_max: job.params.u_max,
            out_off: summary.nominal_off(),
        };
        steps.push((
            Phase::Update,
            Box::new(move |rec| {
                let ops = WeightsOperands {
                    summary: &b.summary,
                    weights: &b.weights,
                };
                kn.weights(rec, d, &weights, ops)?;
                let ops = UpdateOperands {
                    controls: &b.controls,
                    weights: &b.weights,
                    out: &b.summary,
                };
                kn.update(rec, d, &update, ops)
            }),
        ));
    }
}
