//! What every kernel family shares: a compute pipeline over an explicit bind group layout
//! (binding 0: the parameters, a uniform with a dynamic offset; then the storage buffers), the
//! uniform arena that holds every dispatch's parameters for one submission, a cache that creates
//! each bind group once, and the [`Recorder`] that gathers dispatches into one compute pass.

use std::collections::HashMap;

use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};

/// How a kernel family lays out its work for an adapter class; each family has one entry point
/// per style.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Workgroup-memory tiles and tree reductions with barriers: for GPUs.
    Shared,
    /// No workgroup memory and no barriers, each invocation on its own: for CPU adapters
    /// (lavapipe), where barriers are expensive.
    Direct,
}

impl Style {
    /// The style that suits an adapter class: direct on a CPU adapter, shared on the rest.
    pub fn for_class(class: wgpu::DeviceType) -> Style {
        if class == wgpu::DeviceType::Cpu {
            Style::Direct
        } else {
            Style::Shared
        }
    }
}

impl crate::named::Named for Style {
    const WHAT: &'static str = "GPU kernel styles";
    const ALL: &'static [Style] = &[Style::Shared, Style::Direct];
    fn name(self) -> &'static str {
        match self {
            Style::Shared => "shared",
            Style::Direct => "direct",
        }
    }
}

crate::named!(Style);

/// How a kernel accesses one of its storage buffers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Access {
    /// `var<storage, read>`.
    Read,
    /// `var<storage, read_write>`.
    ReadWrite,
}

/// A compiled compute pipeline with its bind group layout.
#[derive(Debug)]
pub(crate) struct Kernel {
    /// Names the kernel in labels and the bind group cache.
    pub name: &'static str,
    layout: wgpu::BindGroupLayout,
    pipeline: wgpu::ComputePipeline,
    params_size: u64,
}

impl Kernel {
    /// Compiles entry point `entry` of a shader whose kernels bind three storage buffers to
    /// read and a fourth to write (GEMM, norm, attention), with parameters of type `P`.
    pub fn three_in_one_out<P>(
        gpu: &Gpu,
        file: &'static str,
        source: &str,
        entry: &'static str,
    ) -> Result<Kernel> {
        use Access::{Read, ReadWrite};
        let access = [Read, Read, Read, ReadWrite];
        Kernel::new(gpu, file, source, entry, &access, size_of::<P>() as u64)
    }

    /// Compiles entry point `entry` of `shaders/{file}` (WGSL `source`) under the name
    /// `entry`; the storage bindings are 1, 2, ... in the order of `access`. A shader or
    /// pipeline wgpu refuses is an error naming the file and the entry point.
    pub fn new(
        gpu: &Gpu,
        file: &'static str,
        source: &str,
        entry: &'static str,
        access: &[Access],
        params_size: u64,
    ) -> Result<Kernel> {
        let device = &gpu.device;
        let mut entries = vec![wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: true,
                min_binding_size: wgpu::BufferSize::new(params_size),
            },
            count: None,
        }];
        entries.extend(
            access
                .iter()
                .zip(1..)
                .map(|(a, binding)| wgpu::BindGroupLayoutEntry {
                    binding,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: *a == Access::Read,
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                }),
        );
        let (layout, pipeline_layout) = gpu.scoped(
            || format!("bind group layout of kernel `{entry}` (shaders/{file})"),
            || {
                let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some(entry),
                    entries: &entries,
                });
                let pipeline_layout =
                    device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                        label: Some(entry),
                        bind_group_layouts: &[Some(&layout)],
                        immediate_size: 0,
                    });
                (layout, pipeline_layout)
            },
        )?;
        let pipeline = pipeline(gpu, file, source, entry, Some(&pipeline_layout))?;
        Ok(Kernel {
            name: entry,
            layout,
            pipeline,
            params_size,
        })
    }
}

/// Compiles entry point `entry` of `shaders/{file}` (WGSL `source`) into a compute pipeline
/// over `layout`, or with `None` the layout the shader implies, inside error scopes: a shader
/// that does not parse or validate, or a pipeline wgpu refuses, is an [`Error::Backend`]
/// naming the file and the entry point, with wgpu's message.
///
/// [`Error::Backend`]: crate::Error::Backend
pub(crate) fn pipeline(
    gpu: &Gpu,
    file: &str,
    source: &str,
    entry: &str,
    layout: Option<&wgpu::PipelineLayout>,
) -> Result<wgpu::ComputePipeline> {
    let device = &gpu.device;
    gpu.scoped(
        || format!("kernel `{entry}` (shaders/{file})"),
        || {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(file),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout,
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                cache: None,
            })
        },
    )
}

