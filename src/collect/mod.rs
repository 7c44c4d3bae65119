//! Training data from the simulator (`vertiformer collect`): episodes of the demonstration
//! policy ([`policy`]) on training terrain ([`TerrainSource`]: seeded rock testbeds, Verti-Bench
//! *training* maps (compiled in, or a folder of them), heightmap files; never the Verti-Bench test worlds), run in
//! parallel and gathered in a fixed order into a [`Dataset`] ([`dataset`]).
//!
//! Determinism: episode `k` draws its terrain, start and policy from `(seed, k)` alone, and
//! the set is the shortest prefix of episodes `0, 1, ...` whose simulated time reaches the
//! target, whatever the number of threads.

pub mod dataset;
pub mod policy;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::model::Sampling;
use crate::sim::{Event, EventMonitor, EventRules, Simulator, VehicleParams};
use crate::world::terrain::training_maps::TRAINING_MAPS;
use crate::world::terrain::verti_bench::{self, BUILTIN_WORLDS};
use crate::world::terrain::{
    ElevationMap, Fill, MapOptions, RockTestbed, SlopeField, TerrainOptions, TerrainSpec, load_map,
};
use crate::world::{PatchSpec, Pose, cut_patch};

pub use dataset::{Dataset, Episode, EpisodeInfo, Window};
pub use policy::{DemoPolicy, PolicyParams};

/// Where a `collect` episode may drive.
#[derive(Debug, Clone)]
pub enum TerrainSource {
    /// One fixed terrain (`rocks:SEED`, a heightmap file): every episode draws its own start.
    Fixed {
        /// Its identifier.
        id: String,
        /// Its map.
        map: Arc<ElevationMap>,
    },
    /// A new rock testbed per episode (`rocks`): seed, size (4 to 6 m by 2.5 to 4 m), rock
    /// count and rock heights (tallest 0.06 to 0.3 m) drawn.
    RandomRocks,
    /// A new slope field per episode (`slopes`, [`SlopeField`]): seed, size (4 to 6 m by 3 to
    /// 5 m) and the grade range's top (15° to 35°) drawn.
    RandomSlopes,
    /// Verti-Bench training maps (`maps:DIR`, the `.bmp` files of a folder): per episode one
    /// map, an extent of 4 to 8 m across and 0.1 to 0.8 m of height between gray 0 and 255.
    Maps(Vec<PathBuf>),
    /// The compiled-in training maps (`maps`: [`TRAINING_MAPS`], the files of
    /// `terrain/verti_bench_maps/` in the order `maps:DIR` reads them), drawn as [`Self::Maps`].
    BuiltinMaps,
}

impl TerrainSource {
    /// Parses one `--terrain` entry: `rocks` (a fresh testbed per episode), `rocks:SEED`,
    /// `slopes` (a fresh slope field per episode),
    /// `maps` (the compiled-in training maps), `maps:DIR` or a heightmap file, or with
    /// `test_worlds` a Verti-Bench world (built-in or `worldN.json`).
    ///
    /// The rule for test worlds: they are for evaluation, so data to *train* on never comes
    /// from them. Unless `test_worlds` says the data is for evaluation (`collect
    /// --allow-test-worlds`), a Verti-Bench world is refused, and so is a heightmap file or a
    /// map of a `maps:` folder whose bytes are a test world's heightmap, whatever it is called.
    pub fn parse(entry: &str, opts: &TerrainOptions, test_worlds: bool) -> Result<TerrainSource> {
        if entry == "rocks" {
            return Ok(TerrainSource::RandomRocks);
        }
        if entry == "maps" {
            return Ok(TerrainSource::BuiltinMaps);
        }
        if entry == "slopes" {
            return Ok(TerrainSource::RandomSlopes);
        }
        if let Some(dir) = entry.strip_prefix("maps:") {
            let files = maps_in(Path::new(dir))?;
            if !test_worlds {
                for f in &files {
                    refuse_test_world(entry, f)?;
                }
            }
            return Ok(TerrainSource::Maps(files));
        }
        let spec = TerrainSpec::parse(entry)?;
        match spec.base() {
            TerrainSpec::Heightmap(path) if !test_worlds => refuse_test_world(entry, path)?,
            TerrainSpec::Builtin(name) if !verti_bench::is_builtin(name) => {
                return Err(Error::input(
                    "--terrain",
                    format!(
                        "`{entry}` is no file, no `rocks`/`maps` source and no built-in world \
                         ({})",
                        BUILTIN_WORLDS.join(", ")
                    ),
                ));
            }
            TerrainSpec::Builtin(_) | TerrainSpec::World(_) if !test_worlds => {
                return Err(test_world_refused(entry, "it is a Verti-Bench test world"));
            }
            TerrainSpec::Family(..) if !test_worlds => {
                return Err(test_world_refused(
                    entry,
                    "it is a terrain of the benchmark",
                ));
            }
            _ => {}
        }
        let t = spec.load(opts)?;
        Ok(TerrainSource::Fixed {
            id: t.id,
            map: Arc::new(t.map),
        })
    }

