//! The engine facade: one API over the backends. A planner needs nothing else: load weights,
//! pick a backend, encode histories, decode candidates.

use std::path::Path;
use std::sync::Arc;

use crate::cpu::{self, CpuModel};
use crate::error::{Error, Result};
use crate::model::ModelConfig;
use crate::model::io::{Futures, History, Prediction};
use crate::model::weights::{LoadOptions, LoadReport, Weights};

/// Which implementation runs the forward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// The GPU when an adapter exists, otherwise the CPU (saying why).
    #[default]
    Auto,
    /// The CPU path.
    Cpu,
    /// The WGSL kernels through wgpu.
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

/// Encoder output of a batch of histories, on whichever backend made it.
#[derive(Debug, Clone)]
pub struct Context {
    inner: cpu::Context,
}

impl Context {
    /// Number of candidates the context was encoded for (1 means: broadcast to any batch).
    pub fn batch(&self) -> usize {
        self.inner.batch()
    }

    /// `[B, P, D]` decoder memory, read back to the host.
    pub fn memory(&self) -> Vec<f32> {
        self.inner.memory().to_vec()
    }
}

/// A loaded model on a chosen backend.
#[derive(Debug)]
pub struct Engine {
    weights: Arc<Weights>,
    report: LoadReport,
    cpu: CpuModel,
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

    /// An engine over already loaded weights.
    pub fn new(weights: Arc<Weights>, backend: Backend) -> Result<Engine> {
        let note = match backend {
            Backend::Cpu => None,
            Backend::Auto => {
                Some("auto: this build has no GPU backend yet; using the CPU".to_string())
            }
            Backend::Gpu => {
                return Err(Error::Backend {
                    backend: "gpu".into(),
                    reason: "this build has no GPU backend yet; use --backend cpu".into(),
                });
            }
        };
        Ok(Engine {
            cpu: CpuModel::new(weights.clone()),
            weights,
            report: LoadReport::default(),
            note,
        })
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
        "cpu"
    }

    /// The device the forward runs on, in words.
    pub fn adapter(&self) -> String {
        format!("CPU, {} threads", rayon::current_num_threads())
    }

    /// Why the backend differs from the one asked for, if it does.
    pub fn note(&self) -> Option<&str> {
        self.note.as_deref()
    }

    /// Encodes a batch of histories.
    pub fn encode(&self, h: &History<'_>) -> Result<Context> {
        Ok(Context {
            inner: self.cpu.encode(h)?,
        })
    }

    /// Decodes `batch` candidates against a context of batch 1 (shared) or `batch`.
    pub fn decode(&self, ctx: &Context, f: &Futures<'_>, batch: usize) -> Result<Prediction> {
        self.cpu.decode(&ctx.inner, f, batch)
    }

    /// Encode and decode in one call.
    pub fn forward(&self, h: &History<'_>, f: &Futures<'_>) -> Result<Prediction> {
        self.cpu.forward(h, f)
    }
}
