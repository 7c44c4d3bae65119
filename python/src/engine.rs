//! `Engine`: a checkpoint on a backend, with `encode`, `decode` and `forward` over NumPy
//! arrays in the model's units (SPEC §6), the task following from which futures are given as
//! in `vertiformer infer`. The forward runs with the GIL released.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::exceptions::PyUserWarning;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use vertiformer::engine::Context;
use vertiformer::model::TensorFile;
use vertiformer::model::weights::LoadReport;
use vertiformer::{Backend, Engine, Error, Futures, History, LoadOptions, Named, Task, Weights};

use crate::arrays::{Dim, array, len, same_batch, slice, view};
use crate::errors::IntoPy;

/// The bundled checkpoint: the small model trained in the project's simulator
/// (`weights/MODEL_CARD.md`), the one the CLI runs without `--weights`.
const BUNDLED: &[u8] = include_bytes!("../../weights/vertiformer-small.safetensors");

/// A predicted batch: `(pred_poses [B, P, 6], pred_actions [B, P, 2])`.
type Predicted<'py> = (Bound<'py, PyArrayDyn<f32>>, Bound<'py, PyArrayDyn<f32>>);

/// Parses a name the CLI takes (`backend`, `task`, `residency`, ...), the error naming it.
pub fn parse<T>(s: &str) -> PyResult<T>
where
    T: Named + std::str::FromStr,
    Error: From<T::Err>,
{
    s.parse::<T>().map_err(Error::from).py()
}

/// Future `name` if `task` reads it (`want`): an error when it is not given, `None` when the
/// task does not read it (a given one is then ignored, as `infer --task` ignores it).
fn needed<'a, 'py>(
    task: Task,
    want: bool,
    arg: Option<&'a Bound<'py, PyAny>>,
    name: &str,
) -> PyResult<Option<&'a Bound<'py, PyAny>>> {
    match (want, arg) {
        (false, _) => Ok(None),
        (true, Some(a)) => Ok(Some(a)),
        (true, None) => Err(Error::MissingTensor {
            name: format!("{name} (needed by task {})", task.name()),
        })
        .py(),
    }
}

/// The bundled checkpoint on `backend`.
pub fn bundled(py: Python<'_>, backend: &str) -> PyResult<PyEngine> {
    let loaded = py
        .detach(|| {
            let file = TensorFile::from_bytes(BUNDLED.to_vec(), "bundled checkpoint")?;
            Weights::from_file(&file, LoadOptions::default())
        })
        .py()?;
    PyEngine::build(py, loaded, backend)
}

/// A VertiFormer checkpoint loaded on a backend (`cpu`, `gpu`, or `auto`: a hardware GPU if
/// there is one, else the CPU).
#[pyclass(name = "Engine", module = "vertiformer", frozen)]
pub struct PyEngine {
    /// Shared with the planners built over it.
    pub inner: Arc<Engine>,
}

/// A batch of histories encoded by an engine (kept by its backend: on the device for the GPU).
#[pyclass(name = "Context", module = "vertiformer", frozen)]
pub struct PyContext {
    inner: Context,
}

#[pymethods]
impl PyContext {
    /// Histories encoded (1: shared by every candidate a decode asks for).
    #[getter]
    fn batch(&self) -> usize {
        self.inner.batch()
    }
}

impl PyEngine {
    /// An engine over loaded weights, with the load's warnings as Python warnings.
    fn build(
        py: Python<'_>,
        (weights, report): (Weights, LoadReport),
        backend: &str,
    ) -> PyResult<PyEngine> {
        let backend: Backend = parse(backend)?;
        for w in report.warnings() {
            PyErr::warn(
                py,
                &py.get_type::<PyUserWarning>(),
                &std::ffi::CString::new(w)?,
                1,
            )?;
        }
        let engine = py.detach(|| Engine::new(Arc::new(weights), backend)).py()?;
        Ok(PyEngine {
            inner: Arc::new(engine),
        })
    }

