//! `Planner`: one MPPI planner over VertiFormer (on the host around the engine, or the
//! GPU-resident cycle) or over the analytic unicycle (`Kinematic`), with the built-in cost or
//! a Python one; `plan(state)` runs one cycle with the GIL released and returns a `Plan`.

use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::exceptions::{PyTypeError, PyUserWarning};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use vertiformer::planner::{
    Cost, EngineRollout, Kinematic, MppiParams, Plan, Planner, Problem, Residency,
};
use vertiformer::sim::Vehicle;
use vertiformer::world::{DeltaFrame, MODEL_STEP};
use vertiformer::{Backend, Named};

use crate::arrays::{Dim, array, rows, slice, view};
use crate::cost::PyCost;
use crate::engine::{PyEngine, parse};
use crate::errors::{IntoPy, bad};
use crate::params;
use crate::state::{PyState, Window, at_rest, point_arg, pose_arg};
use crate::terrain::PyMap;

/// The analytic unicycle (`v`, `ω` commands, glued to the terrain): level, or with
/// `terrain_attitude` the roll and pitch of the plane under `vehicle`'s wheels (the
/// geometry-only baseline).
#[pyclass(name = "Kinematic", module = "vertiformer", frozen)]
pub struct PyKinematic {
    inner: Kinematic,
}

#[pymethods]
impl PyKinematic {
    /// A unicycle stepping `dt` seconds per control (default the model's 1/3 s).
    #[new]
    #[pyo3(signature = (dt = MODEL_STEP, terrain_attitude = false, vehicle = "crawler"))]
    fn new(dt: f32, terrain_attitude: bool, vehicle: &str) -> PyResult<Self> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(bad("dt", format!("{dt} s is not positive")));
        }
        let v: Vehicle = parse(vehicle)?;
        Ok(PyKinematic {
            inner: Kinematic {
                dt,
                terrain_attitude: terrain_attitude.then(|| v.params().body()),
            },
        })
    }
}

/// The executor a planner runs on, as concrete types (the boxed `Cycle` is not `Send`, and
/// the GIL is released around a cycle on another thread's behalf).
enum Inner {
    /// VertiFormer on the host around the engine (either backend).
    Host(Box<Planner<EngineRollout>>),
    /// The whole cycle resident on the GPU.
    #[cfg(feature = "gpu")]
    Resident(Box<vertiformer::planner::resident::GpuPlanner>),
    /// The unicycle.
    Kinematic(Box<Planner<Kinematic>>),
}

/// `$body` with `$p` bound to the planner inside `$inner`, whichever executor it has.
macro_rules! each {
    ($inner:expr, $p:ident => $body:expr) => {
        match $inner {
            Inner::Host($p) => $body,
            #[cfg(feature = "gpu")]
            Inner::Resident($p) => $body,
            Inner::Kinematic($p) => $body,
        }
    };
}

/// An MPPI planner: `model` (an `Engine`: FKD over VertiFormer; or a `Kinematic`) on `map`
/// towards `goal`.
#[pyclass(name = "Planner", module = "vertiformer")]
pub struct PyPlanner {
    inner: Inner,
    /// The Python cost, whose failures `plan` raises.
    custom: Option<Arc<PyCost>>,
    /// The history window the model reads.
    window: Window,
}

/// One cycle's result.
#[pyclass(name = "Plan", module = "vertiformer", frozen)]
pub struct PyPlan {
    /// The control `(v, ω)` to execute now.
    #[pyo3(get)]
    control: (f32, f32),
    /// The updated nominal sequence `[N, 2]`.
    #[pyo3(get)]
    nominal: Py<PyArrayDyn<f32>>,
    /// The cheapest candidate.
    #[pyo3(get)]
    best: usize,
    /// Its cost.
    #[pyo3(get)]
    best_cost: f32,
    /// Every candidate's cost `[K]` (NaN: a dead candidate).
    #[pyo3(get)]
    costs: Py<PyArrayDyn<f32>>,
    /// `1 / Σ w²` of the importance weights.
    #[pyo3(get)]
    effective_samples: f32,
    /// The candidates' controls `[K, N, 2]` with `keep_trajectories`, else `None`.
    #[pyo3(get)]
    controls: Option<Py<PyArrayDyn<f32>>>,
    /// The candidates' poses `[K, N, 6]` with `keep_trajectories`, else `None`.
    #[pyo3(get)]
    rollouts: Option<Py<PyArrayDyn<f32>>>,
    /// Where the cycle's time went (ms): `sample_ms`, `encode_ms`, `decode_ms`, `patches_ms`,
    /// `other_ms`, `cost_ms`, `update_ms`, `total_ms` (and `dispatches` on the GPU).
    #[pyo3(get)]
    timing: Py<PyDict>,
}

