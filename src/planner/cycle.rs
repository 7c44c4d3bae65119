//! Where an MPPI cycle over VertiFormer runs: on the host around the engine
//! ([`Planner`]`<EngineRollout>`, either backend, a host round trip per chunk) or resident on
//! the GPU (`GpuPlanner`, one submission and one readback per cycle). Both are the one MPPI
//! skeleton ([`Mppi`]) over another [`Executor`]; [`Cycle`] boxes the executor so that one type
//! holds either, and [`Cycle::new`] picks it.
//!
//! [`Planner`] stays the generic planner for any [`crate::planner::RolloutModel`] (an analytic
//! model, a user's own); [`Cycle`] is for VertiFormer through an [`EngineRollout`].

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::planner::cost::Cost;
use crate::planner::engine_rollout::EngineRollout;
use crate::planner::mppi::{Executor, Mppi, MppiParams, Planner};
#[cfg(feature = "gpu")]
use crate::planner::resident::GpuPlanner;
use crate::world::terrain::ElevationMap;

/// Which cycle [`Cycle::new`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Residency {
    /// Resident when the rollout's engine runs on the GPU and holds all `K` candidates in one
    /// submission, else on the host (always, without the `gpu` feature).
    #[default]
    Auto,
    /// On the host around the engine (either backend).
    Host,
    /// Resident on the GPU (an error if the engine is not on the GPU, or if the crate was built
    /// without the `gpu` feature).
    Resident,
}

impl std::str::FromStr for Residency {
    type Err = Error;
    fn from_str(s: &str) -> Result<Residency> {
        match s {
            "auto" => Ok(Residency::Auto),
            "host" => Ok(Residency::Host),
            "resident" => Ok(Residency::Resident),
            _ => Err(Error::input(
                "cycle",
                format!("`{s}` is not one of auto, host, resident"),
            )),
        }
    }
}

/// An MPPI planner over VertiFormer, its executor on the host or resident on the GPU: the one
/// skeleton ([`Mppi`]) over a boxed [`Executor`].
pub type Cycle = Mppi<Box<dyn Executor<Model = EngineRollout>>>;

impl Cycle {
    /// A planner as [`Planner::new`] builds one, its executor where `residency` says. A custom
    /// cost ([`Cost::Custom`]) in a resident cycle runs on the CPU over read-back trajectories.
    pub fn new(
        rollout: EngineRollout,
        map: Arc<ElevationMap>,
        goal: [f32; 2],
        params: MppiParams,
        cost: Cost,
        residency: Residency,
    ) -> Result<Cycle> {
        let resident = match residency {
            Residency::Auto => fits_resident(&rollout, &params),
            Residency::Host => false,
            Residency::Resident => true,
        };
        if resident {
            resident_executor(rollout, map, goal, params, cost)
        } else {
            Ok(Planner::new(rollout, map, goal, params, cost)?.boxed())
        }
    }
}

/// Whether the rollout's engine runs on the GPU and holds all `params.samples` candidates in
/// one submission.
#[cfg(feature = "gpu")]
fn fits_resident(rollout: &EngineRollout, params: &MppiParams) -> bool {
    rollout
        .engine()
        .gpu_model()
        .is_some_and(|m| params.samples <= m.max_batch())
}

/// The GPU-resident executor ([`GpuPlanner`]).
#[cfg(feature = "gpu")]
fn resident_executor(
    rollout: EngineRollout,
    map: Arc<ElevationMap>,
    goal: [f32; 2],
    params: MppiParams,
    cost: Cost,
) -> Result<Cycle> {
    Ok(GpuPlanner::new(rollout, map, goal, params, cost)?.boxed())
}

/// Without the `gpu` feature no engine runs on the GPU: [`Residency::Auto`] stays on the host.
#[cfg(not(feature = "gpu"))]
fn fits_resident(_: &EngineRollout, _: &MppiParams) -> bool {
    false
}

/// [`Residency::Resident`] without the `gpu` feature: an error naming the feature.
#[cfg(not(feature = "gpu"))]
fn resident_executor(
    _: EngineRollout,
    _: Arc<ElevationMap>,
    _: [f32; 2],
    _: MppiParams,
    _: Cost,
) -> Result<Cycle> {
    Err(crate::engine::without_gpu_feature(
        "the GPU-resident MPPI cycle",
    ))
}
