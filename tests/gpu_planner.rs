//! The GPU-resident MPPI cycle ([`GpuPlanner`]: one submission, one readback) against the CPU
//! planner (`Planner<EngineRollout>` on the CPU backend) for the same seed: costs, first
//! control, kept trajectories, λ = 0, K = 1, two cycles in a row (warm start), a custom cost
//! (CPU-side over read-back trajectories) and the degenerate and refused cases.
//!
//! Tolerances: both planners see the same noise and the same f32 formulas; they differ in the
//! forward's GEMM and reduction order (GPU kernels vs CPU blocking), the compiler's freedom to
//! fuse multiply-adds in the integration and cost, and the order of the weight sum. The
//! engine-based GPU planner already meets the bound (costs within 1e-4 relative, first
//! control within 1e-4) with the same kernels; the resident one is held to the same bound.
//!
//! The clearance term is off in the backend-against-backend comparisons: it charges 500 per
//! metre of terrain rising into the chassis, so it moves with a pose by 500 times the
//! terrain's slope (3 m/m at this map's unknown cells, which read the robot's height), and the
//! two backends' poses, within 1e-4 of each other as the trajectories must be, then move
//! a cost by more than 1e-4 of it. The term is checked on the device against the CPU over the
//! same read-back trajectories instead (`the_clearance_term_runs_on_the_device`), and its
//! kernels against their CPU twins at the unit level.
#![cfg(feature = "gpu")]

mod common;

use std::sync::Arc;

use vertiformer::gpu::{GpuOptions, Style};
use vertiformer::planner::TimingSource;
use vertiformer::planner::resident::GpuPlanner;
use vertiformer::planner::{
    Cost, CostContext, CostWeights, EngineRollout, MppiParams, Plan, Planner, Problem, RobotState,
};
use vertiformer::world::{DeltaFrame, ElevationMap, Fill, Pose};
use vertiformer::{Backend, Engine, Error, Result};

const GOAL: [f32; 2] = [2.5, 1.2];

use common::small_engine as engine;

/// A rough 40 m × 40 m map centred on the origin (0.1 m cells): two crossed swells up to
/// ±0.3 m and a few unknown cells. Large, because the fixture's re-initialised model predicts
/// metre-sized steps: on a small map nearly every pose would be off it and the off-map
/// penalty would swamp the terms worth comparing.
fn rough_map() -> Arc<ElevationMap> {
    let (rows, cols) = (401, 401);
    let heights = (0..rows * cols)
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            if (r * 7 + c * 3) % 97 == 0 {
                return f32::NAN;
            }
            let (x, y) = (c as f32 * 0.1 - 20.0, r as f32 * 0.1 - 20.0);
            0.2 * (1.3 * x).sin() * (0.9 * y).cos() + 0.1 * (3.1 * x + 2.0 * y).sin()
        })
        .collect();
    let map = ElevationMap::new(0.1, [-20.0, -20.0], rows, cols, heights, Fill::RobotHeight);
    Arc::new(map.unwrap())
}

fn rollout(backend: Backend) -> Result<EngineRollout> {
    EngineRollout::new(engine(backend)?, DeltaFrame::Body)
}

/// The GPU rollout on a device opened for a test (`None` where there is none, as
/// `gpu_or_skip`).
fn rollout_on(test: &str, opts: &GpuOptions) -> Option<Result<EngineRollout>> {
    let gpu = common::gpu_with_or_skip(test, opts)?;
    Some(common::small_engine_on(gpu).and_then(|e| EngineRollout::new(e, DeltaFrame::Body)))
}

fn start(map: &ElevationMap, model: &EngineRollout) -> Result<RobotState> {
    model.state_at_rest(map, Pose::planar(0.5, 1.0, 0.05, 0.2))
}

/// The CPU and the resident planner over the same map, goal, parameters and cost.
fn planners(params: MppiParams, cost: Cost) -> Result<(Planner<EngineRollout>, GpuPlanner)> {
    planners_on(params, cost, rollout(Backend::Gpu)?)
}