impl PyPlan {
    /// The Python form of `plan` (`K` candidates of `N` steps).
    fn of(py: Python<'_>, plan: Plan, (k, n): (usize, usize)) -> PyResult<PyPlan> {
        let t = &plan.timing;
        let timing = PyDict::new(py);
        for (key, v) in [
            ("sample_ms", t.sample_ms),
            ("encode_ms", t.rollout.encode_ms),
            ("decode_ms", t.rollout.decode_ms),
            ("patches_ms", t.rollout.patches_ms),
            ("other_ms", t.rollout.other_ms),
            ("cost_ms", t.cost_ms),
            ("update_ms", t.update_ms),
            ("total_ms", t.total_ms),
        ] {
            timing.set_item(key, v)?;
        }
        if t.dispatches > 0 {
            timing.set_item("dispatches", t.dispatches)?;
        }
        let (controls, rollouts) = match &plan.candidates {
            Some((u, p)) => {
                let poses: Vec<[f32; 6]> = p.iter().map(|p| p.to_array()).collect();
                (
                    Some(rows(py, u, &[k, n, 2])?.unbind()),
                    Some(rows(py, &poses, &[k, n, 6])?.unbind()),
                )
            }
            None => (None, None),
        };
        Ok(PyPlan {
            control: (plan.control[0], plan.control[1]),
            nominal: rows(py, &plan.nominal, &[n, 2])?.unbind(),
            best: plan.best,
            best_cost: plan.best_cost,
            costs: array(py, plan.costs, &[k])?.unbind(),
            effective_samples: plan.effective_samples,
            controls,
            rollouts,
            timing: timing.unbind(),
        })
    }
}

/// The cost argument: `None` (the built-in terms for `body`), a dict of built-in weights, or a
/// callable `cost(poses, controls) -> costs`.
fn cost_arg(
    cost: Option<&Bound<'_, PyAny>>,
    body: vertiformer::world::Body,
) -> PyResult<(Cost, Option<Arc<PyCost>>)> {
    let Some(c) = cost else {
        return Ok((Cost::for_body(body), None));
    };
    if let Ok(d) = c.cast::<PyDict>() {
        return Ok((Cost::Builtin(params::weights(d, body)?), None));
    }
    if c.is_callable() {
        let py_cost = Arc::new(PyCost::new(c.clone().unbind()));
        return Ok((Cost::Custom(py_cost.clone()), Some(py_cost)));
    }
    Err(PyTypeError::new_err(format!(
        "input `cost`: expected None, a dict of weights or a callable cost(poses, controls), got {}",
        c.get_type().name()?
    )))
}

/// The VertiFormer planner over `engine` where `residency` says.
fn engine_planner(
    py: Python<'_>,
    engine: &PyEngine,
    problem: Problem,
    residency: Residency,
    pose_scale: Option<[f32; 6]>,
) -> PyResult<Inner> {
    let e = engine.inner.clone();
    let mut rollout = EngineRollout::new(e.clone(), DeltaFrame::Body).py()?;
    match pose_scale {
        Some(s) => rollout = rollout.with_pose_scale(s),
        None if e.weights().stats.pose_diff_max.is_none() => PyErr::warn(
            py,
            &py.get_type::<PyUserWarning>(),
            c"the checkpoint has no vertiformer.stats pose_diff_max: deltas are taken in metres and radians as predicted (pass pose_scale)",
            1,
        )?,
        None => {}
    }
    let on_gpu = e.backend() == Backend::Gpu;
    let resident = match residency {
        Residency::Auto => {
            on_gpu && problem.params.samples <= vertiformer::engine::DEFAULT_MAX_BATCH
        }
        Residency::Host => false,
        Residency::Resident => true,
    };
    if !resident {
        let p = py.detach(|| Planner::new(rollout, problem)).py()?;
        return Ok(Inner::Host(Box::new(p)));
    }
    resident_planner(py, rollout, problem)
}

/// The GPU-resident cycle.
#[cfg(feature = "gpu")]
fn resident_planner(py: Python<'_>, rollout: EngineRollout, problem: Problem) -> PyResult<Inner> {
    use vertiformer::planner::resident::GpuPlanner;
    let p = py.detach(|| GpuPlanner::new(rollout, problem)).py()?;
    Ok(Inner::Resident(Box::new(p)))
}

/// The GPU-resident cycle in a build without the `gpu` feature: the library's error.
#[cfg(not(feature = "gpu"))]
fn resident_planner(_: Python<'_>, _: EngineRollout, _: Problem) -> PyResult<Inner> {
    Err(vertiformer::Error::Backend {
        backend: Backend::Gpu,
        reason: "the GPU-resident MPPI cycle needs the `gpu` feature, and this vertiformer \
                 package was built without it"
            .into(),
    })
    .py()
}

