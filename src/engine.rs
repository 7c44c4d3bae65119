//! The engine facade: one API over the backends. A planner needs nothing else: load weights,
//! pick a backend, encode histories, decode candidates.

use std::path::Path;
use std::sync::Arc;

pub use crate::backend::Backend;
use crate::cpu::{self, CpuModel};
use crate::error::{Error, Result};
#[cfg(feature = "gpu")]
use crate::gpu::{Gpu, GpuContext, GpuModel};
use crate::model::io::{Futures, History, Prediction};
use crate::model::weights::{LoadOptions, Weights};
use crate::model::{ModelConfig, Precision};

/// Candidates per GPU submission unless the caller says otherwise (an MPPI cycle's 1000
/// samples fit in one); larger batches run in slices.
pub const DEFAULT_MAX_BATCH: usize = 1024;

/// Encoder output of a batch of histories, held by the backend that made it (on the device
/// for the GPU).
#[derive(Debug)]
pub struct Context {
    inner: ContextInner,
}

#[derive(Debug)]
enum ContextInner {
    Cpu(cpu::Context),
    #[cfg(feature = "gpu")]
    Gpu(GpuContext),
}

impl Context {
    /// Number of candidates the context was encoded for (1 means: broadcast to any batch).
    pub fn batch(&self) -> usize {
        match &self.inner {
            ContextInner::Cpu(c) => c.batch(),
            #[cfg(feature = "gpu")]
            ContextInner::Gpu(c) => c.batch(),
        }
    }
}

#[derive(Debug)]
enum Model {
    Cpu(CpuModel),
    #[cfg(feature = "gpu")]
    Gpu(Box<GpuModel>),
}

#[cfg(feature = "gpu")]
impl Model {
    /// The GPU model for [`Backend::Gpu`]: on the adapter [`Gpu::new`] picks, software ones
    /// included.
    fn gpu(weights: &Arc<Weights>, max_batch: usize, precision: Precision) -> Result<Model> {
        Model::on(weights, Arc::new(Gpu::new()?), max_batch, precision)
    }

    /// The GPU model on an opened device, in `precision` ([`GpuModel::with_precision`]).
    fn on(
        weights: &Arc<Weights>,
        gpu: Arc<Gpu>,
        max_batch: usize,
        precision: Precision,
    ) -> Result<Model> {
        let model = GpuModel::with_precision(weights.clone(), gpu, max_batch, precision)?;
        Ok(Model::Gpu(Box::new(model)))
    }

    /// The GPU model for [`Backend::Auto`]: on a hardware adapter only, or why not.
    fn hardware_gpu(weights: &Arc<Weights>, max_batch: usize) -> Result<Model, String> {
        Model::if_hardware(weights, Gpu::new(), max_batch)
    }

    /// The GPU model on `gpu` (the outcome of opening a device) if it is a hardware adapter,
    /// or why not.
    fn if_hardware(
        weights: &Arc<Weights>,
        gpu: Result<Gpu>,
        max_batch: usize,
    ) -> Result<Model, String> {
        let gpu = gpu.map_err(|e| e.to_string())?;
        if gpu.is_cpu() {
            return Err(format!(
                "the only GPU adapter is {}, a software one; the CPU path is faster \
                 (--backend gpu uses it anyway)",
                gpu.describe()
            ));
        }
        Model::on(weights, Arc::new(gpu), max_batch, Precision::F32).map_err(|e| e.to_string())
    }
}

#[cfg(not(feature = "gpu"))]
impl Model {
    /// [`Backend::Gpu`] in a build without the GPU backend: an error naming the feature.
    fn gpu(_: &Arc<Weights>, _: usize, _: Precision) -> Result<Model> {
        Err(without_gpu_feature("the GPU backend"))
    }

    /// [`Backend::Auto`] in a build without the GPU backend: why the CPU runs.
    fn hardware_gpu(_: &Arc<Weights>, _: usize) -> Result<Model, String> {
        Err("vertiformer was built without the `gpu` feature".into())
    }
}

/// The error for asking a build without the `gpu` feature for `what` (the GPU backend, the
/// GPU-resident MPPI cycle).
#[cfg(not(feature = "gpu"))]
pub(crate) fn without_gpu_feature(what: &str) -> Error {
    Error::Backend {
        backend: Backend::Gpu,
        reason: format!("{what} needs the `gpu` feature, and vertiformer was built without it"),
    }
}

/// A loaded model on a chosen backend.
#[derive(Debug)]
pub struct Engine {
    weights: Arc<Weights>,
    model: Model,
    note: Option<String>,
}

impl Engine {
    /// Loads a checkpoint and prepares the backend.
    pub fn load(path: &Path, opts: LoadOptions, backend: Backend) -> Result<Engine> {
        let (weights, _report) = Weights::load(path, opts)?;
        Engine::new(Arc::new(weights), backend)
    }

