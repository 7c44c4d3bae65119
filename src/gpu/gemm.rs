//! The GPU matrix product `Y = epilogue(X·Wᵀ + b)` (`shaders/gemm.wgsl`): PyTorch's `[out, in]`
//! weight layout, strided rows and column offsets, fused bias, exact GELU and residual
//! accumulation. Two kernels: workgroup-memory tiles for GPUs, barrier-free for CPU adapters.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Access, Kernel, Recorder, Style};
use crate::model::ops::Epilogue;

/// The WGSL source.
pub const SOURCE: &str = include_str!("../../shaders/gemm.wgsl");

/// The entry point of a style: `gemm_tiled` stages 64×64 tiles through workgroup memory,
/// `gemm_direct` reads 32×32 tiles straight from memory without barriers.
fn entry(style: Style) -> &'static str {
    match style {
        Style::Shared => "gemm_tiled",
        Style::Direct => "gemm_direct",
    }
}

/// Output tile side of a style's workgroup.
fn tile(style: Style) -> u32 {
    match style {
        Style::Shared => 64,
        Style::Direct => 32,
    }
}

/// One product's shape and operand layout. Strides and offsets of `X` and `W` are in f32
/// values and must be multiples of 4 (the kernel reads them as vec4; pad the rows).
#[derive(Debug, Clone, Copy)]
pub struct GemmShape {
    /// Rows of `X` and `Y`.
    pub m: usize,
    /// Rows of `W` (output columns).
    pub n: usize,
    /// Columns of `X` and `W` used (any value: the tail past `k` is masked).
    pub k: usize,
    /// Row stride of `X`.
    pub ldx: usize,
    /// Offset of `X`'s first value.
    pub x_off: usize,
    /// Row stride of `W`.
    pub ldw: usize,
    /// Offset of `W`'s first value.
    pub w_off: usize,
    /// Row stride of `Y`.
    pub ldy: usize,
    /// Offset of `Y`'s first value (a column offset for a slice).
    pub y_off: usize,
    /// Offset of the first bias value used.
    pub b_off: usize,
    /// What happens to `X·Wᵀ + b`.
    pub epilogue: Epilogue,
}

impl GemmShape {
    /// A product over contiguous, 4-padded rows: `X` is `m × pad4(k)`, `W` is `n × pad4(k)`,
    /// `Y` is `m × ldy` written from column `y_off`.
    pub fn packed(m: usize, n: usize, k: usize, ldy: usize, y_off: usize, e: Epilogue) -> Self {
        let ld = pad4(k);
        GemmShape {
            m,
            n,
            k,
            ldx: ld,
            x_off: 0,
            ldw: ld,
            w_off: 0,
            ldy,
            y_off,
            b_off: 0,
            epilogue: e,
        }
    }
}

/// `k` rounded up to a multiple of 4: the row stride of a vec4-read operand.
pub fn pad4(k: usize) -> usize {
    k.div_ceil(4) * 4
}

/// The operand buffers of one product.
#[derive(Debug, Clone, Copy)]
pub struct GemmOperands<'a> {
    /// `X`.
    pub x: &'a wgpu::Buffer,
    /// `W`, `[n, ldw]`.
    pub w: &'a wgpu::Buffer,
    /// The bias, if any.
    pub bias: Option<&'a wgpu::Buffer>,
    /// `Y` (read too, for [`Epilogue::Accumulate`]).
    pub y: &'a wgpu::Buffer,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Params {
    m: u32,
    n: u32,
    k: u32,
    ldx: u32,
    x_off: u32,
    ldw: u32,
    w_off: u32,
    ldy: u32,
    y_off: u32,
    b_off: u32,
    epilogue: u32,
    has_bias: u32,
}

/// The GEMM pipeline.
#[derive(Debug)]
pub struct Gemm {
    kernel: Kernel,
    variant: Style,
}

