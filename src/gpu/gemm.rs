//! The GPU matrix product `Y = epilogue(X·Wᵀ + b)` (`shaders/gemm.wgsl`): PyTorch's `[out, in]`
//! weight layout, strided rows and column offsets, fused bias, exact GELU and residual
//! accumulation, and (the shared style's kernels) a LayerNorm or RMSNorm of `X` folded in.
//! Workgroup-memory tiles for GPUs (128×128 where the grid fills the device, 64×64 where it
//! would not, the depth split over invocations for products of at most 64 rows or 8 columns),
//! barrier-free 32×32 tiles for CPU adapters.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Kernel, Recorder, Style, u32_of, values};
use crate::gpu::norm::NormKind;
use crate::model::ops::{Epilogue, LN_EPS, RMS_EPS};

/// The WGSL source.
pub const SOURCE: &str = include_str!("../../shaders/gemm.wgsl");

/// The f16-weight form of [`SOURCE`]: `W` bound as `array<vec4<f16>>` and widened to f32 in
/// `w_at`, its one reader (so every kernel computes in f32 on f16 weights); the f16 extension
/// enabled. Made by replacing those two lines, each of which must occur exactly once.
pub fn source_f16() -> String {
    const BINDING: &str = "var<storage, read> w: array<vec4<f32>>;";
    const READ: &str = "return w[p.w_off + min(col, p.n - 1u) * p.ldw + kv];";
    assert_eq!(
        SOURCE.matches(BINDING).count(),
        1,
        "gemm.wgsl: the W binding"
    );
    assert_eq!(
        SOURCE.matches(READ).count(),
        1,
        "gemm.wgsl: the one W read, in w_at"
    );
    let body = SOURCE
        .replace(BINDING, "var<storage, read> w: array<vec4<f16>>;")
        .replace(
            READ,
            "return vec4<f32>(w[p.w_off + min(col, p.n - 1u) * p.ldw + kv]);",
        );
    format!("enable f16;\n{body}")
}

/// The cooperative-matrix kernel (`shaders/gemm_coop.wgsl`), appended to [`source_f16`].
pub const COOP_SOURCE: &str = include_str!("../../shaders/gemm_coop.wgsl");

/// [`source_f16`] with `gemm_coop` appended and the cooperative-matrix extension enabled: f16
/// weights and f16-rounded activations multiplied on cooperative matrices, f32 accumulation.
pub fn source_coop() -> String {
    format!(
        "enable wgpu_cooperative_matrix;\n{}\n{COOP_SOURCE}",
        source_f16()
    )
}

/// Products whose grid of 128×128 tiles has at least this many workgroups take the large tile
/// (`gemm_large`); smaller ones the 64×64 tile, four times as many workgroups. Two resident
/// workgroups of 256 invocations on each of an H100's 132 multiprocessors need 264: below that
/// the large tile would leave part of the device idle.
const LARGE_MIN_WORKGROUPS: u32 = 256;

/// Products with at most this many output columns take `gemm_few_cols` (the output heads).
const FEW_COLS: u32 = 8;

/// Products with at most this many rows take `gemm_few_rows` (a batch-1 encode).
const FEW_ROWS: u32 = 64;

/// The shared style's kernels, by the output tile each computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Tile {
    /// `gemm_large`: 128 × 128.
    Large,
    /// `gemm_tiled`: 64 × 64.
    Small,
    /// `gemm_few_rows`: 8 rows × 32 columns, the depth split over invocations.
    FewRows,
    /// `gemm_few_cols`: 32 rows × 8 columns, the depth split over invocations.
    FewCols,
}

impl Tile {
    /// Every shared-style tile, in declaration order (`tile as usize` indexes it).
    pub(crate) const ALL: [Tile; 4] = [Tile::Large, Tile::Small, Tile::FewRows, Tile::FewCols];

    /// The tile a product of `m × n` outputs takes.
    fn of(m: u32, n: u32) -> Tile {
        if n <= FEW_COLS {
            Tile::FewCols
        } else if m <= FEW_ROWS {
            Tile::FewRows
        } else if m.div_ceil(128) * n.div_ceil(128) >= LARGE_MIN_WORKGROUPS {
            Tile::Large
        } else {
            Tile::Small
        }
    }

