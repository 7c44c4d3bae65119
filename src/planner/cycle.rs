//! Where an MPPI cycle over VertiFormer runs: on the host around the engine
//! ([`Planner`]`<EngineRollout>`, either backend, a host round trip per chunk) or resident on
//! the GPU ([`GpuPlanner`], one submission and one readback per cycle), behind one [`Cycle`].
//!
//! [`Planner`] stays the generic planner for any [`crate::planner::RolloutModel`] (an analytic
//! model, a user's own); [`Cycle`] is for VertiFormer through an [`EngineRollout`].

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::GpuPlanner;
use crate::planner::cost::Cost;
use crate::planner::engine_rollout::EngineRollout;
use crate::planner::mppi::{MppiParams, Plan, Planner};
use crate::planner::pose::Pose;
use crate::planner::state::RobotState;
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

/// An MPPI planner over VertiFormer, on the host or resident on the GPU, with one API.
#[derive(Debug)]
pub enum Cycle {
    /// The host loop around the engine (both variants boxed: they are large and of different
    /// sizes).
    Host(Box<Planner<EngineRollout>>),
    /// The GPU-resident chain.
    Resident(Box<GpuPlanner>),
}

impl Cycle {
    /// A planner as [`Planner::new`] builds one, where `residency` says. A custom cost
    /// ([`Cost::Custom`]) in a resident cycle runs on the CPU over read-back trajectories.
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
            Cycle::Resident(Box::new(GpuPlanner::new(rollout, map, goal, params, cost)?))
        } else {
            Cycle::Host(Box::new(Planner::new(rollout, map, goal, params, cost)?))
        })
    }

    /// `"resident"` or `"host"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Cycle::Host(_) => "host",
            Cycle::Resident(_) => "resident",
        }
    }

    /// One MPPI cycle (see [`Planner::plan`] and [`GpuPlanner::plan`]).
    pub fn plan(&mut self, state: &RobotState) -> Result<Plan> {
        match self {
            Cycle::Host(p) => p.plan(state),
            Cycle::Resident(p) => p.plan(state),
        }
    }

    /// Rolls one control sequence out through the engine.
    pub fn predict(&mut self, state: &RobotState, controls: &[[f32; 2]]) -> Result<Vec<Pose>> {
        match self {
            Cycle::Host(p) => p.predict(state, controls),
            Cycle::Resident(p) => p.predict(state, controls),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &MppiParams {
        match self {
            Cycle::Host(p) => p.params(),
            Cycle::Resident(p) => p.params(),
        }
    }

    /// The map.
    pub fn map(&self) -> &Arc<ElevationMap> {
        match self {
            Cycle::Host(p) => p.map(),
            Cycle::Resident(p) => p.map(),
        }
    }

    /// The goal.
    pub fn goal(&self) -> [f32; 2] {
        match self {
            Cycle::Host(p) => p.goal(),
            Cycle::Resident(p) => p.goal(),
        }
    }

    /// The cost.
    pub fn cost(&self) -> &Cost {
        match self {
            Cycle::Host(p) => p.cost(),
            Cycle::Resident(p) => p.cost(),
        }
    }

    /// The warm-started nominal sequence the next cycle samples around.
    pub fn nominal(&self) -> &[[f32; 2]] {
        match self {
            Cycle::Host(p) => p.nominal(),
            Cycle::Resident(p) => p.nominal(),
        }
    }

    /// Moves the goal (the nominal sequence is kept).
    pub fn set_goal(&mut self, goal: [f32; 2]) -> Result<()> {
        match self {
            Cycle::Host(p) => p.set_goal(goal),
            Cycle::Resident(p) => p.set_goal(goal),
        }
    }

    /// The rollout model.
    pub fn rollout(&mut self) -> &mut EngineRollout {
        match self {
            Cycle::Host(p) => p.model(),
            Cycle::Resident(p) => p.rollout(),
        }
    }
}
