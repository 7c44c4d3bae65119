//! The wgpu device the GPU path runs on: instance, adapter selection (a GPU before a CPU
//! adapter, or the one named by `VERTIFORMER_ADAPTER`), device creation with the adapter's best
//! limits, the check of those limits against what a model needs, and buffer helpers (upload,
//! zeroed allocation, readback).

use std::sync::mpsc;

use wgpu::util::DeviceExt;

use crate::error::{Error, Result};

/// Environment variable naming the adapter to use: a case-insensitive substring of its name
/// (for example `llvmpipe` or `nvidia`).
pub const ADAPTER_ENV: &str = "VERTIFORMER_ADAPTER";

/// Shorthand for a GPU-backend error.
pub(crate) fn backend_error(reason: impl Into<String>) -> Error {
    Error::Backend {
        backend: "gpu".into(),
        reason: reason.into(),
    }
}

/// Preference of an adapter class: discrete and integrated GPUs before virtual and unknown
/// ones, CPU adapters (lavapipe, WARP, llvmpipe through GL) last.
fn class_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// Preference of a graphics API on the same device: native compute APIs before GL.
fn backend_rank(b: wgpu::Backend) -> u8 {
    match b {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    }
}

/// What a workload needs of the device, checked by [`Gpu::check`].
#[derive(Debug, Clone, Copy, Default)]
pub struct Needs {
    /// Largest single storage buffer binding, in bytes.
    pub max_binding_bytes: u64,
    /// Largest number of workgroups along one dispatch dimension.
    pub max_workgroups_per_dimension: u32,
}

/// A wgpu device and queue on the chosen adapter.
#[derive(Debug)]
pub struct Gpu {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    dummy: wgpu::Buffer,
}

