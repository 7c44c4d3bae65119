//! The wgpu device the GPU path runs on: instance, adapter selection (a GPU before a CPU
//! adapter, or the one named by `VERTIFORMER_ADAPTER`), the kernels' style for its class
//! (forced by `VERTIFORMER_GPU_STYLE`), device creation with the adapter's best limits, the
//! check of those limits against what a model needs, buffer helpers (upload, zeroed
//! allocation, readback) and the device's error handling.
//!
//! wgpu reports a failed call (a shader that does not validate, a buffer over the device's
//! limits, an out-of-memory device) not by a return value but to an error scope, or else to an
//! uncaptured-error handler whose default panics. Every allocation, pipeline creation, bind
//! group creation, submission and mapping here runs inside error scopes (`Gpu::scoped`) and
//! comes back as [`Error::Backend`] naming what failed; the handler installed on the device
//! records what escapes the scopes (queue writes) for the next checked call to return; and a
//! device-lost callback marks the device lost, after which every checked call returns an error
//! instead of running on a dead device.

use std::sync::{Arc, Mutex, PoisonError, mpsc};

use crate::error::{Error, Result};
use crate::gpu::coop::COOP_ENV;
pub use crate::gpu::kernel::Style;
use crate::model::Precision;

/// Environment variable naming the adapter to use: a case-insensitive substring of its name
/// (for example `llvmpipe` or `nvidia`).
pub const ADAPTER_ENV: &str = "VERTIFORMER_ADAPTER";

/// Environment variable that forces the kernels' style on any adapter: `shared` (what a GPU
/// runs) or `direct` (what a CPU adapter runs).
pub const STYLE_ENV: &str = "VERTIFORMER_GPU_STYLE";

/// How to open the device: which adapter, and what to take it for.
#[derive(Debug, Clone, Default)]
pub struct GpuOptions {
    /// A case-insensitive substring of the adapter's name; `None`: the most capable adapter.
    pub adapter: Option<String>,
    /// The kernels' style; `None`: the one that suits the adapter's class
    /// ([`Style::for_class`]).
    pub style: Option<Style>,
    /// The class the adapter is taken for instead of the one it reports: runs what a hardware
    /// GPU gets (the automatic backend's choice, its style) on a software adapter, for tests.
    pub class: Option<wgpu::DeviceType>,
    /// Leave timestamp queries off where the adapter has them: profiled runs then take the
    /// path of an adapter without them.
    pub without_timestamps: bool,
    /// Open the device with cooperative matrices for the f16 GEMM ([`crate::gpu::coop`]); an
    /// adapter without what that kernel needs is an error.
    pub cooperative_matrix: bool,
}

impl GpuOptions {
    /// The options the environment sets: the adapter ([`ADAPTER_ENV`]), the style
    /// ([`STYLE_ENV`]; a value other than `shared` or `direct` is an error naming the variable)
    /// and the cooperative-matrix GEMM ([`COOP_ENV`]: `1` or `0`).
    pub fn from_env() -> Result<GpuOptions> {
        let var = |name: &str| std::env::var(name).ok().filter(|s| !s.is_empty());
        let style = match var(STYLE_ENV) {
            Some(v) => Some(
                v.parse::<Style>()
                    .map_err(|e| Error::input(STYLE_ENV, e.to_string()))?,
            ),
            None => None,
        };
        let cooperative_matrix = match var(COOP_ENV) {
            Some(v) => crate::gpu::coop::parse(&v).map_err(|e| Error::input(COOP_ENV, e))?,
            None => false,
        };
        Ok(GpuOptions {
            adapter: var(ADAPTER_ENV),
            style,
            cooperative_matrix,
            ..GpuOptions::default()
        })
    }
}

