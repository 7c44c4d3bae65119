//! NumPy arguments in and out. An array argument must be a float32, C-contiguous `ndarray` of
//! the documented shape; anything else is an error that names the argument and says what was
//! expected (the same `` input `name`: `` wording as the library's). A checked argument is
//! read in place, without a copy. Results are handed to NumPy without a copy either: the Rust
//! vector becomes the array's buffer.

use numpy::{
    PyArray1, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;

use crate::errors::bad;

/// One axis of an expected shape: its name in messages and its size (`None`: any size, the
/// same for every argument that names it, such as the batch `B`).
#[derive(Debug, Clone, Copy)]
pub struct Dim(pub &'static str, pub Option<usize>);

/// The shape `dims` in words: `(B, T=6, S=16, S=16)`.
fn describe(dims: &[Dim]) -> String {
    let axes: Vec<String> = dims
        .iter()
        .map(|Dim(n, s)| match s {
            Some(s) => format!("{n}={s}"),
            None => n.to_string(),
        })
        .collect();
    format!("({})", axes.join(", "))
}

/// Argument `name` as a read-only float32 array of shape `dims`, or the error naming it: not
/// an `ndarray` (`TypeError`), another dtype, another shape, not C-contiguous (`ValueError`).
/// Axes of `dims` without a size take any size; the caller compares them across arguments.
pub fn view<'py>(
    name: &str,
    obj: &Bound<'py, PyAny>,
    dims: &[Dim],
) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let Ok(untyped) = obj.cast::<PyUntypedArray>() else {
        let ty = obj.get_type().name()?;
        return Err(PyTypeError::new_err(format!(
            "input `{name}`: expected a numpy float32 array of shape {}, got {ty}",
            describe(dims)
        )));
    };
    let dtype = untyped.dtype();
    if !dtype.is_equiv_to(&numpy::dtype::<f32>(obj.py())) {
        return Err(bad(
            name,
            format!("dtype {dtype}, expected float32 (convert with `.astype(np.float32)`)"),
        ));
    }
    let shape = untyped.shape();
    let fits = shape.len() == dims.len()
        && shape
            .iter()
            .zip(dims)
            .all(|(n, Dim(_, want))| want.is_none_or(|w| w == *n));
    if !fits {
        return Err(bad(
            name,
            format!("shape {shape:?}, expected {}", describe(dims)),
        ));
    }
    if !untyped.is_c_contiguous() {
        return Err(bad(
            name,
            format!(
                "is not C-contiguous (a transposed or strided view?): pass \
                 `np.ascontiguousarray({name})`"
            ),
        ));
    }
    let typed = obj.cast::<PyArrayDyn<f32>>().map_err(PyErr::from)?;
    typed
        .try_readonly()
        .map_err(|e| bad(name, format!("cannot be read: {e}")))
}

/// The flat values of a checked view (C-contiguous, so always a slice).
pub fn slice<'a>(name: &str, v: &'a PyReadonlyArrayDyn<'_, f32>) -> PyResult<&'a [f32]> {
    v.as_slice().map_err(|e| bad(name, e))
}

/// The size of axis `axis` of a checked view.
pub fn len(v: &PyReadonlyArrayDyn<'_, f32>, axis: usize) -> usize {
    v.shape()[axis]
}

/// Errors unless argument `name`'s batch `got` equals `want`, the batch of `of`.
pub fn same_batch(name: &str, got: usize, of: &str, want: usize) -> PyResult<()> {
    if got == want {
        return Ok(());
    }
    Err(bad(
        name,
        format!("batch {got}, but `{of}` has batch {want}: every input holds the same candidates"),
    ))
}

/// `values` as a NumPy array of `shape` (the vector becomes its buffer).
pub fn array<'py>(
    py: Python<'py>,
    values: Vec<f32>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    PyArray1::from_vec(py, values).reshape(shape.to_vec())
}

/// Fixed-width rows (`[f32; W]`: controls, poses) as one `[rows, W]`-shaped array.
pub fn rows<'py, const W: usize>(
    py: Python<'py>,
    rows: &[[f32; W]],
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    array(py, rows.iter().flatten().copied().collect(), shape)
}