    /// Patches, actions and poses checked against the model and each other, and run by `f`.
    fn with_history<R>(
        &self,
        (patches, actions, poses): (&Bound<'_, PyAny>, &Bound<'_, PyAny>, &Bound<'_, PyAny>),
        f: impl FnOnce(History<'_>) -> PyResult<R>,
    ) -> PyResult<R> {
        let c = self.inner.config();
        let (t, s) = (Some(c.history_len), Some(c.patch_size));
        let b = Dim("B", None);
        let p = view(
            "patches",
            patches,
            &[b, Dim("T", t), Dim("S", s), Dim("S", s)],
        )?;
        let a = view("actions", actions, &[b, Dim("T", t), Dim("2", Some(2))])?;
        let d = view("poses", poses, &[b, Dim("T", t), Dim("6", Some(6))])?;
        let batch = len(&p, 0);
        same_batch("actions", len(&a, 0), "patches", batch)?;
        same_batch("poses", len(&d, 0), "patches", batch)?;
        f(History {
            batch,
            patches: slice("patches", &p)?,
            actions: slice("actions", &a)?,
            poses: slice("poses", &d)?,
        })
    }

    /// The futures a task reads, checked: `[B, P, 2]` actions and `[B, P, 6]` poses with one
    /// batch; `task` (default: the one the given futures imply) must find what it reads.
    fn with_futures<R>(
        &self,
        (actions, poses): (Option<&Bound<'_, PyAny>>, Option<&Bound<'_, PyAny>>),
        task: Option<&str>,
        f: impl FnOnce(Futures<'_>, Option<usize>) -> PyResult<R>,
    ) -> PyResult<R> {
        let p = Some(self.inner.config().pred_len);
        let task: Task = match task {
            Some(t) => parse(t)?,
            None => Task::from_presence(actions.is_some(), poses.is_some()),
        };
        let fa = needed(task, task.uses_actions(), actions, "future_actions")?;
        let fp = needed(task, task.uses_poses(), poses, "future_poses")?;
        let b = Dim("B", None);
        let fa = fa
            .map(|a| view("future_actions", a, &[b, Dim("P", p), Dim("2", Some(2))]))
            .transpose()?;
        let fp = fp
            .map(|a| view("future_poses", a, &[b, Dim("P", p), Dim("6", Some(6))]))
            .transpose()?;
        let batch = match (&fa, &fp) {
            (Some(a), Some(d)) => {
                same_batch("future_poses", len(d, 0), "future_actions", len(a, 0))?;
                Some(len(a, 0))
            }
            (Some(a), None) => Some(len(a, 0)),
            (None, Some(d)) => Some(len(d, 0)),
            (None, None) => None,
        };
        let futures = Futures {
            actions: fa
                .as_ref()
                .map(|a| slice("future_actions", a))
                .transpose()?,
            poses: fp.as_ref().map(|d| slice("future_poses", d)).transpose()?,
        };
        f(futures, batch)
    }

    /// `(pred_poses, pred_actions)` of a prediction of `batch` candidates.
    fn predicted<'py>(
        &self,
        py: Python<'py>,
        pred: vertiformer::Prediction,
    ) -> PyResult<Predicted<'py>> {
        let p = self.inner.config().pred_len;
        let b = pred.batch;
        Ok((
            array(py, pred.poses, &[b, p, 6])?,
            array(py, pred.actions, &[b, p, 2])?,
        ))
    }
}

#[pymethods]
impl PyEngine {
    /// Loads a safetensors checkpoint (the reference's tensor names) onto `backend`.
    #[staticmethod]
    #[pyo3(signature = (path, backend = "auto", heads = None))]
    fn load(py: Python<'_>, path: PathBuf, backend: &str, heads: Option<usize>) -> PyResult<Self> {
        let loaded = py
            .detach(|| Weights::load(&path, LoadOptions { heads }))
            .py()?;
        PyEngine::build(py, loaded, backend)
    }

    /// The bundled checkpoint (the small model trained in simulation, `weights/MODEL_CARD.md`).
    #[staticmethod]
    #[pyo3(signature = (backend = "auto"))]
    fn bundled(py: Python<'_>, backend: &str) -> PyResult<Self> {
        bundled(py, backend)
    }

    /// The configuration inferred from the tensor shapes: `d_model`, `nhead`,
    /// `dim_feedforward`, `encoder_layers`, `decoder_layers`, `history_len` (T), `pred_len`
    /// (P), `patch_size` (S).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.inner.config();
        let d = PyDict::new(py);
        for (k, v) in [
            ("d_model", c.d_model),
            ("nhead", c.nhead),
            ("dim_feedforward", c.dim_feedforward),
            ("encoder_layers", c.encoder_layers),
            ("decoder_layers", c.decoder_layers),
            ("history_len", c.history_len),
            ("pred_len", c.pred_len),
            ("patch_size", c.patch_size),
        ] {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    /// The checkpoint's normalisation statistics (`vertiformer.stats`); absent ones are `None`.
    #[getter]
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = &self.inner.weights().stats;
        let d = PyDict::new(py);
        d.set_item("pose_diff_max", s.pose_diff_max.map(|v| v.to_vec()))?;
        d.set_item("action_mean", s.action_mean.map(|v| v.to_vec()))?;
        d.set_item("action_std", s.action_std.map(|v| v.to_vec()))?;
        d.set_item("patch_mean", s.patch_mean)?;
        d.set_item("patch_std", s.patch_std)?;
        Ok(d)
    }

