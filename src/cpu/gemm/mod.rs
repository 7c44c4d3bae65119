//! The CPU path's one matrix product: `Y = epilogue(X·Wᵀ + b)` with PyTorch's `[out, in]` weight
//! layout, strided rows, and fused epilogues (store, GELU, accumulate into `Y`).
//!
//! Four implementations, picked per call from the kernel family ([`crate::cpu::isa`]):
//! - with AVX-512F, `dot` for few rows of `X` (batch-1 inference streams each weight row once
//!   and forms all dot products from it) or few output columns, and `packed` (a BLIS-style
//!   packed product with a 14×32 register tile) for everything else;
//! - with AVX2 and FMA, `packed_avx2` (the same scheme with a 6×16 tile) for products of at
//!   least a tile's rows and half a tile's columns, `fallback` for the rest;
//! - everywhere else, `fallback`, a wrapper of the `gemm` crate (NEON on aarch64, …).
//!
//! The packed kernels share their driver (buffers, task split, pass finish: `blocked`). With
//! AVX512-BF16, `packed_bf16` runs the bf16 products of [`crate::Precision::Bf16`] over
//! weights packed once ([`PackedBf16`], [`gemm_nt_bf16`]).

use crate::model::ops::Epilogue;

#[cfg(target_arch = "x86_64")]
mod blocked;
#[cfg(target_arch = "x86_64")]
mod dot;
#[cfg(target_arch = "x86_64")]
mod dot_avx2;
mod fallback;
#[cfg(target_arch = "x86_64")]
mod packed;
#[cfg(target_arch = "x86_64")]
mod packed_avx2;
#[cfg(target_arch = "x86_64")]
mod packed_bf16;
#[cfg(target_arch = "x86_64")]
mod prepacked;
#[cfg(test)]
mod tests;

/// A matrix operand: `rows × cols` values, row `r` starting at `r * stride`. Public (with
/// [`gemm_nt`]) for the benches only, through `bench_support`.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    /// Backing slice (at least `(rows - 1) * stride + cols` long).
    pub data: &'a [f32],
    /// Number of rows.
    pub rows: usize,
    /// Distance between row starts.
    pub stride: usize,
}

/// `X` with up to this many rows takes the dot-product path. Measured on Sapphire Rapids
/// (benches/gemm.rs, ratios to the gemm crate in the same run): dot products win clearly up to
/// M = 32 (2.5-3x against 1.5-2x for the packed path), still at 48 and 64, and tie at 96.
#[cfg(target_arch = "x86_64")]
const SMALL_M: usize = 64;
/// Output widths up to this take the dot-product path too (a 32-wide register tile would be
/// mostly padding).
#[cfg(target_arch = "x86_64")]
const SMALL_N: usize = 12;

/// On AVX2, `X` with fewer rows than this, or `W` with fewer than [`AVX2_MIN_N`] rows, takes
/// the dot-product path (batch-1 tokens, the 6-wide output heads); the packed path the rest.
#[cfg(target_arch = "x86_64")]
const AVX2_MIN_M: usize = 16;
#[cfg(target_arch = "x86_64")]
const AVX2_MIN_N: usize = 8;

#[cfg(target_arch = "x86_64")]
pub(crate) use packed_bf16::PackedBf16;
#[cfg(target_arch = "x86_64")]
pub(crate) use prepacked::{PackedF32, gemm_nt_prepacked, packs};

/// No f32 packed kernel exists off x86-64, so nothing is packed ahead.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Debug, Clone)]
pub(crate) enum PackedF32 {}

#[cfg(not(target_arch = "x86_64"))]
impl PackedF32 {
    /// Never: this target has no f32 packed kernel.
    pub(crate) fn new(_w: &[f32], _n: usize, _k: usize) -> Option<PackedF32> {
        None
    }
}

/// Never on this target (no packed kernel runs).
#[cfg(not(target_arch = "x86_64"))]
pub(crate) fn packs(_m: usize, _n: usize, _k: usize) -> bool {
    false
}

