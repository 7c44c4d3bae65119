//! The world the robot drives in, below both the planner and the simulator: terrain and where it
//! comes from ([`terrain`]), poses and their integration ([`pose`]), the angles both backends agree
//! on ([`angle`]), the terrain patches the model reads ([`patch`]) and the chassis' clearance over
//! the ground ([`clearance`]).

pub mod angle;
pub mod clearance;
pub mod patch;
pub mod pose;
pub mod terrain;

/// Seconds between two model steps: the 3 Hz at which the data is logged, the model predicts, the
/// planner's horizon is spaced and the simulator advances per command (SPEC §6).
pub const MODEL_STEP: f32 = 1.0 / 3.0;

/// Model steps per second, `1 / MODEL_STEP`: what a count of steps is divided by to give
/// seconds (exactly as written before it had a name).
pub const MODEL_HZ: f32 = 3.0;

pub use angle::{sincos, wrap_angle};
pub use clearance::{Body, protrusion, wheel_plane_attitude};
pub use patch::{PatchSpec, cut_patch, cut_patches};
pub use pose::{DeltaFrame, POSE_DIM, Pose};
pub use terrain::{ElevationMap, Fill};
