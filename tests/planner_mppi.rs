//! The MPPI logic on its own, with the analytic unicycle model: it reaches a goal on flat
//! ground, it is deterministic per seed, it warm-starts by shifting, and its degenerate cases
//! (no finite cost, λ = 0, K = 1, a pose off the map) behave as documented.

use std::sync::Arc;

use vertiformer::planner::Planner;
use vertiformer::planner::mppi::{importance_weights, sample_noise};
use vertiformer::planner::{
    Cost, CostContext, HistoryWindow, Kinematic, MppiParams, Problem, RobotState, RolloutModel,
    RolloutTiming,
};
use vertiformer::world::{DeltaFrame, ElevationMap, Pose};
use vertiformer::{Error, Result};

fn flat() -> Arc<ElevationMap> {
    Arc::new(ElevationMap::flat(0.05, [0.0, 0.0], 101, 121, 0.0).unwrap())
}

fn state_at(x: f32, y: f32, yaw: f32) -> RobotState {
    RobotState {
        pose: Pose::planar(x, y, 0.0, yaw),
        history: HistoryWindow::at_rest(6, &[0.0; 16 * 16]),
    }
}

fn params(k: usize, seed: u64) -> MppiParams {
    MppiParams {
        samples: k,
        seed,
        ..MppiParams::default()
    }
}

#[test]
fn kinematic_mppi_reaches_a_goal_on_flat_ground() -> Result<()> {
    let map = flat();
    let goal = [5.0, 4.0];
    let model = Kinematic::default();
    let mut planner = Planner::new(
        model,
        Problem {
            map: map.clone(),
            goal,
            params: params(256, 7),
            cost: Cost::default(),
        },
    )?;
    // Start facing away from the goal: the planner has to turn around.
    let mut state = state_at(0.5, 0.5, std::f32::consts::PI);
    let patch = [0.0; 16 * 16];
    let mut reached = None;
    for cycle in 0..80 {
        let plan = planner.plan(&state)?;
        assert!(plan.best_cost.is_finite());
        let next = model.step(&map, &state.pose, plan.control);
        state = state.advanced(next, plan.control, &patch, DeltaFrame::Body);
        if (state.pose.x - goal[0]).hypot(state.pose.y - goal[1]) < 0.25 {
            reached = Some(cycle);
            break;
        }
    }
    // 6.4 m at up to 1 m/s and 3 Hz is at least 20 cycles; allow for the turn and for MPPI's
    // wandering but not for failing to arrive.
    let cycles = reached.expect("the planner did not reach the goal in 80 cycles");
    assert!(
        cycles >= 19,
        "reached in {cycles} cycles: faster than the speed limit allows"
    );
    Ok(())
}

#[test]
fn same_seed_same_plan_and_the_nominal_is_shifted() -> Result<()> {
    let run = |seed| -> Result<_> {
        let mut p = Planner::new(
            Kinematic::default(),
            Problem {
                map: flat(),
                goal: [4.0, 3.0],
                params: params(64, seed),
                cost: Cost::default(),
            },
        )?;
        let s = state_at(1.0, 1.0, 0.0);
        let first = p.plan(&s)?;
        let shifted = p.nominal().to_vec();
        let second = p.plan(&s)?;
        Ok((first, shifted, second))
    };
    let (a1, shifted, a2) = run(3)?;
    let (b1, _, b2) = run(3)?;
    assert_eq!(a1.costs, b1.costs);
    assert_eq!(a2.nominal, b2.nominal);
    let (c1, _, _) = run(4)?;
    assert_ne!(a1.costs, c1.costs, "another seed drew the same noise");
    // Warm start: the kept sequence is the plan's shifted by one, its last step repeated.
    assert_eq!(&shifted[..17], &a1.nominal[1..]);
    assert_eq!(shifted[17], a1.nominal[17]);
    assert_eq!(a1.control, a1.nominal[0]);
    Ok(())
}