/// Unreachable on this target ([`PackedF32`] is uninhabited).
#[cfg(not(target_arch = "x86_64"))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_nt_prepacked(
    _x: Mat<'_>,
    _w: &[f32],
    packed: &PackedF32,
    _bias: Option<&[f32]>,
    _y: &mut [f32],
    _ldy: usize,
    _epilogue: Epilogue,
) {
    match *packed {}
}

/// Weights packed for the bf16 product; none exist off x86-64.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Debug, Clone)]
pub(crate) enum PackedBf16 {}

#[cfg(not(target_arch = "x86_64"))]
impl PackedBf16 {
    /// Never: this target has no bf16 kernel.
    pub(crate) fn new(_w: &[f32], _n: usize, _k: usize) -> Option<PackedBf16> {
        None
    }

    /// Depth (uninhabited).
    pub(crate) fn k(&self) -> usize {
        match *self {}
    }
}

/// `y = epilogue(x·Wᵀ + bias)` as [`gemm_nt`] with bf16 operands: `w` holds `W` rounded and
/// packed, and the rows of `x` are rounded to bf16 as they are packed; f32 accumulation.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_nt_bf16(
    x: Mat<'_>,
    w: &PackedBf16,
    bias: Option<&[f32]>,
    y: &mut [f32],
    ldy: usize,
    epilogue: Epilogue,
) {
    #[cfg(target_arch = "x86_64")]
    {
        let (n, k) = (w.n(), w.k());
        if x.rows == 0 {
            return;
        }
        check(x, k, n * k, n, bias, y, ldy);
        let p = Problem {
            x,
            k,
            w: &[],
            n,
            bias,
            epilogue,
        };
        packed_bf16::gemm_nt(&p, w, y, ldy);
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (x, bias, y, ldy, epilogue);
        match *w {}
    }
}

/// Panics unless the operands hold an `m × n` product over `k` (`w_len` weights).
fn check(
    x: Mat<'_>,
    k: usize,
    w_len: usize,
    n: usize,
    bias: Option<&[f32]>,
    y: &[f32],
    ldy: usize,
) {
    let m = x.rows;
    assert!(
        x.stride >= k && ldy >= n,
        "gemm_nt: row strides shorter than rows"
    );
    assert!(
        x.data.len() >= (m - 1) * x.stride + k,
        "gemm_nt: x too short"
    );
    assert!(y.len() >= (m - 1) * ldy + n, "gemm_nt: y too short");
    assert!(w_len >= n * k, "gemm_nt: w too short");
    if let Some(b) = bias {
        assert!(b.len() >= n, "gemm_nt: bias too short");
    }
}

/// Which implementation computes a product; tests force each one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    /// Picked from the CPU's features and the shape.
    Auto,
    /// The `gemm` crate.
    Fallback,
    /// AVX-512 dot products (tests only force it on CPUs that have AVX-512F).
    #[cfg_attr(not(test), allow(dead_code))]
    Dot,
    /// AVX-512 packed product (likewise).
    #[cfg_attr(not(test), allow(dead_code))]
    Packed,
    /// AVX2+FMA packed product (tests only force it on CPUs that have AVX2 and FMA).
    #[cfg_attr(not(test), allow(dead_code))]
    PackedAvx2,
    /// AVX2+FMA dot products (likewise).
    #[cfg_attr(not(test), allow(dead_code))]
    DotAvx2,
}

/// The product's operands once validated; `y` rows start `ldy` apart.
#[derive(Clone, Copy)]
struct Problem<'a> {
    x: Mat<'a>,
    k: usize,
    w: &'a [f32],
    n: usize,
    bias: Option<&'a [f32]>,
    epilogue: Epilogue,
}