    /// The map episode `rng` draws from this source, with its identifier.
    fn draw(&self, rng: &mut ChaCha8Rng) -> Result<(String, Arc<ElevationMap>)> {
        Ok(match self {
            TerrainSource::Fixed { id, map } => (id.clone(), map.clone()),
            TerrainSource::RandomRocks => {
                // Seeds from 2^40 on, far from the small seeds `eval` names its testbeds by.
                let seed = (1u64 << 40) + rng.random_range(0..1u64 << 40);
                let top = rng.random_range(0.06..0.3);
                let bed = RockTestbed {
                    length: rng.random_range(4.0..6.0),
                    width: rng.random_range(2.5..4.0),
                    rocks: rng.random_range(15..=50),
                    rock_height: [0.02, top],
                    plank_rise: [0.03, top.max(0.04)],
                    seed,
                    ..RockTestbed::default()
                };
                (format!("rocks:{seed}"), Arc::new(bed.generate()?))
            }
            TerrainSource::RandomSlopes => {
                let seed = (1u64 << 40) + rng.random_range(0..1u64 << 40);
                let field = SlopeField {
                    length: rng.random_range(4.0..6.0),
                    width: rng.random_range(3.0..5.0),
                    grade: [5.0, rng.random_range(15.0..35.0)],
                    seed,
                    ..SlopeField::default()
                };
                (format!("slopes:{seed}"), Arc::new(field.generate()?))
            }
            TerrainSource::Maps(files) => {
                let file = &files[rng.random_range(0..files.len())];
                let opts = training_map_options(rng);
                let id = file.file_name().map_or_else(
                    || file.display().to_string(),
                    |f| f.to_string_lossy().into_owned(),
                );
                (format!("maps:{id}"), Arc::new(load_map(file, &opts)?))
            }
            TerrainSource::BuiltinMaps => {
                let m = &TRAINING_MAPS[rng.random_range(0..TRAINING_MAPS.len())];
                let opts = training_map_options(rng);
                (format!("maps:{}", m.name), Arc::new(m.load(&opts)?))
            }
        })
    }
}

/// The placement and height range `rng` draws for a training map (after the map itself).
fn training_map_options(rng: &mut ChaCha8Rng) -> MapOptions {
    let extent = rng.random_range(4.0..8.0f32);
    MapOptions {
        // 128 samples across `extent`, centred on the origin.
        resolution: extent / 127.0,
        origin: [-extent / 2.0, -extent / 2.0],
        fill: Fill::Min,
        height_scale: rng.random_range(0.1..0.8),
        height_offset: 0.0,
    }
}