impl Gpu {
    /// Opens the adapter named by [`ADAPTER_ENV`] if set, else the most capable one.
    pub fn new() -> Result<Gpu> {
        let wanted = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty());
        Gpu::with_adapter(wanted.as_deref())
    }

    /// Opens the adapter whose name contains `name` (case-insensitive), or with `None` the most
    /// capable one: a discrete or integrated GPU before a CPU adapter.
    pub fn with_adapter(name: Option<&str>) -> Result<Gpu> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let listed = |adapters: &[wgpu::Adapter]| {
            adapters
                .iter()
                .map(|a| {
                    let i = a.get_info();
                    format!("`{}` ({:?}, {:?})", i.name, i.backend, i.device_type)
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        if adapters.is_empty() {
            return Err(backend_error(
                "no GPU adapter found (on Linux without a GPU, install Mesa's lavapipe: \
                 `apt-get install mesa-vulkan-drivers libvulkan1`)",
            ));
        }
        let chosen = match name {
            Some(n) => {
                let needle = n.to_lowercase();
                adapters
                    .iter()
                    .filter(|a| a.get_info().name.to_lowercase().contains(&needle))
                    .min_by_key(|a| backend_rank(a.get_info().backend))
                    .ok_or_else(|| {
                        backend_error(format!(
                            "{ADAPTER_ENV}=`{n}` matches no adapter; found {}",
                            listed(&adapters)
                        ))
                    })?
            }
            None => adapters
                .iter()
                .min_by_key(|a| {
                    let i = a.get_info();
                    (class_rank(i.device_type), backend_rank(i.backend))
                })
                .expect("adapters is not empty"),
        };
        let info = chosen.get_info();
        let limits = chosen.limits();
        let (device, queue) = pollster::block_on(chosen.request_device(&wgpu::DeviceDescriptor {
            label: Some("vertiformer"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| backend_error(format!("adapter `{}`: {e}", info.name)))?;
        let dummy = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("unused binding"),
            size: 16,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        Ok(Gpu {
            device,
            queue,
            info,
            limits,
            dummy,
        })
    }

    /// The adapter in words: name, graphics API and class, e.g.
    /// `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu)`.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.backend, self.info.device_type
        )
    }

    /// The adapter's information.
    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The device's limits (the adapter's best).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// A small buffer bound where a kernel's optional operand (a bias, an added table) is absent.
    pub fn dummy(&self) -> &wgpu::Buffer {
        &self.dummy
    }

    /// Whether the adapter is a CPU implementation (lavapipe, WARP, ...).
    pub fn is_cpu(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Checks the device's limits against what a workload needs.
    pub fn check(&self, needs: &Needs) -> Result<()> {
        let l = &self.limits;
        let binding = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
        if needs.max_binding_bytes > binding {
            return Err(backend_error(format!(
                "adapter `{}` binds at most {binding} bytes per storage buffer, the model needs \
                 {} (use a smaller maximum batch)",
                self.info.name, needs.max_binding_bytes
            )));
        }
        if needs.max_workgroups_per_dimension > l.max_compute_workgroups_per_dimension {
            return Err(backend_error(format!(
                "adapter `{}` dispatches at most {} workgroups per dimension, the model needs {} \
                 (use a smaller maximum batch)",
                self.info.name,
                l.max_compute_workgroups_per_dimension,
                needs.max_workgroups_per_dimension
            )));
        }
        const INVOCATIONS: u32 = 256;
        const WORKGROUP_BYTES: u32 = 8 << 10;
        if l.max_compute_invocations_per_workgroup < INVOCATIONS
            || l.max_compute_workgroup_size_x < 16
            || l.max_compute_workgroup_size_y < 16
            || l.max_compute_workgroup_storage_size < WORKGROUP_BYTES
            || l.max_storage_buffers_per_shader_stage < 4
        {
            return Err(backend_error(format!(
                "adapter `{}` lacks the compute limits of the kernels ({INVOCATIONS} invocations \
                 and 16×16 workgroups, {WORKGROUP_BYTES} bytes of workgroup memory, 4 storage \
                 buffers per stage); it has {:?}",
                self.info.name, l
            )));
        }
        Ok(())
    }

    /// A storage buffer holding `data` (also a copy source and destination).
    pub fn upload(&self, label: &str, data: &[f32]) -> wgpu::Buffer {
        // wgpu refuses zero-sized bindings: keep at least one element.
        let data = if data.is_empty() { &[0.0][..] } else { data };
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(data),
                usage: storage_usage(),
            })
    }

    /// A zeroed storage buffer of `len` f32 values (at least one).
    pub fn zeroed(&self, label: &str, len: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: 4 * len.max(1) as u64,
            usage: storage_usage(),
            mapped_at_creation: false,
        })
    }

    /// Reads `len` f32 values from the start of `buffer` (one copy, one submit, one map).
    pub fn read(&self, buffer: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        let staging = self.staging(len);
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, 4 * len as u64);
        self.queue.submit([encoder.finish()]);
        self.map_read(&staging, len)
    }

    /// A mappable buffer for reading back `len` f32 values.
    pub fn staging(&self, len: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            size: 4 * len.max(1) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Waits for the queue, maps `staging` and returns its first `len` f32 values.
    pub fn map_read(&self, staging: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        let bytes = 4 * len as u64;
        let (tx, rx) = mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, ..bytes.max(4), move |r| {
            // The receiver waits below; a send error means it is gone, nothing to do.
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| backend_error(format!("waiting for the device: {e}")))?;
        rx.recv()
            .map_err(|_| backend_error("buffer mapping was dropped"))?
            .map_err(|e| backend_error(format!("mapping the readback buffer: {e}")))?;
        let out = {
            let view = staging
                .get_mapped_range(..bytes.max(4))
                .map_err(|e| backend_error(format!("reading the mapped buffer: {e}")))?;
            bytemuck::cast_slice::<u8, f32>(&view)[..len].to_vec()
        };
        staging.unmap();
        Ok(out)
    }
}

/// Usage of every storage buffer: bound to kernels, written from the host, copied.
fn storage_usage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC
}