impl<'a> Problem<'a> {
    /// The product of `m` rows of no `X` by `W` = `w` (`n` rows of `k`): what packing `W`
    /// reads, and what choosing a path for that shape looks at.
    #[cfg(target_arch = "x86_64")]
    fn of_w(w: &'a [f32], n: usize, k: usize, m: usize) -> Problem<'a> {
        Problem {
            x: Mat {
                data: &[],
                rows: m,
                stride: k,
            },
            k,
            w,
            n,
            bias: None,
            epilogue: Epilogue::Store,
        }
    }
}

/// `y[r, 0..n] = epilogue(x[r, 0..k] · w[0..n, 0..k]ᵀ + bias)` for `r < x.rows`, where `w` is
/// row-major `[n, k]` and row `r` of `y` starts at `r * ldy`.
#[allow(clippy::too_many_arguments)]
pub fn gemm_nt(
    x: Mat<'_>,
    k: usize,
    w: &[f32],
    n: usize,
    bias: Option<&[f32]>,
    y: &mut [f32],
    ldy: usize,
    epilogue: Epilogue,
) {
    gemm_nt_on(x, k, w, n, bias, y, ldy, epilogue, Path::Auto);
}

/// [`gemm_nt`] on a given implementation.
#[allow(clippy::too_many_arguments)]
fn gemm_nt_on(
    x: Mat<'_>,
    k: usize,
    w: &[f32],
    n: usize,
    bias: Option<&[f32]>,
    y: &mut [f32],
    ldy: usize,
    epilogue: Epilogue,
    path: Path,
) {
    if x.rows == 0 || n == 0 {
        return;
    }
    check(x, k, w.len(), n, bias, y, ldy);
    let p = Problem {
        x,
        k,
        w,
        n,
        bias,
        epilogue,
    };
    match resolve(path, &p) {
        Path::Fallback => fallback::gemm_nt(&p, y, ldy),
        #[cfg(target_arch = "x86_64")]
        Path::Dot => dot::gemm_nt(&p, y, ldy),
        #[cfg(target_arch = "x86_64")]
        Path::Packed => packed::gemm_nt(&p, y, ldy),
        #[cfg(target_arch = "x86_64")]
        Path::PackedAvx2 => packed_avx2::gemm_nt(&p, y, ldy),
        #[cfg(target_arch = "x86_64")]
        Path::DotAvx2 => dot_avx2::gemm_nt(&p, y, ldy),
        _ => unreachable!("resolve returns an implementation this CPU has"),
    }
}

/// The implementation `path` stands for on this CPU and shape.
fn resolve(path: Path, p: &Problem<'_>) -> Path {
    // The packed products need a depth; an empty one is the bias alone.
    if p.k == 0 {
        match path {
            Path::Packed => return Path::Dot,
            Path::PackedAvx2 => return Path::DotAvx2,
            _ => {}
        }
    }
    #[cfg(target_arch = "x86_64")]
    match crate::cpu::isa::Isa::detected() {
        crate::cpu::isa::Isa::Avx512 => {
            return match path {
                Path::Auto if p.x.rows <= SMALL_M || p.n <= SMALL_N || p.k == 0 => Path::Dot,
                Path::Auto => Path::Packed,
                other => other,
            };
        }
        crate::cpu::isa::Isa::Avx2 => {
            return match path {
                Path::Auto if p.x.rows >= AVX2_MIN_M && p.n >= AVX2_MIN_N && p.k > 0 => {
                    Path::PackedAvx2
                }
                Path::Auto => Path::DotAvx2,
                other => other,
            };
        }
        crate::cpu::isa::Isa::Portable => {}
    }
    let _ = p;
    Path::Fallback
}

/// A raw pointer to `y` that parallel tasks share; each writes a disjoint set of elements.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct SharedOut(*mut f32);

// SAFETY: the pointer is only dereferenced by tasks writing pairwise disjoint tiles of `y`,
// which outlives every task (they are joined before `gemm_nt` returns).
#[cfg(target_arch = "x86_64")]
unsafe impl Send for SharedOut {}
// SAFETY: as above.
#[cfg(target_arch = "x86_64")]
unsafe impl Sync for SharedOut {}