/// Every dispatch's parameters for one submission, in one uniform buffer at aligned offsets.
#[derive(Debug)]
pub struct Uniforms {
    buffer: wgpu::Buffer,
    slot: u64,
    capacity: usize,
    staged: Vec<u8>,
}

impl Uniforms {
    /// Largest parameter block of any kernel, in bytes.
    const MAX_PARAMS: u64 = 256;

    /// Room for `capacity` dispatches per submission.
    pub fn new(gpu: &Gpu, capacity: usize) -> Result<Uniforms> {
        let align = u64::from(gpu.limits().min_uniform_buffer_offset_alignment);
        let slot = Self::MAX_PARAMS.div_ceil(align) * align;
        let size = slot * capacity.max(1) as u64;
        let buffer = gpu.scoped(
            || format!("allocating the {size}-byte uniform arena"),
            || {
                gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("uniforms"),
                    size,
                    usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                })
            },
        )?;
        Ok(Uniforms {
            buffer,
            slot,
            capacity,
            staged: Vec::new(),
        })
    }

    /// Stages one parameter block; returns its dynamic offset.
    fn push(&mut self, params: &[u8]) -> Result<u32> {
        let used = self.staged.len() as u64 / self.slot;
        if used as usize >= self.capacity {
            return Err(backend_error(format!(
                "more than {} dispatches in one submission",
                self.capacity
            )));
        }
        let offset = self.staged.len();
        self.staged.extend_from_slice(params);
        self.staged.resize(offset + self.slot as usize, 0);
        Ok(offset as u32)
    }
}

/// Bind groups created once per (kernel, buffers) and reused by every later submission.
#[derive(Debug, Default)]
pub struct BindCache {
    groups: HashMap<(&'static str, Vec<wgpu::Buffer>), wgpu::BindGroup>,
}

impl BindCache {
    /// The bind group of `kernel` over `buffers`, created (inside error scopes) on first use.
    fn get(
        &mut self,
        gpu: &Gpu,
        kernel: &Kernel,
        uniforms: &Uniforms,
        buffers: &[&wgpu::Buffer],
    ) -> Result<wgpu::BindGroup> {
        let key = (kernel.name, buffers.iter().map(|b| (*b).clone()).collect());
        if let Some(group) = self.groups.get(&key) {
            return Ok(group.clone());
        }
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &uniforms.buffer,
                offset: 0,
                size: wgpu::BufferSize::new(kernel.params_size),
            }),
        }];
        entries.extend(
            buffers
                .iter()
                .zip(1..)
                .map(|(b, binding)| wgpu::BindGroupEntry {
                    binding,
                    resource: b.as_entire_binding(),
                }),
        );
        let group = gpu.scoped(
            || format!("bind group of kernel `{}`", kernel.name),
            || {
                gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some(kernel.name),
                    layout: &kernel.layout,
                    entries: &entries,
                })
            },
        )?;
        self.groups.insert(key, group.clone());
        Ok(group)
    }
}

/// One recorded dispatch.
#[derive(Debug)]
struct Dispatch {
    /// The kernel's entry point, for per-dispatch timings.
    kernel: &'static str,
    pipeline: wgpu::ComputePipeline,
    bind: wgpu::BindGroup,
    offset: u32,
    groups: [u32; 3],
}

/// Gathers dispatches (in order) for one compute pass of one command encoder.
#[derive(Debug)]
pub struct Recorder<'a> {
    gpu: &'a Gpu,
    cache: &'a mut BindCache,
    uniforms: &'a mut Uniforms,
    dispatches: Vec<Dispatch>,
    /// Where each timed segment starts (dispatch indices, ascending).
    segments: Vec<usize>,
}

/// Timestamps written around the segments of one submission ([`Recorder::finish_each_timed`]),
/// read after the submission has completed.
#[derive(Debug)]
pub struct Timestamps {
    read: wgpu::Buffer,
    segments: usize,
}

