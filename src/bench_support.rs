//! Single-kernel timing for the benches, hidden from the documentation: not part of the API.
//!
//! The kernels are crate-private (each GPU kernel is tested against its CPU twin in its own
//! module), but three benches time one kernel alone, which no public entry point isolates:
//! the CPU GEMM against the `gemm` crate (`benches/gemm.rs`: [`gemm_nt`], [`Mat`] and the
//! exact [`gelu`], in every build), and with feature `gpu` the GPU GEMM's GFLOP/s
//! (`benches/gpu_forward.rs` and `vertiformer bench --gemm`, which `benches/gpu-check/run.sh` runs) and one
//! patch-cutting dispatch against the one-shot cut (`benches/patches.rs`). This module gives
//! them exactly that, set up once and run repeatedly, without exposing the kernel types.

pub use crate::cpu::gelu::gelu;
pub use crate::cpu::gemm::{Mat, gemm_nt};

#[cfg(feature = "gpu")]
use crate::error::Result;
#[cfg(feature = "gpu")]
use crate::gpu::Gpu;
#[cfg(feature = "gpu")]
use crate::gpu::gemm::{Gemm, GemmOperands, GemmShape, pad4};
#[cfg(feature = "gpu")]
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};
#[cfg(feature = "gpu")]
use crate::model::ops::Epilogue;
#[cfg(feature = "gpu")]
use crate::planner::resident::patch::{GpuMap, PatchOperands, PatchShape, Patches};
#[cfg(feature = "gpu")]
use crate::world::{ElevationMap, PatchSpec, Pose};

/// One GEMM `Y = X·Wᵀ + b` of `[M, K]` by `[N, K]` on seeded random inputs in `[-1, 1)`,
/// resident on the device.
#[cfg(feature = "gpu")]
#[derive(Debug)]
pub struct GemmBench<'a> {
    gpu: &'a Gpu,
    kernel: Gemm,
    buffers: [wgpu::Buffer; 4],
    shape: GemmShape,
    cache: BindCache,
    uniforms: Uniforms,
}

#[cfg(feature = "gpu")]
impl<'a> GemmBench<'a> {
    /// Uploads the operands of an `(m, n, k)` product drawn from `seed`, the weights in
    /// `precision` ([`Gpu::half_weights`]: f32, or f16 on an adapter with `shader-f16`), with
    /// the kernel variant that suits the adapter.
    pub fn new(
        gpu: &'a Gpu,
        (m, n, k): (usize, usize, usize),
        seed: u64,
        precision: crate::model::Precision,
    ) -> Result<Self> {
        let half = gpu.half_weights(precision)?;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut random =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
        let x = gpu.upload("x", &random(m * pad4(k)))?;
        let w = random(n * pad4(k));
        let buffers = [
            x,
            if half {
                gpu.upload_f16("w", &w)?
            } else {
                gpu.upload("w", &w)?
            },
            gpu.upload("b", &random(n))?,
            gpu.zeroed("y", m * n)?,
        ];
        Ok(GemmBench {
            gpu,
            kernel: Gemm::with_weights(gpu, gpu.style(), half)?,
            buffers,
            shape: GemmShape::packed(m, n, k, n, 0, Epilogue::Store),
            cache: BindCache::default(),
            uniforms: Uniforms::new(gpu, GemmBench::MAX_PER_SUBMIT)?,
        })
    }

    /// The most products [`GemmBench::run`] records into one submission.
    pub const MAX_PER_SUBMIT: usize = 64;

    /// The kernel variant in use (`Shared` or `Direct`, `Shared, cooperative` where the
    /// products run on cooperative matrices).
    pub fn variant(&self) -> String {
        let coop = if self.kernel.cooperative() {
            ", cooperative"
        } else {
            ""
        };
        format!("{:?}{coop}", self.kernel.variant())
    }

    /// `per_submit` products (at most [`GemmBench::MAX_PER_SUBMIT`]) in one submission, as a
    /// forward chains them, submitted and waited for.
    pub fn run(&mut self, per_submit: usize) -> Result<()> {
        let [x, w, b, y] = &self.buffers;
        let ops = GemmOperands {
            x,
            w,
            bias: Some(b),
            y,
        };
        let mut rec = Recorder::new(self.gpu, &mut self.cache, &mut self.uniforms);
        for _ in 0..per_submit.min(GemmBench::MAX_PER_SUBMIT) {
            self.kernel.record(&mut rec, ops, &self.shape)?;
        }
        rec.submit_and_wait()
    }
}

/// The patches of a batch of poses cut on the device from a map uploaded once.
#[cfg(feature = "gpu")]
#[derive(Debug)]
pub struct PatchBench<'a> {
    gpu: &'a Gpu,
    kernel: Patches,
    map: GpuMap,
    poses: Vec<Pose>,
    spec: PatchSpec,
    pose_buf: wgpu::Buffer,
    out: wgpu::Buffer,
    cache: BindCache,
    uniforms: Uniforms,
}

#[cfg(feature = "gpu")]
impl<'a> PatchBench<'a> {
    /// Uploads `map` and `poses` and allocates the `[B, S, S]` output.
    pub fn new(gpu: &'a Gpu, map: &ElevationMap, poses: &[Pose], spec: PatchSpec) -> Result<Self> {
        Ok(PatchBench {
            gpu,
            kernel: Patches::new(gpu)?,
            map: GpuMap::new(gpu, map)?,
            poses: poses.to_vec(),
            spec,
            pose_buf: gpu.upload("poses", bytemuck::cast_slice(poses))?,
            out: gpu.zeroed("patches", poses.len() * spec.values())?,
            cache: BindCache::default(),
            uniforms: Uniforms::new(gpu, GemmBench::MAX_PER_SUBMIT)?,
        })
    }

    /// The most products [`GemmBench::run`] records into one submission.
    pub const MAX_PER_SUBMIT: usize = 64;

    /// One dispatch into the resident output, submitted and waited for (what the planner's
    /// chain pays per cut).
    pub fn dispatch(&mut self) -> Result<()> {
        let ops = PatchOperands {
            map: &self.map,
            poses: &self.pose_buf,
            out: &self.out,
        };
        let shape = PatchShape::packed(self.poses.len(), self.spec);
        let mut rec = Recorder::new(self.gpu, &mut self.cache, &mut self.uniforms);
        self.kernel.record(&mut rec, ops, &shape)?;
        rec.submit_and_wait()
    }

    /// The one-shot cut: pose upload, dispatch and readback of the patches.
    pub fn one_shot(&self) -> Result<Vec<f32>> {
        self.kernel
            .cut(self.gpu, &self.map, &self.poses, &self.spec)
    }
}