/// The error for a test world in training data (`why` it is one).
fn test_world_refused(entry: &str, why: &str) -> Error {
    Error::input(
        "--terrain",
        format!(
            "`{entry}`: {why}; test worlds are for evaluation, so training data never comes \
             from them (collect on `rocks`, `rocks:SEED`, `maps`, `maps:DIR` or a heightmap \
             file, or pass --allow-test-worlds to collect evaluation data on it)"
        ),
    )
}

/// Errors when the image `file` of `entry` is a test world's heightmap (byte for byte).
fn refuse_test_world(entry: &str, file: &Path) -> Result<()> {
    let bytes = crate::files::read_regular(file, crate::world::terrain::load::MAX_MAP_FILE_BYTES)?;
    match verti_bench::test_world_of(&bytes) {
        Some(world) => Err(test_world_refused(
            entry,
            &format!(
                "{} is the heightmap of the test world {world}",
                file.display()
            ),
        )),
        None => Ok(()),
    }
}

/// The `.bmp` files of `dir`, sorted; an error naming the folder when there are none.
fn maps_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let what = format!("--terrain maps:{}", dir.display());
    let entries = std::fs::read_dir(dir).map_err(|e| Error::input(&what, e.to_string()))?;
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("bmp")))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::input(&what, "holds no .bmp map"));
    }
    Ok(files)
}

/// What to collect.
#[derive(Debug, Clone)]
pub struct CollectOptions {
    /// Where episodes drive; each episode picks one source uniformly.
    pub sources: Vec<TerrainSource>,
    /// Simulated time to collect in all (s).
    pub seconds: f32,
    /// Range of an episode's planned duration (s; default 20 to 60); rollover, stuck or
    /// leaving the map end it sooner.
    pub episode_seconds: [f32; 2],
    /// Seed of every draw.
    pub seed: u64,
    /// How patches are cut (default [`PatchSpec::look_ahead`] at 16 cells a side, the
    /// model's); the dataset and the checkpoint trained on it carry it.
    pub patch: PatchSpec,
    /// The driving policy.
    pub policy: PolicyParams,
    /// The vehicle.
    pub vehicle: VehicleParams,
    /// Log samples per model step (default 4: a 12 Hz log, [`Sampling::REFERENCE`]'s): poses
    /// and commands are logged at every sample, patches at every step, and the trainer
    /// chooses how a step averages them ([`Sampling`]).
    pub log_stride: usize,
}

impl Default for CollectOptions {
    fn default() -> Self {
        CollectOptions {
            sources: vec![TerrainSource::RandomRocks],
            seconds: 600.0,
            episode_seconds: [20.0, 60.0],
            seed: 0,
            patch: PatchSpec::look_ahead(16),
            policy: PolicyParams::default(),
            vehicle: VehicleParams::default(),
            log_stride: Sampling::REFERENCE.stride,
        }
    }
}

/// Shares of what the data holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CollectReport {
    /// Episodes.
    pub episodes: usize,
    /// Model steps (poses).
    pub steps: usize,
    /// Simulated seconds.
    pub simulated_s: f32,
    /// Episodes per ending event (`timeout`: the planned duration ran out).
    pub events: Vec<(&'static str, usize)>,
    /// Share of steps stalled: commanded |v| ≥ 0.2 m/s but under 2 cm travelled.
    pub stall_share: f32,
    /// Share of steps with |roll| > 0.3 rad.
    pub large_roll_share: f32,
    /// Share of steps with |pitch| > 0.3 rad.
    pub large_pitch_share: f32,
    /// Share of steps with |roll| or |pitch| > 0.3 rad (issue 20 asks for at least 5 %).
    pub large_attitude_share: f32,
    /// Share of episodes that end `stuck` (issue 20 asks for under 30 %).
    pub stuck_share: f32,
    /// Share of steps reversing (commanded v < 0).
    pub reverse_share: f32,
    /// Largest |roll| (rad).
    pub roll_max: f32,
}

