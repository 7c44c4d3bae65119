//! The planner around the model: terrain ([`terrain`]), robot poses ([`pose`]), and (in the
//! modules that follow) patch extraction, rollouts, costs and MPPI.

pub mod pose;
pub mod terrain;

pub use pose::Pose;
pub use terrain::{ElevationMap, Fill};
