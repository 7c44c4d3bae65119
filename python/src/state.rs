//! Poses and `RobotState`: what a planner plans from (the pose and the history window of the
//! last `T` steps: patches cut at the poses, the actions driven, the pose deltas), in physical
//! units as the library's `RobotState` holds them.

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use vertiformer::planner::{HistoryWindow, RobotState};
use vertiformer::world::{DeltaFrame, ElevationMap, PatchSpec, Pose, cut_patch};

use crate::arrays::{Dim, array, len, rows, slice, view};
use crate::errors::{IntoPy, bad};
use crate::terrain::PyMap;

/// Argument `name` as a pose: six numbers `(x, y, z, roll, pitch, yaw)` (m, rad), or three
/// `(x, y, yaw)` placed at rest on `map` (level, at the terrain's height).
pub fn pose_arg(name: &str, obj: &Bound<'_, PyAny>, map: &ElevationMap) -> PyResult<Pose> {
    let v: Vec<f32> = obj.extract().map_err(|_| {
        bad(
            name,
            "expected 6 numbers (x, y, z, roll, pitch, yaw) or 3 (x, y, yaw)",
        )
    })?;
    let pose = match v[..] {
        [x, y, z, roll, pitch, yaw] => Pose {
            x,
            y,
            z,
            roll,
            pitch,
            yaw,
        },
        [x, y, yaw] => Pose::planar(x, y, map.height_at(x, y, 0.0), yaw),
        _ => {
            return Err(bad(
                name,
                format!(
                    "{} numbers, expected 6 (x, y, z, roll, pitch, yaw) or 3 (x, y, yaw)",
                    v.len()
                ),
            ));
        }
    };
    if !pose.is_finite() {
        return Err(bad(name, format!("{v:?} is not finite")));
    }
    Ok(pose)
}

/// The robot standing still at `pose` on `map` for a history of `t` steps of `s × s` patches.
pub fn at_rest(map: &ElevationMap, pose: Pose, (t, s): (usize, usize)) -> PyResult<PyState> {
    if t == 0 {
        return Err(bad("history_len", "must be at least 1"));
    }
    let patch = cut_patch(map, &pose, &PatchSpec::new(s)).py()?;
    Ok(PyState {
        inner: RobotState {
            pose,
            history: HistoryWindow::at_rest(t, &patch),
        },
    })
}

/// A point `(x, y)` argument, checked finite and on `map`.
pub fn point_arg(name: &str, p: (f32, f32), map: &ElevationMap) -> PyResult<[f32; 2]> {
    if !(p.0.is_finite() && p.1.is_finite()) {
        return Err(bad(name, format!("{p:?} is not finite")));
    }
    map.check_contains(name, p.0, p.1).py()?;
    Ok([p.0, p.1])
}

/// Where the robot is and the last `T` steps that led there (oldest first): slot `t` holds the
/// patch cut at pose `t`, the action that drove pose `t − 1` to pose `t`, and the body-frame
/// delta between them (m, rad; patches as cut, SPEC §6).
#[pyclass(name = "RobotState", module = "vertiformer", frozen)]
#[derive(Clone)]
pub struct PyState {
    /// The library's state.
    pub inner: RobotState,
}

