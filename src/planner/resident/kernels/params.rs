//! The MPPI kernels' uniform parameter structs, each checked against its WGSL twin in
//! `shaders/mppi.wgsl`.
//!
//! Where the Rust side has one array, WGSL has several members: an array in a WGSL uniform
//! needs a 16-byte element stride, so padding words are scalars there and the 8-value pose
//! vectors are two `vec4<f32>`s (`_a`: values 0-3, `_b`: values 4-7).

use bytemuck::{Pod, Zeroable};

/// The `futures` kernel's uniform.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct FutureParams {
    pub(super) k: u32,
    pub(super) n: u32,
    pub(super) p: u32,
    pub(super) chunk: u32,
    pub(super) grid_x: u32,
    pub(super) _pad: [u32; 3],
    pub(super) mean: [f32; 2],
    pub(super) deviation: [f32; 2],
    pub(super) taps: [f32; 4],
    pub(super) past: [f32; 8],
}

/// The `integrate` kernel's uniform (pose vectors padded to 8 values).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct IntegrateParams {
    pub(super) k: u32,
    pub(super) n: u32,
    pub(super) p: u32,
    pub(super) chunk: u32,
    pub(super) body: u32,
    pub(super) grid_x: u32,
    pub(super) predicted_ld: u32,
    pub(super) _pad: u32,
    pub(super) scale: [f32; 8],
    pub(super) start: [f32; 8],
}

/// The `slide` kernel's uniform.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct SlideParams {
    pub(super) k: u32,
    pub(super) t: u32,
    pub(super) keep: u32,
    pub(super) p: u32,
    pub(super) fresh: u32,
    pub(super) ld: u32,
    pub(super) width: u32,
    pub(super) from_shared: u32,
    pub(super) shared_off: u32,
    pub(super) append: u32,
    pub(super) incoming_ld: u32,
    pub(super) zero_dead: u32,
    pub(super) grid_x: u32,
    pub(super) _pad: [u32; 3],
}

/// The `cost` kernel's uniform.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct CostParams {
    pub(super) k: u32,
    pub(super) n: u32,
    pub(super) out_off: u32,
    pub(super) grid_x: u32,
    pub(super) w: [f32; 4],
    pub(super) off_map: f32,
    pub(super) goal: [f32; 2],
    pub(super) clearance: f32,
    pub(super) bounds: [f32; 4],
    pub(super) free_height: f32,
    pub(super) _pad: [f32; 3],
}

/// The `weights` kernel's uniform.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct WeightParams {
    pub(super) k: u32,
    pub(super) costs_off: u32,
    pub(super) lambda: f32,
    pub(super) _pad: u32,
}

/// The `update` kernel's uniform.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(super) struct UpdateParams {
    pub(super) k: u32,
    pub(super) n: u32,
    pub(super) out_off: u32,
    pub(super) grid_x: u32,
    pub(super) u_min: [f32; 2],
    pub(super) u_max: [f32; 2],
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::layout::assert_wgsl_layout;
    use crate::planner::resident::kernels::SOURCE;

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
                taps,
                past_a: past[0],
                past_b: past[4],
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
                predicted_ld,
                _pad,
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
}
