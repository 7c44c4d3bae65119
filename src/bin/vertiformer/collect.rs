//! The `collect` subcommand: training data from the simulator (episodes of the demonstration
//! policy on rock testbeds and Verti-Bench training maps) as safetensors shards.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{ArgAction, Args};
use indicatif::{ProgressBar, ProgressStyle};
use vertiformer::collect::{CollectOptions, CollectReport, PolicyParams, TerrainSource, collect};
use vertiformer::sim::Vehicle;
use vertiformer::world::PatchSpec;
use vertiformer::world::terrain::{DEFAULT_ROCK_HEIGHT, DEFAULT_SCALE, TerrainOptions};
use vertiformer::{Error, Named, Result};

use crate::args;

/// The compiled-in training maps and fresh rock testbeds (nothing read from disk, so an
/// installed binary collects on its defaults wherever it runs).
const DEFAULT_TERRAINS: &str = "maps,rocks";

/// Arguments of `vertiformer collect`.
#[derive(Args)]
pub struct CollectArgs {
    /// Terrains, comma-separated or repeated; each episode picks one: `rocks` (a fresh seeded
    /// testbed per episode), `rocks:SEED`, `slopes` (a fresh seeded slope field per episode:
    /// ramps and cross-slopes with swells, ridges and ledges), `maps` (the 64 Verti-Bench training maps compiled
    /// in), `maps:DIR` (a folder of Verti-Bench training BMPs), a heightmap file. Verti-Bench
    /// test worlds are refused (see --allow-test-worlds). Default: the compiled-in training maps
    /// and rocks.
    #[arg(long, default_value = DEFAULT_TERRAINS, value_delimiter = ',', action = ArgAction::Append)]
    terrain: Vec<String>,
    /// Collect on Verti-Bench test worlds too (built-in names, `worldN.json`, their heightmaps
    /// in files or `maps:` folders): for evaluation data only, never to train on.
    #[arg(long)]
    allow_test_worlds: bool,
    /// Simulated minutes to collect in all.
    #[arg(long, default_value_t = 60.0, value_parser = args::positive)]
    minutes: f32,
    /// Seed of every draw (terrain, start, policy).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    seed: u64,
    /// Patch side S (the model's patch_size).
    #[arg(long, default_value_t = 16, allow_hyphen_values = true)]
    patch_size: usize,
    /// Patch geometry: `look-ahead` (1.2 m × 0.5 m from 0.3 m behind to 0.9 m ahead: the wheels
    /// and the next second), `centred` (0.8 m × 0.32 m on the pose, the first bundled model's),
    /// `reference` (the official deployment's 0.8 m × 0.32 m crop behind the pose, columns
    /// along the heading) or `LENGTH,WIDTH,OFFSET` (m, rows along the heading). The dataset
    /// and a checkpoint trained on it carry it as `vertiformer.patch`.
    #[arg(long, default_value = "look-ahead", value_parser = args::patch_geometry)]
    patch: PatchSpec,
    /// The simulated vehicle: `crawler` (climbs one wheel radius) or `climber` (one wheel
    /// diameter).
    #[arg(long, value_parser = args::named::<Vehicle>(), default_value_t = Vehicle::Crawler)]
    vehicle: Vehicle,
    /// Range of an episode's cruise speed, `MIN,MAX` (m/s, 0 < MIN ≤ MAX ≤ 1.5). The default
    /// 0.5 to 1.0 keeps the climber moving up slopes and ledges: at 0.3 to 1.0 (what the
    /// bundled model's data were collected at) 48 % of its episodes on `maps,rocks,slopes`
    /// ended stuck, at 0.5 to 1.0 36 %.
    #[arg(long, default_value = "0.5,1.0", value_parser = args::floats::<2>)]
    cruise: [f32; 2],
    /// Log samples per 1/3 s model step: poses and commands are logged at 3 × N Hz (default 4:
    /// 12 Hz, which the trainer's `--average 8` smooths as the reference smooths its 10 Hz log;
    /// 1: one snapshot per step, what datasets held before). N divides the simulator's 40
    /// physics steps per model step.
    #[arg(long, default_value_t = 4)]
    log_stride: usize,
    /// Output folder (created; refused if it already holds a dataset).
    #[arg(long)]
    out: PathBuf,
}

