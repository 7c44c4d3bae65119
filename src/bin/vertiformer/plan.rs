//! The `plan` subcommand: closed-loop MPPI (or IKD, BC) planning cycles on a terrain, one line
//! (or JSON object) per cycle, and a picture of what was planned.

use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use vertiformer::planner::cycle::Residency;
use vertiformer::planner::drive::{Driver, Mode, Step};
use vertiformer::planner::global::Traversability;
use vertiformer::planner::render::{Scene, render, save_png};
use vertiformer::planner::terrain::{
    DEFAULT_SCALE, DEFAULT_WORLD, MapOptions, RockTestbed, World, load_map,
};
use vertiformer::planner::{
    Cost, DeltaFrame, ElevationMap, EngineRollout, MppiParams, PatchSpec, Pose, RobotState,
};
use vertiformer::{Error, Result};

use crate::{BackendArg, commands};

/// The `--mode` values.
#[derive(Clone, Copy, clap::ValueEnum)]
enum ModeArg {
    /// Forward kinodynamics inside MPPI.
    Fkd,
    /// Inverse kinodynamics along a global A* path.
    Ikd,
    /// Behaviour cloning (history only).
    Bc,
}

/// Arguments of `vertiformer plan`.
#[derive(Args)]
pub struct PlanArgs {
    /// Checkpoint. Default: the bundled small checkpoint (untrained).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Terrain: `rocks[:SEED]` (a generated rock testbed), a built-in Verti-Bench world
    /// (`world7`, ...), a Verti-Bench `worldN.json`, or a heightmap file (`.npy`,
    /// `.safetensors`, `.png`, `.bmp`; with --start and --goal). Default: the built-in world.
    #[arg(long)]
    terrain: Option<String>,
    /// Verti-Bench scale factor (every length and height).
    #[arg(long, default_value_t = DEFAULT_SCALE)]
    scale: f32,
    /// Metres per cell of a heightmap file.
    #[arg(long, default_value_t = 0.02)]
    resolution: f32,
    /// Start `x,y,yaw` (m, m, rad). Default: the terrain's first start, facing the goal.
    #[arg(long, value_parser = parse_floats::<3>, allow_hyphen_values = true)]
    start: Option<[f32; 3]>,
    /// Goal `x,y` (m). Default: the terrain's first goal.
    #[arg(long, value_parser = parse_floats::<2>, allow_hyphen_values = true)]
    goal: Option<[f32; 2]>,
    /// How the model chooses controls.
    #[arg(long, value_enum, default_value = "fkd")]
    mode: ModeArg,
    /// Backend.
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendArg,
    /// Where FKD's MPPI cycle runs: `resident` (the whole cycle on the GPU in one submission),
    /// `host` (a loop around the engine, either backend), `auto` (resident on a GPU backend).
    #[arg(long, default_value = "auto")]
    residency: Residency,
    /// MPPI candidates K.
    #[arg(long, default_value_t = 1000)]
    samples: usize,
    /// Horizon N in model steps (a multiple of P).
    #[arg(long, default_value_t = 18)]
    horizon: usize,
    /// Planning cycles (stops early at the goal).
    #[arg(long, default_value_t = 20)]
    cycles: usize,
    /// Seed of the MPPI noise (and of `rocks` without its own).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Distance to the goal that counts as arrived (m).
    #[arg(long, default_value_t = 0.15)]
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
    /// IKD/BC global planner: highest traversable step under the footprint (m).
    #[arg(long, default_value_t = Traversability::default().max_step)]
    max_step: f32,
    /// IKD/BC global planner: steepest traversable slope (rad).
    #[arg(long, default_value_t = Traversability::default().max_slope)]
    max_slope: f32,
    /// Per-step pose delta scale `dx,dy,dz,droll,dpitch,dyaw` (overrides the checkpoint's
    /// `pose_diff_max`). Default: the checkpoint's statistics; for the bundled checkpoint,
    /// which has none, a robot-sized demo scale.
    #[arg(long, value_parser = parse_floats::<6>)]
    pose_scale: Option<[f32; 6]>,
    /// Attention heads override.
    #[arg(long)]
    heads: Option<usize>,
}

/// Pose delta scale for the bundled (untrained, statistics-free) checkpoint: per 1/3 s step
/// about what the paper's 1/10-scale robot does (0.15 m forward, 0.05 m sideways, 0.03 m up,
/// 0.05 rad of roll and pitch, 0.25 rad of yaw), so the untrained model's O(1) outputs move it
/// at a robot's pace instead of metres per step.
const DEMO_POSE_SCALE: [f32; 6] = [0.15, 0.05, 0.03, 0.05, 0.05, 0.25];

fn parse_floats<const N: usize>(s: &str) -> std::result::Result<[f32; N], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>().map_err(|e| format!("`{x}`: {e}")))
        .collect::<std::result::Result<_, _>>()?;
    let arr: [f32; N] = v
        .try_into()
        .map_err(|v: Vec<f32>| format!("{} numbers given, expected {N}", v.len()))?;
    if arr.iter().all(|x| x.is_finite()) {
        Ok(arr)
    } else {
        Err("numbers must be finite".into())
    }
}

/// A terrain with its default start and goal, if it has them.
struct Terrain {
    name: String,
    map: ElevationMap,
    pair: Option<([f32; 2], [f32; 2])>,
}