#[pymethods]
impl PyPlanner {
    /// A planner of `model` (an `Engine` or a `Kinematic`) on `map` towards `goal` `(x, y)`.
    /// `params` overrides MPPI's defaults (`samples` 1000, `horizon` 18, `lambda` 0.1, `sigma`
    /// (0.3, 0.6), `u_min` (-0.5, -1), `u_max` (1, 1), `seed` 0, `keep_trajectories` False);
    /// `cost` is None (the built-in terms, the clearance term checking `vehicle`'s chassis), a
    /// dict of built-in weights, or a callable `cost(poses [K, N, 6], controls [K, N, 2]) ->
    /// [K]` called once per cycle. `residency` (`auto`, `host`, `resident`) says where an
    /// engine's cycle runs; `pose_scale` replaces the checkpoint's pose-delta scale.
    #[new]
    #[pyo3(signature = (model, map, goal, params = None, cost = None, residency = "auto", vehicle = "crawler", pose_scale = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        model: &Bound<'_, PyAny>,
        map: &PyMap,
        goal: (f32, f32),
        params: Option<&Bound<'_, PyDict>>,
        cost: Option<&Bound<'_, PyAny>>,
        residency: &str,
        vehicle: &str,
        pose_scale: Option<[f32; 6]>,
    ) -> PyResult<Self> {
        let vehicle: Vehicle = parse(vehicle)?;
        let residency: Residency = parse(residency)?;
        let (cost, custom) = cost_arg(cost, vehicle.params().body())?;
        let problem = Problem {
            params: params::mppi(params)?,
            cost,
            ..Problem::new(map.inner.clone(), point_arg("goal", goal, &map.inner)?)
        };
        let (inner, window) = if let Ok(e) = model.cast::<PyEngine>() {
            let window = Window::of(e.get());
            (
                engine_planner(py, e.get(), problem, residency, pose_scale)?,
                window,
            )
        } else if let Ok(k) = model.cast::<PyKinematic>() {
            if residency == Residency::Resident {
                return Err(bad(
                    "residency",
                    "the kinematic model runs on the host only",
                ));
            }
            let p = Planner::new(k.get().inner, problem).py()?;
            // The window `eval` gives its baselines (they read no patch).
            let window = Window::from_args(None, None, None)?;
            (Inner::Kinematic(Box::new(p)), window)
        } else {
            return Err(PyTypeError::new_err(format!(
                "input `model`: expected an Engine or a Kinematic, got {}",
                model.get_type().name()?
            )));
        };
        Ok(PyPlanner {
            inner,
            custom,
            window,
        })
    }

    /// One MPPI cycle from `state` (GIL released; a Python cost takes it back for its call).
    /// On success the planner keeps the new nominal sequence, shifted, for the next cycle.
    fn plan(&mut self, py: Python<'_>, state: &Bound<'_, PyState>) -> PyResult<PyPlan> {
        let s = &state.get().inner;
        let inner = &mut self.inner;
        let result = py.detach(|| each!(inner, p => p.plan(s)));
        if let Some(e) = self.custom.as_ref().and_then(|c| c.take_failure()) {
            return Err(e);
        }
        let plan = result.py()?;
        PyPlan::of(py, plan, self.dims())
    }

    /// The poses `[N, 6]` the model expects from `state` under `controls [N, 2]`.
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        state: &Bound<'_, PyState>,
        controls: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let v = view("controls", controls, &[Dim("N", None), Dim("2", Some(2))])?;
        let u: Vec<[f32; 2]> = slice("controls", &v)?
            .chunks_exact(2)
            .map(|c| [c[0], c[1]])
            .collect();
        if u.is_empty() {
            return Err(bad("controls", "holds no step"));
        }
        let s = &state.get().inner;
        let inner = &mut self.inner;
        let poses = py.detach(|| each!(inner, p => p.predict(s, &u))).py()?;
        let rows_: Vec<[f32; 6]> = poses.iter().map(|p| p.to_array()).collect();
        rows(py, &rows_, &[rows_.len(), 6])
    }

    /// The robot at rest at `pose` (6 numbers, or `(x, y, yaw)` on the ground) with the
    /// history window this planner's model reads.
    fn state_at_rest(&self, pose: &Bound<'_, PyAny>) -> PyResult<PyState> {
        let map = each!(&self.inner, p => p.map().clone());
        at_rest(&map, pose_arg("pose", pose, &map)?, self.window)
    }

    /// The goal `(x, y)`; setting it keeps the nominal sequence.
    #[getter]
    fn goal(&self) -> (f32, f32) {
        let g = each!(&self.inner, p => p.goal());
        (g[0], g[1])
    }

    #[setter]
    fn set_goal(&mut self, goal: (f32, f32)) -> PyResult<()> {
        let g = [goal.0, goal.1];
        each!(&mut self.inner, p => p.set_goal(g)).py()
    }

    /// The warm-started nominal sequence `[N, 2]` the next cycle samples around.
    #[getter]
    fn nominal<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let n = each!(&self.inner, p => p.nominal().to_vec());
        let len = n.len();
        rows(py, &n, &[len, 2])
    }

    /// MPPI's parameters, as `params` takes them.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        params::mppi_dict(py, &self.mppi())
    }

    /// Where the cycle runs: `host` or `resident`.
    #[getter]
    fn residency(&self) -> &'static str {
        each!(&self.inner, p => p.kind()).name()
    }

    /// The model's history window `(T, S)`.
    #[getter]
    fn window(&self) -> (usize, usize) {
        (self.window.len, self.window.patch.size)
    }
}

impl PyPlanner {
    /// The parameters.
    fn mppi(&self) -> MppiParams {
        *each!(&self.inner, p => p.params())
    }

    /// `(K, N)`.
    fn dims(&self) -> (usize, usize) {
        let p = self.mppi();
        (p.samples, p.horizon)
    }
}