impl Timestamps {
    /// Milliseconds each segment took on the device (from its pass's start to its end), in
    /// segment order. Call after the submission holding the segments has completed.
    pub fn read_ms(&self, gpu: &Gpu) -> Result<Vec<f64>> {
        let words = gpu.map_read(&self.read, 4 * self.segments)?;
        let ticks: Vec<u64> = words
            .chunks_exact(2)
            .map(|w| u64::from(w[0].to_bits()) | (u64::from(w[1].to_bits()) << 32))
            .collect();
        let period_ns = f64::from(gpu.queue.get_timestamp_period());
        Ok(ticks
            .chunks_exact(2)
            .map(|t| t[1].saturating_sub(t[0]) as f64 * period_ns / 1e6)
            .collect())
    }
}

impl<'a> Recorder<'a> {
    /// A recorder whose parameters go to `uniforms` and bind groups to `cache`; a cache must
    /// always be used with the same uniform arena.
    pub fn new(gpu: &'a Gpu, cache: &'a mut BindCache, uniforms: &'a mut Uniforms) -> Self {
        uniforms.staged.clear();
        Recorder {
            gpu,
            cache,
            uniforms,
            dispatches: Vec::new(),
            segments: Vec::new(),
        }
    }

    /// The device.
    pub fn gpu(&self) -> &Gpu {
        self.gpu
    }

    /// Dispatches recorded so far.
    pub fn dispatches(&self) -> usize {
        self.dispatches.len()
    }

    /// Like [`Recorder::finish`] with every dispatch in a compute pass of its own, timed: the device
    /// time of each, beside its kernel's entry point (in dispatch order). `None` without
    /// timestamp queries.
    pub fn finish_each_timed(
        mut self,
        encoder: &mut wgpu::CommandEncoder,
    ) -> Result<Option<(Timestamps, Vec<&'static str>)>> {
        self.segments = (0..self.dispatches.len()).collect();
        let names = self.dispatches.iter().map(|d| d.kernel).collect();
        Ok(self.finish_timed(encoder)?.map(|t| (t, names)))
    }

    /// Records `kernel` over `buffers` (bindings 1, 2, ...) with `params` on `groups`.
    pub(crate) fn dispatch(
        &mut self,
        kernel: &Kernel,
        params: &[u8],
        buffers: &[&wgpu::Buffer],
        groups: [u32; 3],
    ) -> Result<()> {
        debug_assert!(params.len() as u64 == kernel.params_size);
        if groups.contains(&0) {
            return Ok(());
        }
        let max = self.gpu.limits().max_compute_workgroups_per_dimension;
        if groups.iter().any(|&g| g > max) {
            return Err(backend_error(format!(
                "kernel {} needs {groups:?} workgroups, the adapter allows {max} per dimension",
                kernel.name
            )));
        }
        let limit = self.gpu.limits().max_storage_buffer_binding_size;
        if let Some((binding, b)) = (1..).zip(buffers).find(|(_, b)| b.size() > limit) {
            return Err(backend_error(format!(
                "kernel `{}` binds a buffer of {} bytes at binding {binding}, more than the \
                 device's max_storage_buffer_binding_size of {limit} bytes",
                kernel.name,
                b.size()
            )));
        }
        let offset = self.uniforms.push(params)?;
        let bind = self.cache.get(self.gpu, kernel, self.uniforms, buffers)?;
        self.dispatches.push(Dispatch {
            kernel: kernel.name,
            pipeline: kernel.pipeline.clone(),
            bind,
            offset,
            groups,
        });
        Ok(())
    }

