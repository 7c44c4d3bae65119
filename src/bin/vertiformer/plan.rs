//! The `plan` subcommand: closed-loop MPPI (or IKD, BC) planning cycles on a terrain, one line
//! (or JSON object) per cycle, and a picture of what was planned.

use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use vertiformer::planner::cycle::Residency;
use vertiformer::planner::drive::{Driver, Mode, Step};
use vertiformer::planner::{Cost, EngineRollout, MppiParams, RobotState};
use vertiformer::render::{Scene, picture_size, render, save_png};
use vertiformer::sim::{Event, EventMonitor, EventRules, Simulator, VehicleParams};
use vertiformer::world::terrain::{
    DEFAULT_ROCK_HEIGHT, DEFAULT_SCALE, DEFAULT_WORLD, PAIR_MARGIN, Terrain, TerrainOptions,
    TerrainSpec,
};
use vertiformer::world::{DeltaFrame, PatchSpec, Pose};
use vertiformer::{Error, Named, Result};

use crate::{args, commands};
use vertiformer::Backend;

/// The `--dynamics` values.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum DynamicsArg {
    /// The rapier3d simulator of the rock crawler.
    Sim,
    /// The model's own prediction.
    Model,
}

/// What moves the robot between cycles.
enum Dynamics {
    /// The simulator and the events it is watched for.
    Sim(Box<Simulator>, EventMonitor),
    /// The model's first predicted pose.
    Model,
}

/// Arguments of `vertiformer plan`.
#[derive(Args)]
pub struct PlanArgs {
    /// Checkpoint. Default: the bundled trained small model (weights/vertiformer-small.safetensors).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Terrain: `rocks[:SEED]` (a generated rock testbed), a built-in Verti-Bench world
    /// (`world7`, ...), a Verti-Bench `worldN.json`, or a heightmap file (`.npy`,
    /// `.safetensors`, `.png`, `.bmp`; with --start and --goal). Default: the built-in world.
    #[arg(long)]
    terrain: Option<String>,
    /// Verti-Bench scale factor (every length and height).
    #[arg(long, default_value_t = DEFAULT_SCALE, value_parser = args::positive, allow_hyphen_values = true)]
    scale: f32,
    /// Metres per cell of a heightmap file.
    #[arg(long, default_value_t = 0.02, value_parser = args::positive, allow_hyphen_values = true)]
    resolution: f32,
    /// Start `x,y,yaw` (m, m, rad; on the map, |yaw| ≤ 2π). Default: the terrain's first start,
    /// facing the goal.
    #[arg(long, value_parser = args::floats::<3>, allow_hyphen_values = true)]
    start: Option<[f32; 3]>,
    /// Goal `x,y` (m, on the map). Default: the terrain's first goal.
    #[arg(long, value_parser = args::floats::<2>, allow_hyphen_values = true)]
    goal: Option<[f32; 2]>,
    /// How the model chooses controls.
    #[arg(long, value_parser = args::named::<Mode>(), default_value_t = Mode::Fkd)]
    mode: Mode,
    /// Backend.
    #[arg(long, value_parser = args::named::<Backend>(), default_value_t = Backend::Auto)]
    backend: Backend,
    /// Where FKD's MPPI cycle runs: `resident` (the whole cycle on the GPU in one submission),
    /// `host` (a loop around the engine, either backend), `auto` (resident on a GPU backend).
    #[arg(long, value_parser = args::named::<Residency>(), default_value_t = Residency::Auto)]
    residency: Residency,
    /// MPPI candidates K.
    #[arg(long, default_value_t = 1000)]
    samples: usize,
    /// Horizon N in model steps (a multiple of P, at most 180).
    #[arg(long, default_value_t = 18)]
    horizon: usize,
    /// What moves the robot: `sim` (the rigid-body simulator: each cycle's first control runs
    /// for one 1/3 s step and the next cycle plans from the simulated state) or `model` (the
    /// model's own first predicted pose, no simulator).
    #[arg(long, value_enum, default_value = "sim")]
    dynamics: DynamicsArg,
    /// Planning cycles (stops early at an event; at most 3600).
    #[arg(long, default_value_t = 180, value_parser = cycles)]
    cycles: usize,
    /// MPPI's temperature and speed floor.
    #[command(flatten)]
    tuning: args::MppiTuning,
    /// Tallest rock of a `rocks` testbed (m).
    #[arg(long, default_value_t = DEFAULT_ROCK_HEIGHT, value_parser = args::positive)]
    rock_height: f32,
    /// Seed of the MPPI noise (and of `rocks` without its own).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Distance to the goal that counts as arrived (m).
    #[arg(long, default_value_t = 0.15, value_parser = args::positive, allow_hyphen_values = true)]
    goal_tolerance: f32,
    /// Where to write the picture.
    #[arg(long, default_value = "plan.png")]
    out: PathBuf,
    /// Picture width in pixels.
    #[arg(long, default_value_t = 900)]
    width: u32,
    /// One JSON object per cycle on stdout instead of text.
    #[arg(long)]
    json: bool,
    /// The IKD/BC global planner's limits.
    #[command(flatten)]
    limits: args::GlobalLimits,
    /// Per-step pose delta scale `dx,dy,dz,droll,dpitch,dyaw`: metres and radians per model
    /// unit (overrides the checkpoint's `pose_diff_max`). Default: the checkpoint's statistics,
    /// the identity without them.
    #[arg(long, value_parser = args::nonzero_floats::<6>, allow_hyphen_values = true)]
    pose_scale: Option<[f32; 6]>,
    /// Attention heads override.
    #[arg(long)]
    heads: Option<usize>,
}

