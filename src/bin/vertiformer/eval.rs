//! The `eval` subcommand: closed-loop trials in the simulator over terrains, start/goal pairs
//! and controllers, and the paper's table (success, traversal time, roll, pitch).

use std::path::PathBuf;
use std::sync::Arc;

use clap::{ArgAction, Args};
use vertiformer::eval::{
    ControllerKind, ControllerSettings, SweepRun, SweepTerrain, TrialResult, jobs, load_terrains,
    run_jobs, summarise,
};
use vertiformer::planner::MppiParams;
use vertiformer::render::{Scene, render, save_png};
use vertiformer::sim::{Event, Vehicle};
use vertiformer::world::terrain::{DEFAULT_ROCK_HEIGHT, DEFAULT_SCALE, TerrainOptions};
use vertiformer::world::{ElevationMap, Pose};
use vertiformer::{Error, Named, Precision, Result};

use crate::{args, commands};
use vertiformer::Backend;

/// The shipped worlds and ten rock testbeds: the default sweep.
const DEFAULT_TERRAINS: &str = "world7,world13,world44,world66,rocks:1,rocks:2,rocks:3,rocks:5,rocks:6,rocks:7,rocks:8,rocks:9,rocks:10,rocks:11";

/// Arguments of `vertiformer eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Terrains, comma-separated or repeated: built-in world names, `worldN.json` paths,
    /// `rocks:SEED`, the benchmark's families `cross-slope:DEG[:SEED]`, `ramp:DEG[:SEED]`,
    /// `tip:DEG[:SEED]`, `slope-turn:DEG[:SEED]`, `boulders:H[:SEED]` (H m tall at most) and
    /// `flat[:SEED]` (ten start/goal pairs each);
    /// a world at its own scale: `world44@1/10`.
    #[arg(long, default_value = DEFAULT_TERRAINS, value_delimiter = ',', action = ArgAction::Append)]
    terrain: Vec<String>,
    /// Verti-Bench scale factor.
    #[arg(long, default_value_t = DEFAULT_SCALE, value_parser = args::positive)]
    scale: f32,
    /// Tallest rock of the `rocks:SEED` testbeds (m).
    #[arg(long, default_value_t = DEFAULT_ROCK_HEIGHT, value_parser = args::rock_height)]
    rock_height: f32,
    /// Controllers, comma-separated or repeated: fkd, fkd-no-attitude, ikd, bc, mppi-kinematic,
    /// mppi-geometric, pursuit.
    #[arg(
        long,
        default_value = "fkd,ikd,bc,mppi-kinematic,pursuit",
        value_delimiter = ',',
        action = ArgAction::Append
    )]
    controllers: Vec<String>,
    /// Start/goal pairs per terrain (a rock testbed has one).
    #[arg(long, default_value_t = 10, allow_hyphen_values = true)]
    trials: usize,
    /// Seed of the MPPI noise (each trial adds its index).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    seed: u64,
    /// Checkpoint for the model controllers. Default: the bundled trained small model.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Backend of the model controllers.
    #[arg(long, value_parser = args::named::<Backend>(), default_value_t = Backend::Auto)]
    backend: Backend,
    /// Arithmetic of the products: `f32`; `bf16` (CPU backend, a CPU with AVX512-BF16); `f16`
    /// weights (GPU backend, an adapter with shader-f16).
    #[arg(long, value_parser = args::named::<Precision>(), default_value_t = Precision::F32)]
    precision: Precision,
    /// MPPI candidates K.
    #[arg(long, default_value_t = 1000, allow_hyphen_values = true)]
    samples: usize,
    /// MPPI's temperature and speed floor.
    #[command(flatten)]
    tuning: args::MppiTuning,
    /// The global planner's limits (ikd, bc, pursuit).
    #[command(flatten)]
    limits: args::GlobalLimits,
    /// The simulated vehicle: `crawler` or `climber` (also the chassis the MPPI controllers'
    /// clearance term checks).
    #[arg(long, value_parser = args::named::<Vehicle>(), default_value_t = Vehicle::Crawler)]
    vehicle: Vehicle,
    /// Simulated time limit per trial (s).
    #[arg(long, default_value_t = 60.0, value_parser = args::positive)]
    time_limit: f32,
    /// One JSON object per trial on stdout, then the summary.
    #[arg(long)]
    json: bool,
    /// Folder for a PNG per trial, summary.md and summary.json.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only shard `i` of `n` of the trial list (`i/n`, 0-based): trial `j` belongs to
    /// shard `j mod n`. Shards' `--json` lines concatenated give the whole sweep.
    #[arg(long, value_parser = shard)]
    shard: Option<(usize, usize)>,
    /// Run nothing: read the `--json` output of shards (files, comma-separated or repeated),
    /// and print (and with `--out`, write) the table of all their trials.
    #[arg(long, value_delimiter = ',', action = ArgAction::Append)]
    merge: Vec<PathBuf>,
}