impl Gemm {
    /// The style that suits the adapter ([`Style::for_gpu`]).
    pub fn new(gpu: &Gpu) -> Result<Gemm> {
        Gemm::with_variant(gpu, Style::for_gpu(gpu))
    }

    /// A chosen variant.
    pub fn with_variant(gpu: &Gpu, variant: Style) -> Result<Gemm> {
        use Access::{Read, ReadWrite};
        let kernel = Kernel::new(
            gpu,
            "gemm.wgsl",
            SOURCE,
            entry(variant),
            &[Read, Read, Read, ReadWrite],
            std::mem::size_of::<Params>() as u64,
        )?;
        Ok(Gemm { kernel, variant })
    }

    /// The variant in use.
    pub fn variant(&self) -> Style {
        self.variant
    }

    /// Records one product after checking the layout against the buffers' sizes; a product
    /// with `m = 0` or `n = 0` records nothing.
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        ops: GemmOperands<'_>,
        s: &GemmShape,
    ) -> Result<()> {
        if s.m == 0 || s.n == 0 {
            return Ok(());
        }
        let bad = |what: String| Err(backend_error(format!("gemm {}: {what}", self.kernel.name)));
        if [s.ldx, s.x_off, s.ldw, s.w_off].iter().any(|v| v % 4 != 0) {
            return bad(format!(
                "X and W strides and offsets must be multiples of 4, got {s:?}"
            ));
        }
        if s.ldx < s.k || s.ldw < s.k || s.ldy < s.n {
            return bad(format!("row strides shorter than rows in {s:?}"));
        }
        let len = |b: &wgpu::Buffer| b.size() as usize / 4;
        let k4 = pad4(s.k);
        if len(ops.x) < s.x_off + (s.m - 1) * s.ldx + k4 {
            return bad(format!("X holds {} values, too few for {s:?}", len(ops.x)));
        }
        if len(ops.w) < s.w_off + (s.n - 1) * s.ldw + k4 {
            return bad(format!("W holds {} values, too few for {s:?}", len(ops.w)));
        }
        if len(ops.y) < s.y_off + (s.m - 1) * s.ldy + s.n {
            return bad(format!("Y holds {} values, too few for {s:?}", len(ops.y)));
        }
        if let Some(b) = ops.bias
            && len(b) < s.b_off + s.n
        {
            return bad(format!(
                "the bias holds {} values, too few for {s:?}",
                len(b)
            ));
        }
        let u = |v: usize| -> Result<u32> {
            u32::try_from(v).map_err(|_| backend_error(format!("gemm: {v} exceeds 32 bits")))
        };
        let params = Params {
            m: u(s.m)?,
            n: u(s.n)?,
            k: u(s.k)?,
            ldx: u(s.ldx / 4)?,
            x_off: u(s.x_off / 4)?,
            ldw: u(s.ldw / 4)?,
            w_off: u(s.w_off / 4)?,
            ldy: u(s.ldy)?,
            y_off: u(s.y_off)?,
            b_off: u(s.b_off)?,
            epilogue: match s.epilogue {
                Epilogue::Store => 0,
                Epilogue::Gelu => 1,
                Epilogue::Accumulate => 2,
            },
            has_bias: ops.bias.is_some().into(),
        };
        let tile = tile(self.variant);
        let groups = [params.n.div_ceil(tile), params.m.div_ceil(tile), 1];
        let dummy = rec.gpu().dummy().clone();
        rec.dispatch(
            &self.kernel,
            bytemuck::bytes_of(&params),
            &[ops.x, ops.w, ops.bias.unwrap_or(&dummy), ops.y],
            groups,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::layout::assert_wgsl_layout;

    /// The uniform `Params` the GEMM kernels read.
    #[test]
    fn params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            Params {
                m,
                n,
                k,
                ldx,
                x_off,
                ldw,
                w_off,
                ldy,
                y_off,
                b_off,
                epilogue,
                has_bias
            }
        );
    }
}