/// The output folder, checked before any work: not one of the `maps:` folders read, holding
/// no dataset, and writable.
fn check_out(a: &CollectArgs) -> Result<()> {
    for entry in &a.terrain {
        if let Some(dir) = entry.trim().strip_prefix("maps:")
            && vertiformer::files::same_file(&a.out, Path::new(dir))
        {
            return Err(Error::input(
                "--out",
                format!(
                    "{} is the folder of --terrain {entry}: a dataset is never written into \
                     the maps it is made from (choose another folder)",
                    a.out.display()
                ),
            ));
        }
    }
    vertiformer::collect::dataset::refuse_existing(&a.out)?;
    vertiformer::files::check_output_dir("--out", &a.out, &["report.json", "stats.json"], &[])
}

/// Runs `vertiformer collect`.
pub fn run(a: &CollectArgs) -> Result<()> {
    let terrain_opts = TerrainOptions {
        scale: DEFAULT_SCALE,
        resolution: 0.02,
        seed: a.seed,
        rock_height: DEFAULT_ROCK_HEIGHT,
    };
    let sources = a
        .terrain
        .iter()
        .map(|s| TerrainSource::parse(s.trim(), &terrain_opts, a.allow_test_worlds))
        .collect::<Result<Vec<_>>>()?;
    check_out(a)?;
    let opts = CollectOptions {
        sources,
        seconds: a.minutes * 60.0,
        seed: a.seed,
        patch: PatchSpec {
            size: a.patch_size,
            ..a.patch
        },
        vehicle: a.vehicle.params(),
        policy: PolicyParams {
            cruise: a.cruise,
            ..PolicyParams::default()
        },
        log_stride: a.log_stride,
        ..CollectOptions::default()
    };
    let bar = ProgressBar::new((opts.seconds).ceil() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} simulated s, {elapsed} ({eta} left) {msg}",
        )
        .expect("a valid template"),
    );
    let started = Instant::now();
    let set = collect(&opts, &|s| bar.inc(s.round() as u64))?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f32();
    let report = CollectReport::of(&set);
    let meta = serde_json::json!({
        "seed": a.seed,
        "minutes": a.minutes,
        "terrain": a.terrain.join(","),
        "patch_size": a.patch_size,
        "allow_test_worlds": a.allow_test_worlds,
        "vehicle": a.vehicle.name(),
        "cruise": a.cruise,
        "log_stride": a.log_stride,
        "version": env!("CARGO_PKG_VERSION"),
    });
    let files = set.write(&a.out, &[("vertiformer.collect", meta.to_string())])?;
    let json = serde_json::json!({
        "report": report,
        "wall_s": wall,
        "memory_estimate_bytes": vertiformer::collect::memory_estimate(&opts),
        "peak_rss_bytes": vertiformer::budget::peak_rss(),
    });
    let pretty = serde_json::to_vec_pretty(&json).expect("serialisable");
    vertiformer::files::write_atomic(&a.out.join("report.json"), &pretty)?;
    eprintln!(
        "{} episodes, {:.1} simulated min in {wall:.1} s ({:.0}× real time) → {} ({} files); \
         {:.1} % of steps with |roll| or |pitch| > 0.3 rad, {:.1} % of episodes stuck",
        report.episodes,
        report.simulated_s / 60.0,
        report.simulated_s / wall.max(1e-3),
        a.out.display(),
        files.len(),
        100.0 * report.large_attitude_share,
        100.0 * report.stuck_share
    );
    println!("{}", serde_json::to_string(&json).expect("serialisable"));
    Ok(())
}