fn shard(s: &str) -> std::result::Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or("use i/n")?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|e| format!("`{i}`: {e}"))?,
        n.trim().parse().map_err(|e| format!("`{n}`: {e}"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {i}/{n}: need 0 ≤ i < n"));
    }
    Ok((i, n))
}

/// The `--terrain` list loaded, each with at least one start/goal pair.
fn terrains(a: &EvalArgs) -> Result<Vec<SweepTerrain>> {
    let opts = TerrainOptions {
        scale: a.scale,
        resolution: 0.02,
        seed: a.seed,
        rock_height: a.rock_height,
    };
    load_terrains(&a.terrain, &opts, "--terrain")
}

/// Runs `vertiformer eval`.
pub fn run(a: &EvalArgs) -> Result<()> {
    if !a.merge.is_empty() {
        if let Some(dir) = &a.out {
            let inputs: Vec<(&str, &std::path::Path)> =
                a.merge.iter().map(|m| ("--merge", m.as_path())).collect();
            vertiformer::files::check_output_dir("--out", dir, &SUMMARY_FILES, &inputs)?;
        }
        let results = merged(&a.merge)?;
        return report(a, &results);
    }
    if a.trials == 0 {
        return Err(Error::input("--trials", "must be at least 1"));
    }
    let kinds = a
        .controllers
        .iter()
        .map(|s| s.trim().parse::<ControllerKind>().map_err(Error::from))
        .collect::<Result<Vec<_>>>()?;
    once("--controllers", &a.controllers)?;
    once("--terrain", &a.terrain)?;
    let terrains = terrains(a)?;
    let engine = if kinds.iter().any(|k| k.uses_model()) {
        Some(Arc::new(commands::engine(
            a.weights.as_deref(),
            None,
            (a.backend, a.precision),
        )?))
    } else {
        None
    };
    let settings = ControllerSettings {
        mppi: MppiParams {
            samples: a.samples,
            ..a.tuning.apply(MppiParams::default())
        },
        traversability: a.limits.traversability(),
        vehicle: a.vehicle.params(),
        ..ControllerSettings::default()
    };
    let jobs = jobs(&terrains, a.trials, &kinds);
    if let Some(dir) = &a.out {
        let pictures: Vec<String> = jobs
            .iter()
            .map(|j| picture_name(&terrains[j.terrain].id, j.pair, j.kind))
            .collect();
        let mut files: Vec<&str> = SUMMARY_FILES.to_vec();
        files.extend(pictures.iter().map(String::as_str));
        vertiformer::files::check_output_dir("--out", dir, &files, &[])?;
    }
    let run = SweepRun {
        engine: engine.as_ref(),
        settings: &settings,
        seed: a.seed,
        time_limit: a.time_limit,
        shard: a.shard,
    };
    let results = run_jobs(
        &terrains,
        &jobs,
        &run,
        |r, t, goal| show(a, r, &t.map, goal),
        |j| {
            let id = &terrains[j.terrain].id;
            eprintln!("trial {id} pair {} {} failed:", j.pair, j.kind.name());
        },
    )?;
    report(a, &results)
}

/// Prints trial `r` (a JSON line or a text line) and, with `--out`, draws it.
fn show(a: &EvalArgs, r: &TrialResult, map: &ElevationMap, goal: [f32; 2]) -> Result<()> {
    if a.json {
        println!("{}", serde_json::to_string(r).expect("serialisable"));
    } else if let Some(why) = &r.reason {
        eprintln!(
            "{:<10} pair {:2} {:<15} {}: {why}",
            r.terrain,
            r.pair,
            r.controller.name(),
            r.event.name()
        );
    } else {
        eprintln!(
            "{:<10} pair {:2} {:<15} {:<9} {:5.1} s, |roll| {:.3}, |pitch| {:.3}",
            r.terrain,
            r.pair,
            r.controller.name(),
            r.event.name(),
            r.time,
            r.roll_mean,
            r.pitch_mean
        );
    }
    let Some(dir) = &a.out else {
        return Ok(());
    };
    // A trial that could not start has nothing to draw.
    let Some(&start) = r.driven.first() else {
        return Ok(());
    };
    let scene = Scene {
        map,
        candidates: None,
        driven: &r.driven,
        from: *r.driven.last().unwrap_or(&start),
        chosen: &[] as &[Pose],
        waypoints: &[],
        start,
        goal,
        title: Some(r.event.name()),
    };
    let file = dir.join(picture_name(&r.terrain, r.pair, r.controller));
    save_png(&render(&scene, 600)?, &file)
}

/// The files `--out` holds beside the pictures.
const SUMMARY_FILES: [&str; 2] = ["summary.md", "summary.json"];

/// The picture of a trial in `--out`.
fn picture_name(terrain: &str, pair: usize, kind: ControllerKind) -> String {
    format!("{}-{pair}-{}.png", terrain.replace(':', "_"), kind.name())
}

/// Errors naming `option` when one of its `values` is given twice (a trial would run, and be
/// counted, twice).
fn once(option: &str, values: &[String]) -> Result<()> {
    let mut seen = std::collections::HashSet::new();
    match values.iter().map(|v| v.trim()).find(|v| !seen.insert(*v)) {
        Some(v) => Err(Error::input(
            option,
            format!("`{v}` is listed twice: each is run once"),
        )),
        None => Ok(()),
    }
}