/// [`planners`] with the resident one over `gpu_rollout`.
fn planners_on(
    params: MppiParams,
    cost: Cost,
    gpu_rollout: EngineRollout,
) -> Result<(Planner<EngineRollout>, GpuPlanner)> {
    let map = rough_map();
    let cpu = Planner::new(
        rollout(Backend::Cpu)?,
        Problem {
            map: map.clone(),
            goal: GOAL,
            params,
            cost: cost.clone(),
        },
    )?;
    let gpu = GpuPlanner::new(
        gpu_rollout,
        Problem {
            map,
            goal: GOAL,
            params,
            cost,
        },
    )?;
    Ok((cpu, gpu))
}

/// The built-in cost without its clearance term (module doc).
fn twin_cost() -> Cost {
    Cost::Builtin(CostWeights {
        clearance: 0.0,
        ..CostWeights::default()
    })
}

/// The bound: costs within 1e-4 relative, the first control within 1e-4; the same best
/// candidate and the new nominal sequences within 1e-4.
fn assert_agree(what: &str, gpu: &Plan, cpu: &Plan) {
    assert_eq!(gpu.costs.len(), cpu.costs.len());
    common::assert_close(
        &format!("{what}: costs"),
        &gpu.costs,
        &common::wide(&cpu.costs),
        1e-4,
        f64::INFINITY,
    );
    for (g, c) in gpu.costs.iter().zip(&cpu.costs) {
        assert!(
            (g - c).abs() <= 1e-4 * c.abs().max(1.0),
            "{what}: cost {g} vs {c}"
        );
    }
    for i in 0..2 {
        assert!(
            (gpu.control[i] - cpu.control[i]).abs() <= 1e-4,
            "{what}: control {:?} vs {:?}",
            gpu.control,
            cpu.control
        );
    }
    assert_eq!(gpu.best, cpu.best, "{what}: best candidate");
    let flat = |p: &Plan| p.nominal.iter().flatten().copied().collect::<Vec<f32>>();
    let (g, c) = (flat(gpu), flat(cpu));
    for (a, b) in g.iter().zip(&c) {
        assert!((a - b).abs() <= 1e-4, "{what}: nominal {g:?} vs {c:?}");
    }
    assert!(
        (gpu.effective_samples - cpu.effective_samples).abs()
            <= 1e-3 * cpu.effective_samples.max(1.0),
        "{what}: effective samples {} vs {}",
        gpu.effective_samples,
        cpu.effective_samples
    );
}

fn params(samples: usize) -> MppiParams {
    MppiParams {
        samples,
        seed: 4,
        ..MppiParams::default()
    }
}

#[test]
fn resident_cycle_matches_the_cpu_planner() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("resident_cycle_matches_the_cpu_planner") else {
        return Ok(());
    };
    resident_cycle_parity(rollout(Backend::Gpu)?)
}

#[test]
fn resident_cycle_matches_the_cpu_planner_in_both_styles() -> Result<()> {
    // The shared style is a discrete GPU's: forced here on the CI's software adapter.
    for style in [Style::Shared, Style::Direct] {
        let test = format!("resident_cycle_matches_the_cpu_planner_in_both_styles ({style})");
        let Some(rollout) = rollout_on(&test, &common::in_style(style)) else {
            return Ok(());
        };
        resident_cycle_parity(rollout?)?;
    }
    Ok(())
}

