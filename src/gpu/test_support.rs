//! What tests need of the GPU layer beyond its API, hidden from the documentation: the device
//! for a test (skipped without an adapter, failed under `CI=true`), a context's intermediate
//! buffers read back, and the two ways the error tests break a device on purpose. Not part of
//! the API; the crate's unit tests reach it through `gpu::testing`.

use crate::error::Result;
use crate::gpu::context::{Gpu, GpuOptions};
use crate::gpu::forward::{GpuContext, GpuModel};

/// The GPU for a test named `name`, or `None` when this machine has no adapter: the test then
/// prints that it skipped and why, and passes. With `CI=true` a missing adapter panics
/// instead, so a CI that installs a driver (lavapipe) really runs its GPU tests.
pub fn gpu_or_skip(name: &str) -> Option<Gpu> {
    let opts = GpuOptions::from_env().expect("the GPU variables of the environment");
    gpu_with_or_skip(name, &opts)
}

/// [`gpu_or_skip`] with the device opened as `opts` say (a forced style or class, timestamps
/// left off).
pub fn gpu_with_or_skip(name: &str, opts: &GpuOptions) -> Option<Gpu> {
    match Gpu::open(opts) {
        Ok(gpu) => {
            println!("{name}: running on {}", gpu.describe());
            Some(gpu)
        }
        Err(e) if std::env::var("CI").as_deref() == Ok("true") => {
            panic!("{name}: CI=true and no usable GPU adapter (CI installs lavapipe): {e}")
        }
        Err(e) => {
            eprintln!("SKIPPED {name}: no usable GPU adapter here ({e})");
            None
        }
    }
}

/// The device of the environment opened for the cooperative-matrix GEMM in the shared style,
/// or `None` where the adapter cannot run it: then the refusal must name
/// [`crate::gpu::COOP_ENV`] (checked here), and the test named `name` says it had nothing to
/// run.
pub fn coop_gpu_or_refused(name: &str) -> Option<Gpu> {
    let opts = GpuOptions {
        cooperative_matrix: true,
        style: Some(crate::gpu::Style::Shared),
        ..GpuOptions::from_env().expect("the GPU variables of the environment")
    };
    match Gpu::open(&opts) {
        Ok(gpu) => {
            assert!(
                gpu.has_coop(),
                "{name}: opened without cooperative matrices"
            );
            Some(gpu)
        }
        Err(e) => {
            let e = e.to_string();
            assert!(e.contains(crate::gpu::COOP_ENV), "{name}: {e}");
            println!("{name}: the adapter has no cooperative matrices: {e}");
            None
        }
    }
}

/// A context's `[B, P, D]` decoder memory, read back.
pub fn read_memory(model: &GpuModel, ctx: &GpuContext) -> Result<Vec<f32>> {
    model.read_memory(ctx)
}

/// A context's `[B, P, D]` encoder output, read back.
pub fn read_encoded(model: &GpuModel, ctx: &GpuContext) -> Result<Vec<f32>> {
    model.read_encoded(ctx)
}

/// Writes `bytes` into `buffer` straight on the queue, outside every error scope (a write
/// past the buffer's end is the error the device's handler must catch).
pub fn write_unchecked(gpu: &Gpu, buffer: &wgpu::Buffer, bytes: &[u8]) {
    gpu.queue.write_buffer(buffer, 0, bytes);
}

/// Destroys the device: every later call on it must fail as a lost device.
pub fn destroy_device(gpu: &Gpu) {
    gpu.device.destroy();
}