fn terrain(args: &PlanArgs) -> Result<Terrain> {
    let spec = args.terrain.as_deref().unwrap_or(DEFAULT_WORLD);
    let world = |w: World| {
        let pair = w.pairs.first().map(|(s, g)| ([s[0], s[1]], [g[0], g[1]]));
        Terrain {
            name: format!(
                "Verti-Bench {} ({}, scale {})",
                w.name,
                w.difficulty.name(),
                args.scale
            ),
            map: w.map,
            pair,
        }
    };
    if let Some(rest) = spec.strip_prefix("rocks") {
        let seed = match rest.strip_prefix(':') {
            Some(s) => s
                .parse()
                .map_err(|_| Error::input("terrain", format!("`{s}` is not a seed")))?,
            None if rest.is_empty() => args.seed,
            None => {
                return Err(Error::input(
                    "terrain",
                    format!("`{spec}`: use rocks[:SEED]"),
                ));
            }
        };
        let bed = RockTestbed::with_seed(seed);
        let (s, g) = bed.start_goal();
        return Ok(Terrain {
            name: format!("rock testbed, seed {seed}"),
            map: bed.generate()?,
            pair: Some(([s[0], s[1]], [g[0], g[1]])),
        });
    }
    let path = PathBuf::from(spec);
    if spec.ends_with(".json") {
        return Ok(world(World::load(&path, args.scale)?));
    }
    if !path.exists() {
        return Ok(world(World::builtin(spec, args.scale)?));
    }
    let opts = MapOptions {
        resolution: args.resolution,
        ..MapOptions::default()
    };
    Ok(Terrain {
        name: path.display().to_string(),
        map: load_map(&path, &opts)?,
        pair: None,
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
}

/// Runs `vertiformer plan`.
pub fn run(args: &PlanArgs) -> Result<()> {
    let untrained = args.weights.is_none();
    let engine = Arc::new(commands::engine(
        args.weights.as_deref(),
        args.heads,
        args.backend.into(),
    )?);
    let t = terrain(args)?;
    let (start, goal) = match (args.start, args.goal, t.pair) {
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
    let map = Arc::new(t.map);
    let spec = PatchSpec::new(engine.config().patch_size);
    let mut rollout = EngineRollout::new(engine.clone(), spec, DeltaFrame::Body)?;
    let scale = match (args.pose_scale, untrained) {
        (Some(s), _) => Some(s),
        (None, true) => {
            eprintln!(
                "note: pose deltas scaled by {DEMO_POSE_SCALE:?} (the bundled checkpoint has no statistics)"
            );
            Some(DEMO_POSE_SCALE)
        }
        (None, false) => {
            if engine.weights().stats.pose_diff_max.is_none() {
                eprintln!(
                    "note: the checkpoint has no vertiformer.stats pose_diff_max: deltas are taken in metres and radians as predicted (pass --pose-scale)"
                );
            }
            None
        }
    };
    if let Some(s) = scale {
        let mut norm = *rollout.normaliser();
        if !s.iter().all(|v| v.is_finite() && *v != 0.0) {
            return Err(Error::input(
                "pose-scale",
                format!("{s:?}: scales must be non-zero"),
            ));
        }
        norm.pose_scale = s;
        rollout = rollout.with_normaliser(norm);
    }
    let z = map.height_at(start[0], start[1], 0.0);
    let mut state: RobotState =
        rollout.state_at_rest(&map, Pose::planar(start[0], start[1], z, start[2]))?;
    let params = MppiParams {
        samples: args.samples,
        horizon: args.horizon,
        seed: args.seed,
        keep_trajectories: true,
        ..MppiParams::default()
    };
    let mode = match args.mode {
        ModeArg::Fkd => Mode::Fkd,
        ModeArg::Ikd => Mode::Ikd,
        ModeArg::Bc => Mode::Bc,
    };
    let mode_name = ["fkd", "ikd", "bc"][args.mode as usize];
    let mut driver = Driver::new(
        mode,
        rollout,
        map.clone(),
        [start[0], start[1]],
        goal,
        params,
        Cost::default(),
        &Traversability {
            max_step: args.max_step,
            max_slope: args.max_slope,
            ..Traversability::default()
        },
        0.5 / 3.0,
        args.residency,
    )?;
    eprintln!(
        "planning on {}: {} mode ({} cycle), K = {}, N = {}, {} on {}, from ({:.2}, {:.2}) to ({:.2}, {:.2})",
        t.name,
        mode_name,
        driver.planner().kind(),
        args.samples,
        args.horizon,
        engine.backend_name(),
        engine.adapter(),
        start[0],
        start[1],
        goal[0],
        goal[1]
    );
    if untrained {
        eprintln!(
            "note: the bundled weights are UNTRAINED (random parameters of the reference \
             architecture): the predicted motion is meaningless until you pass --weights with \
             a trained checkpoint"
        );
    }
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
    for cycle in 0..args.cycles {
        let step = driver.step(&state)?;
        let next = driver.advance(&state, &step)?;
        let dist = (next.pose.x - goal[0]).hypot(next.pose.y - goal[1]);
        let line = CycleLine {
            cycle,
            control: step.control,
            best_cost: step.best_cost,
            cycle_ms: step.ms,
            backend: engine.backend_name(),
            mode: mode_name,
            pose: next.pose.to_array(),
            distance_to_goal: dist,
            mppi_ms: step.plan.as_ref().map(|p| p.timing.total_ms),
            effective_samples: step.plan.as_ref().map(|p| p.effective_samples),
        };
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
        if dist < args.goal_tolerance {
            eprintln!("reached the goal after {} cycles", cycle + 1);
            break;
        }
        if !map.contains(state.pose.x, state.pose.y) {
            eprintln!("stopped: the predicted pose left the map");
            break;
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
    };
    save_png(&render(&scene, args.width), &args.out)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
