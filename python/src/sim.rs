//! `Simulator`: the rapier3d crawler on a map, driven one model step (1/3 s) per `step`, with
//! the planner's view of it (`state`: the simulated pose and history window) and the events
//! that end a run (`goal`, `rollover`, `stuck`, `off_map`, `timeout`). Stepping is
//! deterministic, so `reset` replays a run bit for bit.

use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use vertiformer::eval::ClosedLoop;
use vertiformer::sim::{EventRules, Simulator, Vehicle};
use vertiformer::world::{ElevationMap, Pose};

use crate::arrays::rows;
use crate::engine::{PyEngine, parse};
use crate::errors::{IntoPy, bad};
use crate::state::{PyState, Window, point_arg};
use crate::terrain::PyMap;

/// What a run is rebuilt from.
struct Setup {
    map: Arc<ElevationMap>,
    vehicle: Vehicle,
    start: [f32; 3],
    rules: EventRules,
    window: Window,
}

impl Setup {
    /// The vehicle settled at the start, watched for the rules' events.
    fn build(&self) -> PyResult<ClosedLoop> {
        let sim = Simulator::new(self.map.clone(), self.vehicle.params(), self.start)
            .map_err(|e| bad("start", format!("the simulated crawler: {e}")))?;
        let w = &self.window;
        ClosedLoop::new(sim, self.rules.clone(), w.len, w.patch, w.sampling).py()
    }
}

/// The simulated vehicle on `map`, starting at rest at `start` `(x, y, yaw)`.
#[pyclass(name = "Simulator", module = "vertiformer")]
pub struct PySimulator {
    setup: Setup,
    run: ClosedLoop,
    /// `(step, time, event)` of every event so far.
    events: Vec<(usize, f32, &'static str)>,
    steps: usize,
}

#[pymethods]
impl PySimulator {
    /// The vehicle (`crawler` or `climber`) settled at `start` `(x, y, yaw)` on `map`. With a
    /// `goal` `(x, y)` the run ends `goal` within `goal_tolerance` metres; `time_limit`
    /// simulated seconds end it `timeout`. The state keeps the history window `engine`'s
    /// checkpoint reads (its `T`, `S` and patch geometry), else `history_len` steps (default 6)
    /// of `patch_size`² patches (default 16) cut centred on the pose, the bundled model's.
    #[new]
    #[pyo3(signature = (map, start, goal = None, vehicle = "crawler", goal_tolerance = 0.2, time_limit = 60.0, history_len = None, patch_size = None, engine = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        map: &PyMap,
        start: (f32, f32, f32),
        goal: Option<(f32, f32)>,
        vehicle: &str,
        goal_tolerance: f32,
        time_limit: f32,
        history_len: Option<usize>,
        patch_size: Option<usize>,
        engine: Option<PyRef<'_, PyEngine>>,
    ) -> PyResult<Self> {
        for (name, v) in [
            ("goal_tolerance", goal_tolerance),
            ("time_limit", time_limit),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(name, format!("{v} is not positive")));
            }
        }
        let window = Window::from_args(history_len, patch_size, engine.as_deref())?;
        let goal = goal.map(|g| point_arg("goal", g, &map.inner)).transpose()?;
        let setup = Setup {
            map: map.inner.clone(),
            vehicle: parse(vehicle)?,
            start: [start.0, start.1, start.2],
            rules: EventRules {
                goal,
                goal_tolerance,
                time_limit,
                ..EventRules::without_goal()
            },
            window,
        };
        let run = py.detach(|| setup.build())?;
        Ok(PySimulator {
            setup,
            run,
            events: Vec::new(),
            steps: 0,
        })
    }

    /// Puts the vehicle back at the start, at rest, time 0, no events; returns the state.
    fn reset(&mut self, py: Python<'_>) -> PyResult<PyState> {
        let setup = &self.setup;
        self.run = py.detach(|| setup.build())?;
        self.events.clear();
        self.steps = 0;
        Ok(self.state())
    }

    /// Runs `control` `(v, ω)` for one model step (GIL released); returns the event that
    /// holds after it (`goal`, `rollover`, `stuck`, `off_map`, `timeout`) or None.
    fn step(&mut self, py: Python<'_>, control: (f32, f32)) -> PyResult<Option<&'static str>> {
        let run = &mut self.run;
        let event = py.detach(|| run.step([control.0, control.1])).py()?;
        self.steps += 1;
        let name = event.map(|e| e.name());
        if let Some(n) = name {
            self.events.push((self.steps, self.run.time(), n));
        }
        Ok(name)
    }

    /// What a planner plans from: the simulated pose and the history window.
    #[getter]
    fn state(&self) -> PyState {
        PyState {
            inner: self.run.state().clone(),
            patch: self.setup.window.patch,
            sampling: self.setup.window.sampling,
        }
    }

    /// The simulated pose `[6]` now.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        rows(py, &[self.run.state().pose.to_array()], &[6])
    }

    /// The poses driven so far `[steps + 1, 6]`, the start first.
    #[getter]
    fn driven<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let d: Vec<[f32; 6]> = self
            .run
            .driven()
            .iter()
            .map(|p: &Pose| p.to_array())
            .collect();
        rows(py, &d, &[d.len(), 6])
    }

    /// Simulated seconds since the start.
    #[getter]
    fn time(&self) -> f32 {
        self.run.time()
    }

    /// Model steps since the start.
    #[getter]
    fn steps(&self) -> usize {
        self.steps
    }

    /// Every event so far as `(step, time, name)`, in order.
    #[getter]
    fn events(&self) -> Vec<(usize, f32, &'static str)> {
        self.events.clone()
    }

    /// The first event, or None while the run goes on.
    #[getter]
    fn event(&self) -> Option<&'static str> {
        self.events.first().map(|e| e.2)
    }
}
