//! The `plan` subcommand: closed-loop MPPI (or IKD, BC) planning cycles on a terrain, one line
//! (or JSON object) per cycle, and a picture of what was planned.

use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use vertiformer::eval::ClosedLoop;
use vertiformer::planner::{
    Cost, Driver, DriverConfig, EngineRollout, Mode, MppiParams, Problem, Residency, RobotState,
    Step,
};
use vertiformer::render::{Scene, picture_size, render, save_png};
use vertiformer::sim::{Event, EventRules, Simulator, Vehicle};
use vertiformer::world::terrain::{
    DEFAULT_ROCK_HEIGHT, DEFAULT_SCALE, DEFAULT_WORLD, PAIR_MARGIN, Terrain, TerrainOptions,
    TerrainSpec,
};
use vertiformer::world::{DeltaFrame, ElevationMap, MODEL_HZ, Pose};
use vertiformer::{Engine, Error, Named, Precision, Result};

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

/// What moves the robot between cycles, and the robot's state.
enum Dynamics {
    /// The simulator, watched for events.
    Sim(Box<ClosedLoop>),
    /// The model's first predicted pose.
    Model {
        /// The state the next cycle plans from.
        state: RobotState,
        /// The poses reached, the start first.
        driven: Vec<Pose>,
    },
}

/// Why a run stopped before its last cycle.
#[derive(Clone, Copy)]
enum Stop {
    /// The simulator's event.
    Event(Event),
    /// The model's predicted pose came within the goal tolerance.
    Arrived,
    /// The model's predicted pose left the map.
    LeftMap,
}

impl Stop {
    /// The simulator's event, if that is what stopped the run.
    fn event(self) -> Option<Event> {
        match self {
            Stop::Event(e) => Some(e),
            Stop::Arrived | Stop::LeftMap => None,
        }
    }

    /// What is said when the run stops after `cycles` cycles.
    fn message(self, cycles: usize) -> String {
        match self {
            Stop::Event(e) => format!(
                "{e} after {cycles} cycles ({:.1} s simulated)",
                cycles as f32 / MODEL_HZ
            ),
            Stop::Arrived => format!("reached the goal after {cycles} cycles"),
            Stop::LeftMap => "stopped: the predicted pose left the map".to_string(),
        }
    }
}

impl Dynamics {
    /// What the next cycle plans from.
    fn state(&self) -> &RobotState {
        match self {
            Dynamics::Sim(run) => run.state(),
            Dynamics::Model { state, .. } => state,
        }
    }

    /// The poses reached so far, the start first.
    fn driven(&self) -> &[Pose] {
        match self {
            Dynamics::Sim(run) => run.driven(),
            Dynamics::Model { driven, .. } => driven,
        }
    }