    /// Output rows and columns per workgroup.
    fn size(self) -> [u32; 2] {
        match self {
            Tile::Large => [128, 128],
            Tile::Small => [64, 64],
            Tile::FewRows => [8, 32],
            Tile::FewCols => [32, 8],
        }
    }
}

/// Workgroup memory of a folded norm's statistics in the shared style's kernels: gemm.wgsl's
/// `norm_parts` (512) and `norm_rows` (128), two f32 each.
pub(crate) const NORM_WORKGROUP_BYTES: u32 = (512 + 128) * 8;

/// A norm of `X`'s rows (of exactly `k` values) folded into the product: `W` holds the Linear
/// layer's weight times the norm's scale, the bias `b + W·β` (the Linear's bias plus its
/// weight times the norm's shift); for LayerNorm the row sums of the scaled weight follow at
/// `c1_off` of the bias buffer (`gpu/weights.rs` prepares all three). Shared style only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FoldedNorm {
    /// Which norm.
    pub kind: NormKind,
    /// Offset of the first row sum used (LayerNorm), in the bias buffer.
    pub c1_off: usize,
}

/// Where a product's rows go ([`GemmShape::rows`]): product row `r`, at position
/// `i = r % per` of group `r / per`, goes to output row `(r / per)·group + first + i` and
/// takes bias row `i`, bias rows `bias_ld` values apart (0: one bias row for all; a table of
/// `per` rows folds a per-position addend, such as a positional encoding, into the bias).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowMap {
    /// Product rows per group (at least 1).
    pub per: usize,
    /// Output rows per group (at least `first + per`).
    pub group: usize,
    /// The group's first output row.
    pub first: usize,
    /// Distance between bias rows.
    pub bias_ld: usize,
}

impl RowMap {
    /// The output row of product row `r`.
    fn output_row(&self, r: usize) -> usize {
        (r / self.per) * self.group + self.first + r % self.per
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
    /// A norm of `X` folded in, if any.
    pub norm: Option<FoldedNorm>,
    /// Where the product's rows go in `Y` (`None`: row `r` to row `r`).
    pub rows: Option<RowMap>,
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
            norm: None,
            rows: None,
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
    norm: u32,
    eps: f32,
    c1_off: u32,
    y_per: u32,
    y_group: u32,
    y_first: u32,
    bias_ld: u32,
    _pad: u32,
}

/// The GEMM pipelines of a style: the shared style's kernels by [`Tile`], or the direct
/// style's `gemm_direct` (32×32 tiles).
#[derive(Debug)]
pub struct Gemm {
    /// `gemm_direct`, or the shared style's kernels in the order of [`Tile::ALL`].
    kernels: Vec<Kernel>,
    /// `gemm_coop`, which takes every product where the device was opened for it (f16
    /// weights, shared style, [`Gpu::has_coop`]).
    coop: Option<Kernel>,
    variant: Style,
    /// `W` in f16 ([`source_f16`]).
    half: bool,
    /// Tests: take this tile whatever the shape.
    #[cfg(test)]
    force: Option<Tile>,
}

impl Gemm {
    /// In the device's style ([`Gpu::style`]) over f32 weights (tests).
    #[cfg(test)]
    pub fn new(gpu: &Gpu) -> Result<Gemm> {
        Gemm::with_variant(gpu, gpu.style())
    }

    /// A chosen variant over f32 weights (tests).
    #[cfg(test)]
    pub fn with_variant(gpu: &Gpu, variant: Style) -> Result<Gemm> {
        Gemm::with_weights(gpu, variant, false)
    }

    /// A chosen variant over f32 or, where `half`, f16 weights (an adapter with
    /// `shader-f16`).
    pub fn with_weights(gpu: &Gpu, variant: Style, half: bool) -> Result<Gemm> {
        let source = if half {
            source_f16()
        } else {
            SOURCE.to_string()
        };
        let compile = |entry| Kernel::three_in_one_out::<Params>(gpu, "gemm.wgsl", &source, entry);
        let kernels = match variant {
            Style::Shared => Tile::ALL
                .into_iter()
                .map(|t| compile(Gemm::entry(t)))
                .collect::<Result<Vec<_>>>()?,
            Style::Direct => vec![compile("gemm_direct")?],
        };
        let coop = if half && variant == Style::Shared && gpu.has_coop() {
            let src = source_coop();
            Some(Kernel::three_in_one_out::<Params>(
                gpu,
                "gemm_coop.wgsl",
                &src,
                "gemm_coop",
            )?)
        } else {
            None
        };
        Ok(Gemm {
            kernels,
            coop,
            variant,
            half,
            #[cfg(test)]
            force: None,
        })
    }