impl CollectReport {
    /// The report of `set`.
    pub fn of(set: &Dataset) -> CollectReport {
        let steps = set.steps();
        let mut events = Vec::new();
        let mut stuck = 0;
        for ev in [
            Event::Timeout,
            Event::Stuck,
            Event::Rollover,
            Event::OffMap,
            Event::Goal,
        ] {
            let n = set.episodes.iter().filter(|e| e.info.event == ev).count();
            if ev == Event::Stuck {
                stuck = n;
            }
            if n > 0 {
                events.push((ev.name(), n));
            }
        }
        let (mut stall, mut roll, mut pitch, mut rev, mut roll_max) = (0, 0, 0, 0, 0f32);
        let mut attitude = 0;
        for e in &set.episodes {
            for k in 0..e.len() {
                let (p, i) = (e.step_pose(k), k * e.stride);
                roll += usize::from(p.roll.abs() > 0.3);
                pitch += usize::from(p.pitch.abs() > 0.3);
                attitude += usize::from(p.roll.abs() > 0.3 || p.pitch.abs() > 0.3);
                let u = e.actions[i];
                rev += usize::from(u[0] < 0.0);
                if k + 1 < e.len() {
                    let next = e.step_pose(k + 1);
                    let moved = (next.x - p.x).hypot(next.y - p.y);
                    stall += usize::from(u[0].abs() >= 0.2 && moved < 0.02);
                }
            }
            roll_max = e.poses.iter().fold(roll_max, |m, p| m.max(p.roll.abs()));
        }
        let share = |n: usize| n as f32 / steps.max(1) as f32;
        CollectReport {
            episodes: set.episodes.len(),
            steps,
            simulated_s: set.episodes.iter().map(Episode::seconds).sum(),
            events,
            stall_share: share(stall),
            large_roll_share: share(roll),
            large_pitch_share: share(pitch),
            large_attitude_share: share(attitude),
            stuck_share: stuck as f32 / set.episodes.len().max(1) as f32,
            reverse_share: share(rev),
            roll_max,
        }
    }
}

/// Starts tried per episode before it is left out (a start on a steep slope or inside a rock
/// is refused by the simulator).
const START_TRIES: usize = 24;
/// How far inside the map starts lie (m): the crawler's wheels reach 0.25 m ahead of its
/// centre.
const START_MARGIN: f32 = 0.4;
/// How far inside the map waypoints lie (m); beyond it the policy heads back in, with room to
/// turn (the crawler's turning radius is 0.7 m).
const WAYPOINT_MARGIN: f32 = 1.0;
/// An episode ends as `off_map` once the chassis centre is this close to the map's edge (m),
/// before a wheel drops off the heightfield (a fall no real terrain has).
const EDGE_MARGIN: f32 = 0.3;

/// Collects `opts.seconds` of simulated driving. `progress` is called (from any thread) with the
/// simulated seconds of each episode as it finishes, including episodes computed beyond the
/// target and dropped.
pub fn collect(opts: &CollectOptions, progress: &(dyn Fn(f32) + Sync)) -> Result<Dataset> {
    validate(opts)?;
    let chunk = round_size();
    crate::budget::check(
        "--minutes/--patch-size",
        &format!(
            "{} simulated s of {}×{} patches",
            opts.seconds, opts.patch.size, opts.patch.size
        ),
        collect_bytes(opts, chunk),
    )?;
    let mut episodes = Vec::new();
    let mut seconds = 0.0;
    let mut next = 0u64;
    while seconds < opts.seconds {
        let results: Vec<Result<Option<Episode>>> = (next..next + chunk as u64)
            .into_par_iter()
            .map(|k| {
                let e = run_episode(opts, k)?;
                if let Some(e) = &e {
                    progress(e.seconds());
                }
                Ok(e)
            })
            .collect();
        next += chunk as u64;
        for r in results {
            let Some(e) = r? else { continue };
            if seconds >= opts.seconds {
                break;
            }
            seconds += e.seconds();
            episodes.push(e);
        }
        if next > 1_000_000 && episodes.is_empty() {
            return Err(Error::input(
                "--terrain",
                "no episode could start on any terrain (every start too steep or inside a rock)",
            ));
        }
    }
    Ok(Dataset {
        patch: opts.patch,
        episodes,
    })
}