    /// Executes `step`'s control for one model step; why the run stops there, if it does.
    fn advance(
        &mut self,
        driver: &mut Driver,
        step: &Step,
        goal: [f32; 2],
        tolerance: f32,
    ) -> Result<Option<Stop>> {
        match self {
            Dynamics::Sim(run) => Ok(run.step(step.control)?.map(Stop::Event)),
            Dynamics::Model { state, driven } => {
                *state = driver.advance(state, step)?;
                driven.push(state.pose);
                let p = state.pose;
                Ok(if (p.x - goal[0]).hypot(p.y - goal[1]) < tolerance {
                    Some(Stop::Arrived)
                } else if !driver.planner().map().contains(p.x, p.y) {
                    Some(Stop::LeftMap)
                } else {
                    None
                })
            }
        }
    }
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
    /// Arithmetic of the products: `f32`; `bf16` (CPU backend, a CPU with AVX512-BF16); `f16`
    /// weights (GPU backend, an adapter with shader-f16).
    #[arg(long, value_parser = args::named::<Precision>(), default_value_t = Precision::F32)]
    precision: Precision,
    /// Where FKD's MPPI cycle runs: `resident` (the whole cycle on the GPU in one submission),
    /// `host` (a loop around the engine, either backend), `auto` (resident on a GPU backend).
    #[arg(long, value_parser = args::named::<Residency>(), default_value_t = Residency::Auto)]
    residency: Residency,
    /// MPPI candidates K.
    #[arg(long, default_value_t = 1000, allow_hyphen_values = true)]
    samples: usize,
    /// Horizon N in model steps (a multiple of P, at most 180).
    #[arg(long, default_value_t = 18, allow_hyphen_values = true)]
    horizon: usize,
    /// What moves the robot: `sim` (the rigid-body simulator: each cycle's first control runs
    /// for one 1/3 s step and the next cycle plans from the simulated state) or `model` (the
    /// model's own first predicted pose, no simulator).
    #[arg(long, value_enum, default_value = "sim")]
    dynamics: DynamicsArg,
    /// The simulated vehicle (`--dynamics sim`): `crawler` or `climber`; its chassis is also
    /// the one the clearance cost checks.
    #[arg(long, value_parser = args::named::<Vehicle>(), default_value_t = Vehicle::Crawler)]
    vehicle: Vehicle,
    /// Planning cycles (stops early at an event; at most 3600).
    #[arg(long, default_value_t = 180, value_parser = cycles, allow_hyphen_values = true)]
    cycles: usize,
    /// MPPI's temperature and speed floor.
    #[command(flatten)]
    tuning: args::MppiTuning,
    /// Tallest rock of a `rocks` testbed (m).
    #[arg(long, default_value_t = DEFAULT_ROCK_HEIGHT, value_parser = args::rock_height)]
    rock_height: f32,
    /// Seed of the MPPI noise (and of `rocks` without its own).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    seed: u64,
    /// Distance to the goal that counts as arrived (m).
    #[arg(long, default_value_t = 0.15, value_parser = args::positive, allow_hyphen_values = true)]
    goal_tolerance: f32,
    /// Where to write the picture.
    #[arg(long, default_value = "plan.png")]
    out: PathBuf,
    /// Picture width in pixels.
    #[arg(long, default_value_t = 900, allow_hyphen_values = true)]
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
    #[arg(long, allow_hyphen_values = true)]
    heads: Option<usize>,
}

/// The most planning cycles one run drives: 3600, twenty minutes at the model's 3 Hz (one cycle
/// per model step), far past any testbed crossing; more is a typo that would run for hours.
const MAX_CYCLES: usize = 3600;

fn cycles(s: &str) -> std::result::Result<usize, String> {
    let n: usize = s.parse().map_err(|e| format!("`{s}`: {e}"))?;
    if n == 0 {
        return Err("0 cycles plan nothing: give at least 1".into());
    }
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
    /// Where the MPPI cycle's time went (FKD).
    #[serde(skip_serializing_if = "Option::is_none")]
    breakdown: Option<Breakdown>,
    /// `sim` (`pose` is the simulated one) or `model` (the model's prediction).
    dynamics: &'a str,
    /// The event that ended the run after this cycle (`goal`, `rollover`, `stuck`, `off_map`,
    /// `timeout`), else null.
    event: Option<&'a str>,
}

/// An MPPI cycle's time by phase (ms), as `plan --json` reports it.
#[derive(serde::Serialize)]
struct Breakdown {
    sample_ms: f64,
    encode_ms: f64,
    decode_ms: f64,
    patches_ms: f64,
    other_ms: f64,
    cost_ms: f64,
    update_ms: f64,
    /// The GPU-resident cycle's dispatch count.
    #[serde(skip_serializing_if = "Option::is_none")]
    dispatches: Option<usize>,
}