/// The most planning cycles one run drives: 3600, twenty minutes at the model's 3 Hz (one cycle
/// per model step), far past any testbed crossing; more is a typo that would run for hours.
const MAX_CYCLES: usize = 3600;

fn cycles(s: &str) -> std::result::Result<usize, String> {
    let n: usize = s.parse().map_err(|e| format!("`{s}`: {e}"))?;
    if n <= MAX_CYCLES {
        Ok(n)
    } else {
        Err(format!(
            "{n} cycles is more than {MAX_CYCLES}: each cycle is one 1/3 s model step, so \
             {MAX_CYCLES} drive for twenty minutes"
        ))
    }
}

/// The largest start yaw accepted: 2π. A yaw is an angle in radians, and every angle has a
/// value in [−2π, 2π]; a larger one is degrees or a typo (and at 1e30 no f32 angle is left).
const MAX_YAW: f32 = std::f32::consts::TAU;

fn terrain(args: &PlanArgs) -> Result<Terrain> {
    let spec = args.terrain.as_deref().unwrap_or(DEFAULT_WORLD);
    TerrainSpec::parse(spec)?.load(&TerrainOptions {
        scale: args.scale,
        resolution: args.resolution,
        seed: args.seed,
        rock_height: args.rock_height,
    })
}

/// One JSON line per cycle.
#[derive(serde::Serialize)]
struct CycleLine<'a> {
    cycle: usize,
    control: [f32; 2],
    best_cost: f32,
    cycle_ms: f64,
    backend: &'a str,
    mode: &'a str,
    pose: [f32; 6],
    distance_to_goal: f32,
    /// The MPPI cycle alone (FKD), without the rollout of the chosen sequence.
    #[serde(skip_serializing_if = "Option::is_none")]
    mppi_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    effective_samples: Option<f32>,
    /// `sim` (`pose` is the simulated one) or `model` (the model's prediction).
    dynamics: &'a str,
    /// The event that ended the run after this cycle (`goal`, `rollover`, `stuck`, `off_map`,
    /// `timeout`), else null.
    event: Option<&'a str>,
}

