//! The MPPI cycle's own kernels (`shaders/mppi.wgsl`): candidate controls, the decoder's future
//! rows, pose integration into trajectories, the history-window slide, patch normalisation, the
//! built-in cost, the importance weights and the weighted update, each recorded into a
//! [`Recorder`] so [`crate::planner::resident`] chains them with the model's dispatches.
//!
//! Each record call checks its buffers' sizes against the shape it is given; the values are the
//! device's (nothing is read back here).

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Access, Kernel, Recorder, grid};
use crate::planner::{CostWeights, MppiParams};
use crate::world::{DeltaFrame, Pose};

/// The WGSL source: `shaders/sincos.wgsl` (the portable rotation) then `shaders/mppi.wgsl`.
pub const SOURCE: &str = concat!(
    include_str!("../../../shaders/sincos.wgsl"),
    include_str!("../../../shaders/mppi.wgsl")
);

/// Entry points of the shader.
pub const ENTRY_POINTS: &[&str] = &[
    "controls",
    "futures",
    "integrate",
    "slide",
    "normalise",
    "cost",
    "weights",
    "update",
];

/// Invocations per workgroup of the one-item-per-invocation kernels (`WG` in the shader).
const WG: u32 = 64;

/// Values per candidate in the integration state buffer: the pose, the dead flag, padding.
pub const STATE_VALUES: usize = 8;

