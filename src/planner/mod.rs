//! The planner around the model (SPEC §6–8): terrain ([`terrain`]) and the patches cut from it
//! ([`patch`]), poses and their integration ([`pose`]), the robot's state and history window
//! ([`state`]), the dynamics models MPPI rolls out ([`rollout`]: the analytic [`kinematic`]
//! one and VertiFormer through the engine, [`engine_rollout`]), costs ([`cost`], with the chassis' clearance over the terrain from [`clearance`]), MPPI itself
//! ([`mppi`]) and where its cycle over VertiFormer runs ([`cycle`]: host or GPU-resident), the
//! global planner of the IKD and BC modes ([`global`]), and one driver over the three modes
//! ([`drive`]), and the picture of a plan ([`render`]).

pub mod clearance;
pub mod cost;
pub mod cycle;
pub mod drive;
pub mod engine_rollout;
pub mod global;
pub mod kinematic;
pub mod mppi;
pub mod patch;
pub mod pose;
pub mod pursuit;
pub mod render;
#[cfg(feature = "gpu")]
pub mod resident;
pub mod rollout;
pub mod state;
pub mod terrain;

pub use cost::{Cost, CostContext, CostWeights, TrajectoryCost};
pub use cycle::{Cycle, Residency};
pub use drive::{Driver, Mode, Step};
pub use engine_rollout::{DirectStep, EngineRollout, Normaliser};
pub use global::{GlobalPath, Traversability, TraversabilityGrid};
pub use kinematic::Kinematic;
pub use mppi::{
    CycleTiming, Executor, HostLoop, Job, Mppi, MppiParams, Plan, Planner, Rolled, TimingSource,
};
pub use patch::{PatchSpec, cut_patch, cut_patches};
pub use pose::{DeltaFrame, Pose};
pub use pursuit::PurePursuit;
pub use rollout::{RolloutModel, RolloutTiming};
pub use state::{HistoryWindow, RobotState};
pub use terrain::{ElevationMap, Fill};