/// One resident cycle at K = 100 over `gpu_rollout` against the CPU planner: costs, first
/// control, kept trajectories.
fn resident_cycle_parity(gpu_rollout: EngineRollout) -> Result<()> {
    let p = MppiParams {
        keep_trajectories: true,
        ..params(100)
    };
    let (mut cpu, mut gpu) = planners_on(p, twin_cost(), gpu_rollout)?;
    let state = start(cpu.map(), gpu.model())?;
    let (c, g) = (cpu.plan(&state)?, gpu.plan(&state)?);
    assert_agree("K = 100", &g, &c);
    assert!(c.costs.iter().all(|v| v.is_finite()));
    // The comparison covers the terms that matter: every pose on the map (no off-map penalty
    // swamping them) and costs that differ between candidates.
    let (_, cpu_poses) = c.candidates.as_ref().unwrap();
    assert!(cpu_poses.iter().all(|q| cpu.map().contains(q.x, q.y)));
    let (lo, hi) = c
        .costs
        .iter()
        .fold((f32::MAX, 0f32), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(hi > 1.2 * lo, "costs {lo}..{hi}");
    // Kept trajectories: the same [K, N] poses and controls.
    let (cu, cp) = c.candidates.as_ref().unwrap();
    let (gu, gp) = g.candidates.as_ref().unwrap();
    assert_eq!(gu, cu, "candidate controls (same noise, same clamp)");
    let flat = |p: &[Pose]| p.iter().flat_map(|q| q.to_array()).collect::<Vec<f32>>();
    common::assert_close(
        "trajectories",
        &flat(gp),
        &common::wide(&flat(cp)),
        1e-4,
        f64::INFINITY,
    );
    // The start pose's neighbourhood: trajectories really move (a wrong integration that kept
    // every pose at the start would still have matching shapes).
    let last = gp[p.horizon - 1];
    assert!((last.x - state.pose.x).hypot(last.y - state.pose.y) > 1e-3);
    Ok(())
}

#[test]
fn an_averaging_checkpoint_blends_the_same_futures_on_the_device() -> Result<()> {
    // A checkpoint whose steps average two steps of commands (`vertiformer.sampling`): both
    // planners blend each planned command with the one before, the first with the executed
    // command in the history, which must be non-zero for the test to see it.
    let weights = Arc::new(vertiformer::model::Weights {
        sampling: vertiformer::model::Sampling::REFERENCE,
        ..(*common::small_weights()).clone()
    });
    let on = |backend| -> Result<EngineRollout> {
        EngineRollout::new(
            Arc::new(Engine::new(weights.clone(), backend)?),
            DeltaFrame::Body,
        )
    };
    let (cpu_rollout, gpu_rollout) = (on(Backend::Cpu)?, on(Backend::Gpu)?);
    assert_eq!(cpu_rollout.taps(), &[0.5, 0.5]);
    let map = rough_map();
    let problem = |params| Problem {
        map: map.clone(),
        goal: GOAL,
        params,
        cost: twin_cost(),
    };
    let p = MppiParams {
        keep_trajectories: true,
        ..params(100)
    };
    let rest = start(&map, &cpu_rollout)?;
    let moved = Pose {
        x: rest.pose.x + 0.1,
        ..rest.pose
    };
    let state = cpu_rollout.advance(&map, &rest, [0.8, -0.4], moved)?;
    assert_eq!(state.history.commands[5], [0.8, -0.4]);
    assert_eq!(
        state.history.actions[5],
        [0.4, -0.2],
        "half the command, half the rest"
    );
    let (mut cpu, mut gpu) = (
        Planner::new(cpu_rollout, problem(p))?,
        GpuPlanner::new(gpu_rollout, problem(p))?,
    );
    let (c, g) = (cpu.plan(&state)?, gpu.plan(&state)?);
    assert_agree("averaging checkpoint, K = 100", &g, &c);
    // The blend changes the plan: the same candidates through the snapshot blend differ.
    let snapshot = Planner::new(rollout(Backend::Cpu)?, problem(p))?.plan(&state)?;
    let moved_by = c
        .costs
        .iter()
        .zip(&snapshot.costs)
        .map(|(a, b)| (a - b).abs() / b.abs().max(1e-6))
        .fold(0f32, f32::max);
    assert!(moved_by > 1e-3, "blending moved no cost ({moved_by:e})");
    Ok(())
}

#[test]
fn the_attitude_ablation_holds_on_the_device() -> Result<()> {
    // `fkd-no-attitude` through the resident cycle: the integrate kernel takes the rollout's
    // prediction scale, so every kept pose keeps the start's roll and pitch exactly, and the
    // rest of every trajectory is the full model's (patches ignore roll and pitch).
    let Some(_gpu) = common::gpu_or_skip("the_attitude_ablation_holds_on_the_device") else {
        return Ok(());
    };
    let p = MppiParams {
        keep_trajectories: true,
        ..params(16)
    };
    let plan = |rollout: EngineRollout| -> Result<(RobotState, Plan)> {
        let (cpu, mut gpu) = planners_on(p, twin_cost(), rollout)?;
        let state = start(cpu.map(), gpu.model())?;
        let plan = gpu.plan(&state)?;
        Ok((state, plan))
    };
    let (state, full) = plan(rollout(Backend::Gpu)?)?;
    let (_, ablated) = plan(rollout(Backend::Gpu)?.without_predicted_attitude())?;
    let (_, fp) = full.candidates.as_ref().unwrap();
    let (_, ap) = ablated.candidates.as_ref().unwrap();
    assert!(
        fp.iter()
            .any(|q| q.roll != state.pose.roll || q.pitch != state.pose.pitch)
    );
    for (f, a) in fp.iter().zip(ap) {
        assert_eq!(
            (a.roll, a.pitch),
            (state.pose.roll, state.pose.pitch),
            "{a:?}"
        );
        for (x, y) in [(f.x, a.x), (f.y, a.y), (f.z, a.z), (f.yaw, a.yaw)] {
            assert!(
                (x - y).abs() <= 1e-6 * x.abs().max(1.0),
                "{f:?} against {a:?}"
            );
        }
    }
    Ok(())
}

#[test]
fn the_clearance_term_runs_on_the_device() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("the_clearance_term_runs_on_the_device") else {
        return Ok(());
    };
    let p = MppiParams {
        keep_trajectories: true,
        ..params(100)
    };
    let (cpu, mut gpu) = planners(p, Cost::default())?;
    let state = start(cpu.map(), gpu.model())?;
    let g = gpu.plan(&state)?;
    let (controls, poses) = g.candidates.as_ref().unwrap();
    let ctx = CostContext {
        map: cpu.map(),
        goal: GOAL,
        start: state.pose,
    };
    // The CPU's built-in cost over the device's own trajectories, with and without the term.
    let evaluate = |cost: &Cost| {
        let mut out = vec![0.0; p.samples];
        cost.evaluate(&ctx, poses, controls, p.horizon, &mut out);
        out
    };
    let (with, without) = (evaluate(&Cost::default()), evaluate(&twin_cost()));
    common::assert_close("costs", &g.costs, &common::wide(&with), 1e-5, f64::INFINITY);
    for (i, (a, b)) in g.costs.iter().zip(&with).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * b.abs().max(1.0),
            "candidate {i}: {a} vs {b}"
        );
    }
    // The term matters here: some candidates drive where the terrain rises into the chassis.
    let charged = with.iter().zip(&without).filter(|(a, b)| a > b).count();
    assert!(charged > 5, "{charged} candidates pay for clearance");
    Ok(())
}