    /// The backend in use: `cpu` or `gpu` (never `auto`).
    #[getter]
    fn backend(&self) -> &'static str {
        self.inner.backend().name()
    }

    /// The device the forward runs on, in words.
    #[getter]
    fn adapter(&self) -> String {
        self.inner.adapter()
    }

    /// Why the backend differs from the one asked for, if it does.
    #[getter]
    fn note(&self) -> Option<String> {
        self.inner.note().map(str::to_string)
    }

    /// Encodes a batch of histories: `patches [B, T, S, S]`, `actions [B, T, 2]`, `poses
    /// [B, T, 6]` (pose deltas), float32, C-contiguous.
    fn encode(
        &self,
        py: Python<'_>,
        patches: &Bound<'_, PyAny>,
        actions: &Bound<'_, PyAny>,
        poses: &Bound<'_, PyAny>,
    ) -> PyResult<PyContext> {
        self.with_history((patches, actions, poses), |h| {
            let inner = py.detach(|| self.inner.encode(&h)).py()?;
            Ok(PyContext { inner })
        })
    }

    /// Decodes candidates against `ctx`: `future_actions [B, P, 2]` (FKD), `future_poses
    /// [B, P, 6]` (IKD), both, or neither (BC: `batch` candidates, default the context's).
    /// Returns `(pred_poses [B, P, 6], pred_actions [B, P, 2])`.
    #[pyo3(signature = (ctx, future_actions = None, future_poses = None, batch = None))]
    fn decode<'py>(
        &self,
        py: Python<'py>,
        ctx: &PyContext,
        future_actions: Option<&Bound<'py, PyAny>>,
        future_poses: Option<&Bound<'py, PyAny>>,
        batch: Option<usize>,
    ) -> PyResult<Predicted<'py>> {
        let pred = self.with_futures((future_actions, future_poses), None, |f, given| {
            let b = match (given, batch) {
                (Some(g), Some(b)) if g != b => {
                    return Err(crate::errors::bad(
                        "batch",
                        format!("{b}, but the futures hold {g} candidates"),
                    ));
                }
                (Some(g), _) => g,
                (None, b) => b.unwrap_or(ctx.inner.batch()),
            };
            py.detach(|| self.inner.decode(&ctx.inner, &f, b)).py()
        })?;
        self.predicted(py, pred)
    }

    /// Encode and decode in one call, as `vertiformer infer` runs it. `task` (`fkd`, `ikd`,
    /// `bc`, `all`) defaults to the one the given futures imply. Returns `(pred_poses
    /// [B, P, 6], pred_actions [B, P, 2])`.
    #[pyo3(signature = (patches, actions, poses, future_actions = None, future_poses = None, task = None))]
    #[allow(clippy::too_many_arguments)]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        patches: &Bound<'py, PyAny>,
        actions: &Bound<'py, PyAny>,
        poses: &Bound<'py, PyAny>,
        future_actions: Option<&Bound<'py, PyAny>>,
        future_poses: Option<&Bound<'py, PyAny>>,
        task: Option<&str>,
    ) -> PyResult<Predicted<'py>> {
        let pred = self.with_history((patches, actions, poses), |h| {
            self.with_futures((future_actions, future_poses), task, |f, given| {
                if let Some(g) = given {
                    same_batch("future_actions/future_poses", g, "patches", h.batch)?;
                }
                py.detach(|| self.inner.forward(&h, &f)).py()
            })
        })?;
        self.predicted(py, pred)
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "Engine(d_model={}, layers={}+{}, T={}, P={}, S={}, backend={}, adapter={:?})",
            c.d_model,
            c.encoder_layers,
            c.decoder_layers,
            c.history_len,
            c.pred_len,
            c.patch_size,
            self.inner.backend().name(),
            self.inner.adapter()
        )
    }
}
