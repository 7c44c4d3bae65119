//! The library's errors as Python exceptions, with the CLI's messages: a bad argument
//! (`Error::Input`, a NaN in an input, a point off the map or on an untraversable cell) is a
//! `ValueError`; everything else is a `VertiformerError` or one of its subclasses
//! (`CheckpointError`: a file that is not a usable checkpoint; `BackendError`: a backend that
//! cannot run here; `PlanningError`: a model or planner that found no usable answer).

use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use vertiformer::Error;

pyo3::create_exception!(
    vertiformer,
    VertiformerError,
    PyException,
    "An error of the vertiformer library that is not a bad argument."
);
pyo3::create_exception!(
    vertiformer,
    CheckpointError,
    VertiformerError,
    "A file that is not a usable checkpoint or input file: format, tensor names, shapes, dtypes, metadata."
);
pyo3::create_exception!(
    vertiformer,
    BackendError,
    VertiformerError,
    "The requested backend cannot run here (no adapter, a missing feature, device limits)."
);
pyo3::create_exception!(
    vertiformer,
    PlanningError,
    VertiformerError,
    "The model or the planner found no usable answer (non-finite outputs, no finite cost, no path)."
);

/// The Python exception for `e`, its message the one the CLI prints after `error: `.
pub fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::Input { .. }
        | Error::NonFinite { .. }
        | Error::OffMap { .. }
        | Error::Untraversable { .. } => PyValueError::new_err(msg),
        Error::Format { .. }
        | Error::MissingTensor { .. }
        | Error::Shape { .. }
        | Error::Dtype { .. }
        | Error::TiedMismatch { .. }
        | Error::Config { .. }
        | Error::NonFiniteWeight { .. } => CheckpointError::new_err(msg),
        Error::Backend { .. } => BackendError::new_err(msg),
        Error::NonFiniteOutput { .. } | Error::NoFiniteCost { .. } | Error::Unreachable { .. } => {
            PlanningError::new_err(msg)
        }
        // `Error::Io`, and whatever a later library version adds.
        _ => VertiformerError::new_err(msg),
    }
}

/// A library result as a Python one.
pub trait IntoPy<T> {
    /// `Err(e)` becomes the exception [`to_py`] picks.
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for vertiformer::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

/// A `ValueError` naming the argument: `` `name`: reason ``, the library's `Error::Input`
/// wording.
pub fn bad(name: &str, reason: impl std::fmt::Display) -> PyErr {
    to_py(Error::input(name, reason.to_string()))
}

/// Registers the exception classes on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("VertiformerError", py.get_type::<VertiformerError>())?;
    m.add("CheckpointError", py.get_type::<CheckpointError>())?;
    m.add("BackendError", py.get_type::<BackendError>())?;
    m.add("PlanningError", py.get_type::<PlanningError>())?;
    Ok(())
}
