//! A build without the `gpu` feature (`cargo test --no-default-features`), as an embedder's
//! planner links it: the GPU variants still exist, asking for them is an error naming the
//! feature, and the automatic choices run on the CPU (the engine saying why).
#![cfg(not(feature = "gpu"))]

mod common;

use std::sync::Arc;

use vertiformer::planner::{Cost, Cycle, EngineRollout, MppiParams, Problem, Residency};
use vertiformer::world::{DeltaFrame, ElevationMap, Fill};
use vertiformer::{Backend, Error, Result};

use common::small_engine as engine;

#[test]
fn the_gpu_backend_is_an_error_naming_the_feature() {
    match engine(Backend::Gpu) {
        Err(Error::Backend { backend, reason }) => {
            assert_eq!(backend, Backend::Gpu);
            assert!(reason.contains("`gpu` feature"), "{reason}");
        }
        other => panic!("expected Error::Backend, got {other:?}"),
    }
}

#[test]
fn the_auto_backend_runs_on_the_cpu_and_says_why() -> Result<()> {
    let engine = engine(Backend::Auto)?;
    assert_eq!(engine.backend(), Backend::Cpu);
    let note = engine.note().expect("a note on why the CPU runs");
    assert!(note.contains("`gpu` feature"), "{note}");
    Ok(())
}

#[test]
fn the_resident_cycle_is_an_error_naming_the_feature() -> Result<()> {
    let map = Arc::new(ElevationMap::new(
        0.1,
        [-2.0, -2.0],
        41,
        41,
        vec![0.0; 41 * 41],
        Fill::RobotHeight,
    )?);
    let cycle = |residency| {
        let rollout = EngineRollout::new(engine(Backend::Cpu)?, DeltaFrame::Body)?;
        let params = MppiParams {
            samples: 16,
            ..MppiParams::default()
        };
        Cycle::new(
            rollout,
            Problem {
                map: map.clone(),
                goal: [1.0, 1.0],
                params,
                cost: Cost::default(),
            },
            residency,
        )
    };
    assert_eq!(cycle(Residency::Auto)?.kind(), Residency::Host);
    let e = cycle(Residency::Resident).unwrap_err().to_string();
    assert!(e.contains("`gpu` feature"), "{e}");
    Ok(())
}
