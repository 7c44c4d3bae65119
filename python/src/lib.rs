//! `vertiformer._native`: the Python door to the vertiformer library (PyO3, abi3 for
//! CPython ≥ 3.9). A thin layer: every computation is the library's, with NumPy arrays in and
//! out (float32, C-contiguous, shapes checked with errors naming the argument) and the GIL
//! released while the model, the planner or the simulator runs. The Python package
//! `vertiformer` re-exports it with type stubs.
//!
//! | module | what it binds |
//! |---|---|
//! | `errors` | the exception classes and the library's `Error` → exception mapping |
//! | `arrays` | NumPy argument checks and results |
//! | `engine` | `Engine` (load, bundled, encode, decode, forward), `Context` |
//! | `terrain` | `ElevationMap` (arrays, heightmap files, the built-in terrains) |
//! | `state` | `RobotState` (pose and history window) |
//! | `params` | MPPI parameters and cost weights from dicts |
//! | `cost` | a Python callable as the planner's batch cost |
//! | `planner` | `Planner`, `Plan`, `Kinematic` |
//! | `sim` | `Simulator` |
//! | `sweep` | `eval`, `merge` |
//! | `collect` | `collect` |

mod arrays;
mod collect;
mod cost;
mod engine;
mod errors;
mod params;
mod planner;
mod sim;
mod state;
mod sweep;
mod terrain;

use pyo3::prelude::*;

/// The extension module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_class::<engine::PyEngine>()?;
    m.add_class::<engine::PyContext>()?;
    m.add_class::<terrain::PyMap>()?;
    m.add_class::<state::PyState>()?;
    m.add_class::<planner::PyPlanner>()?;
    m.add_class::<planner::PyPlan>()?;
    m.add_class::<planner::PyKinematic>()?;
    m.add_class::<sim::PySimulator>()?;
    m.add_function(wrap_pyfunction!(sweep::eval, m)?)?;
    m.add_function(wrap_pyfunction!(sweep::merge, m)?)?;
    m.add_function(wrap_pyfunction!(collect::collect_data, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("GPU_FEATURE", cfg!(feature = "gpu"))?;
    Ok(())
}
