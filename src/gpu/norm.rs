//! LayerNorm and RMSNorm on the GPU (`shaders/norm.wgsl`): one workgroup per row with a tree
//! reduction (GPUs) or one invocation per row (CPU adapters), rows read and written with their
//! own strides and column offsets.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Kernel, Recorder, Style, WG, grid, u32_of, values};
use crate::model::ops::{LN_EPS, RMS_EPS};

/// The WGSL source.
pub const SOURCE: &str = include_str!("../../shaders/norm.wgsl");

/// The entry point of a style: `norm` runs one workgroup per row with a tree reduction in
/// workgroup memory, `norm_rows` one invocation per row with sequential sums.
fn entry(style: Style) -> &'static str {
    match style {
        Style::Shared => "norm",
        Style::Direct => "norm_rows",
    }
}

/// Which normalisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormKind {
    /// `(x − mean)/sqrt(var + 1e-5)·weight (+ bias)`.
    Layer,
    /// `x/sqrt(mean(x²) + f32::EPSILON)·weight`.
    Rms,
}

/// Rows and where they live: row `r` is read at `x_off + r·ldx` and written at `y_off + r·ldy`.
#[derive(Debug, Clone, Copy)]
pub struct NormShape {
    /// Which normalisation.
    pub kind: NormKind,
    /// Rows.
    pub rows: usize,
    /// Values per row (the length of the weight).
    pub width: usize,
    /// Row stride of the input.
    pub ldx: usize,
    /// Offset of the input's first value.
    pub x_off: usize,
    /// Row stride of the output.
    pub ldy: usize,
    /// Offset of the output's first value.
    pub y_off: usize,
}

/// The buffers of one normalisation.
#[derive(Debug, Clone, Copy)]
pub struct NormOperands<'a> {
    /// Input rows.
    pub x: &'a wgpu::Buffer,
    /// Per-feature scale.
    pub weight: &'a wgpu::Buffer,
    /// Per-feature shift (LayerNorm only; an RMSNorm with a bias is refused).
    pub bias: Option<&'a wgpu::Buffer>,
    /// Output rows (a different buffer from `x`).
    pub y: &'a wgpu::Buffer,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Params {
    rows: u32,
    width: u32,
    ldx: u32,
    x_off: u32,
    ldy: u32,
    y_off: u32,
    mode: u32,
    has_bias: u32,
    eps: f32,
    grid_x: u32,
    _pad: [u32; 2],
}

/// Widest row the shared style's `norm` holds in registers (`WG·PER_LANE` in the shader);
/// wider rows take `norm_rows`.
const SHARED_MAX_WIDTH: usize = 1024;

/// The normalisation pipelines.
#[derive(Debug)]
pub struct Norm {
    /// The style's kernel.
    kernel: Kernel,
    /// `norm_rows` beside the shared style's `norm`, for rows past [`SHARED_MAX_WIDTH`].
    wide: Option<Kernel>,
    variant: Style,
}

impl Norm {
    /// In the device's style ([`Gpu::style`]).
    pub fn new(gpu: &Gpu) -> Result<Norm> {
        Norm::with_variant(gpu, gpu.style())
    }

    /// A chosen variant.
    pub fn with_variant(gpu: &Gpu, variant: Style) -> Result<Norm> {
        let compile = |entry| Kernel::three_in_one_out::<Params>(gpu, "norm.wgsl", SOURCE, entry);
        Ok(Norm {
            kernel: compile(entry(variant))?,
            wide: match variant {
                Style::Shared => Some(compile(entry(Style::Direct))?),
                Style::Direct => None,
            },
            variant,
        })
    }

    /// Records one normalisation after checking the layout against the buffers' sizes.
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        ops: NormOperands<'_>,
        s: &NormShape,
    ) -> Result<()> {
        if s.rows == 0 {
            return Ok(());
        }
        let len = values;
        let last = s.rows - 1;
        if len(ops.x) < s.x_off + last * s.ldx + s.width
            || len(ops.y) < s.y_off + last * s.ldy + s.width
            || len(ops.weight) < s.width
            || ops
                .bias
                .is_some_and(|b| len(b) < s.width || s.kind == NormKind::Rms)
            || s.ldx < s.width
            || s.ldy < s.width
        {
            return Err(backend_error(format!(
                "norm: buffers too small, rows overlapping or an RMSNorm bias in {s:?}"
            )));
        }
        let rows = u32_of("norm", s.rows)?;
        let (kernel, groups) = match (self.variant, &self.wide) {
            (Style::Shared, Some(wide)) if s.width > SHARED_MAX_WIDTH => {
                (wide, grid(rows.div_ceil(WG)))
            }
            (Style::Shared, _) => (&self.kernel, grid(rows)),
            (Style::Direct, _) => (&self.kernel, grid(rows.div_ceil(WG))),
        };
        let params = Params {
            rows,
            width: s.width as u32,
            ldx: s.ldx as u32,
            x_off: s.x_off as u32,
            ldy: s.ldy as u32,
            y_off: s.y_off as u32,
            mode: match s.kind {
                NormKind::Layer => 0,
                NormKind::Rms => 1,
            },
            has_bias: ops.bias.is_some().into(),
            eps: match s.kind {
                NormKind::Layer => LN_EPS,
                NormKind::Rms => RMS_EPS,
            },
            grid_x: groups[0],
            _pad: [0; 2],
        };
        let dummy = rec.gpu().dummy().clone();
        rec.dispatch(
            kernel,
            bytemuck::bytes_of(&params),
            &[ops.x, ops.weight, ops.bias.unwrap_or(&dummy), ops.y],
            groups,
        )
    }
}

