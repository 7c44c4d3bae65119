//! The planner over the world (SPEC §6–8): the robot's state and history window ([`state`]), the
//! dynamics models MPPI rolls out ([`rollout`]: the analytic [`kinematic`] one and VertiFormer
//! through the engine, [`engine_rollout`]), costs ([`cost`], with the chassis' clearance over the
//! terrain from [`crate::world::clearance`]), MPPI itself ([`mppi`]) and where its cycle over
//! VertiFormer runs ([`cycle`]: host or GPU-resident), the global planner of the IKD and BC modes
//! ([`global`]), and one driver over the three modes ([`drive`]). Terrain, poses and patches live
//! in [`crate::world`], below the planner and the simulator.

pub mod cost;
pub mod cycle;
pub mod drive;
pub mod engine_rollout;
pub mod global;
pub mod kinematic;
pub mod mppi;
pub mod problem;
pub mod pursuit;
pub mod residency;
#[cfg(feature = "gpu")]
pub mod resident;
pub mod rollout;
pub mod state;

pub use cost::{Cost, CostContext, CostWeights, TrajectoryCost};
pub use cycle::Cycle;
pub use drive::{Driver, DriverConfig, IKD_SPACING, Mode, Step};
pub use engine_rollout::{DirectStep, EngineRollout, Normaliser};
pub use global::{GlobalPath, Traversability, TraversabilityGrid};
pub use kinematic::Kinematic;
pub use mppi::{
    CycleTiming, Executor, HostLoop, Job, KERNEL_CLASSES, Mppi, MppiParams, Plan, Planner, Rolled,
    TimingSource,
};
pub use problem::Problem;
pub use pursuit::{PurePursuit, PursuitParams};
pub use residency::Residency;
pub use rollout::{RolloutModel, RolloutTiming};
pub use state::{HistoryWindow, RobotState, TickLog};