/// The most simulated seconds one collection may hold: 1e6 s (278 h), far past the 16 h the
/// model was trained on; a larger figure is a typo that would never end.
pub const MAX_SECONDS: f32 = 1e6;
/// The largest patch side `collect` cuts: 1024 cells (4 MB a step), 64 times the model's.
pub const MAX_PATCH_SIZE: usize = 1024;

/// Episodes run in parallel per round: two per thread.
fn round_size() -> usize {
    2 * rayon::current_num_threads().max(1)
}

/// [`collect_bytes`] of `opts` on this machine's thread pool: what `collect` checks against the
/// memory budget before it starts.
pub fn memory_estimate(opts: &CollectOptions) -> u64 {
    collect_bytes(opts, round_size())
}

/// What the process holds besides the data (bytes): the binary, the compiled-in maps, the thread
/// pool's stacks and the allocator's own (14 MB measured for a tiny run), with room.
const BASELINE_BYTES: u64 = 24 << 20;

/// An upper estimate of the bytes a collection holds at its peak, the larger of two moments:
/// during the last parallel round, the episodes kept so far (under the target) and the round's
/// `chunk` episodes (each up to the longest); while writing, the episodes kept (up to the target
/// plus the last one's overshoot) and one shard's serialised bytes (the patches are borrowed,
/// not copied). Each step is a patch, a pose and an action in f32; `BASELINE_BYTES` on top.
/// Saturating: an estimate that overflows is over any budget. `tests/cli_collect.rs` checks it
/// against the measured peak.
pub fn collect_bytes(opts: &CollectOptions, chunk: usize) -> u64 {
    let hz = f64::from(crate::world::MODEL_HZ);
    let longest = f64::from(opts.episode_seconds[1]);
    let step_count = |seconds: f64| (seconds * hz).ceil().min(u64::MAX as f64) as u64 + 1;
    let target = step_count(f64::from(opts.seconds));
    let round = target.saturating_add((chunk as u64).saturating_mul(step_count(longest)));
    let kept = target.saturating_add(step_count(longest));
    let shard = (dataset::EPISODES_PER_SHARD as u64)
        .saturating_mul(step_count(longest))
        .min(kept);
    let steps = round.max(kept.saturating_add(shard));
    let s2 = (opts.patch.size as u64).saturating_mul(opts.patch.size as u64);
    // A patch per step; a pose and a command per log sample.
    let step_bytes = s2
        .saturating_add(8u64.saturating_mul(opts.log_stride as u64))
        .saturating_mul(4);
    steps
        .saturating_mul(step_bytes)
        .saturating_add(BASELINE_BYTES)
}

/// The fastest cruise speed a policy may be given (m/s: the vehicles' top speed).
const MAX_CRUISE: f32 = 1.5;