impl CycleLine<'_> {
    /// Errors naming the cycle and the field when a number of the result is NaN or infinite:
    /// a run never reports (or exits 0 after) a non-finite result.
    fn check(&self) -> Result<()> {
        let fields = [
            ("control", self.control.to_vec()),
            ("best_cost", vec![self.best_cost]),
            ("pose", self.pose.to_vec()),
            ("distance_to_goal", vec![self.distance_to_goal]),
        ];
        for (name, values) in fields {
            if !values.iter().all(|v| v.is_finite()) {
                return Err(Error::input(
                    format!("cycle {} {name}", self.cycle),
                    format!(
                        "{values:?} is not finite (a bad model output?): stopping, no picture written"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Runs `vertiformer plan`.
pub fn run(args: &PlanArgs) -> Result<()> {
    let engine = Arc::new(commands::engine(
        args.weights.as_deref(),
        args.heads,
        args.backend,
    )?);
    let t = terrain(args)?;
    let mut inputs: Vec<(&str, &std::path::Path)> =
        t.files.iter().map(|f| ("--terrain", f.as_path())).collect();
    if let Some(w) = &args.weights {
        inputs.push(("--weights", w));
    }
    vertiformer::files::refuse_same_file("--out", &args.out, &inputs)?;
    let (start, goal) = match (
        args.start,
        args.goal,
        t.pairs_inside(PAIR_MARGIN).first().copied(),
    ) {
        (Some(s), Some(g), _) => (s, g),
        (s, g, Some((ps, pg))) => {
            let goal = g.unwrap_or(pg);
            let s = s.unwrap_or([ps[0], ps[1], (goal[1] - ps[1]).atan2(goal[0] - ps[0])]);
            (s, goal)
        }
        _ => {
            return Err(Error::input(
                "start/goal",
                format!("{} has no start/goal pair: pass --start and --goal", t.name),
            ));
        }
    };
    let (start_arg, goal_arg) = match (args.start, args.goal) {
        (Some(_), Some(_)) => ("--start", "--goal"),
        (s, g) => (
            if s.is_some() {
                "--start"
            } else {
                "--start (the terrain's)"
            },
            if g.is_some() {
                "--goal"
            } else {
                "--goal (the terrain's)"
            },
        ),
    };
    t.map.check_contains(start_arg, start[0], start[1])?;
    if start[2].abs() > MAX_YAW {
        return Err(Error::input(
            start_arg,
            format!(
                "yaw {:?} rad is outside [−2π, 2π]: give the heading in radians (wrap it first)",
                start[2]
            ),
        ));
    }
    t.map.check_contains(goal_arg, goal[0], goal[1])?;
    // The picture's size is checked before the cycles run, not after.
    picture_size(&t.map, args.width)?;
    let map = Arc::new(t.map);
    let spec = PatchSpec::new(engine.config().patch_size);
    let mut rollout = EngineRollout::new(engine.clone(), spec, DeltaFrame::Body)?;
    let scale = match args.pose_scale {
        Some(s) => Some(s),
        None => {
            if engine.weights().stats.pose_diff_max.is_none() {
                eprintln!(
                    "note: the checkpoint has no vertiformer.stats pose_diff_max: deltas are taken in metres and radians as predicted (pass --pose-scale)"
                );
            }
            None
        }
    };
    if let Some(s) = scale {
        rollout = rollout.with_pose_scale(s);
    }
    let mut dynamics = match args.dynamics {
        DynamicsArg::Sim => {
            let sim = Simulator::new(map.clone(), VehicleParams::default(), start)
                .map_err(|e| Error::input(start_arg, format!("the simulated crawler: {e}")))?;
            let rules = EventRules {
                goal_tolerance: args.goal_tolerance,
                // The run's length: the last cycle's step ends it as a timeout.
                time_limit: args.cycles as f32 / 3.0 - 1e-3,
                ..EventRules::new(goal)
            };
            let monitor = EventMonitor::new(rules, &map)?;
            Dynamics::Sim(Box::new(sim), monitor)
        }
        DynamicsArg::Model => Dynamics::Model,
    };
    let first = match &dynamics {
        Dynamics::Sim(sim, _) => sim.state().pose,
        Dynamics::Model => {
            let z = map.height_at(start[0], start[1], 0.0);
            Pose::planar(start[0], start[1], z, start[2])
        }
    };
    let mut state: RobotState = rollout.state_at_rest(&map, first)?;
    let params = MppiParams {
        samples: args.samples,
        horizon: args.horizon,
        seed: args.seed,
        keep_trajectories: true,
        ..args.tuning.apply(MppiParams::default())
    };
    let mode = args.mode;
    let mut driver = Driver::new(
        mode,
        rollout,
        map.clone(),
        [start[0], start[1]],
        goal,
        params,
        Cost::default(),
        &args.limits.traversability(),
        0.5 / 3.0,
        args.residency,
    )?;
    eprintln!(
        "planning on {} ({}): {} mode ({} cycle), K = {}, N = {}, {} on {}, from ({:.2}, {:.2}) to ({:.2}, {:.2})",
        t.name,
        match args.dynamics {
            DynamicsArg::Sim => "driving in the simulator",
            DynamicsArg::Model => "moved by the model's own prediction",
        },
        mode,
        driver.planner().kind(),
        args.samples,
        args.horizon,
        engine.backend(),
        engine.adapter(),
        start[0],
        start[1],
        goal[0],
        goal[1]
    );
    let bar = (!args.json && args.cycles > 1).then(|| {
        let b = ProgressBar::new(args.cycles as u64);
        b.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} cycles, {elapsed} ({eta} left)")
                .expect("a valid template"),
        );
        b
    });
    let mut driven = vec![state.pose];
    let mut last: Option<(Pose, Step)> = None;
    let mut event = None;
    for cycle in 0..args.cycles {
        let step = driver.step(&state)?;
        let next = match &mut dynamics {
            Dynamics::Sim(sim, monitor) => {
                let s = sim.step(step.control)?;
                event = monitor.check(&s);
                driver
                    .planner()
                    .model()
                    .advance(&map, &state, step.control, s.pose)?
            }
            Dynamics::Model => driver.advance(&state, &step)?,
        };
        let dist = (next.pose.x - goal[0]).hypot(next.pose.y - goal[1]);
        let line = CycleLine {
            cycle,
            control: step.control,
            best_cost: step.best_cost,
            cycle_ms: step.ms,
            backend: engine.backend().name(),
            mode: mode.name(),
            pose: next.pose.to_array(),
            distance_to_goal: dist,
            mppi_ms: step.plan.as_ref().map(|p| p.timing.total_ms),
            effective_samples: step.plan.as_ref().map(|p| p.effective_samples),
            dynamics: match args.dynamics {
                DynamicsArg::Sim => "sim",
                DynamicsArg::Model => "model",
            },
            event: event.map(Event::name),
        };
        line.check()?;
        if args.json {
            println!("{}", serde_json::to_string(&line).expect("serialisable"));
        } else {
            let msg = format!(
                "cycle {cycle:3}: control ({:+.3} m/s, {:+.3} rad/s), best cost {:10.3}, \
                 {:8.1} ms, at ({:+.2}, {:+.2}), {dist:.2} m to go",
                step.control[0], step.control[1], step.best_cost, step.ms, next.pose.x, next.pose.y
            );
            match &bar {
                Some(b) if !b.is_hidden() => b.println(msg),
                _ => println!("{msg}"),
            }
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
        last = Some((state.pose, step));
        state = next;
        driven.push(state.pose);
        if let Some(e) = event {
            eprintln!(
                "{e} after {} cycles ({:.1} s simulated)",
                cycle + 1,
                (cycle + 1) as f32 / 3.0
            );
            break;
        }
        if matches!(dynamics, Dynamics::Model) {
            if dist < args.goal_tolerance {
                eprintln!("reached the goal after {} cycles", cycle + 1);
                break;
            }
            if !map.contains(state.pose.x, state.pose.y) {
                eprintln!("stopped: the predicted pose left the map");
                break;
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let candidates = last
        .as_ref()
        .and_then(|(_, s)| s.plan.as_ref())
        .and_then(|p| {
            p.candidates
                .as_ref()
                .map(|(_, poses)| (poses.as_slice(), args.horizon, p.costs.as_slice()))
        });
    let waypoints = driver
        .global_path()
        .map(|g| g.waypoints().to_vec())
        .unwrap_or_default();
    let scene = Scene {
        map: &map,
        candidates,
        driven: &driven,
        from: last.as_ref().map_or(driven[0], |(p, _)| *p),
        chosen: last.as_ref().map_or(&[][..], |(_, s)| &s.expected),
        waypoints: &waypoints,
        start: driven[0],
        goal,
        title: event.map(Event::name),
    };
    save_png(&render(&scene, args.width)?, &args.out)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
