//! What MPPI asks of a dynamics model: roll a batch of control sequences out from the robot's
//! state into absolute poses. The VertiFormer engine is one such model; an analytic one
//! ([`crate::planner::kinematic`]) checks the MPPI logic on its own.

use crate::error::Result;
use crate::planner::state::RobotState;
use crate::world::pose::Pose;
use crate::world::terrain::ElevationMap;

/// Where a rollout's time went, summed over its chunks (milliseconds).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RolloutTiming {
    /// Model encode calls.
    pub encode_ms: f64,
    /// Model decode calls.
    pub decode_ms: f64,
    /// Terrain patch cuts.
    pub patches_ms: f64,
    /// Everything else: input assembly, normalisation, integration.
    pub other_ms: f64,
}

impl RolloutTiming {
    /// Total.
    pub fn total_ms(&self) -> f64 {
        self.encode_ms + self.decode_ms + self.patches_ms + self.other_ms
    }
}

/// A dynamics model MPPI can plan with.
pub trait RolloutModel {
    /// Rolls `k` candidates out from `state`: `controls` is `[k, horizon, 2]` (linear and
    /// angular command per step), `out` receives `[k, horizon]` absolute poses (pose `j` is
    /// the one reached after control `j`). Returns where the time went.
    fn rollout(
        &mut self,
        map: &ElevationMap,
        state: &RobotState,
        controls: &[[f32; 2]],
        k: usize,
        horizon: usize,
        out: &mut Vec<Pose>,
    ) -> Result<RolloutTiming>;

    /// An estimate of the bytes one rollout of `k` candidates over `horizon` steps allocates
    /// beyond the `[k, horizon]` poses it returns (0 by default: a model that needs nothing
    /// else). [`crate::planner::Planner::new`] checks it against the memory budget
    /// ([`crate::budget`]).
    fn memory_bytes(&self, k: usize, horizon: usize) -> u64 {
        let _ = (k, horizon);
        0
    }

    /// Steps per model call: the horizon must be a multiple of it (1 for a step-wise model).
    fn chunk(&self) -> usize {
        1
    }

    /// What runs the model, in words (backend and adapter).
    fn describe(&self) -> String;
}
