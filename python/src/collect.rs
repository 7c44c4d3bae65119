//! `collect` as a function: training data from the simulator as `vertiformer collect` makes
//! it (the same sources, seeds and policy; written as the CLI writes it when asked), returned as
//! the CLI's report and the episodes' arrays.

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use vertiformer::Named;
use vertiformer::collect::{CollectOptions, CollectReport, PolicyParams, TerrainSource, collect};
use vertiformer::sim::Vehicle;
use vertiformer::world::PatchSpec;
use vertiformer::world::terrain::{DEFAULT_ROCK_HEIGHT, DEFAULT_SCALE, TerrainOptions};

use crate::arrays::{array, rows};
use crate::engine::parse;
use crate::errors::{IntoPy, bad};
use crate::sweep::{from_json, list};

/// Collects training data as `vertiformer collect` does: `minutes` of simulated driving of the
/// demonstration policy on `terrain` (`maps`, `maps:DIR`, `rocks`, `rocks:SEED`, `slopes`, a
/// heightmap file), seeded by `seed`, the patches cut as `patch` says (`collect --patch`: a
/// preset or `LENGTH,WIDTH,OFFSET`) at `patch_size` cells a side. With `out`, writes the dataset there as the CLI does
/// (safetensors shards and `stats.json`). Poses and commands are logged `log_stride` times per
/// model step (`collect --log-stride`: default 4, 12 Hz), patches once per step. Returns
/// `{"report": {...}, "episodes": [...]}`, each episode a dict with `terrain`, `seed`, `event`,
/// `stride`, `poses [m, 6]` and `actions [m, 2]` (m = stride·(n − 1) + 1 log samples) and
/// `patches [n, S, S]`. The GIL is released while it runs.
#[pyfunction]
#[pyo3(name = "collect", signature = (terrain = None, minutes = 1.0, seed = 0, patch_size = 16, patch = "look-ahead", vehicle = "crawler", cruise = (0.5, 1.0), allow_test_worlds = false, out = None, log_stride = 4))]
#[allow(clippy::too_many_arguments)]
pub fn collect_data<'py>(
    py: Python<'py>,
    terrain: Option<&Bound<'py, PyAny>>,
    minutes: f32,
    seed: u64,
    patch_size: usize,
    patch: &str,
    vehicle: &str,
    cruise: (f32, f32),
    allow_test_worlds: bool,
    out: Option<PathBuf>,
    log_stride: usize,
) -> PyResult<Bound<'py, PyAny>> {
    if !(minutes.is_finite() && minutes > 0.0) {
        return Err(bad("minutes", format!("{minutes} is not positive")));
    }
    let vehicle: Vehicle = parse(vehicle)?;
    let terrain_opts = TerrainOptions {
        scale: DEFAULT_SCALE,
        resolution: 0.02,
        seed,
        rock_height: DEFAULT_ROCK_HEIGHT,
    };
    let sources = list("terrain", terrain, "maps,rocks")?
        .iter()
        .map(|s| TerrainSource::parse(s, &terrain_opts, allow_test_worlds))
        .collect::<vertiformer::Result<Vec<_>>>()
        .py()?;
    if let Some(dir) = &out {
        vertiformer::collect::dataset::refuse_existing(dir).py()?;
        vertiformer::files::check_output_dir("out", dir, &["report.json", "stats.json"], &[])
            .py()?;
    }
    let opts = CollectOptions {
        sources,
        seconds: minutes * 60.0,
        seed,
        patch: PatchSpec::parse(patch, patch_size).py()?,
        vehicle: vehicle.params(),
        policy: PolicyParams {
            cruise: [cruise.0, cruise.1],
            ..PolicyParams::default()
        },
        log_stride,
        ..CollectOptions::default()
    };
    let set = py.detach(|| collect(&opts, &|_| {})).py()?;
    if let Some(dir) = &out {
        let meta = serde_json::json!({
            "seed": seed,
            "minutes": minutes,
            "patch_size": patch_size,
            "allow_test_worlds": allow_test_worlds,
            "vehicle": vehicle.name(),
            "cruise": [cruise.0, cruise.1],
            "log_stride": log_stride,
            "version": env!("CARGO_PKG_VERSION"),
        });
        py.detach(|| set.write(dir, &[("vertiformer.collect", meta.to_string())]))
            .py()?;
    }
    let result = PyDict::new(py);
    let report = serde_json::to_string(&CollectReport::of(&set)).map_err(|e| bad("report", e))?;
    result.set_item("report", from_json(py, &report)?)?;
    let episodes = PyList::empty(py);
    let s = set.patch.size;
    for e in &set.episodes {
        let d = PyDict::new(py);
        d.set_item("terrain", &e.info.terrain)?;
        d.set_item("seed", e.info.seed)?;
        d.set_item("event", e.info.event.name())?;
        d.set_item("stride", e.stride)?;
        let poses: Vec<[f32; 6]> = e.poses.iter().map(|p| p.to_array()).collect();
        d.set_item("poses", rows(py, &poses, &[poses.len(), 6])?)?;
        d.set_item("actions", rows(py, &e.actions, &[e.actions.len(), 2])?)?;
        d.set_item("patches", array(py, e.patches.clone(), &[e.len(), s, s])?)?;
        episodes.append(d)?;
    }
    result.set_item("episodes", episodes)?;
    Ok(result.into_any())
}
