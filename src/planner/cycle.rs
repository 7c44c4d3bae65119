//! Where an MPPI cycle over VertiFormer runs: on the host around the engine
//! ([`Planner`]`<EngineRollout>`, either backend, a host round trip per chunk) or resident on
//! the GPU ([`GpuPlanner`], one submission and one readback per cycle). Both are the one MPPI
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
use crate::planner::resident::GpuPlanner;
use crate::planner::terrain::ElevationMap;

/// Which cycle [`Cycle::new`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Residency {
    /// Resident when the rollout's engine runs on the GPU and holds all `K` candidates in one
    /// submission, else on the host.
    #[default]
    Auto,
    /// On the host around the engine (either backend).
    Host,
    /// Resident on the GPU (an error if the engine is not on the GPU).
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
        let fits = rollout
            .engine()
            .gpu_model()
            .is_some_and(|m| params.samples <= m.max_batch());
        let resident = match residency {
            Residency::Auto => fits,
            Residency::Host => false,
            Residency::Resident => true,
        };
        Ok(if resident {
            GpuPlanner::new(rollout, map, goal, params, cost)?.boxed()
        } else {
            Planner::new(rollout, map, goal, params, cost)?.boxed()
        })
    }
}
