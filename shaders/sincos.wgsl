// The portable (sin θ, cos θ) every kernel that rotates by a yaw uses, the twin of `sincos` in
// src/world/angle.rs operation by operation, so CPU and GPU rotations agree whatever a GPU's
// own sin/cos accuracy. WGSL has no includes: the Rust side prepends this file to the kernels
// that call it (shaders/patch.wgsl, shaders/mppi.wgsl).

// π/2 in three parts (the first two with 8 significant bits: k·part is exact).
const PIO2_HI: f32 = 201.0 / 128.0;
const PIO2_MID: f32 = 253.0 / 524288.0;
const PIO2_LO: f32 = 1.2675908e-6;
const FRAC_2_PI: f32 = 0.63661975;

// (sin θ, cos θ) by the operations of `sincos` in src/world/angle.rs.
fn sincos(theta: f32) -> vec2<f32> {
    let k = floor(theta * FRAC_2_PI + 0.5);
    let r = theta - k * PIO2_HI - k * PIO2_MID - k * PIO2_LO;
    let r2 = r * r;
    let s = r + r * r2
        * (-1.0 / 6.0 + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362880.0))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40320.0 + r2 * (-1.0 / 3628800.0)))));
    switch i32(k) & 3 {
        case 0: { return vec2<f32>(s, c); }
        case 1: { return vec2<f32>(c, -s); }
        case 2: { return vec2<f32>(-s, -c); }
        default: { return vec2<f32>(-c, s); }
    }
}
