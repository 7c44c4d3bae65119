//! The cooperative-matrix GEMM's gate (`shaders/gemm_coop.wgsl`): off unless
//! `VERTIFORMER_GPU_COOP=1` asks for it, and then only on an adapter that has everything the
//! kernel assumes (checked here, so that a request it cannot honour is an error naming the
//! variable rather than a silently different kernel).
//!
//! wgpu exposes cooperative matrices as an experimental feature. No adapter the project's CI has
//! (lavapipe) offers them, so the kernel is validated and translated to SPIR-V there and run
//! only by `benches/gpu-check` on a GPU that has them.

/// Environment variable that asks for the cooperative-matrix GEMM (`1`) for f16 weights.
pub const COOP_ENV: &str = "VERTIFORMER_GPU_COOP";

/// The subgroup width the kernel's tiling assumes: eight subgroups per 256 invocations.
const SUBGROUP: u32 = 32;

/// Workgroup memory the kernel declares: two stages of 64 X rows and 128 W rows of 40 f16
/// each, a 16×16 f32 patch per subgroup, and the folded norm's 512 moments and 128 row
/// statistics (two f32 each, declared in gemm.wgsl).
pub(crate) const WORKGROUP_BYTES: u32 =
    2 * 2 * (64 + 128) * 40 + 8 * 256 * 4 + crate::gpu::gemm::NORM_WORKGROUP_BYTES;

/// The device features the kernel needs (`shader-f16` among them).
pub(crate) const FEATURES: wgpu::Features = wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX
    .union(wgpu::Features::SUBGROUP)
    .union(wgpu::Features::SHADER_F16);

/// Whether `value` of [`COOP_ENV`] asks for the kernel (`1` or `0`; anything else is an error).
pub(crate) fn parse(value: &str) -> Result<bool, String> {
    match value {
        "1" => Ok(true),
        "0" => Ok(false),
        v => Err(format!(
            "`{v}`: expected 1 (the cooperative-matrix GEMM) or 0"
        )),
    }
}

/// Why `adapter` cannot run the kernel, or `None` where it can: the features, a subgroup-scope
/// 16×16×16 f16 × f16 → f32 configuration, 32-wide subgroups and the workgroup memory.
pub(crate) fn unsupported(adapter: &wgpu::Adapter) -> Option<String> {
    let (info, limits) = (adapter.get_info(), adapter.limits());
    let missing = FEATURES - adapter.features();
    if !missing.is_empty() {
        let names: Vec<String> = missing
            .iter_names()
            .map(|(name, _)| name.to_lowercase())
            .collect();
        return Some(format!("it lacks the feature(s) {}", names.join(", ")));
    }
    let configs = adapter.cooperative_matrix_properties();
    let f16_f32 = configs.iter().any(|c| {
        (c.m_size, c.n_size, c.k_size) == (16, 16, 16)
            && c.ab_type == wgpu::CooperativeScalarType::F16
            && c.cr_type == wgpu::CooperativeScalarType::F32
    });
    if !f16_f32 {
        return Some(format!(
            "no 16×16×16 f16 × f16 → f32 configuration among {configs:?}"
        ));
    }
    if (info.subgroup_min_size, info.subgroup_max_size) != (SUBGROUP, SUBGROUP) {
        return Some(format!(
            "subgroups of {}..={} invocations, the kernel assumes {SUBGROUP}",
            info.subgroup_min_size, info.subgroup_max_size
        ));
    }
    if limits.max_compute_workgroup_storage_size < WORKGROUP_BYTES {
        return Some(format!(
            "{} B of workgroup memory, the kernel declares {WORKGROUP_BYTES}",
            limits.max_compute_workgroup_storage_size
        ));
    }
    None
}

/// The adapter's cooperative-matrix configurations in words (`M×N×K A→C`), or `none`.
pub(crate) fn configurations(adapter: &wgpu::Adapter) -> String {
    if !adapter
        .features()
        .contains(wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX)
    {
        return "none".into();
    }
    let all: Vec<String> = adapter
        .cooperative_matrix_properties()
        .iter()
        .map(|c| {
            format!(
                "{}×{}×{} {:?}→{:?}",
                c.m_size, c.n_size, c.k_size, c.ab_type, c.cr_type
            )
        })
        .collect();
    if all.is_empty() {
        "none".into()
    } else {
        all.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_variable_takes_one_or_zero() {
        assert_eq!(parse("1"), Ok(true));
        assert_eq!(parse("0"), Ok(false));
        assert!(parse("yes").unwrap_err().contains("`yes`"));
    }

    /// The byte count matches the shader's declarations.
    #[test]
    fn workgroup_bytes_match_the_shader() {
        let src = crate::gpu::gemm::COOP_SOURCE;
        let f16s: u32 = ["coop_x: array<f16, ", "coop_w: array<f16, "]
            .iter()
            .map(|decl| declared(src, decl))
            .sum();
        let norm = crate::gpu::gemm::SOURCE;
        let vec2s = declared(norm, "norm_parts: array<vec2<f32>, ")
            + declared(norm, "norm_rows: array<vec2<f32>, ");
        assert_eq!(
            2 * f16s + 4 * declared(src, "coop_out: array<f32, ") + 8 * vec2s,
            WORKGROUP_BYTES
        );
    }

    fn declared(src: &str, decl: &str) -> u32 {
        let rest = &src[src.find(decl).expect(decl) + decl.len()..];
        rest[..rest.find('>').unwrap()].parse().unwrap()
    }
}
