//! What the kernels' twin tests share (test builds only): the device, one-submission
//! recording, random inputs and the error measures (relative L2 and max abs from
//! `crate::compare`, and the ULP toolkit for kernels whose bounds are derived in ulps).
//!
//! The twin tests compare each kernel with its CPU twin (`cpu::gemm`, `cpu::ops`, the planner's
//! host functions) on random inputs with odd sizes. Output buffers (and the padding lanes of
//! vec4-read operands) are poisoned with NaN before each run, so an element the kernel fails to
//! write, or a padding value it wrongly reads, fails the comparison.
//!
//! Tolerances of the model kernels (gemm, norm, attention): the two sides sum in different
//! orders, and the error of an f32 sum of `K` terms with a different order is about `ε·sqrt(K)`
//! times the sum of the terms' magnitudes (`ε = 1.19e-7`, random-walk rounding). Their bounds
//! are `1e-6·sqrt(K)` (about 8ε·sqrt(K)) times that magnitude: loose enough for any summation
//! order, tight enough that a wrong index, a dropped bias or a missing term (errors of the order
//! of the values themselves) fails.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub(crate) use crate::compare::{assert_close, errors};
use crate::gpu::context::Gpu;
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};
pub(crate) use crate::gpu::test_support::gpu_or_skip;

/// Records what `f` asks for into one submission and waits for it.
pub(crate) fn run(gpu: &Gpu, f: impl FnOnce(&mut Recorder<'_>)) {
    let mut cache = BindCache::default();
    let mut uniforms = Uniforms::new(gpu, 16).unwrap();
    let mut rec = Recorder::new(gpu, &mut cache, &mut uniforms);
    f(&mut rec);
    rec.submit_and_wait().unwrap();
}

/// `len` values uniform in `[-1, 1)`.
pub(crate) fn random(rng: &mut ChaCha8Rng, len: usize) -> Vec<f32> {
    (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// `rows × k` values in rows `ld` apart starting at `off`, the rest NaN.
pub(crate) fn strided(values: &[f32], rows: usize, k: usize, ld: usize, off: usize) -> Vec<f32> {
    let mut out = vec![f32::NAN; off + rows * ld];
    for r in 0..rows {
        out[off + r * ld..off + r * ld + k].copy_from_slice(&values[r * k..(r + 1) * k]);
    }
    out
}

/// `f32::EPSILON` in f64, for bounds derived in roundings.
pub(crate) const EPS: f64 = f32::EPSILON as f64;

/// Units in the last place between `a` and `b` (0 for two NaNs, `u64::MAX` for one).
pub(crate) fn ulps(a: f32, b: f32) -> u64 {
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

/// Prints the max abs error, relative L2 error (over the CPU's finite values) and max ulp
/// distance of `got` against `want`; returns the max ulp distance.
pub(crate) fn measure(what: &str, got: &[f32], want: &[f32]) -> u64 {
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
pub(crate) fn assert_ulps(what: &str, got: &[f32], want: &[f32], max_ulps: u64) {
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
pub(crate) fn assert_within(what: &str, got: &[f32], want: &[f32], tol: impl Fn(usize) -> f64) {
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

mod tests {
    use super::*;

    #[test]
    fn ulps_count_representable_values_across_zero_and_nan() {
        assert_eq!(ulps(1.0, 1.0), 0);
        assert_eq!(ulps(1.0, f32::from_bits(1.0f32.to_bits() + 3)), 3);
        assert_eq!(ulps(-0.0, 0.0), 0);
        assert_eq!(ulps(f32::from_bits(1), -f32::from_bits(1)), 2);
        assert_eq!(
            (ulps(f32::NAN, f32::NAN), ulps(f32::NAN, 1.0)),
            (0, u64::MAX)
        );
    }
}
