//! Exact GELU, `0.5·x·(1 + erf(x/√2))`, and its erf: one piecewise polynomial that the scalar
//! code and the AVX2 and AVX-512 lanes evaluate with the same operations in the same order, so
//! that every kernel family computes the same bits (tested).
//!
//! `erf(a)` for `a = |x| < 3.92` is a degree-7 polynomial in `t = a − centre` on the interval
//! `[i/2, (i + 1)/2)` that holds `a` (`i = ⌊2a⌋`, eight intervals, the last ending at 3.92; past
//! it `1 − erf(a) < 3.4e-8` rounds to 1). The vector code looks up each coefficient of its
//! lanes' intervals with one permute (`vpermps`), so a value costs 8 FMAs and 9 permutes: no
//! division, no exponential, one branch-free path (the former two-branch form, with `exp(−a²)`
//! and `1/a`, took about twice the instructions). The coefficients are least-squares fits on
//! Chebyshev nodes, each rounded to f32 before the higher ones were refitted, so that their
//! rounding is absorbed; the same table is `erf` in `shaders/gemm.wgsl`.

/// `|x|` from which erf is ±1.
const ERF_ONE: f32 = 3.92;

/// Centre of each interval (the last is `[3.5, 3.92)`).
const CENTRE: [f32; 8] = [0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.25, 3.71];

/// `COEF[k][i]`: coefficient of `tᵏ` on interval `i`.
const COEF: [[f32; 8]; 8] = [
    [
        0.2763264, 0.71115565, 0.92290014, 0.9866717, 0.9985373, 0.9998994, 0.9999957, 0.9999998,
    ],
    [
        1.0600141,
        0.64293104,
        0.23652112,
        0.052774996,
        0.0071423193,
        0.0005862773,
        2.9189012e-5,
        1.1879054e-6,
    ],
    [
        -0.26500285,
        -0.48220068,
        -0.2956532,
        -0.09235813,
        -0.016072553,
        -0.0016134542,
        -9.630745e-5,
        -5.481247e-8,
    ],
    [
        -0.30917057,
        0.02679096,
        0.16753562,
        0.090157375,
        0.0217245,
        0.0027603807,
        0.00019581261,
        1.0504673e-5,
    ],
    [
        0.12693122,
        0.15075648,
        -0.006085709,
        -0.048043896,
        -0.019011604,
        -0.0032197344,
        -0.0002401497,
        -0.00021538061,
    ],
    [
        0.08003863,
        -0.05328867,
        -0.047179084,
        0.0066188257,
        0.010660414,
        0.0027562797,
        0.00031362948,
        2.3559165e-5,
    ],
    [
        -0.039310906,
        -0.027322728,
        0.020174518,
        0.008485948,
        -0.00348033,
        -0.002015056,
        -0.00069451035,
        0.0025322202,
    ],
    [
        -0.015824044,
        0.018479401,
        0.0036831382,
        -0.0059361206,
        -0.00072449347,
        0.00063590583,
        0.00017359096,
        2.0962223e-5,
    ],
];

/// erf with an absolute error below 6e-8 over all f32 (one f32 ulp of values in `[0.5, 1)`);
/// NaN propagates.
#[inline(always)]
pub(crate) fn erf(v: f32) -> f32 {
    let a = v.abs();
    // `f32::min` and `vminps` both give the bound for a NaN `a`: every lane reads a table entry.
    let ac = a.min(ERF_ONE);
    let i = ((ac + ac) as usize).min(7);
    let t = ac - CENTRE[i];
    let mut p = COEF[7][i];
    for c in COEF[..7].iter().rev() {
        p = p.mul_add(t, c[i]);
    }
    let r = if a < ERF_ONE { p } else { 1.0 };
    if v.is_nan() { v } else { r.copysign(v) }
}

/// Exact GELU: `0.5·x·(1 + erf(x/√2))`, with the crate's erf accurate to 6e-8 absolute. Public for the
/// benches only (through `bench_support`); the crate's API is the model.
#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// [`gelu`] of the first `n` values of each of `m` rows `ldy` apart: the GELU epilogue of the
/// portable GEMM, vectorised for the CPU's family.
pub(crate) fn gelu_rows(y: &mut [f32], ldy: usize, m: usize, n: usize) {
    for row in y.chunks_mut(ldy).take(m) {
        gelu_slice(&mut row[..n]);
    }
}

