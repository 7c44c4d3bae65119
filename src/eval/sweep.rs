//! A closed-loop sweep, as `vertiformer eval` and the Python `eval` run it: the terrains loaded
//! with their start/goal pairs ([`load_terrains`]), the trial list in its fixed order (terrain,
//! then pair, then controller: [`jobs`]), and the trials of one shard run with their seeds
//! (trial `j` of the list seeds its MPPI noise with `seed + j`, whatever the shard:
//! [`run_jobs`]), so that shards concatenated are the whole sweep.

use std::sync::Arc;

use crate::engine::Engine;
use crate::error::{Error, Result};
use crate::eval::controller::{ControllerKind, ControllerSettings};
use crate::eval::trial::{Trial, TrialResult, run_trial};
use crate::planner::MppiParams;
use crate::sim::EventRules;
use crate::world::ElevationMap;
use crate::world::terrain::{PAIR_MARGIN, TerrainOptions, TerrainSpec};

/// A loaded terrain of a sweep: its identifier, its map (shared by its trials) and its
/// start/goal pairs.
#[derive(Debug, Clone)]
pub struct SweepTerrain {
    /// Its identifier (`world7`, `cross-slope:30:1`, ...).
    pub id: String,
    /// Its map.
    pub map: Arc<ElevationMap>,
    /// Its start/goal pairs, `(start, goal)`.
    pub pairs: Vec<([f32; 2], [f32; 2])>,
}

/// One trial of the list: which terrain and pair, and which controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Job {
    /// Index into the terrains.
    pub terrain: usize,
    /// Index of the pair on that terrain.
    pub pair: usize,
    /// `(start, goal)`.
    pub start_goal: ([f32; 2], [f32; 2]),
    /// The controller.
    pub kind: ControllerKind,
}

/// Loads every terrain of `specs` (each parsed by [`TerrainSpec::parse`]) with its pairs
/// inside the map's margin; a terrain without one is an error naming `arg`.
pub fn load_terrains(
    specs: &[String],
    opts: &TerrainOptions,
    arg: &str,
) -> Result<Vec<SweepTerrain>> {
    specs
        .iter()
        .map(|s| {
            let t = TerrainSpec::parse(s.trim())?.load(opts)?;
            let pairs = t.pairs_inside(PAIR_MARGIN);
            if pairs.is_empty() {
                return Err(Error::input(
                    arg,
                    format!("{} has no start/goal pair", t.name),
                ));
            }
            Ok(SweepTerrain {
                id: t.id,
                map: Arc::new(t.map),
                pairs,
            })
        })
        .collect()
}

/// The trial list: for each terrain, its first `trials` pairs, each with every controller.
pub fn jobs(terrains: &[SweepTerrain], trials: usize, kinds: &[ControllerKind]) -> Vec<Job> {
    let mut out = Vec::new();
    for (ti, t) in terrains.iter().enumerate() {
        for (pi, &start_goal) in t.pairs.iter().take(trials).enumerate() {
            for &kind in kinds {
                out.push(Job {
                    terrain: ti,
                    pair: pi,
                    start_goal,
                    kind,
                });
            }
        }
    }
    out
}

/// How the trials of a sweep run.
#[derive(Debug, Clone, Copy)]
pub struct SweepRun<'a> {
    /// The model for the controllers that use one.
    pub engine: Option<&'a Arc<Engine>>,
    /// The controllers' settings (its MPPI seed is replaced per trial).
    pub settings: &'a ControllerSettings,
    /// The base seed: trial `j` of the list plans with `seed + j`.
    pub seed: u64,
    /// Simulated seconds a trial may take.
    pub time_limit: f32,
    /// Shard `(i, n)`: only the trials `j` with `j mod n = i`.
    pub shard: Option<(usize, usize)>,
}

/// Runs the trials of `jobs` in `run`'s shard, in order, calling `each` with every result (and
/// its terrain and goal) as it comes; a failing trial's error is returned after `failed` is
/// told which trial it was.
pub fn run_jobs(
    terrains: &[SweepTerrain],
    jobs: &[Job],
    run: &SweepRun<'_>,
    mut each: impl FnMut(&TrialResult, &SweepTerrain, [f32; 2]) -> Result<()>,
    failed: impl Fn(&Job),
) -> Result<Vec<TrialResult>> {
    let mut results = Vec::new();
    for (j, job) in jobs.iter().enumerate() {
        if run.shard.is_some_and(|(i, n)| j % n != i) {
            continue;
        }
        let t = &terrains[job.terrain];
        let settings = ControllerSettings {
            mppi: MppiParams {
                seed: run.seed + j as u64,
                ..run.settings.mppi
            },
            ..run.settings.clone()
        };
        let (start, goal) = job.start_goal;
        let rules = EventRules {
            goal: Some(goal),
            time_limit: run.time_limit,
            ..EventRules::without_goal()
        };
        let trial = Trial {
            terrain: &t.id,
            pair: job.pair,
            map: &t.map,
            start,
            kind: job.kind,
            rules: &rules,
        };
        let r = run_trial(&trial, run.engine, &settings).inspect_err(|_| failed(job))?;
        each(&r, t, goal)?;
        results.push(r);
    }
    Ok(results)
}
