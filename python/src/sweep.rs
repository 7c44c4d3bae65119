//! `eval` and `merge` as functions: the CLI's closed-loop sweep (the same trial list, shards and
//! seeds as `vertiformer eval`) and the merge of shards' trials into the whole sweep's table
//! (`eval --merge`), each returning what the CLI prints as JSON, as Python dicts and lists.

use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use vertiformer::eval::{
    ControllerKind, ControllerSettings, SweepRun, TrialResult, jobs, load_terrains, run_jobs,
    summarise,
};
use vertiformer::sim::Vehicle;
use vertiformer::world::terrain::{DEFAULT_ROCK_HEIGHT, DEFAULT_SCALE, TerrainOptions};
use vertiformer::{Engine, Named};

use crate::engine::{PyEngine, parse};
use crate::errors::{IntoPy, bad};
use crate::params;

/// `eval`'s default sweep: the shipped worlds and ten rock testbeds.
const DEFAULT_TERRAINS: &str = "world7,world13,world44,world66,rocks:1,rocks:2,rocks:3,rocks:5,rocks:6,rocks:7,rocks:8,rocks:9,rocks:10,rocks:11";

/// `eval`'s default controllers.
const DEFAULT_CONTROLLERS: &str = "fkd,ikd,bc,mppi-kinematic,pursuit";

/// A list argument: a comma-separated string or a list of strings (entries trimmed, each
/// once); `None` is `default`.
pub fn list(name: &str, v: Option<&Bound<'_, PyAny>>, default: &str) -> PyResult<Vec<String>> {
    let Some(v) = v else {
        return Ok(default.split(',').map(str::to_string).collect());
    };
    let items: Vec<String> = match v.extract::<String>() {
        Ok(s) => s.split(',').map(|e| e.trim().to_string()).collect(),
        Err(_) => v
            .extract::<Vec<String>>()
            .map_err(|_| {
                bad(
                    name,
                    "expected a comma-separated string or a list of strings",
                )
            })?
            .into_iter()
            .map(|e| e.trim().to_string())
            .collect(),
    };
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = items.iter().find(|e| !seen.insert(e.as_str())) {
        return Err(bad(
            name,
            format!("`{dup}` is listed twice: each is run once"),
        ));
    }
    if items.is_empty() || items.iter().any(String::is_empty) {
        return Err(bad(name, "holds an empty entry"));
    }
    Ok(items)
}

/// A JSON text as Python objects.
pub fn from_json<'py>(py: Python<'py>, json: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (json,))
}

/// Python objects as JSON text.
fn to_json(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<String> {
    py.import("json")?.call_method1("dumps", (obj,))?.extract()
}

/// `{"trials": [...], "summary": [...]}` of `results`, as `eval --json` prints them.
/// Each part serialised as the CLI prints it, so that a value read back is the CLI's to the
/// bit: the trials each as its line (an `f32` in its shortest form), the summary through a JSON
/// value as `eval --json`'s last line (its `f32`s widened to `f64`).
fn sweep_result<'py>(py: Python<'py>, results: &[TrialResult]) -> PyResult<Bound<'py, PyAny>> {
    let trials = serde_json::to_string(results).map_err(|e| bad("eval", e))?;
    let summary = serde_json::json!(summarise(results)).to_string();
    from_json(
        py,
        &format!(r#"{{"trials": {trials}, "summary": {summary}}}"#),
    )
}