#[test]
fn two_cycles_in_a_row_agree() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("two_cycles_in_a_row_agree") else {
        return Ok(());
    };
    let (mut cpu, mut gpu) = planners(params(100), twin_cost())?;
    let state = start(cpu.map(), gpu.model())?;
    let (c1, g1) = (cpu.plan(&state)?, gpu.plan(&state)?);
    assert_agree("cycle 1", &g1, &c1);
    for (a, b) in gpu.nominal().iter().zip(cpu.nominal()) {
        assert!((a[0] - b[0]).abs() <= 1e-4 && (a[1] - b[1]).abs() <= 1e-4);
    }
    // The robot executed the first control and arrived nearby (the fixture's re-initialised
    // model predicts metre-sized steps, so its own prediction would leave the map); cycle 2
    // samples new noise (stream 1) around the warm-started nominal, from a window that is no
    // longer at rest.
    let model = gpu.model();
    let arrived = Pose::planar(0.62, 1.03, 0.06, 0.25);
    let advanced = model.advance(cpu.map(), &state, c1.control, arrived)?;
    let (c2, g2) = (cpu.plan(&advanced)?, gpu.plan(&advanced)?);
    assert_agree("cycle 2", &g2, &c2);
    assert_ne!(c1.costs, c2.costs, "cycle 2 draws new noise");
    Ok(())
}