    /// The entry point of a shared-style tile.
    fn entry(tile: Tile) -> &'static str {
        match tile {
            Tile::Large => "gemm_large",
            Tile::Small => "gemm_tiled",
            Tile::FewRows => "gemm_few_rows",
            Tile::FewCols => "gemm_few_cols",
        }
    }

    /// The kernel and output tile (rows, columns) of a product of `m × n` outputs. Narrow
    /// products take their narrow kernel even where the cooperative-matrix one exists: its
    /// 64 × 128 tiles would sit nearly empty.
    fn pick(&self, m: u32, n: u32) -> (&Kernel, [u32; 2]) {
        if self.variant == Style::Direct {
            return (&self.kernels[0], [32; 2]);
        }
        #[cfg(test)]
        let tile = self.force.unwrap_or_else(|| Tile::of(m, n));
        #[cfg(not(test))]
        let tile = Tile::of(m, n);
        if let Some(coop) = &self.coop
            && matches!(tile, Tile::Large | Tile::Small)
        {
            return (coop, [64, 128]);
        }
        (&self.kernels[tile as usize], tile.size())
    }

    /// Tests: take `tile` whatever the shape (shared style).
    #[cfg(test)]
    pub(crate) fn force_tile(&mut self, tile: Tile) {
        self.force = Some(tile);
    }

    /// Whether products can take a norm folded in ([`FoldedNorm`]): the shared style's
    /// kernels. The direct style runs the norm on its own.
    pub fn folds_norms(&self) -> bool {
        self.variant == Style::Shared
    }

    /// Whether products run on cooperative matrices (`gemm_coop`).
    pub fn cooperative(&self) -> bool {
        self.coop.is_some()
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
        let bad = |what: String| Err(backend_error(format!("gemm ({:?}): {what}", self.variant)));
        if [s.ldx, s.x_off, s.ldw, s.w_off].iter().any(|v| v % 4 != 0) {
            return bad(format!(
                "X and W strides and offsets must be multiples of 4, got {s:?}"
            ));
        }
        if s.ldx < s.k || s.ldw < s.k || s.ldy < s.n {
            return bad(format!("row strides shorter than rows in {s:?}"));
        }
        let len = values;
        let k4 = pad4(s.k);
        if len(ops.x) < s.x_off + (s.m - 1) * s.ldx + k4 {
            return bad(format!("X holds {} values, too few for {s:?}", len(ops.x)));
        }
        // f16 weights hold two values a word.
        let w_len = if self.half {
            2 * len(ops.w)
        } else {
            len(ops.w)
        };
        if w_len < s.w_off + (s.n - 1) * s.ldw + k4 {
            return bad(format!("W holds {w_len} values, too few for {s:?}"));
        }
        let (last_row, bias_rows) = match s.rows {
            Some(r) if r.per == 0 || r.group < r.first + r.per => {
                return bad(format!(
                    "a row map with groups too short for their rows, in {s:?}"
                ));
            }
            Some(r) => (r.output_row(s.m - 1), (r.per.min(s.m) - 1) * r.bias_ld),
            None => (s.m - 1, 0),
        };
        if len(ops.y) < s.y_off + last_row * s.ldy + s.n {
            return bad(format!("Y holds {} values, too few for {s:?}", len(ops.y)));
        }
        if let Some(b) = ops.bias
            && len(b) < s.b_off + bias_rows + s.n
        {
            return bad(format!(
                "the bias holds {} values, too few for {s:?}",
                len(b)
            ));
        }
        if let Some(f) = s.norm {
            if !self.folds_norms() {
                return bad(format!(
                    "a folded norm needs the shared style's kernels, in {s:?}"
                ));
            }
            let sums = ops.bias.map_or(0, len);
            if f.kind == NormKind::Layer && sums < f.c1_off + s.n {
                return bad(format!(
                    "a folded LayerNorm needs {} bias values (its row sums), the buffer holds \
                     {sums}, in {s:?}",
                    f.c1_off + s.n
                ));
            }
        }
        let u = |v: usize| u32_of("gemm", v);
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
            norm: match s.norm.map(|f| f.kind) {
                None => 0,
                Some(NormKind::Layer) => 1,
                Some(NormKind::Rms) => 2,
            },
            eps: match s.norm.map(|f| f.kind) {
                Some(NormKind::Layer) => LN_EPS,
                Some(NormKind::Rms) => RMS_EPS,
                None => 0.0,
            },
            c1_off: u(s.norm.map_or(0, |f| f.c1_off))?,
            y_per: u(s.rows.map_or(0, |r| r.per))?,
            y_group: u(s.rows.map_or(0, |r| r.group))?,
            y_first: u(s.rows.map_or(0, |r| r.first))?,
            bias_ld: u(s.rows.map_or(0, |r| r.bias_ld))?,
            _pad: 0,
        };
        let (kernel, [rows, cols]) = self.pick(params.m, params.n);
        let groups = [params.n.div_ceil(cols), params.m.div_ceil(rows), 1];
        let dummy = rec.gpu().dummy().clone();
        rec.dispatch(
            kernel,
            bytemuck::bytes_of(&params),
            &[ops.x, ops.w, ops.bias.unwrap_or(&dummy), ops.y],
            groups,
        )
    }
}