/// [`gelu`] of every value of `v`, in the lanes of the CPU's family.
pub(crate) fn gelu_slice(v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    match crate::cpu::Isa::detected() {
        // SAFETY: `detected` picks only a family whose features the CPU reports.
        crate::cpu::Isa::Avx512 => return unsafe { x86::gelu_slice_avx512(v) },
        // SAFETY: as above.
        crate::cpu::Isa::Avx2 => return unsafe { x86::gelu_slice_avx2(v) },
        crate::cpu::Isa::Portable => {}
    }
    v.iter_mut().for_each(|x| *x = gelu(*x));
}

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{gelu_256, gelu_512};

/// The vector forms of [`erf`] and [`gelu`].
#[cfg(target_arch = "x86_64")]
mod x86 {
    use core::arch::x86_64::*;

    use super::{CENTRE, COEF, ERF_ONE, gelu};

    /// [`super::erf`] of the 16 lanes of `v`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn erf_512(v: __m512) -> __m512 {
        let a = _mm512_abs_ps(v);
        let ac = _mm512_min_ps(a, _mm512_set1_ps(ERF_ONE));
        let i = _mm512_cvttps_epi32(_mm512_add_ps(ac, ac));
        // SAFETY: each table row is 8 floats, one unaligned ymm load; the indices are 0..=7,
        // so the permute reads only those lanes.
        let at = |row: &[f32; 8]| unsafe {
            _mm512_permutexvar_ps(i, _mm512_castps256_ps512(_mm256_loadu_ps(row.as_ptr())))
        };
        let t = _mm512_sub_ps(ac, at(&CENTRE));
        let mut p = at(&COEF[7]);
        for c in COEF[..7].iter().rev() {
            p = _mm512_fmadd_ps(p, t, at(c));
        }
        let inside = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, _mm512_set1_ps(ERF_ONE));
        let r = _mm512_mask_blend_ps(inside, _mm512_set1_ps(1.0), p);
        // copysign: the sign bit from v, the rest from r (0xD8: c ? b : a, bit by bit).
        let sign = _mm512_set1_epi32(i32::MIN);
        let r = _mm512_castsi512_ps(_mm512_ternarylogic_epi32::<0xD8>(
            _mm512_castps_si512(r),
            _mm512_castps_si512(v),
            sign,
        ));
        let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
        _mm512_mask_blend_ps(nan, r, v)
    }

    /// [`gelu`] of the 16 lanes of `v`: the AVX-512 kernels apply it to a tile row before
    /// storing it.
    #[target_feature(enable = "avx512f")]
    #[inline]
    pub(crate) fn gelu_512(v: __m512) -> __m512 {
        let e = erf_512(_mm512_mul_ps(
            v,
            _mm512_set1_ps(std::f32::consts::FRAC_1_SQRT_2),
        ));
        _mm512_mul_ps(
            _mm512_mul_ps(_mm512_set1_ps(0.5), v),
            _mm512_add_ps(_mm512_set1_ps(1.0), e),
        )
    }

    /// [`super::erf`] of the 8 lanes of `v`.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn erf_256(v: __m256) -> __m256 {
        let sign = _mm256_set1_ps(-0.0);
        let a = _mm256_andnot_ps(sign, v);
        let ac = _mm256_min_ps(a, _mm256_set1_ps(ERF_ONE));
        let i = _mm256_cvttps_epi32(_mm256_add_ps(ac, ac));
        // SAFETY: each table row is 8 floats, one unaligned ymm load.
        let at =
            |row: &[f32; 8]| unsafe { _mm256_permutevar8x32_ps(_mm256_loadu_ps(row.as_ptr()), i) };
        let t = _mm256_sub_ps(ac, at(&CENTRE));
        let mut p = at(&COEF[7]);
        for c in COEF[..7].iter().rev() {
            p = _mm256_fmadd_ps(p, t, at(c));
        }
        let inside = _mm256_cmp_ps::<_CMP_LT_OQ>(a, _mm256_set1_ps(ERF_ONE));
        let r = _mm256_blendv_ps(_mm256_set1_ps(1.0), p, inside);
        let r = _mm256_or_ps(_mm256_andnot_ps(sign, r), _mm256_and_ps(sign, v));
        let nan = _mm256_cmp_ps::<_CMP_UNORD_Q>(v, v);
        _mm256_blendv_ps(r, v, nan)
    }

    /// [`gelu`] of the 8 lanes of `v`: the AVX2 kernels apply it before storing.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) fn gelu_256(v: __m256) -> __m256 {
        let e = erf_256(_mm256_mul_ps(
            v,
            _mm256_set1_ps(std::f32::consts::FRAC_1_SQRT_2),
        ));
        _mm256_mul_ps(
            _mm256_mul_ps(_mm256_set1_ps(0.5), v),
            _mm256_add_ps(_mm256_set1_ps(1.0), e),
        )
    }

    /// [`gelu`] of every value of `v`, 16 lanes at a time (a masked tail).
    ///
    /// # Safety
    /// AVX-512F present.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn gelu_slice_avx512(v: &mut [f32]) {
        for chunk in v.chunks_mut(16) {
            let m = crate::cpu::avx512::lane_mask(chunk.len());
            // SAFETY: masked to the chunk's values.
            unsafe {
                let x = _mm512_maskz_loadu_ps(m, chunk.as_ptr());
                _mm512_mask_storeu_ps(chunk.as_mut_ptr(), m, gelu_512(x));
            }
        }
    }

    /// [`gelu`] of every value of `v`, 8 lanes at a time (the tail in scalar code).
    ///
    /// # Safety
    /// AVX2 and FMA present.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gelu_slice_avx2(v: &mut [f32]) {
        let mut chunks = v.chunks_exact_mut(8);
        for chunk in &mut chunks {
            // SAFETY: 8 values.
            unsafe {
                _mm256_storeu_ps(
                    chunk.as_mut_ptr(),
                    gelu_256(_mm256_loadu_ps(chunk.as_ptr())),
                )
            };
        }
        chunks
            .into_remainder()
            .iter_mut()
            .for_each(|x| *x = gelu(*x));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every 2^-12 over [-8, 8] (all intervals and their seams), a log sweep from 1e-30, and
    /// the special values.
    fn sweep() -> Vec<f32> {
        let mut v: Vec<f32> = (-32768..=32768).map(|i| i as f32 / 4096.0).collect();
        for i in 0..2000 {
            let x = 1e-30f32 * 1.05f32.powi(i);
            v.extend([x, -x]);
        }
        v.extend([
            0.0,
            -0.0,
            0.5,
            3.5,
            3.92,
            -3.92,
            3.919_999_8,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ]);
        v
    }

    #[test]
    fn gelu_matches_the_erf_definition_in_f64() {
        for i in -400..=400 {
            let x = i as f32 * 0.025;
            let want = 0.5 * x as f64 * (1.0 + libm::erf(x as f64 / std::f64::consts::SQRT_2));
            let got = gelu(x) as f64;
            assert!(
                (got - want).abs() <= 2e-7 * want.abs().max(1.0),
                "x={x}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn erf_is_within_one_ulp_of_the_f64_erf_everywhere() {
        let mut worst = (0f64, 0f32);
        for x in sweep().into_iter().filter(|x| !x.is_nan()) {
            let e = (erf(x) as f64 - libm::erf(x as f64)).abs();
            if e > worst.0 {
                worst = (e, x);
            }
        }
        // 6e-8 = one f32 ulp in [0.5, 1): rounding the result alone costs half of that.
        println!("worst erf error {:e} at {}", worst.0, worst.1);
        assert!(worst.0 < 6e-8, "erf error {:e} at {}", worst.0, worst.1);
        assert!(erf(f32::NAN).is_nan());
    }

    /// Panics naming the first input where `got` and `want` differ in any bit.
    fn same_bits(what: &str, x: &[f32], got: &[f32], want: &[f32]) {
        if let Some(i) = (0..x.len()).find(|&i| got[i].to_bits() != want[i].to_bits()) {
            panic!(
                "{what}: gelu({}) = {} but the scalar code gives {}",
                x[i], got[i], want[i]
            );
        }
    }

    #[test]
    fn every_kernel_family_computes_the_same_bits() {
        // The vector forms run the scalar operations in the scalar order: equal bits on every
        // input, NaN and the tail of a slice included. (Under VERTIFORMER_CPU_KERNELS=portable
        // the dispatched slice is the scalar code itself; the lane forms are still checked
        // wherever the CPU has them.)
        let x = sweep();
        let want: Vec<f32> = x.iter().map(|&v| gelu(v)).collect();
        let mut got = x.clone();
        gelu_slice(&mut got);
        same_bits("gelu_slice", &x, &got, &want);
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") && has!("fma") {
                let mut v = x.clone();
                // SAFETY: checked just above.
                unsafe { x86::gelu_slice_avx2(&mut v) };
                same_bits("avx2", &x, &v, &want);
            }
            if has!("avx512f") {
                let mut v = x.clone();
                // SAFETY: checked just above.
                unsafe { x86::gelu_slice_avx512(&mut v) };
                same_bits("avx512", &x, &v, &want);
            }
        }
    }
}
