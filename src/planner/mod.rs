//! The planner around the model (SPEC §6–8): terrain ([`terrain`]), poses and their
//! integration ([`pose`]), the robot's state and history window ([`state`]), the dynamics
//! models MPPI rolls out ([`rollout`], the analytic [`kinematic`] one), costs ([`cost`]) and
//! MPPI itself ([`mppi`]).

pub mod cost;
pub mod kinematic;
pub mod mppi;
pub mod pose;
pub mod rollout;
pub mod state;
pub mod terrain;

pub use cost::{Cost, CostContext, CostWeights, TrajectoryCost};
pub use kinematic::Kinematic;
pub use mppi::{CycleTiming, MppiParams, Plan, Planner};
pub use pose::{DeltaFrame, Pose};
pub use rollout::{RolloutModel, RolloutTiming};
pub use state::{HistoryWindow, RobotState};
pub use terrain::{ElevationMap, Fill};