#[cfg(test)]
mod tests {
    //! The uniform layout against the WGSL, and the kernels against the CPU's `gemm_nt`.
    //!
    //! Twin tests with NaN-poisoned outputs and the summation-order tolerances of
    //! `gpu::testing` (`1e-6·sqrt(K)` times the terms' magnitude).

    use super::*;
    use crate::cpu::gemm::{Mat, gemm_nt};
    use crate::gpu::kernel::{BindCache, Uniforms};
    use crate::gpu::layout::assert_wgsl_layout;
    use crate::gpu::testing::{gpu_or_skip, random, run, strided};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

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
                has_bias,
                norm,
                eps,
                c1_off,
                y_per,
                y_group,
                y_first,
                bias_ld,
                _pad
            }
        );
    }

    struct GemmCase {
        m: usize,
        n: usize,
        k: usize,
        /// Extra values between rows of X and of Y, and X's leading offset (multiples of 4 for X).
        x_pad: usize,
        y_pad: usize,
        y_off: usize,
        bias: bool,
        epilogue: Epilogue,
    }

    fn check_gemm(gpu: &Gpu, gemm: &Gemm, c: &GemmCase, rng: &mut ChaCha8Rng) {
        let (m, n, k) = (c.m, c.n, c.k);
        let x = random(rng, m * k);
        let w = random(rng, n * k);
        let b = random(rng, n);
        let (ldx, x_off) = (pad4(k) + c.x_pad, c.x_pad);
        let ldw = pad4(k);
        let ldy = n + c.y_pad;
        let y0: Vec<f32> = match c.epilogue {
            Epilogue::Accumulate => random(rng, c.y_off + m * ldy),
            _ => vec![f32::NAN; c.y_off + m * ldy],
        };
        let bias = c.bias.then_some(&b[..]);

        let mut want = y0.clone();
        gemm_nt(
            Mat {
                data: &x,
                rows: m,
                stride: k,
            },
            k,
            &w,
            n,
            bias,
            &mut want[c.y_off..],
            ldy,
            c.epilogue,
        );

        let xb = gpu.upload("x", &strided(&x, m, k, ldx, x_off)).unwrap();
        let wb = gpu.upload("w", &strided(&w, n, k, ldw, 0)).unwrap();
        let bb = gpu.upload("b", &b).unwrap();
        let yb = gpu.upload("y", &y0).unwrap();
        let shape = GemmShape {
            m,
            n,
            k,
            ldx,
            x_off,
            ldw,
            w_off: 0,
            ldy,
            y_off: c.y_off,
            b_off: 0,
            epilogue: c.epilogue,
            norm: None,
            rows: None,
        };
        run(gpu, |rec| {
            let ops = GemmOperands {
                x: &xb,
                w: &wb,
                bias: c.bias.then_some(&bb),
                y: &yb,
            };
            gemm.record(rec, ops, &shape).unwrap();
        });
        let got = gpu.read(&yb, y0.len()).unwrap();

        let tag = format!(
            "{:?} (tile {:?}) m={m} n={n} k={k} {:?} bias={}",
            gemm.variant(),
            gemm.force,
            c.epilogue,
            c.bias
        );
        let mut worst = 0f64;
        for r in 0..m {
            for col in 0..ldy {
                let i = c.y_off + r * ldy + col;
                if col >= n {
                    assert!(
                        got[i].to_bits() == y0[i].to_bits() || (got[i].is_nan() && y0[i].is_nan()),
                        "{tag}: gap ({r}, {col}) was written"
                    );
                    continue;
                }
                // Magnitude of the terms summed into this output.
                let mut scale: f64 = (0..k)
                    .map(|j| (x[r * k + j] as f64 * w[col * k + j] as f64).abs())
                    .sum();
                scale += bias.map_or(0.0, |b| b[col].abs() as f64);
                if c.epilogue == Epilogue::Accumulate {
                    scale += y0[i].abs() as f64;
                }
                let tol = 1e-6 * (k as f64).sqrt() * scale.max(1e-3);
                let err = (got[i] as f64 - want[i] as f64).abs();
                assert!(
                    err <= tol,
                    "{tag}: ({r}, {col}) gpu {} cpu {} err {err:e} tol {tol:e}",
                    got[i],
                    want[i]
                );
                worst = worst.max(err / tol);
            }
        }
        println!("{tag}: worst error {worst:.3} of tolerance");
    }

    /// The cooperative-matrix source parses, validates and translates to SPIR-V (no adapter
    /// here runs it: `benches/gpu-check` tests it on a GPU that has the feature).
    #[test]
    fn the_cooperative_matrix_source_validates_and_translates() {
        let src = source_coop();
        fn show<T>(e: String) -> T {
            panic!("gemm (cooperative matrix): {e}")
        }
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| show(e.emit_to_string_with_path(&src, "gemm_coop")));
        let caps = naga::valid::Capabilities::SHADER_FLOAT16
            | naga::valid::Capabilities::COOPERATIVE_MATRIX
            | naga::valid::Capabilities::SUBGROUP;
        let info = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
            .subgroup_stages(naga::valid::ShaderStages::COMPUTE)
            .subgroup_operations(naga::valid::SubgroupOperationSet::all())
            .validate(&module)
            .unwrap_or_else(|e| show(e.emit_to_string_with_path(&src, "gemm_coop")));
        let options = naga::back::spv::Options {
            lang_version: (1, 6),
            ..Default::default()
        };
        let pipeline = naga::back::spv::PipelineOptions {
            shader_stage: naga::ShaderStage::Compute,
            entry_point: "gemm_coop".into(),
        };
        let words = naga::back::spv::write_vec(&module, &info, &options, Some(&pipeline))
            .unwrap_or_else(|e| show(e.to_string()));
        assert!(words.len() > 100, "SPIR-V of {} words", words.len());
    }

    #[test]
    fn the_f16_weight_source_validates() {
        let src = source_f16();
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{}", e.emit_to_string_with_path(&src, "gemm (f16)")));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::SHADER_FLOAT16,
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}", e.emit_to_string_with_path(&src, "gemm (f16)")));
    }

    /// `gemm` over f16 weights on the device: `[x, w, bias]` (rows of `k`, padded to 4 here),
    /// `Y` starting as `y0`; returns `Y` after the product of `shape`.
    fn f16_product(
        gpu: &Gpu,
        gemm: &Gemm,
        [x, w, b]: [&[f32]; 3],
        y0: &[f32],
        shape: &GemmShape,
    ) -> Vec<f32> {
        let pad = |v: &[f32], rows| strided(v, rows, shape.k, shape.ldx, 0);
        let xb = gpu.upload("x", &pad(x, shape.m)).unwrap();
        let wb = gpu.upload_f16("w", &pad(w, shape.n)).unwrap();
        let bb = gpu.upload("b", b).unwrap();
        let yb = gpu.upload("y", y0).unwrap();
        run(gpu, |rec| {
            let ops = GemmOperands {
                x: &xb,
                w: &wb,
                bias: Some(&bb),
                y: &yb,
            };
            gemm.record(rec, ops, shape).unwrap();
        });
        gpu.read(&yb, y0.len()).unwrap()
    }

    #[test]
    fn f16_weights_give_the_f32_product_of_the_rounded_weights() {
        // The kernels widen each f16 weight to f32 and compute as before: against the CPU
        // product over the same weights rounded to f16, the f32 tolerance holds.
        let Some(gpu) = gpu_or_skip("f16_weights_give_the_f32_product_of_the_rounded_weights")
        else {
            return;
        };
        if !gpu.has_f16() {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let forced = Tile::ALL.map(|t| (Style::Shared, Some(t)));
        for (variant, tile) in forced.into_iter().chain([(Style::Direct, None)]) {
            let mut gemm = Gemm::with_weights(&gpu, variant, true).unwrap();
            gemm.force = tile;
            for (m, n, k) in [(7, 33, 17), (257, 300, 35), (130, 2, 6)] {
                let x = random(&mut rng, m * k);
                let w: Vec<f32> = random(&mut rng, n * k)
                    .into_iter()
                    .map(|v| half::f16::from_f32(v).to_f32())
                    .collect();
                let b = random(&mut rng, n);
                let mut want = vec![0f32; m * n];
                let xm = Mat {
                    data: &x,
                    rows: m,
                    stride: k,
                };
                gemm_nt(xm, k, &w, n, Some(&b), &mut want, n, Epilogue::Gelu);
                let shape = GemmShape::packed(m, n, k, n, 0, Epilogue::Gelu);
                let got = f16_product(&gpu, &gemm, [&x, &w, &b], &vec![f32::NAN; m * n], &shape);
                for (i, (g, c)) in got.iter().zip(&want).enumerate() {
                    let tol = 1e-6 * (k as f64).sqrt() * (k as f64).max(1.0);
                    let err = (*g as f64 - *c as f64).abs();
                    assert!(
                        err <= tol,
                        "{variant:?} {tile:?} {m}×{n}×{k} [{i}]: gpu {g} cpu {c} err {err:e}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_cooperative_matrix_gemm_gives_the_f32_product_of_the_rounded_operands() {
        // gemm_coop rounds X to f16 as it stages it and multiplies f16 by f16 into f32
        // accumulators: each product of two f16 values is exact in f32, so against the CPU
        // product over X and W rounded to f16 only the summation order differs and the f32
        // tolerance holds. Runs where the adapter has cooperative matrices (the GPU check);
        // elsewhere asking for them must fail naming the variable.
        let name = "the_cooperative_matrix_gemm_gives_the_f32_product_of_the_rounded_operands";
        let Some(gpu) = crate::gpu::test_support::coop_gpu_or_refused(name) else {
            return;
        };
        let gemm = Gemm::with_weights(&gpu, Style::Shared, true).unwrap();
        assert!(gemm.cooperative());
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let round = |v: Vec<f32>| -> Vec<f32> {
            v.into_iter()
                .map(|v| half::f16::from_f32(v).to_f32())
                .collect()
        };
        let epilogues = [Epilogue::Store, Epilogue::Gelu, Epilogue::Accumulate];
        for (m, n, k) in [(3, 8, 6), (65, 129, 33), (200, 300, 512), (1, 2, 1)] {
            for epilogue in epilogues {
                let x = round(random(&mut rng, m * k));
                let w = round(random(&mut rng, n * k));
                let b = random(&mut rng, n);
                let (ldy, y_off) = (n + 3, 2);
                let y0 = random(&mut rng, y_off + m * ldy);
                let mut want: Vec<f32> = (0..m)
                    .flat_map(|r| y0[y_off + r * ldy..][..n].to_vec())
                    .collect();
                let xm = Mat {
                    data: &x,
                    rows: m,
                    stride: k,
                };
                gemm_nt(xm, k, &w, n, Some(&b), &mut want, n, epilogue);
                let shape = GemmShape::packed(m, n, k, ldy, y_off, epilogue);
                let got = f16_product(&gpu, &gemm, [&x, &w, &b], &y0, &shape);
                let tol = 1e-6 * (k as f64).sqrt() * (k as f64).max(1.0);
                for r in 0..m {
                    for c in 0..ldy {
                        let (g, i) = (got[y_off + r * ldy + c], y_off + r * ldy + c);
                        if c >= n {
                            assert_eq!(g, y0[i], "{m}×{n}×{k} ({r},{c}): gap written");
                            continue;
                        }
                        let want = want[r * n + c];
                        let err = (g as f64 - want as f64).abs();
                        assert!(
                            err <= tol * (1.0 + want.abs() as f64),
                            "{epilogue:?} {m}×{n}×{k} ({r},{c}): gpu {g} cpu {want} err {err:e}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gemm_matches_cpu_on_odd_shapes_for_every_epilogue() {
        let Some(gpu) = gpu_or_skip("gemm_matches_cpu_on_odd_shapes_for_every_epilogue") else {
            return;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // The shared style forced to each of its tiles, then as it picks, then the direct one.
        let forced = Tile::ALL.map(|t| (Style::Shared, Some(t)));
        let rest = [(Style::Shared, None), (Style::Direct, None)];
        for (variant, tile) in forced.into_iter().chain(rest) {
            let mut gemm = Gemm::with_variant(&gpu, variant).unwrap();
            gemm.force = tile;
            let shapes = [
                (1, 1, 1),
                (1, 67, 130),
                (7, 5, 3),
                (7, 33, 17),
                (9, 96, 64),
                (65, 130, 66),
                (130, 2, 6),
                (257, 300, 35),
                (9001, 67, 259),
            ];
            for (i, &(m, n, k)) in shapes.iter().enumerate() {
                // A narrow kernel forced onto 9001 rows only repeats its smaller cases, slowly
                // on a CPU adapter.
                if matches!(tile, Some(Tile::FewRows | Tile::FewCols)) && m > 1000 {
                    continue;
                }
                for (j, epilogue) in [Epilogue::Store, Epilogue::Gelu, Epilogue::Accumulate]
                    .into_iter()
                    .enumerate()
                {
                    let case = GemmCase {
                        m,
                        n,
                        k,
                        x_pad: 4 * ((i + j) % 2),
                        y_pad: (i + 2 * j) % 3,
                        y_off: (i + j) % 5,
                        bias: (i + j) % 3 != 1,
                        epilogue,
                    };
                    check_gemm(&gpu, &gemm, &case, &mut rng);
                }
            }
        }
    }

    #[test]
    fn a_row_map_places_rows_and_takes_per_position_bias_rows() {
        // Product row r (group r / 3, position r % 3) into row (r / 3)·5 + 1 + r % 3 of Y with
        // bias row r % 3: against the CPU product of each row with its bias row, placed by
        // hand; the rows between the groups stay as they were (NaN). Both styles.
        let name = "a_row_map_places_rows_and_takes_per_position_bias_rows";
        let Some(gpu) = gpu_or_skip(name) else {
            return;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        let (m, n, k) = (14, 37, 21);
        let map = RowMap {
            per: 3,
            group: 5,
            first: 1,
            bias_ld: n + 2,
        };
        let x = random(&mut rng, m * k);
        let w = random(&mut rng, n * k);
        let table = random(&mut rng, 3 * map.bias_ld);
        let out_rows = map.output_row(m - 1) + 1;
        let y0 = vec![f32::NAN; out_rows * n];
        let mut want = y0.clone();
        for r in 0..m {
            let bias = &table[(r % 3) * map.bias_ld..][..n];
            let row = &mut want[map.output_row(r) * n..][..n];
            let xm = Mat {
                data: &x[r * k..][..k],
                rows: 1,
                stride: k,
            };
            gemm_nt(xm, k, &w, n, Some(bias), row, n, Epilogue::Store);
        }
        for variant in [Style::Shared, Style::Direct] {
            let gemm = Gemm::with_variant(&gpu, variant).unwrap();
            let xb = gpu.upload("x", &strided(&x, m, k, pad4(k), 0)).unwrap();
            let wb = gpu.upload("w", &strided(&w, n, k, pad4(k), 0)).unwrap();
            let bb = gpu.upload("b", &table).unwrap();
            let yb = gpu.upload("y", &y0).unwrap();
            let shape = GemmShape {
                rows: Some(map),
                ..GemmShape::packed(m, n, k, n, 0, Epilogue::Store)
            };
            run(&gpu, |rec| {
                let ops = GemmOperands {
                    x: &xb,
                    w: &wb,
                    bias: Some(&bb),
                    y: &yb,
                };
                gemm.record(rec, ops, &shape).unwrap();
            });
            let got = gpu.read(&yb, y0.len()).unwrap();
            for (i, (g, c)) in got.iter().zip(&want).enumerate() {
                if c.is_nan() {
                    assert!(g.is_nan(), "{variant:?}: row {} written", i / n);
                    continue;
                }
                let tol = 1e-6 * (k as f64).sqrt() * (k as f64 + 1.0);
                let err = (*g as f64 - *c as f64).abs();
                assert!(err <= tol, "{variant:?} [{i}]: gpu {g} cpu {c} err {err:e}");
            }
        }
    }

    #[test]
    fn gemm_gelu_erf_is_accurate_over_the_f32_range() {
        let Some(gpu) = gpu_or_skip("gemm_gelu_erf_is_accurate_over_the_f32_range") else {
            return;
        };
        // GELU of each input through a 1×1 product with weight 1: gelu(v) = 0.5·v·(1 + erf(v/√2)).
        let mut v: Vec<f32> = (-400_000..=400_000).map(|i| i as f32 * 2.5e-5).collect();
        let mut e = 1e-30f32;
        while e < 1e30 {
            v.extend([e, -e]);
            e *= 1.37;
        }
        let n = v.len();
        let xb = gpu.upload("x", &strided(&v, n, 1, 4, 0)).unwrap();
        let wb = gpu
            .upload("w", &[1.0, f32::NAN, f32::NAN, f32::NAN])
            .unwrap();
        let yb = gpu.upload("y", &vec![f32::NAN; n]).unwrap();
        let gemm = Gemm::new(&gpu).unwrap();
        run(&gpu, |rec| {
            let ops = GemmOperands {
                x: &xb,
                w: &wb,
                bias: None,
                y: &yb,
            };
            let shape = GemmShape::packed(n, 1, 1, 1, 0, Epilogue::Gelu);
            gemm.record(rec, ops, &shape).unwrap();
        });
        let got = gpu.read(&yb, n).unwrap();
        // Error budget: erf below 1e-7 absolute (scaled by 0.5·|v| in GELU), the f32 rounding of
        // `1 + erf` (half an ulp of a value in [0, 2], 6e-8, also scaled) and of the products
        // (two ulps of the result).
        let mut worst_erf = 0f64;
        for (x, g) in v.iter().zip(&got) {
            let x = *x as f64;
            let want = 0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2));
            let err = (*g as f64 - want).abs();
            let ulp = (want.abs() * f32::EPSILON as f64).max(f32::MIN_POSITIVE as f64);
            let tol = 0.5 * x.abs() * (1e-7 + 6e-8) + 2.0 * ulp;
            assert!(
                err <= tol,
                "gelu({x}): gpu {g} want {want} err {err:e} tol {tol:e}"
            );
            if x.abs() > 1e-3 {
                worst_erf = worst_erf.max((err - 2.0 * ulp).max(0.0) / (0.5 * x.abs()));
            }
        }
        println!("gelu: worst implied erf error {worst_erf:.2e} (budget 1e-7 + 6e-8 rounding)");
    }

    /// A buffer the device holds but cannot bind whole as a storage buffer (lavapipe: 128 MiB
    /// of at most 2 GiB), given to a kernel: an `Error::Backend` naming the kernel, the size and
    /// the limit, not wgpu's panic.
    #[test]
    fn a_buffer_over_the_binding_limit_is_an_error_naming_size_and_limit() {
        let name = "a_buffer_over_the_binding_limit_is_an_error_naming_size_and_limit";
        let Some(gpu) = gpu_or_skip(name) else {
            return;
        };
        let limits = gpu.limits().clone();
        let bind = limits.max_storage_buffer_binding_size;
        if bind >= limits.max_buffer_size || bind > 1 << 30 {
            println!("binding limit {bind} B: too large to allocate past here, not checked");
            return;
        }
        let gemm = Gemm::new(&gpu).unwrap();
        let x = gpu.upload("x", &[1.0; 4]).unwrap();
        let wide = gpu.zeroed("wide", (bind / 4 + 1) as usize).unwrap();
        let mut cache = BindCache::default();
        let mut uniforms = Uniforms::new(&gpu, 4).unwrap();
        let mut rec = Recorder::new(&gpu, &mut cache, &mut uniforms);
        let ops = GemmOperands {
            x: &x,
            w: &x,
            bias: None,
            y: &wide,
        };
        let shape = GemmShape::packed(1, 1, 4, 1, 0, Epilogue::Store);
        let reason = match gemm.record(&mut rec, ops, &shape) {
            Err(crate::Error::Backend {
                backend: crate::Backend::Gpu,
                reason,
            }) => reason,
            other => panic!("expected a GPU backend error, got {other:?}"),
        };
        println!("oversized binding: {reason}");
        for part in [
            "kernel `gemm_".to_string(),
            (bind + 4).to_string(),
            format!("max_storage_buffer_binding_size of {bind}"),
        ] {
            assert!(reason.contains(&part), "`{part}` missing from: {reason}");
        }
    }
}
