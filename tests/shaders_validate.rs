//! Every WGSL shader parses and validates with naga (the front end wgpu itself uses), with no
//! device needed, so a shader error fails on any machine; every `.wgsl` file under `shaders/` is
//! one the crate compiles, and every entry point the Rust side names exists.
#![cfg(feature = "gpu")]

mod common;

use vertiformer::gpu::{SHADERS, Shader};

/// The model's shaders and the planner's.
fn all() -> impl Iterator<Item = &'static Shader> {
    SHADERS
        .iter()
        .chain(vertiformer::planner::resident::SHADERS)
}

#[test]
fn every_shader_parses_and_validates() {
    for shader in all() {
        let module = naga::front::wgsl::parse_str(shader.source).unwrap_or_else(|e| {
            panic!(
                "{}",
                e.emit_to_string_with_path(shader.source, &format!("shaders/{}", shader.file))
            )
        });
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .unwrap_or_else(|e| {
            panic!(
                "{}",
                e.emit_to_string_with_path(shader.source, &format!("shaders/{}", shader.file))
            )
        });
        for entry in shader.entry_points {
            assert!(
                module.entry_points.iter().any(|e| e.name == *entry),
                "shaders/{}: no entry point `{entry}`",
                shader.file
            );
        }
    }
}

#[test]
fn every_shader_file_is_compiled_by_the_crate() {
    let dir = common::repo("shaders");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".wgsl") {
            assert!(
                all().any(|s| s.file == name)
                    || vertiformer::gpu::APPENDED.iter().any(|(f, _)| *f == name),
                "shaders/{name} is in none of gpu::SHADERS, gpu::APPENDED and \
                 planner::resident::SHADERS"
            );
        }
    }
}

#[test]
fn every_entry_point_has_a_kernel_class() {
    // Per-kernel timings sum by class; an entry point the classes do not know would be
    // counted as `other`.
    let appended = vertiformer::gpu::APPENDED.iter().copied();
    let files = all().map(|s| (s.file, s.entry_points)).chain(appended);
    for (file, entry_points) in files {
        for entry in entry_points {
            let class = vertiformer::gpu::kernel_class(entry);
            assert_ne!(class, "other", "{file}: entry point {entry}");
        }
    }
}