    /// An engine over already loaded weights (GPU: [`DEFAULT_MAX_BATCH`] per submission).
    pub fn new(weights: Arc<Weights>, backend: Backend) -> Result<Engine> {
        Engine::with_max_batch(weights, backend, DEFAULT_MAX_BATCH)
    }

    /// An engine whose GPU buffers hold `max_batch` candidates per submission.
    pub fn with_max_batch(
        weights: Arc<Weights>,
        backend: Backend,
        max_batch: usize,
    ) -> Result<Engine> {
        match backend {
            Backend::Cpu => Ok(Engine::cpu(weights, None)),
            Backend::Gpu => Ok(Engine {
                model: Model::gpu(&weights, max_batch, Precision::F32)?,
                weights,
                note: None,
            }),
            Backend::Auto => Ok(Engine::auto(
                Model::hardware_gpu(&weights, max_batch),
                weights,
            )),
        }
    }

    /// An engine on the CPU, with a note.
    fn cpu(weights: Arc<Weights>, note: Option<String>) -> Engine {
        Engine {
            model: Model::Cpu(CpuModel::new(weights.clone())),
            weights,
            note,
        }
    }

    /// The engine [`Backend::Auto`] makes of the GPU model it was offered, or of why none.
    fn auto(gpu: Result<Model, String>, weights: Arc<Weights>) -> Engine {
        match gpu {
            Ok(model) => Engine {
                weights,
                model,
                note: None,
            },
            Err(why) => Engine::cpu(weights, Some(format!("auto backend uses the CPU: {why}"))),
        }
    }

    /// An engine on a device opened by the caller (its adapter, style and class as
    /// [`crate::gpu::GpuOptions`] set them), `max_batch` candidates per submission.
    #[cfg(feature = "gpu")]
    pub fn on_gpu(weights: Arc<Weights>, gpu: Arc<Gpu>, max_batch: usize) -> Result<Engine> {
        Ok(Engine {
            model: Model::on(&weights, gpu, max_batch, Precision::F32)?,
            weights,
            note: None,
        })
    }

    /// What [`Backend::Auto`] makes of `gpu`, the outcome of opening a device: the GPU where
    /// it is a hardware adapter (and the model fits it), else the CPU with a note saying why.
    /// [`Engine::new`] with `Auto` is this over [`Gpu::new`].
    #[cfg(feature = "gpu")]
    pub fn auto_with(weights: Arc<Weights>, gpu: Result<Gpu>, max_batch: usize) -> Engine {
        Engine::auto(Model::if_hardware(&weights, gpu, max_batch), weights)
    }

    /// An engine whose products run in `precision`. bf16 is a CPU precision: it needs the CPU
    /// backend (`auto` then means the CPU) and a CPU with AVX512-BF16; f16 weights are a GPU
    /// precision (`auto` then means the GPU) and need an adapter with `shader-f16`.
    pub fn with_precision(
        weights: Arc<Weights>,
        backend: Backend,
        precision: Precision,
    ) -> Result<Engine> {
        match precision {
            Precision::F32 => return Engine::new(weights, backend),
            Precision::F16 => return Engine::f16(weights, backend),
            Precision::Bf16 => {}
        }
        let note = match backend {
            Backend::Gpu => {
                return Err(Error::input(
                    "--precision",
                    format!("{precision} runs on the CPU backend only; the GPU runs f32 or f16"),
                ));
            }
            Backend::Auto => Some(format!("{precision} runs on the CPU backend")),
            Backend::Cpu => None,
        };
        let model = Model::Cpu(CpuModel::with_precision(weights.clone(), precision)?);
        Ok(Engine {
            weights,
            model,
            note,
        })
    }

    /// f16 weights: a GPU precision (`auto` then means the GPU, whatever the adapter).
    fn f16(weights: Arc<Weights>, backend: Backend) -> Result<Engine> {
        if backend == Backend::Cpu {
            return Err(Error::input(
                "--precision",
                "f16 runs on the GPU backend (--backend gpu); the CPU runs f32 or bf16",
            ));
        }
        Ok(Engine {
            model: Model::gpu(&weights, DEFAULT_MAX_BATCH, Precision::F16)?,
            weights,
            note: (backend == Backend::Auto).then(|| "f16 runs on the GPU backend".into()),
        })
    }

    /// The GPU model when this engine runs on the GPU (for the resident planning cycle,
    /// [`crate::planner::resident::GpuPlanner`]).
    #[cfg(feature = "gpu")]
    pub(crate) fn gpu_model(&self) -> Option<&GpuModel> {
        match &self.model {
            Model::Gpu(m) => Some(m),
            Model::Cpu(_) => None,
        }
    }