    /// Uploads the parameters and records every dispatch into one compute pass of `encoder`.
    pub fn finish(self, encoder: &mut wgpu::CommandEncoder) {
        self.gpu
            .queue
            .write_buffer(&self.uniforms.buffer, 0, &self.uniforms.staged);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("vertiformer"),
            timestamp_writes: None,
        });
        for d in &self.dispatches {
            pass.set_pipeline(&d.pipeline);
            pass.set_bind_group(0, &d.bind, &[d.offset]);
            pass.dispatch_workgroups(d.groups[0], d.groups[1], d.groups[2]);
        }
    }

    /// Like [`Recorder::finish`], but each segment (from `segments`; dispatches before the
    /// first belong to none) in a compute pass of its own with timestamps at its start and
    /// end, all in `encoder`, so one submission is timed part by part. `None` when the device
    /// has no timestamp queries ([`Gpu::has_timestamps`]) or nothing was recorded: the
    /// dispatches are then recorded as by [`Recorder::finish`].
    fn finish_timed(self, encoder: &mut wgpu::CommandEncoder) -> Result<Option<Timestamps>> {
        if !self.gpu.has_timestamps() || self.segments.is_empty() {
            self.finish(encoder);
            return Ok(None);
        }
        let n = self.segments.len();
        let queries = u32::try_from(2 * n)
            .ok()
            .filter(|&q| q <= wgpu::QUERY_SET_MAX_QUERIES)
            .ok_or_else(|| backend_error(format!("{n} timed segments are too many")))?;
        let (set, resolve, read) = self.gpu.timestamp_queries(queries)?;
        self.gpu
            .queue
            .write_buffer(&self.uniforms.buffer, 0, &self.uniforms.staged);
        let mut bounds = vec![0];
        bounds.extend(&self.segments);
        bounds.push(self.dispatches.len());
        for (i, w) in bounds.windows(2).enumerate() {
            // Segment i is pass i + 1; pass 0 holds what precedes the first segment.
            let timestamp_writes = (i > 0).then(|| wgpu::ComputePassTimestampWrites {
                query_set: &set,
                beginning_of_pass_write_index: Some(2 * (i as u32 - 1)),
                end_of_pass_write_index: Some(2 * (i as u32 - 1) + 1),
            });
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("vertiformer timed"),
                timestamp_writes,
            });
            for d in &self.dispatches[w[0]..w[1]] {
                pass.set_pipeline(&d.pipeline);
                pass.set_bind_group(0, &d.bind, &[d.offset]);
                pass.dispatch_workgroups(d.groups[0], d.groups[1], d.groups[2]);
            }
        }
        encoder.resolve_query_set(&set, 0..queries, &resolve, 0);
        encoder.copy_buffer_to_buffer(&resolve, 0, &read, 0, 8 * u64::from(queries));
        Ok(Some(Timestamps { read, segments: n }))
    }

    /// Records everything into a fresh encoder, submits it and waits for the device.
    pub fn submit_and_wait(self) -> Result<()> {
        let gpu = self.gpu;
        let mut encoder = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("vertiformer"),
            });
        self.finish(&mut encoder);
        gpu.submit("the recorded dispatches", encoder)?;
        gpu.wait()
    }
}

/// Workgroups for `count` one-dimensional groups folded onto a 2D grid (each dimension at most
/// 65535, the WebGPU default limit): `[x, y, 1]`, with `x` passed to the kernel as `grid_x`.
pub(crate) fn grid(count: u32) -> [u32; 3] {
    const MAX: u32 = 65535;
    if count <= MAX {
        [count, 1, 1]
    } else {
        [MAX, count.div_ceil(MAX), 1]
    }
}

/// The class a kernel's entry point belongs to in per-kernel timings: `gemm`, `attention`,
/// `norm`, `copy` (rows moved between buffers), `patch` (patch cutting), `mppi` (the resident
/// planner's futures, integration, cost and update), or `other` for an entry point this list
/// does not know (a test checks that every shader's entry points are known).
pub fn class_of(entry: &str) -> &'static str {
    match entry {
        "gemm_tiled" | "gemm_large" | "gemm_few_rows" | "gemm_few_cols" | "gemm_direct"
        | "gemm_coop" => "gemm",
        "attention" | "attention_shared" | "attention_subgroup" => "attention",
        "norm" | "norm_rows" => "norm",
        "copy_rows" => "copy",
        "cut_patches" => "patch",
        "futures" | "integrate" | "slide" | "cost" | "clearance" | "weights" | "update" => "mppi",
        _ => "other",
    }
}

/// Invocations per workgroup of the one-item-per-invocation kernels (`WG` in their shaders:
/// attention, embed, `norm_rows`, patch and the MPPI kernels).
pub(crate) const WG: u32 = 64;

/// Values in a buffer of f32.
pub(crate) fn values(b: &wgpu::Buffer) -> usize {
    b.size() as usize / 4
}

/// `v` as a u32 for a uniform of `kernel`.
pub(crate) fn u32_of(kernel: &str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| backend_error(format!("{kernel}: {v} exceeds 32 bits")))
}

/// Workgroups of [`WG`] invocations for `items` invocations of `kernel`, on [`grid`].
pub(crate) fn groups_for(kernel: &str, items: usize) -> Result<[u32; 3]> {
    Ok(grid(u32_of(kernel, items)?.div_ceil(WG)))
}