fn validate(opts: &CollectOptions) -> Result<()> {
    if opts.sources.is_empty() {
        return Err(Error::input("--terrain", "names no terrain"));
    }
    if !(opts.seconds.is_finite() && opts.seconds > 0.0) {
        return Err(Error::input(
            "--minutes",
            format!("{} s is not a positive duration", opts.seconds),
        ));
    }
    if opts.seconds > MAX_SECONDS {
        return Err(Error::input(
            "--minutes",
            format!(
                "{} min is more than the {} min one collection holds",
                opts.seconds / 60.0,
                MAX_SECONDS / 60.0
            ),
        ));
    }
    if opts.patch.size > MAX_PATCH_SIZE {
        return Err(Error::input(
            "--patch-size",
            format!(
                "{} is more than {MAX_PATCH_SIZE} cells a side",
                opts.patch.size
            ),
        ));
    }
    let [lo, hi] = opts.policy.cruise;
    if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi && hi <= MAX_CRUISE) {
        return Err(Error::input(
            "--cruise",
            format!("{lo}..{hi} m/s is not a range with 0 < MIN ≤ MAX ≤ {MAX_CRUISE}"),
        ));
    }
    let [lo, hi] = opts.episode_seconds;
    if !(lo.is_finite() && hi.is_finite() && lo >= 1.0 && lo <= hi) {
        return Err(Error::input(
            "episode_seconds",
            format!("{lo} to {hi} s: need 1 ≤ lo ≤ hi"),
        ));
    }
    let per_step = crate::sim::PHYSICS_STEPS_PER_STEP as usize;
    if opts.log_stride == 0 || !per_step.is_multiple_of(opts.log_stride) {
        return Err(Error::input(
            "--log-stride",
            format!(
                "{} samples per model step do not divide its {per_step} physics steps \
                 (1, 2, 4, 5, 8, 10, 20 or 40 do)",
                opts.log_stride
            ),
        ));
    }
    opts.patch.validate()?;
    opts.vehicle.validate()
}