#[cfg(test)]
mod tests {
    //! The uniform layout against the WGSL, and the kernels against the CPU's `layer_norm` and
    //! `rms_norm`.
    //!
    //! Twin tests with NaN-poisoned outputs and the summation-order tolerances of
    //! `gpu::testing` (`1e-6·sqrt(K)` times the terms' magnitude).

    use super::*;
    use crate::cpu::ops;
    use crate::gpu::layout::assert_wgsl_layout;
    use crate::gpu::testing::{gpu_or_skip, random, run, strided};
    use crate::model::weights;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The uniform `Params` the normalisation kernels read.
    #[test]
    fn params_match_the_wgsl_layout() {
        // WGSL has no arrays in uniforms without a 16-byte stride: the Rust `[u32; 2]` padding
        // is two scalar members there.
        assert_wgsl_layout!(
            SOURCE,
            Params {
                rows,
                width,
                ldx,
                x_off,
                ldy,
                y_off,
                mode,
                has_bias,
                eps,
                grid_x,
                _pad0: _pad[0],
                _pad1: _pad[1],
            }
        );
    }

    #[test]
    fn norms_match_cpu_on_strided_rows() {
        let Some(gpu) = gpu_or_skip("norms_match_cpu_on_strided_rows") else {
            return;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // 70 000 rows: more workgroups than one grid dimension holds (65 535) in the shared
        // style, so its grid folds onto two dimensions. 1100 wide: past what the shared style's
        // `norm` holds in registers.
        let shapes = [
            (1, 1),
            (7, 33),
            (9001, 64),
            (30, 512),
            (5, 130),
            (3, 1024),
            (3, 1100),
            (70_000, 5),
        ];
        let variants = [Style::Shared, Style::Direct];
        let cases = variants.into_iter().flat_map(|v| shapes.map(|s| (v, s)));
        for (variant, (rows, width)) in cases {
            let norm = Norm::with_variant(&gpu, variant).unwrap();
            for kind in [NormKind::Layer, NormKind::Rms] {
                let (ldx, x_off, ldy, y_off) = (width + 3, 2, width + 5, 1);
                // Values with an offset so LayerNorm's mean matters.
                let x: Vec<f32> = random(&mut rng, rows * width)
                    .into_iter()
                    .map(|v| 3.0 * v + 0.5)
                    .collect();
                let nw = weights::Norm {
                    weight: random(&mut rng, width),
                    bias: (kind == NormKind::Layer).then(|| random(&mut rng, width)),
                };
                let mut want = vec![0f32; rows * width];
                match kind {
                    NormKind::Layer => ops::layer_norm(&x, &nw, &mut want),
                    NormKind::Rms => {
                        want.copy_from_slice(&x);
                        ops::rms_norm(&mut want, width, &nw);
                    }
                }
                let xb = gpu
                    .upload("x", &strided(&x, rows, width, ldx, x_off))
                    .unwrap();
                let gb = gpu.upload("gamma", &nw.weight).unwrap();
                let bb = nw.bias.as_ref().map(|b| gpu.upload("beta", b).unwrap());
                let yb = gpu
                    .upload("y", &vec![f32::NAN; y_off + rows * ldy])
                    .unwrap();
                run(&gpu, |rec| {
                    let ops = NormOperands {
                        x: &xb,
                        weight: &gb,
                        bias: bb.as_ref(),
                        y: &yb,
                    };
                    let shape = NormShape {
                        kind,
                        rows,
                        width,
                        ldx,
                        x_off,
                        ldy,
                        y_off,
                    };
                    norm.record(rec, ops, &shape).unwrap();
                });
                let got = gpu.read(&yb, y_off + rows * ldy).unwrap();
                // Mean and variance are sums of `width` terms: relative error ≈ ε·sqrt(width) of
                // the normalised value (|value| + |bias| bounds the magnitudes involved).
                let tol = 1e-6 * (width as f64).sqrt();
                for r in 0..rows {
                    for c in 0..ldy {
                        let g = got[y_off + r * ldy + c];
                        if c >= width {
                            assert!(
                                g.is_nan(),
                                "{variant:?} {kind:?} {rows}×{width}: gap ({r},{c}) written"
                            );
                            continue;
                        }
                        let w = want[r * width + c] as f64;
                        let b = nw.bias.as_ref().map_or(0.0, |b| b[c].abs() as f64);
                        let err = (g as f64 - w).abs();
                        assert!(
                            err <= tol * (w.abs() + b + 1.0),
                            "{variant:?} {kind:?} {rows}×{width} ({r},{c}): gpu {g} cpu {w} err {err:e}"
                        );
                    }
                }
            }
        }
    }
}