#[test]
fn lambda_zero_and_one_candidate_agree() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("lambda_zero_and_one_candidate_agree") else {
        return Ok(());
    };
    let greedy = MppiParams {
        lambda: 0.0,
        ..params(64)
    };
    let (mut cpu, mut gpu) = planners(greedy, twin_cost())?;
    let state = start(cpu.map(), gpu.model())?;
    let (c, g) = (cpu.plan(&state)?, gpu.plan(&state)?);
    assert_agree("λ = 0", &g, &c);
    assert_eq!(g.effective_samples, 1.0);

    let (mut cpu, mut gpu) = planners(params(1), twin_cost())?;
    let (c, g) = (cpu.plan(&state)?, gpu.plan(&state)?);
    assert_agree("K = 1", &g, &c);
    assert_eq!(g.costs.len(), 1);
    Ok(())
}

#[test]
fn custom_cost_runs_on_the_cpu_over_read_back_trajectories() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("custom_cost_runs_on_the_cpu_over_read_back_trajectories")
    else {
        return Ok(());
    };
    // Straight-line progress along +x plus the built-in terms at half weight: a cost the device
    // does not know.
    let half = CostWeights {
        goal: 0.5,
        terminal: 5.0,
        roll: 2.5,
        pitch: 2.5,
        clearance: 0.0,
        off_map: 500.0,
        ..CostWeights::default()
    };
    let custom = move |ctx: &CostContext<'_>, poses: &[Pose], u: &[[f32; 2]]| -> f32 {
        use vertiformer::planner::TrajectoryCost;
        half.cost(ctx, poses, u) - poses.last().map_or(0.0, |p| p.x - ctx.start.x)
    };
    let (mut cpu, mut gpu) = planners(params(48), Cost::Custom(Arc::new(custom)))?;
    let state = start(cpu.map(), gpu.model())?;
    let (c, g) = (cpu.plan(&state)?, gpu.plan(&state)?);
    assert_agree("custom cost", &g, &c);
    assert!(
        g.candidates.is_none(),
        "trajectories are kept only when asked for"
    );
    Ok(())
}

#[test]
fn no_finite_cost_is_an_error_and_keeps_the_nominal() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("no_finite_cost_is_an_error_and_keeps_the_nominal") else {
        return Ok(());
    };
    // An infinite weight makes every cost infinite (the device writes NaN for it); both
    // planners refuse the cycle and keep the nominal sequence.
    let broken = Cost::Builtin(CostWeights {
        goal: f32::INFINITY,
        ..CostWeights::default()
    });
    let (mut cpu, mut gpu) = planners(params(16), broken)?;
    let state = start(cpu.map(), gpu.model())?;
    let before = gpu.nominal().to_vec();
    let e = gpu.plan(&state).unwrap_err();
    assert!(matches!(e, Error::NoFiniteCost { candidates: 16 }), "{e}");
    let e = e.to_string();
    assert!(e.contains("costs") && e.contains("NaN or infinite"), "{e}");
    assert_eq!(gpu.nominal(), &before[..]);
    let ce = cpu.plan(&state).unwrap_err();
    assert!(matches!(ce, Error::NoFiniteCost { candidates: 16 }), "{ce}");
    assert_eq!(e, ce.to_string());
    Ok(())
}