#[test]
fn noise_is_seeded_per_cycle_and_candidate_zero_is_the_nominal() {
    let a = sample_noise(1, 0, 10, 18, [0.3, 0.6]);
    let b = sample_noise(1, 1, 10, 18, [0.3, 0.6]);
    assert!(a[..18].iter().all(|e| *e == [0.0, 0.0]));
    assert_ne!(a[18..], b[18..]);
    assert_eq!(a, sample_noise(1, 0, 10, 18, [0.3, 0.6]));
    // Sample statistics of 9 × 18 × 2 draws: std within 15 % of σ (about 4 standard errors).
    let n = sample_noise(5, 0, 1000, 18, [0.3, 0.6]);
    let std = |i: usize| {
        let v: Vec<f64> = n[18..].iter().map(|e| e[i] as f64).collect();
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    };
    assert!((std(0) / 0.3 - 1.0).abs() < 0.02, "{}", std(0));
    assert!((std(1) / 0.6 - 1.0).abs() < 0.02, "{}", std(1));
}

#[test]
fn importance_weights_shift_and_skip_non_finite_costs() -> Result<()> {
    let mut w = Vec::new();
    let best = importance_weights(&[3.0, 1.0, f32::NAN, 2.0, f32::INFINITY], 1.0, &mut w)?;
    assert_eq!(best, 1);
    assert_eq!((w[2], w[4]), (0.0, 0.0));
    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    let e = |d: f32| (-d).exp();
    let z = e(2.0) + 1.0 + e(1.0);
    assert!((w[0] - e(2.0) / z).abs() < 1e-6 && (w[3] - e(1.0) / z).abs() < 1e-6);
    // Huge costs: the minimum shift keeps exp() from underflowing to 0/0.
    let mut w2 = Vec::new();
    importance_weights(
        &[1e6 + 3.0, 1e6 + 1.0, f32::NAN, 1e6 + 2.0, f32::INFINITY],
        1.0,
        &mut w2,
    )?;
    for (a, b) in w.iter().zip(&w2) {
        assert!((a - b).abs() < 1e-3, "{w:?} vs {w2:?}");
    }
    // λ is relative to the mean excess cost (here (2 + 0 + 1) / 3 = 1): costs a hundred times
    // larger give the same weights.
    let mut w3 = Vec::new();
    importance_weights(
        &[300.0, 100.0, f32::NAN, 200.0, f32::INFINITY],
        1.0,
        &mut w3,
    )?;
    for (a, b) in w.iter().zip(&w3) {
        assert!((a - b).abs() < 1e-6, "{w:?} vs {w3:?}");
    }
    // Equal costs leave nothing to weigh by: all weight on the first.
    importance_weights(&[2.0, 2.0, 2.0], 1.0, &mut w3)?;
    assert_eq!(w3, vec![1.0, 0.0, 0.0]);
    // λ = 0: all weight on the best.
    importance_weights(&[3.0, 1.0, 2.0], 0.0, &mut w)?;
    assert_eq!(w, vec![0.0, 1.0, 0.0]);
    let err = importance_weights(&[f32::NAN, f32::INFINITY], 1.0, &mut w).unwrap_err();
    assert!(
        matches!(err, Error::NoFiniteCost { candidates: 2 }),
        "{err}"
    );
    assert!(err.to_string().contains("all 2 candidate costs"), "{err}");
    Ok(())
}

/// A model whose every prediction is NaN, as a broken checkpoint might give.
struct Broken;

impl RolloutModel for Broken {
    fn rollout(
        &mut self,
        _map: &ElevationMap,
        _state: &RobotState,
        _controls: &[[f32; 2]],
        k: usize,
        horizon: usize,
        out: &mut Vec<Pose>,
    ) -> Result<RolloutTiming> {
        out.clear();
        out.resize(k * horizon, Pose::from_array([f32::NAN; 6]));
        Ok(RolloutTiming::default())
    }
    fn describe(&self) -> String {
        "NaN".into()
    }
}

#[test]
fn all_costs_nan_is_an_error_and_the_nominal_is_kept() -> Result<()> {
    let mut p = Planner::new(
        Broken,
        Problem {
            map: flat(),
            goal: [4.0, 3.0],
            params: params(32, 0),
            cost: Cost::default(),
        },
    )?;
    let before = p.nominal().to_vec();
    let err = p.plan(&state_at(1.0, 1.0, 0.0)).unwrap_err();
    assert!(
        matches!(err, Error::NoFiniteCost { candidates: 32 }),
        "{err}"
    );
    let msg = err.to_string();
    assert!(msg.contains("costs") && msg.contains("nominal"), "{msg}");
    assert_eq!(p.nominal(), &before[..]);
    Ok(())
}