impl Breakdown {
    fn of(t: &vertiformer::planner::CycleTiming) -> Breakdown {
        Breakdown {
            sample_ms: t.sample_ms,
            encode_ms: t.rollout.encode_ms,
            decode_ms: t.rollout.decode_ms,
            patches_ms: t.rollout.patches_ms,
            other_ms: t.rollout.other_ms,
            cost_ms: t.cost_ms,
            update_ms: t.update_ms,
            dispatches: (t.dispatches > 0).then_some(t.dispatches),
        }
    }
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

/// The run's start `x, y, yaw`, its goal `x, y` and the name of where the start came from
/// (for errors): the options, else the terrain's first pair, facing the goal. Both checked to
/// lie on the map, the yaw to be in radians.
fn ends(args: &PlanArgs, t: &Terrain) -> Result<([f32; 3], [f32; 2], &'static str)> {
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
    let start_arg = if args.start.is_some() {
        "--start"
    } else {
        "--start (the terrain's)"
    };
    let goal_arg = if args.goal.is_some() {
        "--goal"
    } else {
        "--goal (the terrain's)"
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
    Ok((start, goal, start_arg))
}

/// The engine's rollout with the delta scale `--pose-scale` gives, else the checkpoint's (a
/// note when it has none).
fn rollout(args: &PlanArgs, engine: &Arc<Engine>) -> Result<EngineRollout> {
    let rollout = EngineRollout::new(engine.clone(), DeltaFrame::Body)?;
    if let Some(s) = args.pose_scale {
        return Ok(rollout.with_pose_scale(s));
    }
    if engine.weights().stats.pose_diff_max.is_none() {
        eprintln!(
            "note: the checkpoint has no vertiformer.stats pose_diff_max: deltas are taken in metres and radians as predicted (pass --pose-scale)"
        );
    }
    Ok(rollout)
}

/// The robot at rest at `start`, moved as `--dynamics` says.
fn dynamics(
    args: &PlanArgs,
    rollout: &EngineRollout,
    map: &Arc<ElevationMap>,
    (start, goal, start_arg): ([f32; 3], [f32; 2], &str),
) -> Result<Dynamics> {
    Ok(match args.dynamics {
        DynamicsArg::Sim => {
            let sim = Simulator::new(map.clone(), args.vehicle.params(), start)
                .map_err(|e| Error::input(start_arg, format!("the simulated crawler: {e}")))?;
            let rules = EventRules {
                goal_tolerance: args.goal_tolerance,
                // The run's length: the last cycle's step ends it as a timeout.
                time_limit: args.cycles as f32 / MODEL_HZ - 1e-3,
                ..EventRules::new(goal)
            };
            let engine = rollout.engine();
            Dynamics::Sim(Box::new(ClosedLoop::new(
                sim,
                rules,
                engine.config().history_len,
                engine.weights().patch,
                engine.weights().sampling,
            )?))
        }
        DynamicsArg::Model => {
            let z = map.height_at(start[0], start[1], 0.0);
            let state =
                rollout.state_at_rest(map, Pose::planar(start[0], start[1], z, start[2]))?;
            let driven = vec![state.pose];
            Dynamics::Model { state, driven }
        }
    })
}

/// A progress bar over the cycles, unless the output is JSON or a single cycle.
fn progress(args: &PlanArgs) -> Option<ProgressBar> {
    (!args.json && args.cycles > 1).then(|| {
        let b = ProgressBar::new(args.cycles as u64);
        b.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} cycles, {elapsed} ({eta} left)")
                .expect("a valid template"),
        );
        b
    })
}

/// Prints what cycle `cycle` did (`step`, reaching `pose`), as a JSON line or a text line.
fn report(
    args: &PlanArgs,
    backend: Backend,
    (cycle, step, pose): (usize, &Step, Pose),
    goal: [f32; 2],
    stop: Option<Stop>,
    bar: Option<&ProgressBar>,
) -> Result<()> {
    let dist = (pose.x - goal[0]).hypot(pose.y - goal[1]);
    let line = CycleLine {
        cycle,
        control: step.control,
        best_cost: step.best_cost,
        cycle_ms: step.ms,
        backend: backend.name(),
        mode: args.mode.name(),
        pose: pose.to_array(),
        distance_to_goal: dist,
        mppi_ms: step.plan.as_ref().map(|p| p.timing.total_ms),
        effective_samples: step.plan.as_ref().map(|p| p.effective_samples),
        breakdown: step.plan.as_ref().map(|p| Breakdown::of(&p.timing)),
        dynamics: match args.dynamics {
            DynamicsArg::Sim => "sim",
            DynamicsArg::Model => "model",
        },
        event: stop.and_then(Stop::event).map(Event::name),
    };
    line.check()?;
    if args.json {
        println!("{}", serde_json::to_string(&line).expect("serialisable"));
        return Ok(());
    }
    let msg = format!(
        "cycle {cycle:3}: control ({:+.3} m/s, {:+.3} rad/s), best cost {:10.3}, \
         {:8.1} ms, at ({:+.2}, {:+.2}), {dist:.2} m to go",
        step.control[0], step.control[1], step.best_cost, step.ms, pose.x, pose.y
    );
    match bar {
        Some(b) if !b.is_hidden() => b.println(msg),
        _ => println!("{msg}"),
    }
    Ok(())
}

