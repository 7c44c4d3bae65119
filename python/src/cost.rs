//! A Python callable as the planner's cost: `cost(poses, controls) -> costs`, called once per
//! cycle with the whole batch (`poses [K, N, 6]`, `controls [K, N, 2]` float32; `costs [K]`),
//! through the library's batch hook `TrajectoryCost::costs`. The planner releases the GIL for
//! its cycle; the cost takes it back for the one call. An exception in the callable (or a
//! result of the wrong shape) makes every cost of the cycle NaN and is re-raised by `plan`.

use std::sync::Mutex;

use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use vertiformer::planner::{CostContext, TrajectoryCost};
use vertiformer::world::Pose;

use crate::arrays::array;

/// The user's cost and the first failure of a cycle, kept for `plan` to raise.
pub struct PyCost {
    func: Py<PyAny>,
    failure: Mutex<Option<PyErr>>,
}

impl PyCost {
    /// The cost `func` (any callable: checked when called).
    pub fn new(func: Py<PyAny>) -> PyCost {
        PyCost {
            func,
            failure: Mutex::new(None),
        }
    }

    /// The failure of the last evaluation, if any (cleared).
    pub fn take_failure(&self) -> Option<PyErr> {
        self.failure.lock().map(|mut f| f.take()).unwrap_or(None)
    }

    /// Calls the cost on `[K, n]` poses and controls into `out` (`K = out.len()`).
    fn call(
        &self,
        py: Python<'_>,
        poses: &[Pose],
        controls: &[[f32; 2]],
        n: usize,
        out: &mut [f32],
    ) -> PyResult<()> {
        let k = out.len();
        let p: Vec<f32> = poses.iter().flat_map(|p| p.to_array()).collect();
        let u: Vec<f32> = controls.iter().flatten().copied().collect();
        let result = self
            .func
            .bind(py)
            .call1((array(py, p, &[k, n, 6])?, array(py, u, &[k, n, 2])?))?;
        let wrong = |got: String| {
            PyTypeError::new_err(format!(
                "input `cost`: the callable returned {got}, expected a float array of shape \
                 ({k},): one cost per candidate"
            ))
        };
        if let Ok(a) = result.cast::<PyArrayDyn<f32>>() {
            if a.shape() != [k] {
                return Err(wrong(format!("shape {:?}", a.shape())));
            }
            out.copy_from_slice(&a.to_vec()?);
        } else if let Ok(a) = result.cast::<PyArrayDyn<f64>>() {
            if a.shape() != [k] {
                return Err(wrong(format!("shape {:?}", a.shape())));
            }
            for (o, v) in out.iter_mut().zip(a.to_vec()?) {
                *o = v as f32;
            }
        } else {
            let v: Vec<f32> = result.extract().map_err(|_| {
                wrong(format!(
                    "a {}",
                    result
                        .get_type()
                        .name()
                        .map_or("?".into(), |n| n.to_string())
                ))
            })?;
            if v.len() != k {
                return Err(wrong(format!("{} values", v.len())));
            }
            out.copy_from_slice(&v);
        }
        Ok(())
    }
}

impl TrajectoryCost for PyCost {
    fn cost(&self, ctx: &CostContext<'_>, poses: &[Pose], controls: &[[f32; 2]]) -> f32 {
        let mut out = [0.0];
        self.costs(ctx, poses, controls, poses.len(), &mut out);
        out[0]
    }

    fn costs(
        &self,
        _ctx: &CostContext<'_>,
        poses: &[Pose],
        controls: &[[f32; 2]],
        n: usize,
        out: &mut [f32],
    ) {
        if let Err(e) = Python::attach(|py| self.call(py, poses, controls, n, out)) {
            out.fill(f32::NAN);
            if let Ok(mut f) = self.failure.lock() {
                f.get_or_insert(e);
            }
        }
    }
}
