//! The planner's settings from Python dicts: MPPI's parameters (`samples`, `horizon`,
//! `lambda`, `sigma`, `u_min`, `u_max`, `seed`, `keep_trajectories`) and the built-in cost's
//! weights (`goal`, `terminal`, `roll`, `pitch`, `clearance`, `free_height`, `off_map`). A
//! key left out keeps the library's default (the CLI's); an unknown key is an error naming it.

use pyo3::prelude::*;
use pyo3::types::PyDict;
use vertiformer::planner::{CostWeights, MppiParams};
use vertiformer::world::Body;

use crate::errors::bad;

/// The keys `params` takes.
const MPPI_KEYS: [&str; 8] = [
    "samples",
    "horizon",
    "lambda",
    "sigma",
    "u_min",
    "u_max",
    "seed",
    "keep_trajectories",
];

/// The keys a cost dict takes.
const COST_KEYS: [&str; 7] = [
    "goal",
    "terminal",
    "roll",
    "pitch",
    "clearance",
    "free_height",
    "off_map",
];

/// Each `(key, value)` of `d`, unknown keys refused with the argument's name.
fn entries<'py>(
    arg: &str,
    d: &Bound<'py, PyDict>,
    known: &[&str],
) -> PyResult<Vec<(String, Bound<'py, PyAny>)>> {
    d.iter()
        .map(|(k, v)| {
            let key: String = k
                .extract()
                .map_err(|_| bad(arg, format!("key {k} is not a string")))?;
            if !known.contains(&key.as_str()) {
                return Err(bad(
                    arg,
                    format!("unknown key `{key}` (known: {})", known.join(", ")),
                ));
            }
            Ok((key, v))
        })
        .collect()
}

/// `v` as a `T`, the error naming `arg.key`.
fn value<'py, T: FromPyObjectOwned<'py>>(
    arg: &str,
    key: &str,
    v: &Bound<'py, PyAny>,
) -> PyResult<T> {
    v.extract().map_err(|_| {
        bad(
            &format!("{arg}.{key}"),
            format!("{v} is not a {}", std::any::type_name::<T>()),
        )
    })
}

/// MPPI's parameters: the defaults (K = 1000, N = 18, ...) with `d`'s entries.
pub fn mppi(d: Option<&Bound<'_, PyDict>>) -> PyResult<MppiParams> {
    let mut p = MppiParams::default();
    let Some(d) = d else { return Ok(p) };
    for (key, v) in entries("params", d, &MPPI_KEYS)? {
        let a = "params";
        match key.as_str() {
            "samples" => p.samples = value(a, &key, &v)?,
            "horizon" => p.horizon = value(a, &key, &v)?,
            "lambda" => p.lambda = value(a, &key, &v)?,
            "sigma" => p.sigma = value(a, &key, &v)?,
            "u_min" => p.u_min = value(a, &key, &v)?,
            "u_max" => p.u_max = value(a, &key, &v)?,
            "seed" => p.seed = value(a, &key, &v)?,
            _ => p.keep_trajectories = value(a, &key, &v)?,
        }
    }
    Ok(p)
}

/// The built-in cost's weights for `body`'s chassis, with `d`'s entries.
pub fn weights(d: &Bound<'_, PyDict>, body: Body) -> PyResult<CostWeights> {
    let mut w = CostWeights {
        body,
        ..CostWeights::default()
    };
    for (key, v) in entries("cost", d, &COST_KEYS)? {
        let x: f32 = value("cost", &key, &v)?;
        match key.as_str() {
            "goal" => w.goal = x,
            "terminal" => w.terminal = x,
            "roll" => w.roll = x,
            "pitch" => w.pitch = x,
            "clearance" => w.clearance = x,
            "free_height" => w.free_height = x,
            _ => w.off_map = x,
        }
    }
    Ok(w)
}

/// `p` as the dict [`mppi`] reads.
pub fn mppi_dict<'py>(py: Python<'py>, p: &MppiParams) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("samples", p.samples)?;
    d.set_item("horizon", p.horizon)?;
    d.set_item("lambda", p.lambda)?;
    d.set_item("sigma", p.sigma)?;
    d.set_item("u_min", p.u_min)?;
    d.set_item("u_max", p.u_max)?;
    d.set_item("seed", p.seed)?;
    d.set_item("keep_trajectories", p.keep_trajectories)?;
    Ok(d)
}