/// Runs `vertiformer plan`.
pub fn run(args: &PlanArgs) -> Result<()> {
    let engine = Arc::new(commands::engine(
        args.weights.as_deref(),
        args.heads,
        (args.backend, args.precision),
    )?);
    let t = terrain(args)?;
    let mut inputs: Vec<(&str, &std::path::Path)> =
        t.files.iter().map(|f| ("--terrain", f.as_path())).collect();
    if let Some(w) = &args.weights {
        inputs.push(("--weights", w));
    }
    vertiformer::files::check_output("--out", &args.out, &inputs)?;
    let (start, goal, start_arg) = ends(args, &t)?;
    // The picture's size is checked before the cycles run, not after.
    picture_size(&t.map, args.width)?;
    let map = Arc::new(t.map);
    let rollout = rollout(args, &engine)?;
    let mut dynamics = dynamics(args, &rollout, &map, (start, goal, start_arg))?;
    let problem = Problem {
        params: MppiParams {
            samples: args.samples,
            horizon: args.horizon,
            seed: args.seed,
            keep_trajectories: true,
            ..args.tuning.apply(MppiParams::default())
        },
        cost: Cost::for_body(args.vehicle.params().body()),
        ..Problem::new(map.clone(), goal)
    };
    let config = DriverConfig {
        traversability: args.limits.traversability(),
        residency: args.residency,
        ..DriverConfig::new(args.mode, [start[0], start[1]])
    };
    let mut driver = Driver::new(rollout, problem, &config)?;
    eprintln!(
        "planning on {} ({}): {} mode ({} cycle), K = {}, N = {}, {} on {}, from ({:.2}, {:.2}) to ({:.2}, {:.2})",
        t.name,
        match args.dynamics {
            DynamicsArg::Sim => "driving in the simulator",
            DynamicsArg::Model => "moved by the model's own prediction",
        },
        args.mode,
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
    let bar = progress(args);
    let mut last: Option<(Pose, Step)> = None;
    let mut stop = None;
    for cycle in 0..args.cycles {
        let from = dynamics.state().pose;
        let step = driver.step(dynamics.state())?;
        stop = dynamics.advance(&mut driver, &step, goal, args.goal_tolerance)?;
        let reached = (cycle, &step, dynamics.state().pose);
        report(args, engine.backend(), reached, goal, stop, bar.as_ref())?;
        if let Some(b) = &bar {
            b.inc(1);
        }
        last = Some((from, step));
        if let Some(s) = stop {
            eprintln!("{}", s.message(cycle + 1));
            break;
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    picture(
        args,
        &map,
        &driver,
        dynamics.driven(),
        last.as_ref(),
        (goal, stop),
    )
}

/// Draws the run: the last cycle's candidates and chosen sequence, the poses driven, the
/// global path; titled with the event that ended it.
fn picture(
    args: &PlanArgs,
    map: &ElevationMap,
    driver: &Driver,
    driven: &[Pose],
    last: Option<&(Pose, Step)>,
    (goal, stop): ([f32; 2], Option<Stop>),
) -> Result<()> {
    let candidates = last.and_then(|(_, s)| s.plan.as_ref()).and_then(|p| {
        p.candidates
            .as_ref()
            .map(|(_, poses)| (poses.as_slice(), args.horizon, p.costs.as_slice()))
    });
    let waypoints = driver
        .global_path()
        .map(|g| g.waypoints().to_vec())
        .unwrap_or_default();
    let scene = Scene {
        map,
        candidates,
        driven,
        from: last.map_or(driven[0], |(p, _)| *p),
        chosen: last.map_or(&[][..], |(_, s)| &s.expected),
        waypoints: &waypoints,
        start: driven[0],
        goal,
        title: stop.and_then(Stop::event).map(Event::name),
    };
    save_png(&render(&scene, args.width)?, &args.out)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
