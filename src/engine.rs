//! The engine facade: one API over the backends. A planner needs nothing else: load weights,
//! pick a backend, encode histories, decode candidates.

use std::path::Path;
use std::sync::Arc;

use crate::cpu::{self, CpuModel};
use crate::error::{Error, Result};
use crate::gpu::{Gpu, GpuContext, GpuModel};
use crate::model::ModelConfig;
use crate::model::io::{Futures, History, Prediction};
use crate::model::weights::{LoadOptions, LoadReport, Weights};

/// Candidates per GPU submission unless the caller says otherwise (an MPPI cycle's 1000
/// samples fit in one); larger batches run in slices.
pub const DEFAULT_MAX_BATCH: usize = 1024;

/// Which implementation runs the forward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// A hardware GPU adapter when one exists, otherwise the CPU path (saying why). A software
    /// adapter such as lavapipe is not taken: the CPU path is faster than emulated Vulkan.
    #[default]
    Auto,
    /// The CPU path.
    Cpu,
    /// The WGSL kernels through wgpu, on the adapter `VERTIFORMER_ADAPTER` names or the most
    /// capable one (software adapters included).
    Gpu,
}

impl std::str::FromStr for Backend {
    type Err = Error;
    fn from_str(s: &str) -> Result<Backend> {
        match s {
            "auto" => Ok(Backend::Auto),
            "cpu" => Ok(Backend::Cpu),
            "gpu" => Ok(Backend::Gpu),
            other => Err(Error::input(
                "backend",
                format!("`{other}` is not one of auto, cpu, gpu"),
            )),
        }
    }
}

/// Encoder output of a batch of histories, held by the backend that made it (on the device
/// for the GPU).
#[derive(Debug)]
pub struct Context {
    inner: ContextInner,
}

#[derive(Debug)]
enum ContextInner {
    Cpu(cpu::Context),
    Gpu(GpuContext),
}

impl Context {
    /// Number of candidates the context was encoded for (1 means: broadcast to any batch).
    pub fn batch(&self) -> usize {
        match &self.inner {
            ContextInner::Cpu(c) => c.batch(),
            ContextInner::Gpu(c) => c.batch(),
        }
    }
}

#[derive(Debug)]
enum Model {
    Cpu(CpuModel),
    Gpu(Box<GpuModel>),
}

/// A loaded model on a chosen backend.
#[derive(Debug)]
pub struct Engine {
    weights: Arc<Weights>,
    report: LoadReport,
    model: Model,
    note: Option<String>,
}

impl Engine {
    /// Loads a checkpoint and prepares the backend.
    pub fn load(path: &Path, opts: LoadOptions, backend: Backend) -> Result<Engine> {
        let (weights, report) = Weights::load(path, opts)?;
        let mut engine = Engine::new(Arc::new(weights), backend)?;
        engine.report = report;
        Ok(engine)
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
        let gpu_model = |gpu: Gpu| GpuModel::new(weights.clone(), Arc::new(gpu), max_batch);
        let (model, note) = match backend {
            Backend::Cpu => (Model::Cpu(CpuModel::new(weights.clone())), None),
            Backend::Gpu => (Model::Gpu(Box::new(gpu_model(Gpu::new()?)?)), None),
            Backend::Auto => {
                let why = match Gpu::new() {
                    Ok(gpu) if gpu.is_cpu() => Err(format!(
                        "the only GPU adapter is {}, a software one; the CPU path is faster \
                         (--backend gpu uses it anyway)",
                        gpu.describe()
                    )),
                    Ok(gpu) => gpu_model(gpu).map_err(|e| e.to_string()),
                    Err(e) => Err(e.to_string()),
                };
                match why {
                    Ok(m) => (Model::Gpu(Box::new(m)), None),
                    Err(why) => (
                        Model::Cpu(CpuModel::new(weights.clone())),
                        Some(format!("auto backend uses the CPU: {why}")),
                    ),
                }
            }
        };
        Ok(Engine {
            weights,
            report: LoadReport::default(),
            model,
            note,
        })
    }

    /// The GPU model when this engine runs on the GPU (for the resident planning cycle,
    /// [`crate::planner::resident::GpuPlanner`]).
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

    /// What the loader did with each tensor of the checkpoint.
    pub fn load_report(&self) -> &LoadReport {
        &self.report
    }

    /// Name of the backend in use (`cpu` or `gpu`).
    pub fn backend_name(&self) -> &'static str {
        match self.model {
            Model::Cpu(_) => "cpu",
            Model::Gpu(_) => "gpu",
        }
    }

    /// The device the forward runs on, in words.
    pub fn adapter(&self) -> String {
        match &self.model {
            Model::Cpu(_) => format!("CPU, {} threads", rayon::current_num_threads()),
            Model::Gpu(m) => m.gpu().describe(),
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
            (Model::Gpu(m), ContextInner::Gpu(c)) => m.decode(c, f, batch),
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
