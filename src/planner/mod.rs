//! The planner around the model: terrain ([`terrain`]), robot poses ([`pose`]), the global
//! planner of the IKD and BC modes ([`global`]), and (in the modules that follow) patch
//! extraction, rollouts, costs and MPPI.

pub mod global;
pub mod pose;
pub mod terrain;

pub use global::{GlobalPath, Traversability, TraversabilityGrid};
pub use pose::Pose;
pub use terrain::{ElevationMap, Fill};
