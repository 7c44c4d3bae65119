//! VertiFormer as MPPI's dynamics model: the batched, chunked rollout (chunk 0 encoded once and
//! broadcast, windows slid by `P`) equals a candidate-by-candidate oracle built from plain
//! forwards; MPPI runs on it deterministically; IKD and BC ask the model directly.

mod common;

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vertiformer::planner::{
    Cost, EngineRollout, MppiParams, Planner, Problem, RobotState, RolloutModel,
};
use vertiformer::world::{DeltaFrame, ElevationMap, Fill, Pose, cut_patch};
use vertiformer::{Backend, Engine, Futures, History, Result};

use common::small_engine as engine;

/// A rough 3 m × 2 m map with rocks up to 0.4 m (seeded).
fn rough_map() -> ElevationMap {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (rows, cols) = (41, 61);
    let bumps: Vec<[f32; 3]> = (0..12)
        .map(|_| {
            [
                rng.random_range(0.0..3.0),
                rng.random_range(0.0..2.0),
                rng.random_range(0.05..0.4),
            ]
        })
        .collect();
    let heights = (0..rows * cols)
        .map(|i| {
            let (x, y) = ((i % cols) as f32 * 0.05, (i / cols) as f32 * 0.05);
            bumps
                .iter()
                .map(|b| b[2] * (-((x - b[0]).powi(2) + (y - b[1]).powi(2)) / 0.02).exp())
                .fold(0.0, f32::max)
        })
        .collect();
    ElevationMap::new(0.05, [0.0, 0.0], rows, cols, heights, Fill::RobotHeight).unwrap()
}

fn random_controls(seed: u64, k: usize, n: usize) -> Vec<[f32; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..k * n)
        .map(|_| [rng.random_range(0.0..1.0), rng.random_range(-1.0..1.0)])
        .collect()
}

/// One candidate rolled out with batch-1 forwards, the window kept as plain vectors.
fn oracle(
    engine: &Engine,
    map: &ElevationMap,
    start: &RobotState,
    controls: &[[f32; 2]],
) -> Vec<Pose> {
    let cfg = *engine.config();
    let (t, p, s) = (cfg.history_len, cfg.pred_len, cfg.patch_size);
    let spec = engine.weights().patch;
    let mut patches = start.history.patches.clone();
    let mut actions: Vec<f32> = start.history.actions.iter().flatten().copied().collect();
    let mut deltas: Vec<f32> = start.history.deltas.iter().flatten().copied().collect();
    let mut pose = start.pose;
    let mut out = Vec::new();
    for chunk in controls.chunks(p) {
        let fut: Vec<f32> = chunk.iter().flatten().copied().collect();
        let h = History {
            batch: 1,
            patches: &patches,
            actions: &actions,
            poses: &deltas,
        };
        let pred = engine
            .forward(
                &h,
                &Futures {
                    actions: Some(&fut),
                    poses: None,
                },
            )
            .unwrap();
        for (j, u) in chunk.iter().enumerate() {
            let d: [f32; 6] = pred.poses[j * 6..j * 6 + 6].try_into().unwrap();
            pose = pose.integrate(d, DeltaFrame::Body);
            out.push(pose);
            patches.drain(..s * s);
            patches.extend(cut_patch(map, &pose, &spec).unwrap());
            actions.drain(..2);
            actions.extend_from_slice(u);
            deltas.drain(..6);
            deltas.extend_from_slice(&d);
        }
        assert_eq!(patches.len(), t * s * s);
    }
    out
}

#[test]
fn chunked_batched_rollout_equals_the_per_candidate_oracle() -> Result<()> {
    let engine = engine(Backend::Cpu)?;
    let map = rough_map();
    let mut model = EngineRollout::new(engine.clone(), DeltaFrame::Body)?;
    let state = model.state_at_rest(&map, Pose::planar(1.0, 1.0, 0.0, 0.3))?;
    // Three chunks: the shared chunk 0, chunk 1 slid from the shared window, chunk 2 from
    // per-candidate windows. (Longer horizons only add chaos: the untrained model's chained
    // dynamics double a rounding difference about every step, measured here.)
    let (k, n) = (9, 9);
    let controls = random_controls(5, k, n);
    let mut poses = Vec::new();
    let timing = model.rollout(&map, &state, &controls, k, n, &mut poses)?;
    assert!(timing.encode_ms > 0.0 && timing.decode_ms > 0.0);
    let mut want = Vec::new();
    for c in controls.chunks(n) {
        want.extend(oracle(&engine, &map, &state, c));
    }
    let got: Vec<f32> = poses.iter().flat_map(|p| p.to_array()).collect();
    let want: Vec<f32> = want.iter().flat_map(|p| p.to_array()).collect();
    // Both sides are f32 forwards of the same inputs; they differ only in GEMM blocking
    // (batch 9 vs batch 1 kernels): chunk 0 agrees exactly, each later step about doubles
    // the 1e-7 relative rounding difference (measured: 2e-6 abs at step 5 on poses of
    // magnitude 7), so nine steps stay near 1e-6 relative, well inside 1e-5.
    common::assert_close_f32("rollout poses", &got, &want, 1e-5, 1e-4);
    Ok(())
}