#[test]
fn lambda_zero_takes_the_best_candidate_and_one_sample_takes_itself() -> Result<()> {
    let s = state_at(1.0, 1.0, 0.0);
    let mut p = Planner::new(
        Kinematic::default(),
        Problem {
            map: flat(),
            goal: [4.0, 1.0],
            params: MppiParams {
                lambda: 0.0,
                keep_trajectories: true,
                ..params(64, 2)
            },
            cost: Cost::default(),
        },
    )?;
    let plan = p.plan(&s)?;
    let (controls, _) = plan.candidates.as_ref().unwrap();
    assert_eq!(
        &plan.nominal[..],
        &controls[plan.best * 18..(plan.best + 1) * 18]
    );
    assert_eq!(plan.effective_samples, 1.0);

    let mut one = Planner::new(
        Kinematic::default(),
        Problem {
            map: flat(),
            goal: [4.0, 1.0],
            params: params(1, 2),
            cost: Cost::default(),
        },
    )?;
    let plan = one.plan(&s)?;
    assert_eq!(plan.costs.len(), 1);
    let noise = sample_noise(2, 0, 1, 18, MppiParams::default().sigma);
    let want: Vec<[f32; 2]> = noise
        .iter()
        .map(|e| MppiParams::default().clamp(*e))
        .collect();
    assert_eq!(
        plan.nominal, want,
        "K = 1: the nominal becomes the one (clamped) sample"
    );
    Ok(())
}

#[test]
fn a_custom_cost_is_used_and_sees_the_trajectories() -> Result<()> {
    // Prefer candidates that end far to the left (+y), ignoring the goal.
    let left = |_: &CostContext<'_>, poses: &[Pose], _: &[[f32; 2]]| -poses.last().unwrap().y;
    let mut p = Planner::new(
        Kinematic::default(),
        Problem {
            map: flat(),
            goal: [5.0, 1.0],
            params: MppiParams {
                keep_trajectories: true,
                // Forward only: reversing while turning right would end far to the left too.
                u_min: [0.0, -1.0],
                ..params(128, 1)
            },
            cost: Cost::Custom(Arc::new(left)),
        },
    )?;
    let plan = p.plan(&state_at(2.0, 2.0, 0.0))?;
    for k in 0..128 {
        let last = plan.trajectory(k, 18).unwrap()[17];
        assert_eq!(plan.costs[k], -last.y);
    }
    assert!(
        plan.nominal.iter().map(|u| u[1]).sum::<f32>() > 0.0,
        "did not turn left"
    );
    Ok(())
}

#[test]
fn off_map_states_and_goals_are_errors() -> Result<()> {
    let bounds = flat().bounds();
    let e = Planner::new(
        Kinematic::default(),
        Problem {
            map: flat(),
            goal: [50.0, 1.0],
            params: params(8, 0),
            cost: Cost::default(),
        },
    )
    .unwrap_err();
    assert!(
        matches!(&e, Error::OffMap { what, x: 50.0, y: 1.0, bounds: b } if what == "goal" && *b == bounds),
        "{e}"
    );
    let e = e.to_string();
    assert!(
        e.contains("`goal`") && e.contains("(50, 1) is off the map (x 0..6, y 0..5)"),
        "{e}"
    );
    let mut p = Planner::new(
        Kinematic::default(),
        Problem {
            map: flat(),
            goal: [5.0, 1.0],
            params: params(8, 0),
            cost: Cost::default(),
        },
    )?;
    let e = p.set_goal([1.0, -0.5]).unwrap_err();
    assert!(
        matches!(&e, Error::OffMap { what, x: 1.0, y: -0.5, .. } if what == "goal"),
        "{e}"
    );
    assert_eq!(p.goal(), [5.0, 1.0], "a refused goal is not taken");
    let e = p.plan(&state_at(-1.0, 1.0, 0.0)).unwrap_err();
    assert!(
        matches!(&e, Error::OffMap { what, x: -1.0, y: 1.0, .. } if what == "state.pose"),
        "{e}"
    );
    let e = e.to_string();
    assert!(e.contains("state.pose") && e.contains("off the map"), "{e}");
    let e = p
        .plan(&state_at(f32::NAN, 1.0, 0.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("state.pose"), "{e}");
    let e = Planner::new(
        Kinematic::default(),
        Problem {
            map: flat(),
            goal: [5.0, 1.0],
            params: MppiParams {
                lambda: -1.0,
                ..params(8, 0)
            },
            cost: Cost::default(),
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("lambda"), "{e}");
    Ok(())
}