/// Values before the nominal sequence in the summary buffer: best index (u32 bits), its cost,
/// effective samples, number of finite costs (u32 bits).
pub const SUMMARY_HEADER: usize = 4;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ControlParams {
    count: u32,
    n: u32,
    grid_x: u32,
    _pad: u32,
    u_min: [f32; 2],
    u_max: [f32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FutureParams {
    k: u32,
    n: u32,
    p: u32,
    chunk: u32,
    grid_x: u32,
    _pad: [u32; 3],
    mean: [f32; 2],
    deviation: [f32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct IntegrateParams {
    k: u32,
    n: u32,
    p: u32,
    chunk: u32,
    body: u32,
    grid_x: u32,
    _pad: [u32; 2],
    scale: [f32; 8],
    start: [f32; 8],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SlideParams {
    k: u32,
    t: u32,
    keep: u32,
    p: u32,
    fresh: u32,
    ld: u32,
    width: u32,
    from_shared: u32,
    shared_off: u32,
    append: u32,
    incoming_ld: u32,
    zero_dead: u32,
    grid_x: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NormaliseParams {
    k: u32,
    values: u32,
    t: u32,
    first: u32,
    slots: u32,
    ld: u32,
    grid_x: u32,
    _pad: u32,
    mean: f32,
    deviation: f32,
    _pad1: [f32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CostParams {
    k: u32,
    n: u32,
    out_off: u32,
    grid_x: u32,
    w: [f32; 4],
    off_map: f32,
    goal: [f32; 2],
    clearance: f32,
    bounds: [f32; 4],
    free_height: f32,
    _pad: [f32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct WeightParams {
    k: u32,
    costs_off: u32,
    lambda: f32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct UpdateParams {
    k: u32,
    n: u32,
    out_off: u32,
    grid_x: u32,
    u_min: [f32; 2],
    u_max: [f32; 2],
}

/// The sizes of one cycle: `K` candidates of `N` steps, the model's window `T` and chunk `P`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleDims {
    /// Candidates `K`.
    pub k: usize,
    /// Steps per candidate `N`.
    pub n: usize,
    /// History slots `T`.
    pub t: usize,
    /// Steps per model call `P`.
    pub p: usize,
}

impl CycleDims {
    /// The layout of this cycle's summary readback.
    pub fn summary(&self) -> SummaryLayout {
        SummaryLayout {
            k: self.k,
            n: self.n,
        }
    }

    /// Window slots kept from the old window by a slide (`T − P`, at least 0).
    pub fn keep(&self) -> usize {
        self.t.saturating_sub(self.p)
    }

    /// Window slots a slide fills with new steps (`T − keep`).
    pub fn fresh(&self) -> usize {
        self.t - self.keep()
    }
}

/// The one definition of the summary buffer each cycle reads back: [`SUMMARY_HEADER`] values
/// (the best candidate as u32 bits, its cost, the effective samples, the number of finite
/// costs as u32 bits), the new nominal sequence `[N, 2]`, then the costs `[K]`. The cost,
/// weights and update kernels write it, [`SummaryLayout::read`] parses it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SummaryLayout {
    /// Candidates `K`.
    pub k: usize,
    /// Steps `N`.
    pub n: usize,
}

/// A parsed summary readback.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The cheapest candidate.
    pub best: usize,
    /// Its cost.
    pub best_cost: f32,
    /// `1 / Σ w²`.
    pub effective_samples: f32,
    /// How many costs were finite (0: the cycle has no update).
    pub finite: u32,
    /// The weighted update `[N]`.
    pub nominal: Vec<[f32; 2]>,
    /// The costs `[K]`.
    pub costs: Vec<f32>,
}

impl SummaryLayout {
    /// Where the nominal sequence starts.
    pub fn nominal_off(&self) -> usize {
        SUMMARY_HEADER
    }

    /// Where the costs start.
    pub fn costs_off(&self) -> usize {
        SUMMARY_HEADER + 2 * self.n
    }

    /// Values in the summary.
    pub fn values(&self) -> usize {
        self.costs_off() + self.k
    }

    /// Parses the first [`SummaryLayout::values`] values of a readback.
    pub fn read(&self, values: &[f32]) -> Summary {
        debug_assert!(values.len() >= self.values(), "a short summary readback");
        Summary {
            best: values[0].to_bits() as usize,
            best_cost: values[1],
            effective_samples: values[2],
            finite: values[3].to_bits(),
            nominal: bytemuck::cast_slice(&values[self.nominal_off()..self.costs_off()]).to_vec(),
            costs: values[self.costs_off()..self.values()].to_vec(),
        }
    }
}

/// One part of the history window (patches, actions or deltas) as the scratch lays it out:
/// `[K, T]` rows `ld` apart, `width` values used per row.
#[derive(Debug, Clone, Copy)]
pub struct WindowPart<'a> {
    /// The scratch buffer (`[K·T, ld]`).
    pub window: &'a wgpu::Buffer,
    /// Row stride.
    pub ld: usize,
    /// Values used per row.
    pub width: usize,
    /// Where this part's slot 0 starts in the shared batch-1 window buffer (its rows are `ld`
    /// apart there too).
    pub shared_off: usize,
    /// Rows appended into the fresh slots: `[K·P]` rows this far apart (`None`: the patches,
    /// which are cut into the fresh slots afterwards).
    pub incoming: Option<(&'a wgpu::Buffer, usize)>,
    /// Whether a dead candidate's whole part is zeroed (the deltas).
    pub zero_dead: bool,
}

/// The MPPI kernels' pipelines.
#[derive(Debug)]
pub struct MppiKernels {
    controls: Kernel,
    futures: Kernel,
    integrate: Kernel,
    slide: Kernel,
    normalise: Kernel,
    cost: Kernel,
    weights: Kernel,
    update: Kernel,
}

/// Values in a buffer of f32.
fn len(b: &wgpu::Buffer) -> usize {
    b.size() as usize / 4
}

/// Errors unless every `(buffer, values needed)` pair fits, naming the kernel.
fn check(kernel: &str, needs: &[(&wgpu::Buffer, usize)]) -> Result<()> {
    match needs.iter().find(|(b, n)| len(b) < *n) {
        Some((b, n)) => Err(backend_error(format!(
            "{kernel}: a buffer holds {} values, the cycle needs {n}",
            len(b)
        ))),
        None => Ok(()),
    }
}

fn u32_of(v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| backend_error("mppi kernels: a size exceeds u32"))
}

/// Workgroups for `items` invocations of a 64-wide kernel.
fn groups_for(items: usize) -> Result<[u32; 3]> {
    Ok(grid(u32_of(items)?.div_ceil(WG)))
}

impl MppiKernels {
    /// Compiles the eight pipelines.
    pub fn new(gpu: &Gpu) -> Result<MppiKernels> {
        use Access::{Read, ReadWrite};
        let k = |name: &'static str, access: &[Access], size: usize| {
            Kernel::new(gpu, "mppi.wgsl", SOURCE, name, access, size as u64)
        };
        use std::mem::size_of;
        Ok(MppiKernels {
            controls: k(
                "controls",
                &[Read, Read, ReadWrite],
                size_of::<ControlParams>(),
            )?,
            futures: k("futures", &[Read, ReadWrite], size_of::<FutureParams>())?,
            integrate: k(
                "integrate",
                &[Read, ReadWrite, ReadWrite, ReadWrite],
                size_of::<IntegrateParams>(),
            )?,
            slide: k(
                "slide",
                &[Read, Read, Read, ReadWrite],
                size_of::<SlideParams>(),
            )?,
            normalise: k("normalise", &[ReadWrite], size_of::<NormaliseParams>())?,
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

    /// `controls[k, j] = clamp(nominal[j] + noise[k, j])`, all `[·, 2]`.
    pub fn controls(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        params: &MppiParams,
        (noise, nominal, controls): (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer),
    ) -> Result<()> {
        let count = d.k * d.n;
        check(
            "controls",
            &[
                (noise, 2 * count),
                (nominal, 2 * d.n),
                (controls, 2 * count),
            ],
        )?;
        let g = groups_for(2 * count)?;
        let p = ControlParams {
            count: u32_of(count)?,
            n: u32_of(d.n)?,
            grid_x: g[0],
            _pad: 0,
            u_min: params.u_min,
            u_max: params.u_max,
        };
        rec.dispatch(
            &self.controls,
            bytemuck::bytes_of(&p),
            &[noise, nominal, controls],
            g,
        )
    }

    /// Chunk `chunk`'s controls normalised (`(u − mean) / std`) into the decoder's `[K·P, 4]`
    /// future-action rows.
    pub fn futures(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        chunk: usize,
        (mean, deviation): ([f32; 2], [f32; 2]),
        (controls, future): (&wgpu::Buffer, &wgpu::Buffer),
    ) -> Result<()> {
        check(
            "futures",
            &[(controls, 2 * d.k * d.n), (future, 4 * d.k * d.p)],
        )?;
        let g = groups_for(2 * d.k * d.p)?;
        let p = FutureParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            p: u32_of(d.p)?,
            chunk: u32_of(chunk)?,
            grid_x: g[0],
            _pad: [0; 3],
            mean,
            deviation,
        };
        rec.dispatch(
            &self.futures,
            bytemuck::bytes_of(&p),
            &[controls, future],
            g,
        )
    }

    /// Chunk `chunk`'s predicted deltas (`[K·P, 6]` at the start of `predicted`, model units,
    /// times `scale`) integrated from each candidate's pose (`start` for chunk 0) into the
    /// `[K, N, 6]` trajectories, the per-candidate `state` (pose and dead flag) and the `[K·P,
    /// 6]` poses the next patches are cut at.
    #[allow(clippy::too_many_arguments)]
    pub fn integrate(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        chunk: usize,
        (scale, frame, start): ([f32; 6], DeltaFrame, Pose),
        predicted: &wgpu::Buffer,
        (state, trajectories, cut_at): (&wgpu::Buffer, &wgpu::Buffer, &wgpu::Buffer),
    ) -> Result<()> {
        check(
            "integrate",
            &[
                (predicted, 6 * d.k * d.p),
                (state, STATE_VALUES * d.k),
                (trajectories, 6 * d.k * d.n),
                (cut_at, 6 * d.k * d.p),
            ],
        )?;
        let g = groups_for(d.k)?;
        let pad = |a: [f32; 6]| [a[0], a[1], a[2], a[3], a[4], a[5], 0.0, 0.0];
        let p = IntegrateParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            p: u32_of(d.p)?,
            chunk: u32_of(chunk)?,
            body: (frame == DeltaFrame::Body).into(),
            grid_x: g[0],
            _pad: [0; 2],
            scale: pad(scale),
            start: pad(start.to_array()),
        };
        rec.dispatch(
            &self.integrate,
            bytemuck::bytes_of(&p),
            &[predicted, state, trajectories, cut_at],
            g,
        )
    }

    /// Slides one part of every candidate's window by `P`: from the shared batch-1 window
    /// (`shared`, candidate stride 0) when `from_shared`, else in place; then appends the
    /// incoming rows and zeroes dead candidates as `part` says.
    pub fn slide(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        part: &WindowPart<'_>,
        (shared, from_shared, state): (&wgpu::Buffer, bool, &wgpu::Buffer),
    ) -> Result<()> {
        let rows_end = |rows: usize, ld: usize| rows.saturating_sub(1) * ld + part.width;
        let (incoming, incoming_ld) = part.incoming.unwrap_or((state, 0));
        let mut needs = vec![
            (part.window, rows_end(d.k * d.t, part.ld)),
            (state, STATE_VALUES * d.k),
        ];
        if from_shared {
            needs.push((shared, part.shared_off + rows_end(d.t, part.ld)));
        }
        if part.incoming.is_some() {
            needs.push((incoming, rows_end(d.k * d.p, incoming_ld)));
        }
        check("slide", &needs)?;
        if part.window == shared || part.window == incoming || part.window == state {
            return Err(backend_error("slide: the window is also an input"));
        }
        let g = groups_for(d.k * part.width)?;
        let p = SlideParams {
            k: u32_of(d.k)?,
            t: u32_of(d.t)?,
            keep: u32_of(d.keep())?,
            p: u32_of(d.p)?,
            fresh: u32_of(d.fresh())?,
            ld: u32_of(part.ld)?,
            width: u32_of(part.width)?,
            from_shared: from_shared.into(),
            shared_off: u32_of(part.shared_off)?,
            append: part.incoming.is_some().into(),
            incoming_ld: u32_of(incoming_ld)?,
            zero_dead: part.zero_dead.into(),
            grid_x: g[0],
            _pad: [0; 3],
        };
        rec.dispatch(
            &self.slide,
            bytemuck::bytes_of(&p),
            &[shared, incoming, state, part.window],
            g,
        )
    }

    /// `(p − mean) / std` over the `values` first values of the fresh slots of every
    /// candidate's `[T, ld]` patch window.
    pub fn normalise(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        (values, ld): (usize, usize),
        (mean, deviation): (f32, f32),
        patches: &wgpu::Buffer,
    ) -> Result<()> {
        check("normalise", &[(patches, d.k * d.t * ld)])?;
        let g = groups_for(d.k * d.fresh() * values)?;
        let p = NormaliseParams {
            k: u32_of(d.k)?,
            values: u32_of(values)?,
            t: u32_of(d.t)?,
            first: u32_of(d.keep())?,
            slots: u32_of(d.fresh())?,
            ld: u32_of(ld)?,
            grid_x: g[0],
            _pad: 0,
            mean,
            deviation,
            _pad1: [0.0; 2],
        };
        rec.dispatch(&self.normalise, bytemuck::bytes_of(&p), &[patches], g)
    }

    /// The built-in cost of every candidate's `[N, 6]` trajectory into `out[out_off..][..K]`
    /// (NaN for a non-finite trajectory); `bounds` are the map's `[x0, y0, x1, y1]`, and
    /// `protrusion` the `[K, N]` clearance of the trajectories' poses
    /// ([`Patches::record_clearance`](super::patch::Patches::record_clearance); unread when
    /// the clearance weight is 0).
    #[allow(clippy::too_many_arguments)]
    pub fn cost(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        (w, goal, bounds): (&CostWeights, [f32; 2], [f32; 4]),
        (trajectories, protrusion): (&wgpu::Buffer, &wgpu::Buffer),
        (out, out_off): (&wgpu::Buffer, usize),
    ) -> Result<()> {
        check(
            "cost",
            &[
                (trajectories, 6 * d.k * d.n),
                (protrusion, d.k * d.n),
                (out, out_off + d.k),
            ],
        )?;
        let g = groups_for(d.k)?;
        let p = CostParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            out_off: u32_of(out_off)?,
            grid_x: g[0],
            w: [w.goal, w.terminal, w.roll, w.pitch],
            off_map: w.off_map,
            goal,
            clearance: w.clearance,
            bounds,
            free_height: w.free_height,
            _pad: [0.0; 3],
        };
        let buffers = [trajectories, out, protrusion];
        rec.dispatch(&self.cost, bytemuck::bytes_of(&p), &buffers, g)
    }

    /// The importance weights of the `K` costs at `summary[costs_off..]` into `weights`, and the
    /// summary header (best, its cost, effective samples, finite count) into `summary[..4]`.
    pub fn weights(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        lambda: f32,
        (summary, costs_off): (&wgpu::Buffer, usize),
        weights: &wgpu::Buffer,
    ) -> Result<()> {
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
        rec.dispatch(
            &self.weights,
            bytemuck::bytes_of(&p),
            &[summary, weights],
            [1, 1, 1],
        )
    }

    /// `U_new[j] = clamp(Σ_k w_k u_k[j])` into `out[out_off..][..2N]`.
    pub fn update(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        params: &MppiParams,
        (controls, weights): (&wgpu::Buffer, &wgpu::Buffer),
        (out, out_off): (&wgpu::Buffer, usize),
    ) -> Result<()> {
        check(
            "update",
            &[
                (controls, 2 * d.k * d.n),
                (weights, d.k),
                (out, out_off + 2 * d.n),
            ],
        )?;
        let g = groups_for(2 * d.n)?;
        let p = UpdateParams {
            k: u32_of(d.k)?,
            n: u32_of(d.n)?,
            out_off: u32_of(out_off)?,
            grid_x: g[0],
            u_min: params.u_min,
            u_max: params.u_max,
        };
        rec.dispatch(
            &self.update,
            bytemuck::bytes_of(&p),
            &[controls, weights, out],
            g,
        )
    }
}

#[cfg(test)]
mod tests {
    //! Each uniform `*Params` struct of the MPPI kernels against its WGSL twin, and each kernel,
    //! recorded alone on small seeded inputs, against its CPU twin (the function the host loop
    //! runs: `candidate_controls`, `Normaliser::action`, `integrate_chunk`, `slide_windows`,
    //! `Normaliser::patch`, `Cost::evaluate`, `importance_weights` and `effective_samples`,
    //! `weighted_update`). Outputs are poisoned with NaN first, so a value a kernel fails to
    //! write, or writes where it should not, fails the comparison.
    //!
    //! Where the Rust side has one array, WGSL has several members: an array in a WGSL uniform
    //! needs a 16-byte element stride, so padding words are scalars there and the 8-value pose
    //! vectors are two `vec4<f32>`s (`_a`: values 0-3, `_b`: values 4-7).
    //!
    //! Tolerances, from the arithmetic (`ε = 2^-23`): copies, clamps and single correctly rounded
    //! adds are bit-exact (controls, slide, and the best index, its cost and the finite count of
    //! the weights). A division may be off by 2.5 ulp in WGSL (exact on lavapipe), so the
    //! normalisations allow 3 ulp. Multiply-adds may be fused by the GPU compiler (Vulkan allows
    //! it) where the CPU rounds twice, and WGSL's `exp` and `sqrt` are less exact than Rust's
    //! (`exp`: 3 + 2|x| ulp), so integrate, cost, weights and update get bounds derived at each
    //! test.

    use super::*;
    use crate::gpu::layout::assert_wgsl_layout;
    use crate::gpu::testing::{errors, random, run};
    use crate::planner::engine_rollout::{
        Chunk, Normaliser, Slide, Windows, integrate_chunk, slide_windows,
    };
    use crate::planner::mppi::{
        candidate_controls, effective_samples, importance_weights, sample_noise, weighted_update,
    };
    use crate::planner::{Cost, CostContext};
    use crate::world::clearance::protrusion;
    use crate::world::{ElevationMap, Fill};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_summary_layout_reads_back_what_the_kernels_write_where() {
        let layout = SummaryLayout { k: 3, n: 2 };
        let mut values = vec![
            f32::from_bits(2), // best
            0.5,               // its cost
            1.7,               // effective samples
            f32::from_bits(3), // finite costs
        ];
        values.extend([0.1, 0.2, 0.3, 0.4]); // nominal [N, 2]
        values.extend([2.0, 1.0, 0.5]); // costs [K]
        values.extend([9.0; 6]); // trajectories follow
        assert_eq!(layout.values(), 11);
        let s = layout.read(&values);
        assert_eq!(
            (s.best, s.best_cost, s.effective_samples, s.finite),
            (2, 0.5, 1.7, 3)
        );
        assert_eq!(s.nominal, vec![[0.1, 0.2], [0.3, 0.4]]);
        assert_eq!(s.costs, vec![2.0, 1.0, 0.5]);
    }

    /// `ControlParams` matches the WGSL `ControlParams`.
    #[test]
    fn control_params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            ControlParams {
                count,
                n,
                grid_x,
                _pad,
                u_min,
                u_max
            }
        );
    }

    /// `FutureParams` matches the WGSL `FutureParams`.
    #[test]
    fn future_params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            FutureParams {
                k,
                n,
                p,
                chunk,
                grid_x,
                _pad0: _pad[0],
                _pad1: _pad[1],
                _pad2: _pad[2],
                mean,
                deviation,
            }
        );
    }

    /// `IntegrateParams` matches the WGSL `IntegrateParams`.
    #[test]
    fn integrate_params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            IntegrateParams {
                k,
                n,
                p,
                chunk,
                body,
                grid_x,
                _pad0: _pad[0],
                _pad1: _pad[1],
                scale_a: scale[0],
                scale_b: scale[4],
                start_a: start[0],
                start_b: start[4],
            }
        );
    }

    /// `SlideParams` matches the WGSL `SlideParams`.
    #[test]
    fn slide_params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            SlideParams {
                k,
                t,
                keep,
                p,
                fresh,
                ld,
                width,
                from_shared,
                shared_off,
                append,
                incoming_ld,
                zero_dead,
                grid_x,
                _pad0: _pad[0],
                _pad1: _pad[1],
                _pad2: _pad[2],
            }
        );
    }

    /// `NormaliseParams` matches the WGSL `NormaliseParams`.
    #[test]
    fn normalise_params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            NormaliseParams {
                k,
                values,
                t,
                first,
                slots,
                ld,
                grid_x,
                _pad,
                mean,
                deviation,
                _pad1: _pad1[0],
                _pad2: _pad1[1],
            }
        );
    }

    /// `CostParams` matches the WGSL `CostParams`.
    #[test]
    fn cost_params_match_the_wgsl_layout() {
        // The goal is one `[f32; 2]` in Rust, two scalars in WGSL (a `vec2<f32>` at offset 36
        // would not be 8-byte aligned).
        assert_wgsl_layout!(
            SOURCE,
            CostParams {
                k,
                n,
                out_off,
                grid_x,
                w,
                off_map,
                goal_x: goal[0],
                goal_y: goal[1],
                clearance,
                bounds,
                free_height,
                _pad0: _pad[0],
                _pad1: _pad[1],
                _pad2: _pad[2],
            }
        );
    }

    /// `WeightParams` matches the WGSL `WeightParams`.
    #[test]
    fn weight_params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            WeightParams {
                k,
                costs_off,
                lambda,
                _pad
            }
        );
    }

    /// `UpdateParams` matches the WGSL `UpdateParams`.
    #[test]
    fn update_params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            UpdateParams {
                k,
                n,
                out_off,
                grid_x,
                u_min,
                u_max
            }
        );
    }

    const EPS: f64 = f32::EPSILON as f64;

    /// Units in the last place between `a` and `b` (0 for two NaNs, `u64::MAX` for one).
    fn ulps(a: f32, b: f32) -> u64 {
        if a.is_nan() || b.is_nan() {
            return if a.is_nan() && b.is_nan() {
                0
            } else {
                u64::MAX
            };
        }
        let key = |x: f32| {
            let bits = i64::from(x.to_bits() & 0x7fff_ffff);
            if x.is_sign_negative() { -bits } else { bits }
        };
        key(a).abs_diff(key(b))
    }

    /// The max abs error, relative L2 error (over the CPU's finite values) and max ulp distance.
    fn measure(what: &str, got: &[f32], want: &[f32]) -> u64 {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        let worst = got.iter().zip(want).map(|(g, w)| ulps(*g, *w)).max();
        let (g, w): (Vec<f32>, Vec<f64>) = got
            .iter()
            .zip(want)
            .filter(|(_, w)| w.is_finite())
            .map(|(g, w)| (*g, f64::from(*w)))
            .unzip();
        let (rel, abs) = errors(&g, &w);
        let worst = worst.unwrap_or(0);
        println!("{what}: max abs {abs:.3e}, rel L2 {rel:.3e}, max {worst} ulp");
        worst
    }

    /// `got` against the CPU twin's `want` value by value: NaN exactly where the CPU has NaN,
    /// elsewhere at most `max_ulps` apart.
    fn assert_ulps(what: &str, got: &[f32], want: &[f32], max_ulps: u64) {
        measure(what, got, want);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let d = ulps(*g, *w);
            assert!(
                d <= max_ulps,
                "{what}[{i}]: gpu {g:e}, cpu {w:e}: {d} ulp apart (≤ {max_ulps})"
            );
        }
    }

    /// `got` against `want`: NaN exactly where the CPU has NaN, elsewhere `tol(i)` apart at most.
    fn assert_within(what: &str, got: &[f32], want: &[f32], tol: impl Fn(usize) -> f64) {
        measure(what, got, want);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let err = (f64::from(*g) - f64::from(*w)).abs();
            let ok = (g.is_nan() && w.is_nan()) || err <= tol(i);
            assert!(
                ok,
                "{what}[{i}]: gpu {g:e}, cpu {w:e}: {err:e} apart (≤ {:e})",
                tol(i)
            );
        }
    }

    fn kernels(gpu: &Gpu) -> MppiKernels {
        MppiKernels::new(gpu).unwrap()
    }

    fn nans(len: usize) -> Vec<f32> {
        vec![f32::NAN; len]
    }

    /// A normaliser with non-trivial statistics (the paper's pose scale).
    fn normaliser() -> Normaliser {
        Normaliser {
            pose_scale: [0.15, 0.05, 0.03, 0.05, 0.05, 0.25],
            action_mean: [0.4, -0.1],
            action_std: [0.3, 0.7],
            patch_mean: 0.1,
            patch_std: 0.4,
        }
    }

    #[test]
    fn controls_match_candidate_controls() {
        let Some(gpu) = Gpu::for_test("controls_match_candidate_controls") else {
            return;
        };
        // K·N·2 = 938 values: several workgroups and a partial last one.
        let d = CycleDims {
            k: 67,
            n: 7,
            t: 1,
            p: 7,
        };
        let params = MppiParams {
            samples: d.k,
            horizon: d.n,
            sigma: [0.8, 1.5],
            ..MppiParams::default()
        };
        let noise = sample_noise(5, 3, d.k, d.n, params.sigma);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut nominal: Vec<[f32; 2]> = (0..d.n)
            .map(|_| [rng.random_range(-0.2..1.2), rng.random_range(-1.2..1.2)])
            .collect();
        (nominal[0], nominal[1]) = (params.u_max, params.u_min);
        let mut want = Vec::new();
        candidate_controls(&nominal, &noise, &params, &mut want);
        assert!(
            want.iter()
                .any(|u| u[0] == params.u_min[0] || u[1] == params.u_max[1])
        );
        let nb = gpu.upload("noise", bytemuck::cast_slice(&noise)).unwrap();
        let mb = gpu
            .upload("nominal", bytemuck::cast_slice(&nominal))
            .unwrap();
        let cb = gpu.upload("controls", &nans(2 * d.k * d.n)).unwrap();
        run(&gpu, |rec| {
            kernels(&gpu)
                .controls(rec, d, &params, (&nb, &mb, &cb))
                .unwrap()
        });
        let got = gpu.read(&cb, 2 * d.k * d.n).unwrap();
        // One correctly rounded add (nothing to fuse) and a clamp: bit-exact.
        assert_ulps("controls", &got, bytemuck::cast_slice(&want), 0);
    }

    #[test]
    fn futures_match_the_normalised_actions() {
        let Some(gpu) = Gpu::for_test("futures_match_the_normalised_actions") else {
            return;
        };
        let d = CycleDims {
            k: 37,
            n: 9,
            t: 4,
            p: 3,
        };
        let norm = normaliser();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let controls = random(&mut rng, 2 * d.k * d.n);
        let cb = gpu.upload("controls", &controls).unwrap();
        let fb = gpu.upload("future", &nans(4 * d.k * d.p)).unwrap();
        for chunk in 0..d.n / d.p {
            run(&gpu, |rec| {
                let stats = (norm.action_mean, norm.action_std);
                kernels(&gpu)
                    .futures(rec, d, chunk, stats, (&cb, &fb))
                    .unwrap()
            });
            // The decoder's `[K·P, 4]` future rows: the actions in columns 0-1, 2-3 untouched.
            let mut want = nans(4 * d.k * d.p);
            for (row, w) in want.chunks_mut(4).enumerate() {
                let (k, j) = (row / d.p, row % d.p);
                let at = 2 * (k * d.n + chunk * d.p + j);
                w[..2].copy_from_slice(&norm.action([controls[at], controls[at + 1]]));
            }
            let got = gpu.read(&fb, want.len()).unwrap();
            // A subtraction and a division: the division may be off by 2.5 ulp in WGSL.
            assert_ulps(&format!("futures, chunk {chunk}"), &got, &want, 3);
        }
    }

    #[test]
    fn integrate_matches_integrate_chunk_with_dead_candidates() {
        let Some(gpu) = Gpu::for_test("integrate_matches_integrate_chunk_with_dead_candidates")
        else {
            return;
        };
        // K = 70: two workgroups; two chunks, the second starting from the kernel's own state.
        let d = CycleDims {
            k: 70,
            n: 6,
            t: 4,
            p: 3,
        };
        let norm = normaliser();
        // Heading close to π, so yaws wrap.
        let start = Pose {
            x: 1.5,
            y: -0.5,
            z: 0.2,
            roll: 0.05,
            pitch: -0.02,
            yaw: 3.05,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let chunks = d.n / d.p;
        let mut predicted: Vec<Vec<f32>> = (0..chunks)
            .map(|_| random(&mut rng, 6 * d.k * d.p))
            .collect();
        // Dead candidates: a NaN z at chunk 0 step 1, an infinite x at chunk 1 step 0, a NaN
        // yaw at the last step of all.
        predicted[0][(3 * d.p + 1) * 6 + 2] = f32::NAN;
        predicted[1][(5 * d.p) * 6] = f32::INFINITY;
        predicted[1][(8 * d.p + d.p - 1) * 6 + 5] = f32::NAN;
        for frame in [DeltaFrame::Body, DeltaFrame::World] {
            let mut current = vec![start; d.k];
            let mut dead = vec![false; d.k];
            let mut out = vec![Pose::default(); d.k * d.n];
            let mut cut = vec![Pose::default(); d.k * d.p];
            let kn = kernels(&gpu);
            let pb = gpu.zeroed("predicted", 6 * d.k * d.p).unwrap();
            let sb = gpu.upload("state", &nans(STATE_VALUES * d.k)).unwrap();
            let tb = gpu.upload("trajectories", &nans(6 * d.k * d.n)).unwrap();
            let cb = gpu.upload("cut at", &nans(6 * d.k * d.p)).unwrap();
            for (c, pred) in predicted.iter().enumerate() {
                let at = Chunk {
                    p: d.p,
                    horizon: d.n,
                    chunk: c,
                    start,
                };
                let cpu = (
                    (&mut current[..], &mut dead[..]),
                    (&mut out[..], &mut cut[..]),
                );
                integrate_chunk(&norm, frame, at, pred, cpu.0, cpu.1);
                gpu.queue.write_buffer(&pb, 0, bytemuck::cast_slice(pred));
                run(&gpu, |rec| {
                    let how = (norm.pose_scale, frame, start);
                    kn.integrate(rec, d, c, how, &pb, (&sb, &tb, &cb)).unwrap()
                });
                // Per step, contraction may skip up to three roundings of values ≤ 0.25 (the
                // scaled delta, the two rotated products: 0.4 ulp of 1, 5e-8), the portable
                // sincos may differ by 2 ulp of 1 times a delta ≤ 0.15 (4e-8), a yaw half an ulp
                // of π apart turns a delta ≤ 0.15 by 2e-8, and the sum of inputs that differ may
                // round 1 ulp of the pose (|x| < 3: 2.4e-7) apart: under 4e-7 a step, and the
                // differences add up over the chunks' steps (4e-7 per step of the horizon).
                let tol = 4e-7 * ((c + 1) * d.p) as f64;
                let what = format!("integrate {frame:?}, chunk {c}");
                let got = gpu.read(&cb, 6 * d.k * d.p).unwrap();
                assert_within(
                    &format!("{what}: cut poses"),
                    &got,
                    bytemuck::cast_slice(&cut),
                    |_| tol,
                );
                let got = gpu.read(&sb, STATE_VALUES * d.k).unwrap();
                let want: Vec<f32> = current
                    .iter()
                    .zip(&dead)
                    .flat_map(|(p, &dead)| {
                        let mut v = p.to_array().to_vec();
                        v.extend([f32::from(u8::from(dead)), f32::NAN]);
                        v
                    })
                    .collect();
                // The flag and the unused value: exact (NaN stays NaN, nothing writes it).
                assert_within(&format!("{what}: state"), &got, &want, |i| {
                    if i % STATE_VALUES < 6 { tol } else { 0.0 }
                });
            }
            assert!(dead[3] && dead[5] && dead[8] && dead.iter().filter(|d| **d).count() == 3);
            let got = gpu.read(&tb, 6 * d.k * d.n).unwrap();
            let tol = 4e-7 * d.n as f64;
            let want: &[f32] = bytemuck::cast_slice(&out);
            assert_within(
                &format!("integrate {frame:?}: trajectories"),
                &got,
                want,
                |_| tol,
            );
        }
    }

    /// `values` in rows of `width` laid out `ld` apart, the padding NaN.
    fn pad(values: &[f32], width: usize, ld: usize) -> Vec<f32> {
        let mut out = nans(values.len() / width * ld);
        for (o, v) in out.chunks_mut(ld).zip(values.chunks(width)) {
            o[..width].copy_from_slice(v);
        }
        out
    }

    #[test]
    fn slide_matches_slide_windows_from_shared_and_in_place() {
        let Some(gpu) = Gpu::for_test("slide_matches_slide_windows_from_shared_and_in_place")
        else {
            return;
        };
        let kn = kernels(&gpu);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        // T > P (slots kept) and T < P (only the chunk's last T steps kept); 3×3 patches in rows
        // of 12 as the scratch pads them.
        for (t, p) in [(4, 3), (2, 3)] {
            let d = CycleDims { k: 70, n: p, t, p };
            let (ss, ld_patch) = (9, 12);
            let widths = [(ss, ld_patch), (2, 4), (6, 8)];
            let shared = Windows {
                patches: random(&mut rng, t * ss),
                actions: random(&mut rng, t * 2),
                deltas: random(&mut rng, t * 6),
            };
            let (patches, actions, deltas) = (
                random(&mut rng, d.k * p * ss),
                random(&mut rng, d.k * p * 2),
                random(&mut rng, d.k * p * 6),
            );
            let dead: Vec<bool> = (0..d.k).map(|k| k % 7 == 2).collect();
            let mut state = nans(STATE_VALUES * d.k);
            for (s, &dead) in state.chunks_mut(STATE_VALUES).zip(&dead) {
                s[6] = f32::from(u8::from(dead));
            }
            let state = gpu.upload("state", &state).unwrap();
            // The shared batch-1 window as the resident cycle uploads it.
            let mut window = pad(&shared.patches, ss, ld_patch);
            window.extend(pad(&shared.actions, 2, 4));
            window.extend(pad(&shared.deltas, 6, 8));
            let window = gpu.upload("window", &window).unwrap();
            // The incoming rows: the future-action rows `[K·P, 4]`, the decoder's `[K·P, 6]`.
            let future = gpu.upload("future", &pad(&actions, 2, 4)).unwrap();
            let predicted = gpu.upload("predicted", &deltas).unwrap();
            let new = Slide {
                k: d.k,
                shared: true,
                patches: &patches,
                deltas: &deltas,
                actions: &actions,
                dead: &dead,
            };
            let mut first = Windows::default();
            slide_windows((t, p, ss), &shared, &mut first, &new);
            let mut second = Windows::default();
            slide_windows(
                (t, p, ss),
                &first,
                &mut second,
                &Slide {
                    shared: false,
                    ..new
                },
            );
            for (from_shared, old, want) in [(true, &shared, &first), (false, &first, &second)] {
                // In place, the window starts as the CPU's (its fresh patches included).
                let start = |v: &[f32], (w, ld): (usize, usize)| {
                    if from_shared {
                        nans(d.k * t * ld)
                    } else {
                        pad(v, w, ld)
                    }
                };
                let bufs = [
                    gpu.upload("patches", &start(&old.patches, widths[0]))
                        .unwrap(),
                    gpu.upload("actions", &start(&old.actions, widths[1]))
                        .unwrap(),
                    gpu.upload("deltas", &start(&old.deltas, widths[2]))
                        .unwrap(),
                ];
                let incoming = [None, Some((&future, 4)), Some((&predicted, 6))];
                let offsets = [0, t * ld_patch, t * (ld_patch + 4)];
                run(&gpu, |rec| {
                    for i in 0..3 {
                        let part = WindowPart {
                            window: &bufs[i],
                            ld: widths[i].1,
                            width: widths[i].0,
                            shared_off: offsets[i],
                            incoming: incoming[i],
                            zero_dead: i == 2,
                        };
                        kn.slide(rec, d, &part, (&window, from_shared, &state))
                            .unwrap();
                    }
                });
                let mut want_patches = pad(&want.patches, ss, ld_patch);
                if from_shared {
                    // The patches' fresh slots are left for the patch kernel.
                    for row in want_patches.chunks_mut(ld_patch * t) {
                        row[d.keep() * ld_patch..].fill(f32::NAN);
                    }
                }
                let wants = [
                    want_patches,
                    pad(&want.actions, 2, 4),
                    pad(&want.deltas, 6, 8),
                ];
                for (i, (b, w)) in bufs.iter().zip(&wants).enumerate() {
                    let got = gpu.read(b, w.len()).unwrap();
                    let what = format!("slide T={t} P={p} shared={from_shared}, part {i}");
                    // Copies and zeros: bit-exact, the row padding untouched.
                    assert_ulps(&what, &got, w, 0);
                }
            }
        }
    }

    #[test]
    fn normalise_matches_the_normalised_patches() {
        let Some(gpu) = Gpu::for_test("normalise_matches_the_normalised_patches") else {
            return;
        };
        let norm = normaliser();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (t, p) in [(4, 3), (2, 3)] {
            let d = CycleDims { k: 23, n: p, t, p };
            let (values, ld) = (9, 12);
            let window = random(&mut rng, d.k * t * ld);
            let b = gpu.upload("patches", &window).unwrap();
            run(&gpu, |rec| {
                let stats = (norm.patch_mean, norm.patch_std);
                kernels(&gpu)
                    .normalise(rec, d, (values, ld), stats, &b)
                    .unwrap()
            });
            // Only the fresh slots' values change; the kept slots and the padding do not.
            let mut want = window.clone();
            for (i, v) in want.iter_mut().enumerate() {
                let (slot, col) = ((i / ld) % t, i % ld);
                if slot >= d.keep() && col < values {
                    *v = norm.patch(*v);
                }
            }
            let got = gpu.read(&b, want.len()).unwrap();
            // A subtraction and a division: the division may be off by 2.5 ulp in WGSL.
            assert_ulps(&format!("normalise T={t} P={p}"), &got, &want, 3);
        }
    }

    #[test]
    fn cost_matches_the_builtin_cost() {
        let Some(gpu) = Gpu::for_test("cost_matches_the_builtin_cost") else {
            return;
        };
        let d = CycleDims {
            k: 70,
            n: 6,
            t: 4,
            p: 3,
        };
        // Cell centres over x ∈ [-1, 2], y ∈ [-1, 1], a 0.15 m rock at (0.5, 0) that rises
        // into some poses' chassis.
        let heights = (0..21 * 31)
            .map(|i| {
                let (x, y) = (-1.0 + 0.1 * (i % 31) as f32, -1.0 + 0.1 * (i / 31) as f32);
                0.15 * (-((x - 0.5).powi(2) + y * y) / 0.01).exp()
            })
            .collect();
        let map = ElevationMap::new(0.1, [-1.0, -1.0], 21, 31, heights, Fill::Min).unwrap();
        let w = CostWeights::default();
        let goal = [1.5, 0.3];
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut poses: Vec<Pose> = (0..d.k * d.n)
            .map(|_| Pose {
                x: rng.random_range(-1.5..2.5),
                y: rng.random_range(-1.5..1.5),
                z: rng.random_range(-0.2..0.2),
                roll: rng.random_range(-0.3..0.3),
                pitch: rng.random_range(-0.3..0.3),
                yaw: rng.random_range(-3.0..3.0),
            })
            .collect();
        // Every third pose near the rock.
        for p in poses.iter_mut().step_by(3) {
            (p.x, p.y) = (rng.random_range(0.3..0.7), rng.random_range(-0.2..0.2));
        }
        // On the map's edges (inside), dead from step 2 on (NaN poses, as integrate writes),
        // an infinite x, a NaN height alone, and a distance whose square overflows.
        (poses[0].x, poses[1].y) = (2.0, -1.0);
        poses[d.n + 2..2 * d.n].fill(Pose::from_array([f32::NAN; 6]));
        poses[2 * d.n + 4].x = f32::INFINITY;
        poses[3 * d.n + 1].z = f32::NAN;
        poses[4 * d.n + 5].x = 1e20;
        let ctx = CostContext {
            map: &map,
            goal,
            start: poses[0],
        };
        let controls = vec![[0.0; 2]; d.k * d.n];
        let mut want = vec![0.0; d.k];
        Cost::Builtin(w).evaluate(&ctx, &poses, &controls, d.n, &mut want);
        let tb = gpu
            .upload("trajectories", bytemuck::cast_slice(&poses))
            .unwrap();
        // The clearance kernel has its own test (resident::patch): here its CPU twin's values.
        let rise: Vec<f32> = poses.iter().map(|p| protrusion(&map, p, &w.body)).collect();
        assert!(rise.iter().filter(|&&r| r > w.free_height).count() > 5);
        let rb = gpu.upload("protrusion", &rise).unwrap();
        let out_off = 3;
        let ob = gpu.upload("costs", &nans(out_off + d.k + 1)).unwrap();
        run(&gpu, |rec| {
            let how = (&w, goal, map.bounds());
            kernels(&gpu)
                .cost(rec, d, how, (&tb, &rb), (&ob, out_off))
                .unwrap()
        });
        let got = gpu.read(&ob, out_off + d.k + 1).unwrap();
        assert!(
            got[..out_off]
                .iter()
                .chain(&got[out_off + d.k..])
                .all(|v| v.is_nan())
        );
        let got = &got[out_off..out_off + d.k];
        // A trajectory with a non-finite pose component, or a cost that overflows, is dead
        // (NaN) on both backends, the same candidates.
        assert!(want[0].is_finite() && want[1..5].iter().all(|c| c.is_nan()));
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_eq!(g.is_nan(), w.is_nan(), "candidate {i}: gpu {g}, cpu {w}");
        }
        let finite = |v: &[f32]| -> Vec<f32> {
            v.iter()
                .zip(&want)
                .map(|(g, w)| if w.is_finite() { *g } else { f32::NAN })
                .collect()
        };
        // Every term is non-negative, so the cost S bounds every partial sum and term. Both
        // sides compute `sqrt(dx² + dy²)` (WGSL's sqrt within 1 ulp of the correctly rounded
        // one Rust's is) and the same correctly rounded `protrusion − free_height`, and up to
        // 8 roundings (the products and sums, which may be fused) may differ, each by at most
        // ε·S: 10ε·S per step, N + 1 terms.
        let tol = |i: usize| 10.0 * (d.n + 1) as f64 * EPS * f64::from(want[i]).abs();
        assert_within("cost", &finite(got), &finite(&want), tol);
    }

    #[test]
    fn weights_match_importance_weights() {
        let Some(gpu) = Gpu::for_test("weights_match_importance_weights") else {
            return;
        };
        let kn = kernels(&gpu);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut costs: Vec<f32> = (0..300).map(|_| rng.random_range(0.0..20.0)).collect();
        // Unusable candidates, a far outlier (its weight underflows), and the minimum twice, in
        // different lanes of the 256-wide reduction (the lower index wins).
        for (i, c) in [(5, f32::NAN), (77, f32::INFINITY), (150, f32::NEG_INFINITY)] {
            costs[i] = c;
        }
        costs[200] = 5e4;
        (costs[10], costs[260]) = (-1.0, -1.0);
        // Beyond the median's sample of 1024, with ties (whole costs), a NaN inside the sample.
        let mut wide: Vec<f32> = (0..1500).map(|_| rng.random_range(0..40) as f32).collect();
        wide[3] = f32::NAN;
        let cases: Vec<(&str, Vec<f32>, f32)> = vec![
            ("K=300 λ=1", costs.clone(), 1.0),
            ("K=300 λ=0.05", costs.clone(), 0.05),
            ("K=300 λ=0", costs.clone(), 0.0),
            ("K=7 λ=2", costs[..7].to_vec(), 2.0),
            ("K=1500 ties λ=0.3", wide, 0.3),
            // The median ties with the best: a temperature of 0, all weight on the best.
            ("half tie", vec![3.0, 1.0, 1.0, 1.0, 1.0, 2.0, 4.0], 1.0),
            ("all NaN", vec![f32::NAN; 5], 1.0),
        ];
        for (what, costs, lambda) in cases {
            let d = CycleDims {
                k: costs.len(),
                n: 3,
                t: 1,
                p: 3,
            };
            let costs_off = SUMMARY_HEADER + 2 * d.n;
            let mut summary = nans(costs_off);
            summary.extend(&costs);
            let sb = gpu.upload("summary", &summary).unwrap();
            let wb = gpu.upload("weights", &nans(d.k)).unwrap();
            run(&gpu, |rec| {
                kn.weights(rec, d, lambda, (&sb, costs_off), &wb).unwrap()
            });
            let header = gpu.read(&sb, SUMMARY_HEADER).unwrap();
            let got = gpu.read(&wb, d.k).unwrap();
            let finite = costs.iter().filter(|c| c.is_finite()).count();
            assert_eq!(header[3].to_bits() as usize, finite, "{what}: finite count");
            let mut want = Vec::new();
            let Ok(best) = importance_weights(&costs, lambda, &mut want) else {
                assert_eq!(finite, 0, "{what}");
                assert_eq!(header[0].to_bits(), u32::MAX, "{what}: no best");
                assert!(header[1].is_nan() && header[2] == 0.0, "{what}: {header:?}");
                assert!(got.iter().all(|w| w.is_nan()), "{what}: weights written");
                continue;
            };
            // A comparison and copies: exact.
            assert_eq!(header[0].to_bits() as usize, best, "{what}: best");
            assert_eq!(
                header[1].to_bits(),
                costs[best].to_bits(),
                "{what}: its cost"
            );
            // w_k = e_k / Σ e with e_k = exp(x_k), x_k = −(S_k − min)/T, T = λ·(median − min):
            // T is exact on both (a comparison, a subtraction and a product in f32). Relative to
            // w_k: the GPU's division in x_k (2.5 ulp, so 3.5|x_k|ε in e_k), its exp (3 + 2|x_k|
            // ulp; Rust's is within 1), the sums in different orders (the CPU's in sequence
            // within (K − 1)ε, the GPU's strided then tree within (K/256 + 8)ε) and the final
            // division (2.5 + 0.5 ulp). Plus f32::MIN_POSITIVE absolute: a GPU may flush the
            // subnormal weights of far candidates to 0.
            let k = d.k as f64;
            let t = f64::from(crate::planner::mppi::temperature(
                &costs,
                lambda,
                costs[best],
            ));
            let x = |i: usize| {
                let c = f64::from(costs[i]);
                if c.is_finite() && t > 0.0 {
                    (c - f64::from(costs[best])) / t
                } else {
                    0.0
                }
            };
            let rel = |i: usize| EPS * (3.0 + 1.0 + 5.5 * x(i) + (k - 1.0) + k / 256.0 + 8.0 + 3.0);
            let tol = |i: usize| rel(i) * f64::from(want[i]) + f64::from(f32::MIN_POSITIVE);
            if t == 0.0 {
                // One-hot: exact.
                assert_ulps(&format!("weights {what}"), &got, &want, 0);
            } else {
                assert_within(&format!("weights {what}"), &got, &want, tol);
            }
            // 1/Σw²: twice the weights' relative error, and a sum of K squares.
            let ess = effective_samples(&want);
            let worst = (0..d.k).map(rel).fold(0.0, f64::max);
            let ess_tol = (2.0 * worst + 2.0 * k * EPS) * f64::from(ess);
            assert_within(&format!("ess {what}"), &header[2..3], &[ess], |_| ess_tol);
        }
    }

    #[test]
    fn update_matches_weighted_update() {
        let Some(gpu) = Gpu::for_test("update_matches_weighted_update") else {
            return;
        };
        let kn = kernels(&gpu);
        // 2N = 80 outputs: two workgroups.
        let d = CycleDims {
            k: 300,
            n: 40,
            t: 1,
            p: 40,
        };
        let params = MppiParams {
            samples: d.k,
            horizon: d.n,
            ..MppiParams::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        // Controls past the limits, so the clamp of the sum matters.
        let mut controls: Vec<f32> = (0..2 * d.k * d.n)
            .map(|_| rng.random_range(-1.5..1.5))
            .collect();
        let mut costs: Vec<f32> = (0..d.k).map(|_| rng.random_range(0.0..3.0)).collect();
        // A dead candidate: NaN cost, weight 0, and NaN controls that must be skipped.
        costs[9] = f32::NAN;
        controls[2 * 9 * d.n..2 * 10 * d.n].fill(f32::NAN);
        let cb = gpu.upload("controls", &controls).unwrap();
        let u: &[[f32; 2]] = bytemuck::cast_slice(&controls);
        for lambda in [0.5, 0.0] {
            let mut w = Vec::new();
            importance_weights(&costs, lambda, &mut w).unwrap();
            let want = weighted_update(&w, u, d.n, &params);
            let wb = gpu.upload("weights", &w).unwrap();
            let out_off = 4;
            let ob = gpu.upload("nominal", &nans(out_off + 2 * d.n + 1)).unwrap();
            run(&gpu, |rec| {
                kn.update(rec, d, &params, (&cb, &wb), (&ob, out_off))
                    .unwrap()
            });
            let got = gpu.read(&ob, out_off + 2 * d.n + 1).unwrap();
            assert!(got[..out_off].iter().all(|v| v.is_nan()) && got[out_off + 2 * d.n].is_nan());
            // The same sum in the same order; the GPU may fuse each `acc + w·u`, skipping the
            // product's rounding (ε/2 of |w·u|) and so moving every later partial sum by up to
            // one rounding (ε of the sum, ≤ max |u| as Σw = 1): within 2Kε·max|u|. λ = 0 sums one
            // product 1·u: exact.
            let tol = if lambda == 0.0 {
                0.0
            } else {
                2.0 * d.k as f64 * EPS * 1.5
            };
            let what = format!("update λ={lambda}");
            assert_within(
                &what,
                &got[out_off..out_off + 2 * d.n],
                bytemuck::cast_slice(&want),
                |_| tol,
            );
        }
    }
}
