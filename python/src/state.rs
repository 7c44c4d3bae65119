//! Poses and `RobotState`: what a planner plans from (the pose and the history window of the
//! last `T` steps: patches cut at the poses, the actions driven, the pose deltas), in physical
//! units as the library's `RobotState` holds them.

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use vertiformer::model::Sampling;
use vertiformer::planner::{HistoryWindow, RobotState};
use vertiformer::world::{DeltaFrame, ElevationMap, PatchSpec, Pose, cut_patch};

use crate::arrays::{Dim, array, len, rows, slice, view};
use crate::engine::PyEngine;
use crate::errors::{IntoPy, bad};
use crate::terrain::PyMap;

/// The history window a model reads: `len` steps of patches cut as `patch` says.
#[derive(Debug, Clone, Copy)]
pub struct Window {
    /// Steps `T`.
    pub len: usize,
    /// How each patch is cut (its `size` is `S`).
    pub patch: PatchSpec,
    /// How its steps are taken from a log (`vertiformer.sampling`).
    pub sampling: Sampling,
}

impl Window {
    /// The window `engine`'s checkpoint reads: its `T` and its patch geometry
    /// (`vertiformer.patch`).
    pub fn of(engine: &PyEngine) -> Window {
        let e = &engine.inner;
        Window {
            len: e.config().history_len,
            patch: e.weights().patch,
            sampling: e.weights().sampling,
        }
    }

    /// `history_len` and `patch_size` as given (each checked against `engine`'s where both
    /// are given); without an engine the bundled model's window: 6 steps of 16 × 16 patches
    /// cut centred on the pose ([`PatchSpec::centred`]).
    pub fn from_args(
        history_len: Option<usize>,
        patch_size: Option<usize>,
        engine: Option<&PyEngine>,
    ) -> PyResult<Window> {
        let w = match engine {
            Some(e) => Window::of(e),
            None => Window {
                len: 6,
                patch: PatchSpec::centred(16),
                sampling: Sampling::SNAPSHOT,
            },
        };
        let given = |name: &str, v: Option<usize>, model: usize| match v {
            Some(v) if engine.is_some() && v != model => Err(bad(
                name,
                format!("{v} contradicts the engine's {model} (leave it out to take the engine's)"),
            )),
            Some(0) => Err(bad(name, "must be at least 1")),
            Some(v) => Ok(v),
            None => Ok(model),
        };
        let len = given("history_len", history_len, w.len)?;
        let size = given("patch_size", patch_size, w.patch.size)?;
        Ok(Window {
            len,
            patch: PatchSpec { size, ..w.patch },
            sampling: w.sampling,
        })
    }
}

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

/// The robot standing still at `pose` on `map` with a history window `w`.
pub fn at_rest(map: &ElevationMap, pose: Pose, w: Window) -> PyResult<PyState> {
    if w.len == 0 {
        return Err(bad("history_len", "must be at least 1"));
    }
    let patch = cut_patch(map, &pose, &w.patch).py()?;
    Ok(PyState {
        inner: RobotState {
            pose,
            history: HistoryWindow::at_rest(w.len, &patch),
        },
        patch: w.patch,
        sampling: w.sampling,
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
    /// How its patches are cut (what `advanced` cuts the next one with).
    pub patch: PatchSpec,
    /// How its checkpoint takes steps from a log (`advanced` builds snapshot steps only).
    pub sampling: Sampling,
}

#[pymethods]
impl PyState {
    /// A state from its parts: `pose` (6 numbers), `patches [T, S, S]`, `actions [T, 2]`,
    /// `deltas [T, 6]` (float32), the patches cut as `engine`'s checkpoint cuts them (without
    /// one: centred on the pose, as the bundled model's), which `advanced` goes on with.
    #[new]
    #[pyo3(signature = (pose, patches, actions, deltas, engine = None))]
    fn new(
        pose: &Bound<'_, PyAny>,
        patches: &Bound<'_, PyAny>,
        actions: &Bound<'_, PyAny>,
        deltas: &Bound<'_, PyAny>,
        engine: Option<PyRef<'_, PyEngine>>,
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
            commands: slice("actions", &a)?
                .chunks_exact(2)
                .map(|c| [c[0], c[1]])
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
        let w = Window::from_args(Some(t), Some(s), engine.as_deref())?;
        Ok(PyState {
            inner,
            patch: w.patch,
            sampling: w.sampling,
        })
    }

    /// The robot standing still at `pose` (6 numbers, or `(x, y, yaw)` on the ground) for a
    /// whole history window, the state a planner starts from when nothing earlier is known:
    /// `engine`'s (its `T`, `S` and patch geometry), else `history_len` steps (default 6) of
    /// `patch_size`² patches (default 16) cut centred on the pose, the bundled model's.
    #[staticmethod]
    #[pyo3(signature = (map, pose, history_len = None, patch_size = None, engine = None))]
    fn at_rest(
        map: &PyMap,
        pose: &Bound<'_, PyAny>,
        history_len: Option<usize>,
        patch_size: Option<usize>,
        engine: Option<PyRef<'_, PyEngine>>,
    ) -> PyResult<Self> {
        let w = Window::from_args(history_len, patch_size, engine.as_deref())?;
        at_rest(&map.inner, pose_arg("pose", pose, &map.inner)?, w)
    }

    /// The state after `action` `(v, ω)` drove the robot to `pose` (6 numbers): the window
    /// slides by one step, the patch cut at `pose` on `map`, the delta in the body frame.
    fn advanced(&self, map: &PyMap, pose: &Bound<'_, PyAny>, action: (f32, f32)) -> PyResult<Self> {
        let next = pose_arg("pose", pose, &map.inner)?;
        if !self.sampling.is_snapshot() {
            return Err(bad(
                "engine",
                format!(
                    "its checkpoint averages each step over {} log samples \
                     (vertiformer.sampling {}): one pose per step cannot build that history; \
                     drive it through Simulator, which logs at its rate",
                    self.sampling.average,
                    self.sampling.to_metadata()
                ),
            ));
        }
        if !(action.0.is_finite() && action.1.is_finite()) {
            return Err(bad("action", format!("{action:?} is not finite")));
        }
        let patch = cut_patch(&map.inner, &next, &self.patch).py()?;
        Ok(PyState {
            inner: self
                .inner
                .advanced(next, [action.0, action.1], &patch, DeltaFrame::Body),
            patch: self.patch,
            sampling: self.sampling,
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