/// Episode `k`: its terrain, start, policy and duration drawn from `(seed, k)`. `None` when no
/// start of [`START_TRIES`] could be placed.
fn run_episode(opts: &CollectOptions, k: u64) -> Result<Option<Episode>> {
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    rng.set_stream(k);
    let source = &opts.sources[rng.random_range(0..opts.sources.len())];
    let (terrain, map) = source.draw(&mut rng)?;
    let [x0, y0, x1, y1] = map.bounds();
    let shrink = |m: f32| [x0 + m, y0 + m, x1 - m, y1 - m];
    let (area, waypoints) = (shrink(START_MARGIN), shrink(WAYPOINT_MARGIN));
    if waypoints[0] >= waypoints[2] || waypoints[1] >= waypoints[3] {
        return Err(Error::input(
            "--terrain",
            format!(
                "{terrain} is too small to drive on: {:.2} × {:.2} m, at least {} m a side",
                x1 - x0,
                y1 - y0,
                2.0 * WAYPOINT_MARGIN
            ),
        ));
    }
    let mut sim = None;
    for _ in 0..START_TRIES {
        let start = [
            rng.random_range(area[0]..=area[2]),
            rng.random_range(area[1]..=area[3]),
            rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
        ];
        if let Ok(s) = Simulator::new(map.clone(), opts.vehicle.clone(), start) {
            sim = Some(s);
            break;
        }
    }
    let Some(mut sim) = sim else {
        return Ok(None);
    };
    let [lo, hi] = opts.episode_seconds;
    let duration = rng.random_range(lo..=hi);
    let policy_seed = rng.random::<u64>();
    let mut policy = DemoPolicy::new(opts.policy, waypoints, policy_seed);
    let rules = EventRules {
        time_limit: duration,
        ..EventRules::without_goal()
    };
    let mut monitor = EventMonitor::new(rules, &map)?;
    let spec = opts.patch;
    // Room for the planned duration up front: growing by doubling would copy the patches
    // (both copies resident at once) and leave up to twice the room they need.
    let steps = (duration * crate::world::MODEL_HZ).ceil() as usize + 2;
    let stride = opts.log_stride;
    let mut poses: Vec<Pose> = Vec::with_capacity(steps * stride);
    let mut actions = Vec::with_capacity(steps * stride);
    let mut patches = Vec::with_capacity(steps * spec.values());
    let mut pose = sim.state().pose;
    let event = loop {
        // The policy decides once per model step, as the planner does; the log samples the
        // command and the pose `stride` times over it.
        let u = policy.action(&pose);
        patches.extend(cut_patch(&map, &pose, &spec)?);
        let mut state = sim.state();
        for _ in 0..stride {
            poses.push(state.pose);
            actions.push(u);
            state = sim.tick(u, stride as u32)?;
        }
        pose = state.pose;
        if !(x0 + EDGE_MARGIN..=x1 - EDGE_MARGIN).contains(&pose.x)
            || !(y0 + EDGE_MARGIN..=y1 - EDGE_MARGIN).contains(&pose.y)
        {
            break Event::OffMap;
        }
        match monitor.check(&state) {
            None | Some(Event::Goal) => {}
            Some(e) => break e,
        }
    };
    // The final pose, with the command the policy gives there.
    actions.push(policy.action(&pose));
    poses.push(pose);
    patches.extend(cut_patch(&map, &pose, &spec)?);
    let (lo_h, hi_h) = map.height_range();
    Ok(Some(Episode {
        info: EpisodeInfo {
            name: format!("ep{k:06}"),
            terrain,
            seed: opts.seed,
            extent: (x1 - x0).max(y1 - y0),
            relief: hi_h - lo_h,
            event,
        },
        stride,
        poses,
        actions,
        patches,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(seed: u64) -> CollectOptions {
        CollectOptions {
            seconds: 30.0,
            episode_seconds: [5.0, 10.0],
            seed,
            patch: PatchSpec::look_ahead(8),
            ..CollectOptions::default()
        }
    }

    #[test]
    fn collection_is_deterministic_and_reaches_its_time() {
        let a = collect(&tiny(3), &|_| {}).unwrap();
        let b = collect(&tiny(3), &|_| {}).unwrap();
        assert_eq!(a, b);
        let r = CollectReport::of(&a);
        assert!(r.simulated_s >= 30.0, "{r:?}");
        assert!(
            a.episodes
                .iter()
                .all(|e| e.info.terrain.starts_with("rocks:"))
        );
        for e in &a.episodes {
            assert_eq!(e.stride, 4);
            assert_eq!(e.poses.len(), 4 * (e.len() - 1) + 1);
            assert_eq!(e.actions.len(), e.poses.len());
            assert_eq!(e.patches.len(), e.len() * 64);
            assert!(e.patches.iter().all(|p| (-1.0..=1.0).contains(p)));
        }
        assert_ne!(a, collect(&tiny(4), &|_| {}).unwrap());
        // Logging between steps does not change the driving: a snapshot log holds the same
        // steps, bit for bit (the held command re-sent at each sample is the same target).
        let snap = collect(
            &CollectOptions {
                log_stride: 1,
                ..tiny(3)
            },
            &|_| {},
        )
        .unwrap();
        assert_eq!(snap.episodes.len(), a.episodes.len());
        for (s, e) in snap.episodes.iter().zip(&a.episodes) {
            assert_eq!(s.len(), e.len());
            assert!((0..e.len()).all(|k| s.step_pose(k) == e.step_pose(k)));
            assert_eq!(s.patches, e.patches);
        }
    }

    #[test]
    fn slope_fields_tip_the_climber_and_the_report_counts_it() {
        // Issue 20's data target: at least 5 % of steps with |roll| or |pitch| > 0.3 rad. On
        // rock testbeds alone the default crawler gives about 2 %; slope fields of up to 15-35°
        // tilt most steps (about half of them past 0.3 rad in 30 simulated minutes).
        let opts = CollectOptions {
            sources: vec![TerrainSource::RandomSlopes],
            seconds: 120.0,
            vehicle: VehicleParams::climber(),
            ..tiny(5)
        };
        let set = collect(&opts, &|_| {}).unwrap();
        assert!(
            set.episodes
                .iter()
                .all(|e| e.info.terrain.starts_with("slopes:"))
        );
        let r = CollectReport::of(&set);
        assert!(r.large_attitude_share > 0.05, "{r:?}");
        assert!(
            r.large_attitude_share >= r.large_roll_share.max(r.large_pitch_share)
                && r.large_attitude_share <= r.large_roll_share + r.large_pitch_share,
            "{r:?}"
        );
        let stuck = set
            .episodes
            .iter()
            .filter(|e| e.info.event == Event::Stuck)
            .count();
        assert_eq!(r.stuck_share, stuck as f32 / set.episodes.len() as f32);
    }

    #[test]
    fn the_builtin_maps_are_the_shipped_folder_and_collect_the_same_data() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("terrain/verti_bench_maps");
        let files = maps_in(&dir).unwrap();
        let names: Vec<String> = files
            .iter()
            .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        let builtin: Vec<&str> = TRAINING_MAPS.iter().map(|m| m.name).collect();
        assert_eq!(names, builtin);
        for (f, m) in files.iter().zip(&TRAINING_MAPS) {
            assert!(std::fs::read(f).unwrap() == m.bmp, "{}", m.name);
        }
        let with = |source: TerrainSource| CollectOptions {
            sources: vec![source],
            ..tiny(5)
        };
        let from_folder = collect(&with(TerrainSource::Maps(files)), &|_| {}).unwrap();
        let from_memory = collect(&with(TerrainSource::BuiltinMaps), &|_| {}).unwrap();
        assert!(
            from_folder
                .episodes
                .iter()
                .all(|e| e.info.terrain.starts_with("maps:"))
        );
        assert_eq!(from_folder, from_memory);
    }

    #[test]
    fn test_worlds_are_refused_by_content_unless_allowed_and_bad_entries_are_named() {
        let o = TerrainOptions {
            scale: 1.0 / 32.0,
            resolution: 0.02,
            seed: 0,
            rock_height: crate::world::terrain::DEFAULT_ROCK_HEIGHT,
        };
        let e = TerrainSource::parse("world7", &o, false).unwrap_err();
        assert!(e.to_string().contains("--allow-test-worlds"), "{e}");
        assert!(matches!(
            TerrainSource::parse("world7", &o, true).unwrap(),
            TerrainSource::Fixed { .. }
        ));
        let e = TerrainSource::parse("maps:/nonexistent/dir", &o, false).unwrap_err();
        assert!(e.to_string().contains("maps:/nonexistent/dir"), "{e}");
        let e = TerrainSource::parse("missing.npy", &o, false).unwrap_err();
        assert!(
            e.to_string().contains("no file") && !e.to_string().contains("test world"),
            "{e}"
        );
        assert!(matches!(
            TerrainSource::parse("rocks:4", &o, false).unwrap(),
            TerrainSource::Fixed { .. }
        ));
        assert!(matches!(
            TerrainSource::parse("maps", &o, false).unwrap(),
            TerrainSource::BuiltinMaps
        ));
        // The test worlds' own folder: its BMPs are recognised by their bytes.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("terrain/verti_bench");
        let entry = format!("maps:{}", dir.display());
        let e = TerrainSource::parse(&entry, &o, false).unwrap_err();
        assert!(e.to_string().contains("heightmap of the test world"), "{e}");
        let copy =
            std::env::temp_dir().join(format!("vertiformer-renamed-{}.bmp", std::process::id()));
        std::fs::copy(dir.join("7.bmp"), &copy).unwrap();
        let e = TerrainSource::parse(copy.to_str().unwrap(), &o, false).unwrap_err();
        std::fs::remove_file(&copy).unwrap();
        assert!(e.to_string().contains("world7"), "{e}");
        assert!(matches!(
            TerrainSource::parse(&entry, &o, true).unwrap(),
            TerrainSource::Maps(_)
        ));
        let bad = CollectOptions {
            seconds: 0.0,
            ..CollectOptions::default()
        };
        let e = collect(&bad, &|_| {}).unwrap_err();
        assert!(e.to_string().contains("--minutes"), "{e}");
    }
}
