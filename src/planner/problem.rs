//! What an MPPI planner is asked to solve: [`Problem`], the map, the goal, the sampling
//! parameters and the cost that every constructor of the one MPPI skeleton takes together.

use std::sync::Arc;

use crate::planner::cost::Cost;
use crate::planner::mppi::MppiParams;
use crate::world::terrain::ElevationMap;

/// Reach `goal` on `map`, sampling as `params` says and scoring candidates by `cost`.
#[derive(Clone)]
pub struct Problem {
    /// The terrain the candidates are rolled out and costed on.
    pub map: Arc<ElevationMap>,
    /// World `(x, y)` of the goal (checked to lie on the map).
    pub goal: [f32; 2],
    /// Candidates, horizon, noise, limits, temperature and seed.
    pub params: MppiParams,
    /// How a candidate's trajectory is scored.
    pub cost: Cost,
}

impl Problem {
    /// `goal` on `map` with the default parameters and the built-in cost.
    pub fn new(map: Arc<ElevationMap>, goal: [f32; 2]) -> Problem {
        Problem {
            map,
            goal,
            params: MppiParams::default(),
            cost: Cost::default(),
        }
    }
}

impl std::fmt::Debug for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Problem")
            .field(
                "map",
                &format_args!("{}×{}", self.map.cols(), self.map.rows()),
            )
            .field("goal", &self.goal)
            .field("params", &self.params)
            .field("cost", &self.cost)
            .finish()
    }
}
