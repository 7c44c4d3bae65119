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
use crate::planner::{CostWeights, DeltaFrame, MppiParams, Pose};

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
    _pad: f32,
    bounds: [f32; 4],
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
            cost: k("cost", &[Read, ReadWrite], size_of::<CostParams>())?,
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
    /// (NaN for a non-finite trajectory); `bounds` are the map's `[x0, y0, x1, y1]`.
    #[allow(clippy::too_many_arguments)]
    pub fn cost(
        &self,
        rec: &mut Recorder<'_>,
        d: CycleDims,
        (w, goal, bounds): (&CostWeights, [f32; 2], [f32; 4]),
        trajectories: &wgpu::Buffer,
        (out, out_off): (&wgpu::Buffer, usize),
    ) -> Result<()> {
        check(
            "cost",
            &[(trajectories, 6 * d.k * d.n), (out, out_off + d.k)],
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
            _pad: 0.0,
            bounds,
        };
        rec.dispatch(&self.cost, bytemuck::bytes_of(&p), &[trajectories, out], g)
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
    //! Each uniform `*Params` struct of the MPPI kernels against its WGSL twin.
    //!
    //! Where the Rust side has one array, WGSL has several members: an array in a WGSL uniform
    //! needs a 16-byte element stride, so padding words are scalars there and the 8-value pose
    //! vectors are two `vec4<f32>`s (`_a`: values 0-3, `_b`: values 4-7).

    use super::*;
    use crate::gpu::layout::assert_wgsl_layout;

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
                _pad,
                bounds,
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
}