/// Shorthand for a GPU-backend error.
pub(crate) fn backend_error(reason: impl Into<String>) -> Error {
    Error::Backend {
        backend: crate::Backend::Gpu,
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

/// What the device's callbacks report: the loss of the device, and the errors no error scope
/// caught.
#[derive(Debug, Default)]
struct Health {
    /// Why the device was lost, once it was.
    lost: Mutex<Option<String>>,
    /// The first uncaptured error since the last check, and how many followed it.
    uncaptured: Mutex<Option<(String, usize)>>,
}

impl Health {
    fn lose(&self, why: String) {
        let mut lost = self.lost.lock().unwrap_or_else(PoisonError::into_inner);
        lost.get_or_insert(why);
    }

    fn lost(&self) -> Option<String> {
        self.lost
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    fn record(&self, error: String) {
        let mut u = self
            .uncaptured
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        match &mut *u {
            Some((_, more)) => *more += 1,
            None => *u = Some((error, 0)),
        }
    }

    fn take_uncaptured(&self) -> Option<(String, usize)> {
        self.uncaptured
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
    }
}

/// What wgpu said, in one message: the validation or internal error's description (the failing
/// call, the object's label and the cause), or the out-of-memory error's source.
fn describe(e: &wgpu::Error) -> String {
    match e {
        wgpu::Error::OutOfMemory { source } => format!("out of device memory ({source})"),
        other => other.to_string().trim_end().to_string(),
    }
}

/// A wgpu device and queue on the chosen adapter.
#[derive(Debug)]
pub struct Gpu {
    /// The device. Calls made on it directly bypass the error handling of [`Gpu`]'s helpers;
    /// their errors are recorded by the device's handler and returned by the next checked call.
    pub(crate) device: wgpu::Device,
    /// Its queue.
    pub(crate) queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    dummy: wgpu::Buffer,
    health: Arc<Health>,
    class: wgpu::DeviceType,
    style: Style,
    /// Everything the adapter offers (the device asks for timestamp queries, f16 and subgroups
    /// alone).
    adapter_features: wgpu::Features,
    /// The adapter's cooperative-matrix configurations, in words (for [`Gpu::report`]).
    coop_configs: String,
}

impl Gpu {
    /// Opens the device as the environment says ([`GpuOptions::from_env`]).
    pub fn new() -> Result<Gpu> {
        Gpu::open(&GpuOptions::from_env()?)
    }

    /// Opens the adapter whose name contains `opts.adapter` (case-insensitive), or without one
    /// the most capable: a discrete or integrated GPU before a CPU adapter.
    pub fn open(opts: &GpuOptions) -> Result<Gpu> {
        let name = opts.adapter.as_deref();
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
        let adapter_features = chosen.features();
        let coop_configs = crate::gpu::coop::configurations(chosen);
        // Timestamp queries split a profiled cycle inside its one submission; f16 storage and
        // arithmetic serve the f16 weights; subgroups the attention's softmax. All optional.
        let mut features = chosen.features()
            & (wgpu::Features::TIMESTAMP_QUERY
                | wgpu::Features::SHADER_F16
                | wgpu::Features::SUBGROUP);
        if opts.without_timestamps {
            features.remove(wgpu::Features::TIMESTAMP_QUERY);
        }
        let experimental = if opts.cooperative_matrix {
            if let Some(why) = crate::gpu::coop::unsupported(chosen) {
                return Err(Error::input(
                    COOP_ENV,
                    format!(
                        "adapter `{}` cannot run the cooperative-matrix GEMM: {why}",
                        info.name
                    ),
                ));
            }
            features |= crate::gpu::coop::FEATURES;
            // SAFETY: wgpu's experimental cooperative matrices are asked for only here, on
            // the caller's request, for the one kernel that uses them (`gemm_coop`), whose
            // needs `coop::unsupported` has just checked.
            unsafe { wgpu::ExperimentalFeatures::enabled() }
        } else {
            wgpu::ExperimentalFeatures::disabled()
        };
        let (device, queue) = pollster::block_on(chosen.request_device(&wgpu::DeviceDescriptor {
            label: Some("vertiformer"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: experimental,
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| backend_error(format!("adapter `{}`: {e}", info.name)))?;
        let health = Arc::new(Health::default());
        let h = health.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| h.record(describe(&e))));
        let h = health.clone();
        device.set_device_lost_callback(move |reason, message| {
            h.lose(if message.is_empty() {
                format!("{reason:?}")
            } else {
                format!("{reason:?}: {message}")
            })
        });
        let dummy = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("unused binding"),
            size: 16,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let class = opts.class.unwrap_or(info.device_type);
        let gpu = Gpu {
            device,
            queue,
            limits,
            dummy,
            health,
            class,
            style: opts.style.unwrap_or_else(|| Style::for_class(class)),
            info,
            adapter_features,
            coop_configs,
        };
        gpu.alive()?;
        Ok(gpu)
    }

    /// The adapter in words: name, graphics API, class (and the class it is taken for, where
    /// [`GpuOptions::class`] set one) and the kernels' style, e.g.
    /// `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan, Cpu), direct kernels`.
    pub fn describe(&self) -> String {
        let taken = if self.class == self.info.device_type {
            String::new()
        } else {
            format!(" taken for {:?}", self.class)
        };
        let coop = if self.has_coop() {
            " (cooperative matrices for f16)"
        } else {
            ""
        };
        format!(
            "{} ({:?}, {:?}{taken}), {} kernels{coop}",
            self.info.name, self.info.backend, self.info.device_type, self.style
        )
    }

    /// What a GPU check wants to know of the adapter, one item a line: name and driver, class
    /// and API, the kernels' style, subgroup sizes, the compute limits the kernels depend on
    /// and every feature the adapter offers.
    pub fn report(&self) -> String {
        let (i, l) = (&self.info, &self.limits);
        let mut features: Vec<String> = self
            .adapter_features
            .iter_names()
            .map(|(name, _)| name.to_lowercase())
            .collect();
        features.sort();
        [
            format!("adapter: {}", self.describe()),
            format!("driver: {} ({})", i.driver, i.driver_info),
            format!(
                "subgroup sizes: {}..={}",
                i.subgroup_min_size, i.subgroup_max_size
            ),
            format!(
                "limits: storage binding {} B, buffer {} B, workgroup storage {} B, \
                 {} invocations per workgroup, {} workgroups per dimension",
                l.max_storage_buffer_binding_size,
                l.max_buffer_size,
                l.max_compute_workgroup_storage_size,
                l.max_compute_invocations_per_workgroup,
                l.max_compute_workgroups_per_dimension
            ),
            format!("timestamps used: {}", self.has_timestamps()),
            format!(
                "subgroups for the attention softmax: {}",
                match self.subgroup_lanes() {
                    Some(lanes) if self.style() == Style::Shared => format!("{lanes} lanes"),
                    Some(_) => "not in the direct style".to_string(),
                    None => "none".to_string(),
                }
            ),
            format!(
                "cooperative matrices: {}; used: {}",
                self.coop_configs,
                self.has_coop()
            ),
            format!("adapter features: {}", features.join(", ")),
        ]
        .join("\n")
    }

    /// The adapter's smallest subgroup, where the device runs subgroup operations
    /// (`wgpu::Features::SUBGROUP`): the attention's softmax segments fit in it.
    pub fn subgroup_lanes(&self) -> Option<u32> {
        let has = self.device.features().contains(wgpu::Features::SUBGROUP);
        (has && self.info.subgroup_min_size > 0).then_some(self.info.subgroup_min_size)
    }

    /// Whether the device runs f16 shaders (`wgpu::Features::SHADER_F16`): f16 weights.
    pub fn has_f16(&self) -> bool {
        self.device.features().contains(wgpu::Features::SHADER_F16)
    }

    /// Whether `precision` keeps the weights in f16 on this device: `false` for f32, `true` for
    /// f16 where the device has `shader-f16`; f16 without it and bf16 (a CPU precision) are
    /// errors naming `--precision`.
    pub fn half_weights(&self, precision: Precision) -> Result<bool> {
        match precision {
            Precision::F32 => Ok(false),
            Precision::F16 if self.has_f16() => Ok(true),
            Precision::F16 => Err(Error::input(
                "--precision",
                format!(
                    "f16 needs an adapter with shader-f16; {} has none (use --precision f32)",
                    self.describe()
                ),
            )),
            Precision::Bf16 => Err(Error::input(
                "--precision",
                "bf16 runs on the CPU backend only; the GPU runs f32 or f16",
            )),
        }
    }

    /// Whether the device was opened for the cooperative-matrix GEMM
    /// ([`GpuOptions::cooperative_matrix`]), which f16 weights then run on.
    pub fn has_coop(&self) -> bool {
        self.device
            .features()
            .contains(wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX)
    }

    /// The style the kernels run in: [`GpuOptions::style`], else the class's.
    pub fn style(&self) -> Style {
        self.style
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

    /// Whether the adapter is (taken for) a CPU implementation (lavapipe, WARP, ...).
    pub fn is_cpu(&self) -> bool {
        self.class == wgpu::DeviceType::Cpu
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
        // The tiled GEMMs: two stages of both operands (16 KiB) and a folded norm's moments.
        const WORKGROUP_BYTES: u32 = (16 << 10) + crate::gpu::gemm::NORM_WORKGROUP_BYTES;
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

    /// Fails if the device was lost, or if a call outside the error scopes (a queue write, a
    /// call on [`Gpu::device`] directly) failed since the last check. Polls the device first:
    /// wgpu reports a loss from the device's maintenance, which a poll runs.
    pub(crate) fn alive(&self) -> Result<()> {
        let polled = self.device.poll(wgpu::PollType::Poll);
        if let Some(why) = self.health.lost() {
            return Err(backend_error(format!(
                "the device on adapter `{}` was lost ({why}); every GPU call on it fails from \
                 here on (open a new one, or use the CPU backend)",
                self.info.name
            )));
        }
        polled.map_err(|e| backend_error(format!("polling the device: {e}")))?;
        match self.health.take_uncaptured() {
            Some((error, more)) => Err(backend_error(format!(
                "an earlier GPU call failed{}: {error}",
                match more {
                    0 => String::new(),
                    n => format!(" (and {n} more after it)"),
                }
            ))),
            None => Ok(()),
        }
    }

    /// Runs `f`, the wgpu calls of one step, inside out-of-memory, internal and validation
    /// error scopes, after checking the device is [alive](Gpu::alive): an error wgpu reports
    /// comes back as [`Error::Backend`], `what` (the failing kernel, buffer or submission)
    /// followed by wgpu's message.
    pub(crate) fn scoped<R>(
        &self,
        what: impl FnOnce() -> String,
        f: impl FnOnce() -> R,
    ) -> Result<R> {
        self.alive()?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let internal = self.device.push_error_scope(wgpu::ErrorFilter::Internal);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        // Popped innermost first; wgpu resolves the futures at once on native backends.
        let errors = [validation.pop(), internal.pop(), oom.pop()].map(pollster::block_on);
        if let Some(e) = errors.iter().flatten().next() {
            return Err(backend_error(format!("{}: {}", what(), describe(e))));
        }
        // Calls on a lost device fail silently (their errors go to the lost callback).
        self.alive()?;
        Ok(out)
    }

    /// A buffer of `size` bytes after checking `size` against the device's `max_buffer_size`.
    fn buffer(
        &self,
        label: &str,
        size: Option<u64>,
        usage: wgpu::BufferUsages,
        mapped_at_creation: bool,
    ) -> Result<wgpu::Buffer> {
        let limit = self.limits.max_buffer_size;
        let size = size.filter(|&s| s <= limit).ok_or_else(|| {
            backend_error(format!(
                "buffer `{label}` of {} bytes exceeds the device's max_buffer_size of {limit} \
                 bytes (adapter `{}`)",
                size.map_or_else(|| "more than 2^64".into(), |s| s.to_string()),
                self.info.name
            ))
        })?;
        self.scoped(
            || format!("allocating buffer `{label}` of {size} bytes"),
            || {
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size,
                    usage,
                    mapped_at_creation,
                })
            },
        )
    }

    /// A storage buffer holding `data` (also a copy source and destination).
    pub fn upload(&self, label: &str, data: &[f32]) -> Result<wgpu::Buffer> {
        // wgpu refuses zero-sized bindings: keep at least one element.
        let data = if data.is_empty() { &[0.0][..] } else { data };
        self.upload_bytes(label, bytemuck::cast_slice(data))
    }

    /// A storage buffer created mapped and filled with `bytes` (a multiple of 4, at least 4).
    fn upload_bytes(&self, label: &str, bytes: &[u8]) -> Result<wgpu::Buffer> {
        let buffer = self.buffer(label, Some(bytes.len() as u64), storage_usage(), true)?;
        buffer
            .get_mapped_range_mut(..)
            .map_err(|e| backend_error(format!("filling buffer `{label}`: {e}")))?
            .copy_from_slice(bytes);
        buffer.unmap();
        Ok(buffer)
    }

    /// A storage buffer holding `data` rounded to f16 (nearest, ties to even), two bytes a
    /// value, padded with zeros to a multiple of 4 values.
    pub fn upload_f16(&self, label: &str, data: &[f32]) -> Result<wgpu::Buffer> {
        let mut halves: Vec<u16> = data
            .iter()
            .map(|&v| half::f16::from_f32(v).to_bits())
            .collect();
        halves.resize(halves.len().max(1).div_ceil(4) * 4, 0);
        self.upload_bytes(label, bytemuck::cast_slice(&halves))
    }

    /// A zeroed storage buffer of `len` f32 values (at least one).
    pub fn zeroed(&self, label: &str, len: usize) -> Result<wgpu::Buffer> {
        self.buffer(label, f32_bytes(len.max(1)), storage_usage(), false)
    }

    /// Reads `len` f32 values from the start of `buffer` (one copy, one submit, one map).
    pub fn read(&self, buffer: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        let staging = self.staging(len)?;
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, 4 * len as u64);
        self.submit("the readback copy", encoder)?;
        self.map_read(&staging, len)
    }

    /// A mappable buffer for reading back `len` f32 values.
    pub fn staging(&self, len: usize) -> Result<wgpu::Buffer> {
        let usage = wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST;
        self.buffer("staging", f32_bytes(len.max(1)), usage, false)
    }

    /// Whether the device writes timestamp queries (`wgpu::Features::TIMESTAMP_QUERY`), which
    /// the recorder uses to time the parts of one submission (a profiled planning cycle).
    pub fn has_timestamps(&self) -> bool {
        self.device
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// A query set of `count` timestamps with a buffer to resolve them into and a readback
    /// buffer of the same size.
    pub(crate) fn timestamp_queries(
        &self,
        count: u32,
    ) -> Result<(wgpu::QuerySet, wgpu::Buffer, wgpu::Buffer)> {
        let set = self.scoped(
            || format!("a query set of {count} timestamps"),
            || {
                self.device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("vertiformer timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count,
                })
            },
        )?;
        let bytes = Some(8 * u64::from(count));
        let usage = wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC;
        let resolve = self.buffer("timestamp resolve", bytes, usage, false)?;
        let usage = wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST;
        let read = self.buffer("timestamp readback", bytes, usage, false)?;
        Ok((set, resolve, read))
    }

    /// Finishes `encoder` and submits it (`what` names it in errors).
    pub(crate) fn submit(&self, what: &str, encoder: wgpu::CommandEncoder) -> Result<()> {
        self.scoped(
            || format!("submitting {what}"),
            || self.queue.submit([encoder.finish()]),
        )?;
        Ok(())
    }

    /// Waits for every submission to complete.
    pub(crate) fn wait(&self) -> Result<()> {
        let waited = self.device.poll(wgpu::PollType::wait_indefinitely());
        self.alive()?;
        waited.map_err(|e| backend_error(format!("waiting for the device: {e}")))?;
        Ok(())
    }

    /// Waits for the queue, maps `staging` and returns its first `len` f32 values.
    pub fn map_read(&self, staging: &wgpu::Buffer, len: usize) -> Result<Vec<f32>> {
        let bytes = 4 * len as u64;
        let (tx, rx) = mpsc::channel();
        self.scoped(
            || {
                format!(
                    "mapping {bytes} bytes of a {}-byte readback buffer",
                    staging.size()
                )
            },
            || {
                staging.map_async(wgpu::MapMode::Read, ..bytes.max(4), move |r| {
                    // The receiver waits below; a send error means it is gone, nothing to do.
                    let _ = tx.send(r);
                })
            },
        )?;
        self.wait()?;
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

/// Bytes of `len` f32 values, `None` past `u64`.
fn f32_bytes(len: usize) -> Option<u64> {
    u64::try_from(len).ok()?.checked_mul(4)
}

/// Usage of every storage buffer: bound to kernels, written from the host, copied.
fn storage_usage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn naming_an_absent_adapter_is_a_clear_backend_error() {
        let name = "naming_an_absent_adapter_is_a_clear_backend_error";
        if crate::gpu::testing::gpu_or_skip(name).is_none() {
            return;
        }
        let opts = GpuOptions {
            adapter: Some("no-such-adapter-anywhere".into()),
            ..GpuOptions::default()
        };
        let err = Gpu::open(&opts).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("no-such-adapter-anywhere") && msg.contains("found"),
            "{msg}"
        );
    }
}