    /// The model's configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.weights.config
    }

    /// The weights.
    pub fn weights(&self) -> &Arc<Weights> {
        &self.weights
    }

    /// The backend in use: [`Backend::Cpu`] or [`Backend::Gpu`] (never `Auto`).
    pub fn backend(&self) -> Backend {
        match self.model {
            Model::Cpu(_) => Backend::Cpu,
            #[cfg(feature = "gpu")]
            Model::Gpu(_) => Backend::Gpu,
        }
    }

    /// The GPU kernels' style, on the GPU backend.
    #[cfg(feature = "gpu")]
    pub fn gpu_style(&self) -> Option<crate::gpu::Style> {
        match &self.model {
            Model::Gpu(m) => Some(m.gpu().style()),
            Model::Cpu(_) => None,
        }
    }

    /// A forward on the GPU backend with every dispatch timed ([`GpuModel::profile_forward`]);
    /// `None` on the CPU.
    #[cfg(feature = "gpu")]
    pub fn profile_gpu_forward(
        &self,
        h: &History<'_>,
        f: &Futures<'_>,
    ) -> Result<Option<crate::gpu::ForwardProfile>> {
        match &self.model {
            Model::Gpu(m) => m.profile_forward(h, f).map(Some),
            Model::Cpu(_) => Ok(None),
        }
    }

    /// The GPU adapter's report ([`Gpu::report`]), on the GPU backend.
    #[cfg(feature = "gpu")]
    pub fn gpu_report(&self) -> Option<String> {
        match &self.model {
            Model::Gpu(m) => Some(m.gpu().report()),
            Model::Cpu(_) => None,
        }
    }

    /// The device the forward runs on, in words (on the GPU with the kernels' style).
    pub fn adapter(&self) -> String {
        match &self.model {
            Model::Cpu(_) => format!("CPU, {} threads", rayon::current_num_threads()),
            #[cfg(feature = "gpu")]
            Model::Gpu(m) => m.gpu().describe(),
        }
    }

    /// The arithmetic of the products (f32 on the GPU).
    pub fn precision(&self) -> Precision {
        match &self.model {
            Model::Cpu(m) => m.precision(),
            #[cfg(feature = "gpu")]
            Model::Gpu(m) => m.precision(),
        }
    }

    /// Why the backend differs from the one asked for, if it does.
    pub fn note(&self) -> Option<&str> {
        self.note.as_deref()
    }

    /// Encodes a batch of histories.
    pub fn encode(&self, h: &History<'_>) -> Result<Context> {
        let inner = match &self.model {
            Model::Cpu(m) => ContextInner::Cpu(m.encode(h)?),
            #[cfg(feature = "gpu")]
            Model::Gpu(m) => ContextInner::Gpu(m.encode(h)?),
        };
        Ok(Context { inner })
    }

    /// Decodes `batch` candidates against a context of batch 1 (shared) or `batch`. A
    /// non-finite prediction is an error ([`Error::NonFiniteOutput`]).
    pub fn decode(&self, ctx: &Context, f: &Futures<'_>, batch: usize) -> Result<Prediction> {
        let pred = self.decode_lenient(ctx, f, batch)?;
        pred.check_finite(self.config().pred_len, &futures_of(f))?;
        Ok(pred)
    }

    /// [`Engine::decode`] that lets non-finite predictions through: a planner's rollout marks
    /// such a candidate dead and keeps it out of the other candidates' inputs.
    pub(crate) fn decode_lenient(
        &self,
        ctx: &Context,
        f: &Futures<'_>,
        batch: usize,
    ) -> Result<Prediction> {
        match (&self.model, &ctx.inner) {
            (Model::Cpu(m), ContextInner::Cpu(c)) => m.decode(c, f, batch),
            #[cfg(feature = "gpu")]
            (Model::Gpu(m), ContextInner::Gpu(c)) => m.decode(c, f, batch),
            #[cfg(feature = "gpu")]
            _ => Err(Error::input(
                "context",
                "was encoded by an engine on another backend",
            )),
        }
    }

    /// Encode and decode in one call. A non-finite prediction is an error
    /// ([`Error::NonFiniteOutput`]).
    pub fn forward(&self, h: &History<'_>, f: &Futures<'_>) -> Result<Prediction> {
        let pred = match &self.model {
            Model::Cpu(m) => m.forward(h, f),
            #[cfg(feature = "gpu")]
            Model::Gpu(m) => m.forward(h, f),
        }?;
        let mut inputs = vec![
            ("patches", h.patches),
            ("actions", h.actions),
            ("poses", h.poses),
        ];
        inputs.extend(futures_of(f));
        pred.check_finite(self.config().pred_len, &inputs)?;
        Ok(pred)
    }
}

/// The future tensors that are present, named as in an input file.
fn futures_of<'a>(f: &Futures<'a>) -> Vec<(&'static str, &'a [f32])> {
    [("future_actions", f.actions), ("future_poses", f.poses)]
        .into_iter()
        .filter_map(|(n, v)| v.map(|v| (n, v)))
        .collect()
}