#[test]
fn refuses_a_cpu_engine_and_too_many_samples() -> Result<()> {
    let map = rough_map();
    let e = GpuPlanner::new(
        rollout(Backend::Cpu)?,
        Problem {
            map: map.clone(),
            goal: GOAL,
            params: params(8),
            cost: Cost::default(),
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("rollout") && e.contains("Backend::Gpu"), "{e}");
    let Some(_gpu) = common::gpu_or_skip("refuses_a_cpu_engine_and_too_many_samples") else {
        return Ok(());
    };
    let w = engine(Backend::Cpu)?.weights().clone();
    let small = Arc::new(Engine::with_max_batch(w, Backend::Gpu, 8)?);
    let model = EngineRollout::new(small, DeltaFrame::Body)?;
    let e = GpuPlanner::new(
        model,
        Problem {
            map,
            goal: GOAL,
            params: params(9),
            cost: Cost::default(),
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("samples") && e.contains("maximum batch of 8"),
        "{e}"
    );
    Ok(())
}

#[test]
fn profiling_splits_the_cycle_and_gives_the_same_plan() -> Result<()> {
    let Some(gpu) = common::gpu_or_skip("profiling_splits_the_cycle_and_gives_the_same_plan")
    else {
        return Ok(());
    };
    let want = if gpu.has_timestamps() {
        TimingSource::DeviceTimestamps
    } else {
        TimingSource::DeviceSubmissions
    };
    profiled_cycle(|| rollout(Backend::Gpu), want)
}

#[test]
fn profiling_without_timestamps_submits_the_parts_apart() -> Result<()> {
    // The branch an adapter without timestamp queries takes, run on one that has them.
    let opts = GpuOptions {
        without_timestamps: true,
        ..GpuOptions::from_env()?
    };
    let test = "profiling_without_timestamps_submits_the_parts_apart";
    if common::gpu_with_or_skip(test, &opts).is_none() {
        return Ok(());
    }
    let make = || rollout_on(test, &opts).expect("a device opened once already");
    profiled_cycle(make, TimingSource::DeviceSubmissions)
}

/// Two resident planners over rollouts from `make`, one profiled: the same plan, every part
/// timed, the profiled timing from `want`.
fn profiled_cycle(
    mut make: impl FnMut() -> Result<EngineRollout>,
    want: TimingSource,
) -> Result<()> {
    let map = rough_map();
    let mut planner = || {
        GpuPlanner::new(
            make()?,
            Problem {
                map: map.clone(),
                goal: GOAL,
                params: params(32),
                cost: Cost::default(),
            },
        )
    };
    let (mut one, mut split) = (planner()?, planner()?);
    split.set_profiling(true);
    let state = start(&map, one.model())?;
    let (a, b) = (one.plan(&state)?, split.plan(&state)?);
    assert_eq!(
        a.costs, b.costs,
        "the same dispatches, only submitted apart"
    );
    assert_eq!(a.nominal, b.nominal);
    let r = b.timing.rollout;
    assert!(r.encode_ms > 0.0 && r.decode_ms > 0.0 && r.patches_ms > 0.0);
    assert!(b.timing.cost_ms > 0.0 && b.timing.update_ms > 0.0);
    assert!(a.timing.total_ms > 0.0);
    // Unprofiled, the cycle is the one submission that runs.
    assert_eq!(a.timing.source, TimingSource::Device);
    println!(
        "profiled on {}: {:?}, encode {:.3} ms, decode {:.3} ms, patches {:.3} ms, other {:.3} ms",
        one.model().engine().adapter(),
        b.timing.source,
        r.encode_ms,
        r.decode_ms,
        r.patches_ms,
        r.other_ms
    );
    assert_eq!(b.timing.source, want);
    // The dispatches are counted whether profiled or not, and are the same ones.
    assert!(a.timing.dispatches > 10, "{:?}", a.timing);
    assert_eq!(a.timing.dispatches, b.timing.dispatches);
    let by_class: f64 = b.timing.gpu_kernels.iter().sum();
    if want == TimingSource::DeviceTimestamps {
        // Every dispatch timed once: summed by kernel class it is what the device steps sum to
        // (`sample_ms` is the host's uploads).
        let steps = r.total_ms() + b.timing.cost_ms + b.timing.update_ms;
        assert!(
            (by_class - steps).abs() <= 1e-6 * steps.max(1.0),
            "by class {by_class} ms, by step {steps} ms"
        );
        assert!(
            b.timing.gpu_kernels[0] > 0.0,
            "no GEMM time: {:?}",
            b.timing
        );
        let other = vertiformer::planner::KERNEL_CLASSES.len() - 1;
        assert_eq!(b.timing.gpu_kernels[other], 0.0, "a kernel without a class");
    } else {
        assert_eq!(by_class, 0.0);
    }
    Ok(())
}

#[test]
fn cycle_picks_where_it_runs() -> Result<()> {
    use vertiformer::planner::{Cycle, Residency};
    let map = rough_map();
    let make = |backend, residency| -> Result<Cycle> {
        let p = params(16);
        Cycle::new(
            rollout(backend)?,
            Problem {
                map: map.clone(),
                goal: GOAL,
                params: p,
                cost: Cost::default(),
            },
            residency,
        )
    };
    assert_eq!(make(Backend::Cpu, Residency::Auto)?.kind(), Residency::Host);
    let e = make(Backend::Cpu, Residency::Resident)
        .unwrap_err()
        .to_string();
    assert!(e.contains("Backend::Gpu"), "{e}");
    let Some(_gpu) = common::gpu_or_skip("cycle_picks_where_it_runs") else {
        return Ok(());
    };
    let (mut resident, mut host) = (
        make(Backend::Gpu, Residency::Auto)?,
        make(Backend::Gpu, Residency::Host)?,
    );
    assert_eq!(
        (resident.kind(), host.kind()),
        (Residency::Resident, Residency::Host)
    );
    let state = start(&map, resident.model())?;
    assert_agree(
        "resident vs host on the GPU",
        &resident.plan(&state)?,
        &host.plan(&state)?,
    );
    Ok(())
}

#[test]
fn dead_candidates_stay_dead_without_poisoning_the_others() -> Result<()> {
    let Some(_gpu) = common::gpu_or_skip("dead_candidates_stay_dead_without_poisoning_the_others")
    else {
        return Ok(());
    };
    // A forward-delta scale near f32's maximum (1.5e38 m per model unit): a candidate whose x
    // or y (the rotation mixes them) overflows to infinity dies, the others live on far off the
    // map, where the patches read the fill. With the fixture model (its patches the reference's
    // crop, having no `vertiformer.patch`) and this seed 30 of the 64 die over the 18 steps
    // (7e37 kills none, 2e38 50). The cost reads only roll and pitch, so survivors keep finite
    // costs and dead ones NaN.
    let huge = |r: EngineRollout| {
        let mut n = *r.normaliser();
        n.pose_scale[0] = 1.5e38;
        r.with_normaliser(n)
    };
    let sideways = |_: &CostContext<'_>, poses: &[Pose], _: &[[f32; 2]]| -> f32 {
        poses.iter().map(|p| p.roll.abs() + p.pitch.abs()).sum()
    };
    let cost = Cost::Custom(Arc::new(sideways));
    let map = rough_map();
    let p = MppiParams {
        keep_trajectories: true,
        ..params(64)
    };
    let mut cpu = Planner::new(
        huge(rollout(Backend::Cpu)?),
        Problem {
            map: map.clone(),
            goal: GOAL,
            params: p,
            cost: cost.clone(),
        },
    )?;
    let mut gpu = GpuPlanner::new(
        huge(rollout(Backend::Gpu)?),
        Problem {
            map,
            goal: GOAL,
            params: p,
            cost,
        },
    )?;
    let state = start(cpu.map(), gpu.model())?;
    let (c, g) = (cpu.plan(&state)?, gpu.plan(&state)?);
    let n = p.horizon;
    let dead = |plan: &Plan| -> Vec<Option<usize>> {
        (0..p.samples)
            .map(|k| {
                plan.trajectory(k, n)
                    .unwrap()
                    .iter()
                    .position(|q| !q.is_finite())
            })
            .collect()
    };
    let (dc, dg) = (dead(&c), dead(&g));
    assert_eq!(dc, dg, "the same candidates die at the same steps");
    let died = dc.iter().filter(|d| d.is_some()).count();
    assert!(
        died > 0 && died < p.samples,
        "{died} of {} died: the test needs both",
        p.samples
    );
    for (k, d) in dc.iter().enumerate() {
        let traj = c.trajectory(k, n).unwrap();
        if let Some(step) = d {
            assert!(
                traj[*step..]
                    .iter()
                    .all(|q| q.to_array().iter().all(|v| v.is_nan())),
                "{k}"
            );
            assert!(c.costs[k].is_nan() && g.costs[k].is_nan(), "{k}");
        } else {
            let (a, b) = (c.costs[k], g.costs[k]);
            assert!(
                (a - b).abs() <= 1e-4 * a.abs().max(1.0),
                "candidate {k}: {a} vs {b}"
            );
        }
    }
    assert_eq!(c.best, g.best);
    for i in 0..2 {
        assert!(
            (c.control[i] - g.control[i]).abs() <= 1e-4,
            "{:?} vs {:?}",
            c.control,
            g.control
        );
    }
    Ok(())
}