#[test]
fn the_attitude_ablation_keeps_the_starting_attitude_and_nothing_else_changes() -> Result<()> {
    let engine = engine(Backend::Cpu)?;
    let map = rough_map();
    let full = || EngineRollout::new(engine.clone(), DeltaFrame::Body);
    let (mut with, mut without) = (full()?, full()?.without_predicted_attitude());
    let mut state = with.state_at_rest(&map, Pose::planar(1.0, 1.0, 0.0, 0.3))?;
    (state.pose.roll, state.pose.pitch) = (0.05, -0.08);
    let (k, n) = (5, 9);
    let controls = random_controls(9, k, n);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    with.rollout(&map, &state, &controls, k, n, &mut a)?;
    without.rollout(&map, &state, &controls, k, n, &mut b)?;
    // The model predicts some attitude change; the ablation drops exactly that.
    assert!(a.iter().any(|p| p.roll != 0.05 || p.pitch != -0.08));
    for (p, q) in a.iter().zip(&b) {
        assert_eq!((q.roll, q.pitch), (0.05, -0.08), "{q:?}");
        assert_eq!([p.x, p.y, p.z, p.yaw], [q.x, q.y, q.z, q.yaw]);
    }
    let scale = without.prediction_scale();
    assert_eq!((scale[3], scale[4]), (0.0, 0.0));
    assert_eq!(with.prediction_scale(), with.normaliser().pose_scale);
    Ok(())
}

#[test]
fn mppi_on_vertiformer_is_deterministic_and_finite() -> Result<()> {
    let engine = engine(Backend::Cpu)?;
    let map = Arc::new(rough_map());
    let run = || -> Result<_> {
        let model = EngineRollout::new(engine.clone(), DeltaFrame::Body)?;
        let state = model.state_at_rest(&map, Pose::planar(0.5, 1.0, 0.0, 0.0))?;
        let params = MppiParams {
            samples: 64,
            seed: 9,
            ..MppiParams::default()
        };
        let mut planner = Planner::new(
            model,
            Problem {
                map: map.clone(),
                goal: [2.5, 1.0],
                params,
                cost: Cost::default(),
            },
        )?;
        planner.plan(&state)
    };
    let (a, b) = (run()?, run()?);
    assert_eq!(a.costs, b.costs);
    assert_eq!(a.control, b.control);
    assert!(a.costs.iter().all(|c| c.is_finite()));
    Ok(())
}

#[test]
fn the_bf16_planner_commands_what_the_f32_planner_commands() -> Result<()> {
    if !vertiformer::cpu::Isa::has_bf16() {
        println!("skipped: this CPU has no AVX512-BF16 (or the avx512 kernels are capped off)");
        return Ok(());
    }
    let map = Arc::new(rough_map());
    let plan = |precision| -> Result<_> {
        // The trained model: a random-init one predicts noise, under which MPPI's weights are
        // flat and its mean moves with any perturbation.
        let path = common::repo("weights/vertiformer-small.safetensors");
        let (weights, _) = vertiformer::Weights::load(&path, Default::default())?;
        let engine = Arc::new(Engine::with_precision(
            Arc::new(weights),
            Backend::Cpu,
            precision,
        )?);
        let model = EngineRollout::new(engine, DeltaFrame::Body)?;
        let state = model.state_at_rest(&map, Pose::planar(0.5, 1.0, 0.0, 0.0))?;
        let params = MppiParams {
            samples: 256,
            seed: 9,
            ..MppiParams::default()
        };
        let problem = Problem {
            map: map.clone(),
            goal: [2.5, 1.0],
            params,
            cost: Cost::default(),
        };
        Planner::new(model, problem)?.plan(&state)
    };
    let (a, b) = (
        plan(vertiformer::Precision::F32)?,
        plan(vertiformer::Precision::Bf16)?,
    );
    // The same noise, costs within bf16's few 1e-3 of the predictions: MPPI's weighted mean
    // moves by a small part of the sampling spread (0.3 m/s and 0.3 rad/s by default).
    let d = [
        (a.control[0] - b.control[0]).abs(),
        (a.control[1] - b.control[1]).abs(),
    ];
    println!(
        "first control f32 {:?} bf16 {:?}: |difference| {d:?}",
        a.control, b.control
    );
    assert!(
        d[0] <= 0.03 && d[1] <= 0.03,
        "{:?} vs {:?}",
        a.control,
        b.control
    );
    Ok(())
}