/// Prints the table of `results` (or, with `--json`, its summary line) and writes `summary.md`
/// and `summary.json` into `--out`.
fn report(a: &EvalArgs, results: &[TrialResult]) -> Result<()> {
    let summary = summarise(results);
    let table = markdown(&summary, results);
    if a.json {
        println!("{}", serde_json::json!({ "summary": summary }));
    } else {
        print!("{table}");
    }
    if let Some(dir) = &a.out {
        vertiformer::files::write_atomic(&dir.join("summary.md"), table.as_bytes())?;
        let json = serde_json::to_vec_pretty(
            &serde_json::json!({ "summary": summary, "trials": results }),
        )
        .expect("serialisable");
        vertiformer::files::write_atomic(&dir.join("summary.json"), &json)?;
    }
    Ok(())
}

/// The trials of shards' `--json` outputs (their summary lines skipped). Errors name the file
/// and line: unreadable, not a trial, an unknown controller, a trial listed twice.
fn merged(files: &[PathBuf]) -> Result<Vec<TrialResult>> {
    let mut results: Vec<TrialResult> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for path in files {
        let what = |line: usize| format!("--merge {}:{line}", path.display());
        let bytes = vertiformer::files::read_regular(path, 1 << 30)?;
        let text = std::str::from_utf8(&bytes).map_err(|e| {
            Error::input(
                format!("--merge {}", path.display()),
                format!("not UTF-8 text: {e}"),
            )
        })?;
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let value: serde_json::Value = serde_json::from_str(line)
                .map_err(|e| Error::input(what(i + 1), format!("not JSON: {e}")))?;
            if value.get("summary").is_some() {
                continue;
            }
            let t: TrialResult = serde_json::from_value(value)
                .map_err(|e| Error::input(what(i + 1), format!("not a trial: {e}")))?;
            t.check().map_err(|e| Error::input(what(i + 1), e))?;
            if !seen.insert((t.terrain.clone(), t.pair, t.controller)) {
                return Err(Error::input(
                    what(i + 1),
                    format!(
                        "trial {} pair {} {} is listed twice",
                        t.terrain,
                        t.pair,
                        t.controller.name()
                    ),
                ));
            }
            results.push(t);
        }
    }
    if results.is_empty() {
        return Err(Error::input("--merge", "the files hold no trial"));
    }
    Ok(results)
}

/// The paper's table as markdown.
fn markdown(rows: &[vertiformer::eval::Summary], results: &[TrialResult]) -> String {
    let mut s = String::from(
        "| controller | success | 95 % CI | p vs fkd | rollover | stuck | off map | timeout \
         | no path | time (s) | roll (rad) | pitch (rad) | max roll | max pitch \
         | 1 s error y (m), roll, pitch |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let time = match (r.time_mean, r.time_sd) {
            (Some(m), Some(sd)) => format!("{m:.2} ± {sd:.2}"),
            _ => "–".into(),
        };
        // No trial drove: no angles to show.
        let drove = |text: String| {
            if r.trials > r.no_path {
                text
            } else {
                "–".to_string()
            }
        };
        let ci = r.success_ci.map_or("–".into(), |[lo, hi]| {
            format!("{:.0}–{:.0} %", 100.0 * lo, 100.0 * hi)
        });
        let p = r
            .mcnemar_p
            .map_or("–".into(), |p| format!("{p:.3} ({} pairs)", r.paired));
        let err = r.prediction_error.map_or("–".into(), |[y, roll, pitch]| {
            format!("{y:.3}, {roll:.3}, {pitch:.3}")
        });
        s += &format!(
            "| {} | {}/{} | {ci} | {p} | {} | {} | {} | {} | {} | {time} | {} | {} | {} | {} | {err} |\n",
            r.controller,
            r.success,
            r.trials,
            r.rollover,
            r.stuck,
            r.off_map,
            r.timeout,
            r.no_path,
            drove(format!("{:.3} ± {:.3}", r.roll_mean, r.roll_sd)),
            drove(format!("{:.3} ± {:.3}", r.pitch_mean, r.pitch_sd)),
            drove(format!("{:.3}", r.roll_max)),
            drove(format!("{:.3}", r.pitch_max)),
        );
    }
    // Each pair that could not start once (every controller has the same reason).
    let mut left_out: Vec<(&str, usize, &str)> = results
        .iter()
        .filter(|r| r.event == Event::InvalidStart)
        .filter_map(|r| Some((r.terrain.as_str(), r.pair, r.reason.as_deref()?)))
        .collect();
    left_out.sort();
    left_out.dedup();
    if !left_out.is_empty() {
        s += &format!(
            "\nLeft out of the rates, {} start/goal pair(s) that could not start:\n",
            left_out.len()
        );
        for (terrain, pair, why) in left_out {
            s += &format!("- {terrain} pair {pair}: {why}\n");
        }
    }
    s
}
