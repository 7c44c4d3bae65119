//! The three driving modes behind one API: FKD inside MPPI, IKD along a global A* path, BC
//! from the history alone; each decides controls within the limits and closes the loop on the
//! model's own prediction.

mod common;

use std::sync::Arc;

use vertiformer::planner::{Driver, DriverConfig, EngineRollout, Mode, MppiParams, Problem};
use vertiformer::world::{DeltaFrame, ElevationMap, Fill, Pose};
use vertiformer::{Backend, Error, Result};

/// A 3 m × 2 m map, flat but for a wall across x = 1.5 m with a gap at 1.0 < y < 1.9 m.
fn walled() -> Arc<ElevationMap> {
    wall_with_gap(1.0..1.9)
}

/// A 3 m × 2 m map, flat but for a wall across x = 1.5 m open where `y` lies in `gap`.
fn wall_with_gap(gap: std::ops::Range<f32>) -> Arc<ElevationMap> {
    let (rows, cols, res) = (41, 61, 0.05);
    let heights = (0..rows * cols)
        .map(|i| {
            let (x, y) = ((i % cols) as f32 * res, (i / cols) as f32 * res);
            if (x - 1.5).abs() < 0.08 && !gap.contains(&y) {
                0.5
            } else {
                0.0
            }
        })
        .collect();
    Arc::new(ElevationMap::new(res, [0.0, 0.0], rows, cols, heights, Fill::RobotHeight).unwrap())
}

fn driver(
    mode: Mode,
    map: &Arc<ElevationMap>,
) -> Result<(Driver, vertiformer::planner::RobotState)> {
    let engine = common::small_engine(Backend::Cpu)?;
    let rollout = EngineRollout::new(engine, DeltaFrame::Body)?;
    let state = rollout.state_at_rest(map, Pose::planar(0.4, 0.4, 0.0, 0.0))?;
    let params = MppiParams {
        samples: 32,
        seed: 1,
        ..MppiParams::default()
    };
    let problem = Problem {
        params,
        ..Problem::new(map.clone(), [2.6, 0.4])
    };
    let config = DriverConfig {
        spacing: 0.15,
        ..DriverConfig::new(mode, [0.4, 0.4])
    };
    let d = Driver::new(rollout, problem, &config)?;
    Ok((d, state))
}

#[test]
fn every_mode_decides_controls_within_the_limits() -> Result<()> {
    let map = walled();
    let limits = MppiParams::default();
    for mode in [Mode::Fkd, Mode::Ikd, Mode::Bc] {
        let (mut d, state) = driver(mode, &map)?;
        let step = d.step(&state)?;
        for i in 0..2 {
            assert!(
                (limits.u_min[i]..=limits.u_max[i]).contains(&step.control[i]),
                "{mode:?}: {:?}",
                step.control
            );
        }
        let want = if mode == Mode::Fkd { 18 } else { 3 };
        assert_eq!(step.expected.len(), want, "{mode:?}");
        assert_eq!(step.plan.is_some(), mode == Mode::Fkd);
        assert!(step.best_cost.is_finite(), "{mode:?}");
        // The loop closes on the model's first expected pose.
        let next = d.advance(&state, &step)?;
        assert_eq!(next.pose, step.expected[0]);
        assert_eq!(next.history.actions[5], step.control);
    }
    Ok(())
}

#[test]
fn ikd_follows_a_global_path_through_the_gap() -> Result<()> {
    let map = walled();
    let (d, _) = driver(Mode::Ikd, &map)?;
    let path = d.global_path().expect("IKD plans a global path");
    let crossing = path
        .waypoints()
        .windows(2)
        .find(|w| (w[0][0] - 1.5) * (w[1][0] - 1.5) <= 0.0)
        .expect("the path crosses the wall line");
    let f = (1.5 - crossing[0][0]) / (crossing[1][0] - crossing[0][0]);
    let y = crossing[0][1] + f * (crossing[1][1] - crossing[0][1]);
    assert!((1.0..1.9).contains(&y), "crossed the wall at y = {y}");
    assert!("ikd".parse::<Mode>()? == Mode::Ikd && "walk".parse::<Mode>().is_err());
    Ok(())
}

#[test]
fn a_goal_behind_a_closed_wall_is_unreachable_for_ikd_and_bc_not_fkd() -> Result<()> {
    let closed = wall_with_gap(0.0..0.0);
    for mode in [Mode::Ikd, Mode::Bc] {
        let e = driver(mode, &closed).unwrap_err();
        assert!(
            matches!(
                e,
                Error::Unreachable {
                    start: [0.4, 0.4],
                    goal: [2.6, 0.4]
                }
            ),
            "{mode:?}: {e}"
        );
    }
    // The caller's fallback: FKD needs no global path.
    let (mut d, state) = driver(Mode::Fkd, &closed)?;
    assert!(d.global_path().is_none());
    d.step(&state)?;
    Ok(())
}