#[pymethods]
impl PyState {
    /// A state from its parts: `pose` (6 numbers), `patches [T, S, S]`, `actions [T, 2]`,
    /// `deltas [T, 6]` (float32).
    #[new]
    fn new(
        pose: &Bound<'_, PyAny>,
        patches: &Bound<'_, PyAny>,
        actions: &Bound<'_, PyAny>,
        deltas: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let p = view(
            "patches",
            patches,
            &[Dim("T", None), Dim("S", None), Dim("S", None)],
        )?;
        let (t, s) = (len(&p, 0), len(&p, 1));
        if len(&p, 2) != s {
            return Err(bad(
                "patches",
                format!("shape ({t}, {s}, {}): patches are square", len(&p, 2)),
            ));
        }
        let a = view("actions", actions, &[Dim("T", Some(t)), Dim("2", Some(2))])?;
        let d = view("deltas", deltas, &[Dim("T", Some(t)), Dim("6", Some(6))])?;
        let v: Vec<f32> = pose
            .extract()
            .map_err(|_| bad("pose", "expected 6 numbers (x, y, z, roll, pitch, yaw)"))?;
        let pose: [f32; 6] = v
            .try_into()
            .map_err(|v: Vec<f32>| bad("pose", format!("{} numbers, expected 6", v.len())))?;
        let history = HistoryWindow {
            len: t,
            patch_size: s,
            patches: slice("patches", &p)?.to_vec(),
            actions: slice("actions", &a)?
                .chunks_exact(2)
                .map(|c| [c[0], c[1]])
                .collect(),
            deltas: slice("deltas", &d)?
                .chunks_exact(6)
                .map(|c| std::array::from_fn(|i| c[i]))
                .collect(),
        };
        let inner = RobotState {
            pose: Pose::from_array(pose),
            history,
        };
        if !inner.pose.is_finite() {
            return Err(bad("pose", format!("{pose:?} is not finite")));
        }
        inner.history.validate().py()?;
        Ok(PyState { inner })
    }

    /// The robot standing still at `pose` (6 numbers, or `(x, y, yaw)` on the ground) for a
    /// whole history of `history_len` steps of `patch_size`² patches (the model's `T` and `S`:
    /// `engine.config`), the state a planner starts from when nothing earlier is known.
    #[staticmethod]
    #[pyo3(signature = (map, pose, history_len = 6, patch_size = 16))]
    fn at_rest(
        map: &PyMap,
        pose: &Bound<'_, PyAny>,
        history_len: usize,
        patch_size: usize,
    ) -> PyResult<Self> {
        at_rest(
            &map.inner,
            pose_arg("pose", pose, &map.inner)?,
            (history_len, patch_size),
        )
    }

    /// The state after `action` `(v, ω)` drove the robot to `pose` (6 numbers): the window
    /// slides by one step, the patch cut at `pose` on `map`, the delta in the body frame.
    fn advanced(&self, map: &PyMap, pose: &Bound<'_, PyAny>, action: (f32, f32)) -> PyResult<Self> {
        let next = pose_arg("pose", pose, &map.inner)?;
        if !(action.0.is_finite() && action.1.is_finite()) {
            return Err(bad("action", format!("{action:?} is not finite")));
        }
        let spec = PatchSpec::new(self.inner.history.patch_size);
        let patch = cut_patch(&map.inner, &next, &spec).py()?;
        Ok(PyState {
            inner: self
                .inner
                .advanced(next, [action.0, action.1], &patch, DeltaFrame::Body),
        })
    }

    /// `[6]`: x, y, z (m), roll, pitch, yaw (rad).
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        array(py, self.inner.pose.to_array().to_vec(), &[6])
    }

    /// `[T, S, S]` patches, oldest first.
    #[getter]
    fn patches<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let h = &self.inner.history;
        array(py, h.patches.clone(), &[h.len, h.patch_size, h.patch_size])
    }

    /// `[T, 2]` actions `(v, ω)`.
    #[getter]
    fn actions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let h = &self.inner.history;
        rows(py, &h.actions, &[h.len, 2])
    }

    /// `[T, 6]` body-frame pose deltas.
    #[getter]
    fn deltas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let h = &self.inner.history;
        rows(py, &h.deltas, &[h.len, 6])
    }

    fn __repr__(&self) -> String {
        let p = self.inner.pose;
        format!(
            "RobotState(pose=({:.3}, {:.3}, {:.3}, {:.3}, {:.3}, {:.3}), T={}, S={})",
            p.x,
            p.y,
            p.z,
            p.roll,
            p.pitch,
            p.yaw,
            self.inner.history.len,
            self.inner.history.patch_size
        )
    }
}
