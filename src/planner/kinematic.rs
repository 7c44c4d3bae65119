//! An analytic unicycle model (`v`, `ω` commands, the robot glued to the terrain): the
//! reference the MPPI logic is tested with, independent of any learned model; level, or with
//! the roll and pitch of the wheels' plane under each pose (the geometry-only baseline).

use std::time::Instant;

use crate::error::{Error, Result};
use crate::planner::rollout::{RolloutModel, RolloutTiming};
use crate::planner::state::RobotState;
use crate::world::terrain::ElevationMap;
use crate::world::{Body, Pose, wheel_plane_attitude, wrap_angle};

/// Unicycle kinematics: per step of `dt` seconds the robot turns by `ω·dt` and moves `v·dt`
/// along its mean heading; its height follows the terrain under it; roll and pitch stay 0, or
/// with `terrain_attitude` are those of the plane its wheels stand on there
/// ([`wheel_plane_attitude`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematic {
    /// Seconds per step.
    pub dt: f32,
    /// The body whose wheels' plane gives each pose's roll and pitch (`None`: level).
    pub terrain_attitude: Option<Body>,
}

impl Default for Kinematic {
    /// The model's step of 1/3 s (3 Hz, SPEC §6), level.
    fn default() -> Self {
        Kinematic {
            dt: crate::world::MODEL_STEP,
            terrain_attitude: None,
        }
    }
}

impl Kinematic {
    /// The pose after one step of `u = (v, ω)` from `p`.
    pub fn step(&self, map: &ElevationMap, p: &Pose, u: [f32; 2]) -> Pose {
        let mid = p.yaw + 0.5 * u[1] * self.dt;
        let (s, c) = mid.sin_cos();
        let (x, y) = (p.x + u[0] * self.dt * c, p.y + u[0] * self.dt * s);
        let mut next = Pose {
            x,
            y,
            z: map.height_at(x, y, p.z),
            roll: 0.0,
            pitch: 0.0,
            yaw: wrap_angle(p.yaw + u[1] * self.dt),
        };
        if let Some(body) = &self.terrain_attitude {
            (next.roll, next.pitch) = wheel_plane_attitude(map, &next, body);
        }
        next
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
        let attitude = match self.terrain_attitude {
            Some(_) => "attitude of the wheels' plane",
            None => "level",
        };
        format!("unicycle kinematics, dt {:.3} s, {attitude}, CPU", self.dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Fill;

    #[test]
    fn the_geometric_variant_takes_the_wheels_plane_and_the_level_one_none() {
        // A cross slope rising to +y: driving along +x, the left side is up.
        let (n, res) = (81, 0.05);
        let heights = (0..n * n).map(|i| 0.3 * ((i / n) as f32 * res)).collect();
        let map = ElevationMap::new(res, [0.0, 0.0], n, n, heights, Fill::Min).unwrap();
        let start = Pose::planar(1.0, 2.0, 0.6, 0.0);
        let level = Kinematic::default().step(&map, &start, [0.6, 0.0]);
        assert_eq!((level.roll, level.pitch), (0.0, 0.0));
        let body = Body::default();
        let geometric = Kinematic {
            terrain_attitude: Some(body),
            ..Kinematic::default()
        };
        let p = geometric.step(&map, &start, [0.6, 0.0]);
        assert_eq!(
            [p.x, p.y, p.z, p.yaw],
            [level.x, level.y, level.z, level.yaw]
        );
        assert_eq!((p.roll, p.pitch), wheel_plane_attitude(&map, &p, &body));
        assert!(
            (p.roll - 0.3f32.atan()).abs() < 1e-4 && p.pitch.abs() < 1e-5,
            "{p:?}"
        );
    }
}
