//! Where an MPPI cycle over VertiFormer runs: on the host around the engine
//! ([`Planner`]`<EngineRollout>`, either backend, a host round trip per chunk) or resident on
//! the GPU (`GpuPlanner`, one submission and one readback per cycle). Both are the one MPPI
//! skeleton ([`Mppi`]) over another [`Executor`]; [`Cycle`] boxes the executor so that one type
//! holds either, and [`Cycle::new`] picks it.
//!
//! [`Planner`] stays the generic planner for any [`crate::planner::RolloutModel`] (an analytic
//! model, a user's own); [`Cycle`] is for VertiFormer through an [`EngineRollout`].

use crate::error::Result;
use crate::planner::engine_rollout::EngineRollout;
use crate::planner::mppi::{Executor, Mppi, MppiParams, Planner};
use crate::planner::problem::Problem;
pub use crate::planner::residency::Residency;
#[cfg(feature = "gpu")]
use crate::planner::resident::GpuPlanner;

/// An MPPI planner over VertiFormer, its executor on the host or resident on the GPU: the one
/// skeleton ([`Mppi`]) over a boxed [`Executor`].
pub type Cycle = Mppi<Box<dyn Executor<Model = EngineRollout>>>;

impl Cycle {
    /// A planner as [`Planner::new`] builds one, its executor where `residency` says. A custom
    /// cost ([`Cost::Custom`](crate::planner::Cost::Custom)) in a resident cycle runs on the CPU over read-back trajectories.
    pub fn new(rollout: EngineRollout, problem: Problem, residency: Residency) -> Result<Cycle> {
        let resident = match residency {
            Residency::Auto => fits_resident(&rollout, &problem.params),
            Residency::Host => false,
            Residency::Resident => true,
        };
        if resident {
            resident_executor(rollout, problem)
        } else {
            Ok(Planner::new(rollout, problem)?.boxed())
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
fn resident_executor(rollout: EngineRollout, problem: Problem) -> Result<Cycle> {
    Ok(GpuPlanner::new(rollout, problem)?.boxed())
}

/// Without the `gpu` feature no engine runs on the GPU: [`Residency::Auto`] stays on the host.
#[cfg(not(feature = "gpu"))]
fn fits_resident(_: &EngineRollout, _: &MppiParams) -> bool {
    false
}

/// [`Residency::Resident`] without the `gpu` feature: an error naming the feature.
#[cfg(not(feature = "gpu"))]
fn resident_executor(_: EngineRollout, _: Problem) -> Result<Cycle> {
    Err(crate::engine::without_gpu_feature(
        "the GPU-resident MPPI cycle",
    ))
}
