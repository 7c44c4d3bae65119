//! An analytic unicycle model (`v`, `ω` commands, the robot glued to the terrain): the
//! reference the MPPI logic is tested with, independent of any learned model.

use std::time::Instant;

use crate::error::{Error, Result};
use crate::planner::rollout::{RolloutModel, RolloutTiming};
use crate::planner::state::RobotState;
use crate::world::terrain::ElevationMap;
use crate::world::{Pose, wrap_angle};

/// Unicycle kinematics: per step of `dt` seconds the robot turns by `ω·dt` and moves `v·dt`
/// along its mean heading; its height follows the terrain under it, roll and pitch stay 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematic {
    /// Seconds per step.
    pub dt: f32,
}

impl Default for Kinematic {
    /// The model's step of 1/3 s (3 Hz, SPEC §6).
    fn default() -> Self {
        Kinematic {
            dt: crate::world::MODEL_STEP,
        }
    }
}

impl Kinematic {
    /// The pose after one step of `u = (v, ω)` from `p`.
    pub fn step(&self, map: &ElevationMap, p: &Pose, u: [f32; 2]) -> Pose {
        let mid = p.yaw + 0.5 * u[1] * self.dt;
        let (s, c) = mid.sin_cos();
        let (x, y) = (p.x + u[0] * self.dt * c, p.y + u[0] * self.dt * s);
        Pose {
            x,
            y,
            z: map.height_at(x, y, p.z),
            roll: 0.0,
            pitch: 0.0,
            yaw: wrap_angle(p.yaw + u[1] * self.dt),
        }
    }
}

impl RolloutModel for Kinematic {
    fn rollout(
        &mut self,
        map: &ElevationMap,
        state: &RobotState,
        controls: &[[f32; 2]],
        k: usize,
        horizon: usize,
        out: &mut Vec<Pose>,
    ) -> Result<RolloutTiming> {
        if controls.len() != k * horizon {
            return Err(Error::input(
                "controls",
                format!("holds {} steps, expected {k}×{horizon}", controls.len()),
            ));
        }
        let start = Instant::now();
        out.clear();
        for seq in controls.chunks(horizon.max(1)) {
            let mut p = state.pose;
            for &u in seq {
                p = self.step(map, &p, u);
                out.push(p);
            }
        }
        Ok(RolloutTiming {
            other_ms: start.elapsed().as_secs_f64() * 1e3,
            ..RolloutTiming::default()
        })
    }

    fn describe(&self) -> String {
        format!("unicycle kinematics, dt {:.3} s, CPU", self.dt)
    }
}