#[test]
fn ikd_and_bc_ask_the_model_for_actions() -> Result<()> {
    let engine = engine(Backend::Cpu)?;
    let map = rough_map();
    let model = EngineRollout::new(engine.clone(), DeltaFrame::Body)?;
    let state = model.state_at_rest(&map, Pose::planar(1.0, 1.0, 0.0, 0.0))?;
    let desired: Vec<Pose> = (1..=3)
        .map(|i| Pose::planar(1.0 + 0.1 * i as f32, 1.0, 0.0, 0.0))
        .collect();
    let ikd = model.ikd(&state, &desired)?;
    assert_eq!(ikd.actions.len(), 3);
    // The same numbers as a plain IKD forward with the body-frame deltas (identity stats).
    let h = &state.history;
    let (acts, dels): (Vec<f32>, Vec<f32>) = (
        h.actions.iter().flatten().copied().collect(),
        h.deltas.iter().flatten().copied().collect(),
    );
    let fut = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0].repeat(3);
    let hist = History {
        batch: 1,
        patches: &h.patches,
        actions: &acts,
        poses: &dels,
    };
    let pred = engine.forward(
        &hist,
        &Futures {
            actions: None,
            poses: Some(&fut),
        },
    )?;
    let got: Vec<f32> = ikd.actions.iter().flatten().copied().collect();
    common::assert_close_f32("ikd actions", &got, &pred.actions, 1e-5, 1e-5);
    let bc = model.bc(&state)?;
    assert_eq!((bc.actions.len(), bc.poses.len()), (3, 3));
    assert!(bc.poses.iter().all(|p| p.is_finite()));
    let err = model.ikd(&state, &desired[..2]).unwrap_err().to_string();
    assert!(err.contains("desired poses"), "{err}");
    Ok(())
}

#[test]
fn an_averaging_checkpoint_blends_commands_and_unblends_its_actions() -> Result<()> {
    // `vertiformer.sampling` at 4 samples per step averaged over 8: a step's action is half
    // its command and half the one before ([0.5, 0.5]).
    let weights = Arc::new(vertiformer::model::Weights {
        sampling: vertiformer::model::Sampling::REFERENCE,
        ..(*common::small_weights()).clone()
    });
    let model = EngineRollout::new(
        Arc::new(Engine::new(weights, Backend::Cpu)?),
        DeltaFrame::Body,
    )?;
    assert_eq!(model.taps(), &[0.5, 0.5]);
    let map = rough_map();
    let rest = model.state_at_rest(&map, Pose::planar(1.0, 1.0, 0.0, 0.0))?;
    let state = model.advance(&map, &rest, [0.6, 0.2], Pose::planar(1.1, 1.0, 0.0, 0.0))?;
    // Sums of halves: within an ulp or two of the decimal values.
    let near = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6;
    assert!(near(state.history.actions[5], [0.3, 0.1]));
    let plan = [[0.8, -0.2], [0.4, 0.6], [1.0, 0.0]];
    let blended: Vec<[f32; 2]> = (0..3)
        .map(|g| model.action_of(&state.history, &plan, g))
        .collect();
    for (b, want) in blended.iter().zip([[0.7, 0.0], [0.6, 0.2], [0.7, 0.3]]) {
        assert!(near(*b, want), "{b:?} {want:?}");
    }
    // IKD and BC predict blended actions: the commands that blend to them are the plan.
    let back = model.commands_of(&state.history, &blended, |u| u);
    for (b, p) in back.iter().zip(&plan) {
        assert!(near(*b, *p), "{b:?} {p:?}");
    }
    // Clamped one at a time, each next command is solved against the clamped one.
    let clamp = |u: [f32; 2]| [u[0].clamp(-1.0, 0.7), u[1]];
    let clamped = model.commands_of(&state.history, &blended, clamp);
    assert!(near(clamped[0], [0.7, -0.2]), "{:?}", clamped[0]);
    assert!((clamped[1][0] - 0.5).abs() < 1e-6, "{:?}", clamped[1]);
    Ok(())
}

#[test]
#[cfg(feature = "gpu")]
fn gpu_and_cpu_planners_agree() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("gpu_and_cpu_planners_agree") else {
        return Ok(());
    };
    let map = Arc::new(rough_map());
    let plan = |backend| -> Result<_> {
        let model = EngineRollout::new(engine(backend)?, DeltaFrame::Body)?;
        let state = model.state_at_rest(&map, Pose::planar(0.5, 1.0, 0.0, 0.0))?;
        let params = MppiParams {
            samples: 100,
            seed: 4,
            ..MppiParams::default()
        };
        let mut planner = Planner::new(
            model,
            Problem {
                map: map.clone(),
                goal: [2.5, 1.2],
                params,
                cost: Cost::default(),
            },
        )?;
        planner.plan(&state)
    };
    let (cpu, gpu) = (plan(Backend::Cpu)?, plan(Backend::Gpu)?);
    // The bound: costs within 1e-4 relative, the first control within 1e-4.
    common::assert_close_f32(
        "candidate costs",
        &gpu.costs,
        &cpu.costs,
        1e-4,
        f64::INFINITY,
    );
    for i in 0..2 {
        assert!(
            (gpu.control[i] - cpu.control[i]).abs() <= 1e-4,
            "{:?} vs {:?}",
            gpu.control,
            cpu.control
        );
    }
    Ok(())
}
