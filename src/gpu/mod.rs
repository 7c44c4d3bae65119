//! The GPU path: our own WGSL compute kernels (`shaders/`) run through wgpu.
//!
//! [`Gpu`] opens the adapter; each kernel family (the crate-private `gemm`, `norm`, `attention`
//! and `embed`, each tested there against its CPU twin) owns its pipeline, bind group layout and
//! dispatch shape and checks every call against its buffers; a `Recorder` gathers the
//! dispatches of one submission into one compute pass, with their parameters in one uniform
//! buffer and bind groups created once (`BindCache`). [`GpuModel`] runs the whole forward with
//! them, mirroring the CPU path's `CpuModel`.
//!
//! This module knows nothing of the planner above it: the GPU-resident MPPI cycle and its
//! kernels (`crate::planner::resident`) are built over the device interface it exposes to the
//! crate ([`Gpu`], `Recorder`, the kernel and scratch types, the model's recording entry
//! points).
//!
//! wgpu's errors (a refused shader or pipeline, a buffer over the device's limits, running out
//! of device memory, a lost device) come back as [`crate::Error::Backend`] naming the kernel,
//! buffer or submission at fault, never as a panic: see [`context`].

pub(crate) mod attention;
pub mod context;
pub mod coop;
pub(crate) mod embed;
pub mod forward;
pub(crate) mod gemm;
pub(crate) mod kernel;
#[cfg(test)]
pub(crate) mod layout;
pub(crate) mod norm;
mod record;
pub(crate) mod rows;
pub(crate) mod scratch;
#[doc(hidden)]
pub mod test_support;
#[cfg(test)]
pub(crate) mod testing;
mod weights;

pub use context::{ADAPTER_ENV, Gpu, GpuOptions, Needs, STYLE_ENV, Style};
pub use coop::COOP_ENV;
pub use forward::{ForwardProfile, GpuContext, GpuModel};
pub use kernel::class_of as kernel_class;
/// An adapter's class as wgpu reports it (discrete, integrated, virtual, CPU, other), for
/// [`GpuOptions::class`].
pub use wgpu::DeviceType as AdapterClass;

/// A shader file and the entry points the kernels use.
#[derive(Debug, Clone, Copy)]
pub struct Shader {
    /// File name under `shaders/`.
    pub file: &'static str,
    /// The WGSL source.
    pub source: &'static str,
    /// Entry points the Rust side compiles.
    pub entry_points: &'static [&'static str],
}

impl Shader {
    /// Compiles every entry point on `gpu`, each into a pipeline over the layout the shader
    /// implies: the device-side check (the adapter's compiler and limits) beside the naga
    /// validation of `tests/shaders_validate.rs`. A shader or pipeline wgpu refuses is an
    /// [`crate::Error::Backend`] naming the file and the entry point, with wgpu's message.
    pub fn compile(&self, gpu: &Gpu) -> crate::Result<()> {
        for entry in self.entry_points {
            kernel::pipeline(gpu, self.file, self.source, entry, None)?;
        }
        Ok(())
    }
}

/// WGSL files that are not shaders on their own but are appended to one, with the entry
/// points they add: `gemm_coop.wgsl` to the f16 form of `gemm.wgsl`, `attention_subgroup.wgsl`
/// to `attention.wgsl` (each validated in its module's tests with the capabilities it needs).
pub const APPENDED: &[(&str, &[&str])] = &[
    ("gemm_coop.wgsl", &["gemm_coop"]),
    ("attention_subgroup.wgsl", &["attention_subgroup"]),
];

/// The model's shaders (validated without a device by `tests/shaders_validate.rs`, with the
/// planner's own, `crate::planner::resident::SHADERS`).
pub const SHADERS: &[Shader] = &[
    Shader {
        file: "gemm.wgsl",
        source: gemm::SOURCE,
        entry_points: &[
            "gemm_tiled",
            "gemm_large",
            "gemm_few_rows",
            "gemm_few_cols",
            "gemm_direct",
        ],
    },
    Shader {
        file: "norm.wgsl",
        source: norm::SOURCE,
        entry_points: &["norm", "norm_rows"],
    },
    Shader {
        file: "attention.wgsl",
        source: attention::SOURCE,
        entry_points: &["attention", "attention_shared"],
    },
    Shader {
        file: "embed.wgsl",
        source: embed::SOURCE,
        entry_points: &["copy_rows"],
    },
];
