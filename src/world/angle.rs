//! Angles both backends agree on: the portable [`sincos`] (a polynomial the WGSL kernels evaluate
//! with the same operations) and [`wrap_angle`].

/// `π/2` in three parts for the argument reduction of [`sincos`]: the first two have 8
/// significant bits (201·2⁻⁷ and 253·2⁻¹⁹), so `k·part` is exact for `|k| < 2¹⁶` whether or
/// not a compiler fuses it into a multiply-add.
const PIO2_HI: f32 = 201.0 / 128.0;
const PIO2_MID: f32 = 253.0 / 524_288.0;
const PIO2_LO: f32 = 1.267_590_8e-6;

/// `(sin θ, cos θ)` in f32, by the operations `sincos` of `shaders/patch.wgsl` performs: `θ`
/// reduced by the nearest multiple `k` of π/2 to `|r| ≲ π/4`, Taylor polynomials to `r⁹` and
/// `r¹⁰` (truncation below 2·10⁻⁹), the quadrant from `k mod 4`. Within 3·10⁻⁷ of the exact
/// values for `|θ| ≤ 1000`; accuracy degrades beyond `|θ| ≈ 10⁵`. For any CPU code whose
/// results must match a WGSL kernel's that rotates by an angle.
pub fn sincos(theta: f32) -> (f32, f32) {
    let k = (theta * std::f32::consts::FRAC_2_PI + 0.5).floor();
    let r = theta - k * PIO2_HI - k * PIO2_MID - k * PIO2_LO;
    let r2 = r * r;
    let s = r + r
        * r2
        * (-1.0 / 6.0 + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362_880.0))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40_320.0 + r2 * (-1.0 / 3_628_800.0)))));
    match (k as i32) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// Wraps an angle to `(-π, π]`.
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w <= -PI { w + TAU } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sincos_is_within_3e7_of_the_exact_values() {
        let mut worst = 0f64;
        for k in -200_000..=200_000 {
            let t = k as f32 * 0.005;
            let (s, c) = sincos(t);
            let t = t as f64;
            worst = worst
                .max((s as f64 - t.sin()).abs())
                .max((c as f64 - t.cos()).abs());
        }
        assert!(worst <= 3e-7, "worst error {worst:e}");
    }
}