/// Runs closed-loop trials in the simulator as `vertiformer eval` does: for each terrain, its
/// first `trials` start/goal pairs, each controller (`fkd`, `fkd-no-attitude`, `ikd`, `bc`,
/// `mppi-kinematic`, `mppi-geometric`, `pursuit`); trial `j` of the list is seeded `seed + j`,
/// and with `shard=(i, n)` only trials with `j mod n = i` run. `params` overrides MPPI's
/// defaults (as `Planner` takes them; the seed is the trial's). The model controllers run
/// `engine` (default: the bundled model on `auto`). Returns `{"trials": [...], "summary":
/// [...]}` as `eval --json` prints them. The GIL is released while the trials run.
#[pyfunction]
#[pyo3(signature = (terrain = None, controllers = None, trials = 10, seed = 0, params = None, engine = None, vehicle = "crawler", time_limit = 60.0, scale = DEFAULT_SCALE, rock_height = DEFAULT_ROCK_HEIGHT, shard = None))]
#[allow(clippy::too_many_arguments)]
pub fn eval<'py>(
    py: Python<'py>,
    terrain: Option<&Bound<'py, PyAny>>,
    controllers: Option<&Bound<'py, PyAny>>,
    trials: usize,
    seed: u64,
    params: Option<&Bound<'py, PyDict>>,
    engine: Option<&PyEngine>,
    vehicle: &str,
    time_limit: f32,
    scale: f32,
    rock_height: f32,
    shard: Option<(usize, usize)>,
) -> PyResult<Bound<'py, PyAny>> {
    if trials == 0 {
        return Err(bad("trials", "must be at least 1"));
    }
    if let Some((i, n)) = shard
        && (n == 0 || i >= n)
    {
        return Err(bad("shard", format!("shard {i}/{n}: need 0 ≤ i < n")));
    }
    if !(time_limit.is_finite() && time_limit > 0.0) {
        return Err(bad("time_limit", format!("{time_limit} s is not positive")));
    }
    let kinds = list("controllers", controllers, DEFAULT_CONTROLLERS)?
        .iter()
        .map(|s| parse::<ControllerKind>(s))
        .collect::<PyResult<Vec<_>>>()?;
    let specs = list("terrain", terrain, DEFAULT_TERRAINS)?;
    let vehicle: Vehicle = parse(vehicle)?;
    let engine: Option<Arc<Engine>> = match (engine, kinds.iter().any(|k| k.uses_model())) {
        (Some(e), _) => Some(e.inner.clone()),
        (None, true) => Some(crate::engine::bundled(py, "auto")?.inner),
        (None, false) => None,
    };
    let settings = ControllerSettings {
        mppi: params::mppi(params)?,
        vehicle: vehicle.params(),
        ..ControllerSettings::default()
    };
    let opts = TerrainOptions {
        scale,
        resolution: 0.02,
        seed,
        rock_height,
    };
    let results = py
        .detach(|| {
            sweep(
                &specs,
                &opts,
                &kinds,
                trials,
                (seed, shard),
                engine.as_ref(),
                &settings,
                time_limit,
            )
        })
        .py()?;
    sweep_result(py, &results)
}

/// The trials of `eval`, in the CLI's order and with its seeds (`eval::sweep`).
#[allow(clippy::too_many_arguments)]
fn sweep(
    specs: &[String],
    opts: &TerrainOptions,
    kinds: &[ControllerKind],
    trials: usize,
    (seed, shard): (u64, Option<(usize, usize)>),
    engine: Option<&Arc<Engine>>,
    settings: &ControllerSettings,
    time_limit: f32,
) -> vertiformer::Result<Vec<TrialResult>> {
    let terrains = load_terrains(specs, opts, "terrain")?;
    let jobs = jobs(&terrains, trials, kinds);
    let run = SweepRun {
        engine,
        settings,
        seed,
        time_limit,
        shard,
    };
    run_jobs(&terrains, &jobs, &run, |_, _, _| Ok(()), |_| {})
}

/// Merges shards of a sweep as `vertiformer eval --merge` does: each part is what `eval`
/// returned (a dict with `trials`) or a list of its trial dicts. A trial listed twice is an
/// error. Returns `{"trials": [...], "summary": [...]}` of the whole sweep.
#[pyfunction]
pub fn merge<'py>(py: Python<'py>, parts: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let mut results: Vec<TrialResult> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (pi, part) in parts.try_iter()?.enumerate() {
        let part = part?;
        let trials = match part.cast::<PyDict>() {
            Ok(d) => d
                .get_item("trials")?
                .ok_or_else(|| bad(&format!("parts[{pi}]"), "a dict without `trials`"))?,
            Err(_) => part,
        };
        let trials = trials.cast::<PyList>().map_err(|_| {
            bad(
                &format!("parts[{pi}]"),
                "expected an eval() result or a list of trials",
            )
        })?;
        for (ti, t) in trials.iter().enumerate() {
            let what = format!("parts[{pi}][{ti}]");
            let r: TrialResult = serde_json::from_str(&to_json(py, &t)?)
                .map_err(|e| bad(&what, format!("not a trial: {e}")))?;
            r.check().map_err(|e| bad(&what, e))?;
            if !seen.insert((r.terrain.clone(), r.pair, r.controller)) {
                return Err(bad(
                    &what,
                    format!(
                        "trial {} pair {} {} is listed twice",
                        r.terrain,
                        r.pair,
                        r.controller.name()
                    ),
                ));
            }
            results.push(r);
        }
    }
    if results.is_empty() {
        return Err(bad("parts", "the parts hold no trial"));
    }
    sweep_result(py, &results)
}
