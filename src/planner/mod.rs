//! The planner around the model: terrain ([`terrain`]), robot poses ([`pose`]), and (in the
//! modules that follow) patch extraction, rollouts, costs and MPPI.

pub mod patch;
pub mod pose;
pub mod terrain;

pub use patch::{PatchSpec, cut_patch, cut_patches};
pub use pose::Pose;
pub use terrain::{ElevationMap, Fill};
