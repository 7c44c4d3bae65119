//! wgpu's errors come back as `Error::Backend` instead of panicking in wgpu's default
//! uncaptured-error handler: a shader that does not validate (naming the file and the entry
//! point), buffers over the device's limits (naming the size and the limit), a failed call
//! outside the error scopes (reported by the next checked call), and a lost device (every later
//! call fails at once, without hanging), after which an `Engine` on the CPU still runs.
#![cfg(feature = "gpu")]

mod common;

use std::sync::Arc;

use vertiformer::cpu::CpuModel;
use vertiformer::gpu::{Gpu, GpuModel, SHADERS, Shader, test_support};
use vertiformer::model::random;
use vertiformer::{Backend, Engine, Error, Task};

/// The reason of an `Error::Backend` from the GPU, or a failure naming what came instead.
fn gpu_reason<T: std::fmt::Debug>(what: &str, r: vertiformer::Result<T>) -> String {
    match r {
        Err(Error::Backend {
            backend: Backend::Gpu,
            reason,
        }) => {
            println!("{what}: {reason}");
            reason
        }
        other => panic!("{what}: expected a GPU backend error, got {other:?}"),
    }
}

#[test]
fn a_shader_wgpu_refuses_is_an_error_naming_the_file_and_entry_point() {
    let Some(gpu) =
        common::gpu_or_skip("a_shader_wgpu_refuses_is_an_error_naming_the_file_and_entry_point")
    else {
        return;
    };
    let broken = Shader {
        file: "broken.wgsl",
        source: "@compute @workgroup_size(1) fn main() { let x: u32 = 1.5; }",
        entry_points: &["main"],
    };
    let reason = gpu_reason("broken shader", broken.compile(&gpu));
    assert!(
        reason.contains("shaders/broken.wgsl") && reason.contains("`main`"),
        "the error names neither the file nor the entry point: {reason}"
    );
    assert!(
        reason.contains("expected to be `u32`"),
        "the error lacks wgpu's message: {reason}"
    );
    let missing = Shader {
        file: "gemm.wgsl",
        source: SHADERS[0].source,
        entry_points: &["no_such_entry"],
    };
    let reason = gpu_reason("missing entry point", missing.compile(&gpu));
    assert!(
        reason.contains("shaders/gemm.wgsl") && reason.contains("`no_such_entry`"),
        "{reason}"
    );
    // The refused shaders leave nothing behind: every shader of the crate compiles after them.
    for shader in SHADERS
        .iter()
        .chain(vertiformer::planner::resident::SHADERS)
    {
        shader
            .compile(&gpu)
            .unwrap_or_else(|e| panic!("shaders/{}: {e}", shader.file));
    }
}

#[test]
fn buffers_over_the_device_limits_are_errors_naming_size_and_limit() {
    let Some(gpu) =
        common::gpu_or_skip("buffers_over_the_device_limits_are_errors_naming_size_and_limit")
    else {
        return;
    };
    let limits = gpu.limits().clone();
    let values = (limits.max_buffer_size / 4 + 1) as usize;
    let reason = gpu_reason("oversized buffer", gpu.zeroed("huge", values));
    for part in [
        "`huge`".to_string(),
        (4 * values).to_string(),
        format!("max_buffer_size of {}", limits.max_buffer_size),
    ] {
        assert!(reason.contains(&part), "`{part}` missing from: {reason}");
    }
    let reason = gpu_reason("staging past usize", gpu.staging(usize::MAX));
    assert!(reason.contains("max_buffer_size"), "{reason}");
    // A kernel given a buffer over the binding limit: `gpu::gemm`'s unit tests.

    // The device is still usable.
    let data = [1.0, 2.0, 3.0];
    let b = gpu.upload("fine", &data).unwrap();
    assert_eq!(gpu.read(&b, 3).unwrap(), data);
}

#[test]
fn a_failed_call_outside_the_scopes_is_reported_by_the_next_call() {
    let Some(gpu) =
        common::gpu_or_skip("a_failed_call_outside_the_scopes_is_reported_by_the_next_call")
    else {
        return;
    };
    let small = gpu.zeroed("small", 4).unwrap();
    // 64 bytes into a 16-byte buffer, straight on the queue: a validation error no scope
    // catches (wgpu's default handler would panic here).
    test_support::write_unchecked(&gpu, &small, &[0u8; 64]);
    let reason = gpu_reason("after a bad write", gpu.zeroed("next", 4));
    assert!(
        reason.contains("an earlier GPU call failed") && reason.contains("write_buffer"),
        "{reason}"
    );
    // Reported once: the next call runs.
    assert_eq!(gpu.read(&small, 4).unwrap(), [0.0; 4]);
}

#[test]
fn after_a_device_loss_gpu_calls_fail_and_the_cpu_engine_still_runs() {
    let Some(gpu) =
        common::gpu_or_skip("after_a_device_loss_gpu_calls_fail_and_the_cpu_engine_still_runs")
    else {
        return;
    };
    let gpu: Arc<Gpu> = Arc::new(gpu);
    let w = common::small_weights();
    let model = GpuModel::new(w.clone(), gpu.clone(), 2).unwrap();
    let inputs = random::inputs(&w.config, 2, 7);
    let (h, f) = (inputs.history(), inputs.futures(Task::Fkd).unwrap());
    let before = model.forward(&h, &f).unwrap();

    test_support::destroy_device(&gpu);
    for attempt in ["first", "second"] {
        let reason = gpu_reason(
            &format!("{attempt} forward after the loss"),
            model.forward(&h, &f),
        );
        assert!(reason.contains("was lost (Destroyed)"), "{reason}");
    }
    let reason = gpu_reason("encode after the loss", model.encode(&h));
    assert!(reason.contains("was lost"), "{reason}");
    let reason = gpu_reason(
        "a new model on the lost device",
        GpuModel::new(w.clone(), gpu.clone(), 2),
    );
    assert!(reason.contains("was lost"), "{reason}");

    // The CPU path needs no device: same process, same weights.
    let engine = Engine::new(w.clone(), Backend::Cpu).unwrap();
    assert_eq!(engine.backend(), Backend::Cpu);
    let cpu = engine.forward(&h, &f).unwrap();
    assert_eq!(cpu, CpuModel::new(w).forward(&h, &f).unwrap());
    common::assert_close(
        "GPU forward before the loss against the CPU",
        &before.poses,
        &common::wide(&cpu.poses),
        1e-5,
        f64::INFINITY,
    );
}
