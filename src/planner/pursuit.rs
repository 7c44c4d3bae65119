//! Pure pursuit along a global path at a constant speed: the model-free `pursuit` baseline of
//! the closed-loop evaluation. Each step it steers towards the path point a lookahead distance
//! ahead of the robot's closest point, with the unicycle form of the classic law
//! `ω = 2 v sin α / L` (`α` the bearing of that point in the robot's frame, `L` the lookahead).

use crate::error::{Error, Result};
use crate::planner::global::GlobalPath;
use crate::world::pose::Pose;

/// How pure pursuit drives: its speed, how far ahead it aims and how fast it may turn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PursuitParams {
    /// Constant forward speed (m/s).
    pub speed: f32,
    /// Arc length ahead of the robot's closest path point that it steers towards (m).
    pub lookahead: f32,
    /// Largest turn rate commanded (rad/s).
    pub max_angular: f32,
}

impl Default for PursuitParams {
    /// The evaluation's baseline: 0.5 m/s, 0.3 m ahead, at most 1 rad/s.
    fn default() -> Self {
        PursuitParams {
            speed: 0.5,
            lookahead: 0.3,
            max_angular: 1.0,
        }
    }
}

/// A pure-pursuit controller over one path.
#[derive(Debug, Clone)]
pub struct PurePursuit {
    path: GlobalPath,
    speed: f32,
    lookahead: f32,
    max_angular: f32,
}

impl PurePursuit {
    /// Follows `path` as `params` say. Errors name the field that is not finite and positive.
    pub fn new(path: GlobalPath, params: PursuitParams) -> Result<Self> {
        let PursuitParams {
            speed,
            lookahead,
            max_angular,
        } = params;
        for (name, v) in [
            ("speed", speed),
            ("lookahead", lookahead),
            ("max_angular", max_angular),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::input(
                    name,
                    format!("{v} is not finite and positive"),
                ));
            }
        }
        Ok(PurePursuit {
            path,
            speed,
            lookahead,
            max_angular,
        })
    }

    /// The path.
    pub fn path(&self) -> &GlobalPath {
        &self.path
    }

    /// The command `(v, ω)` from `pose`: full speed towards the lookahead point; near the goal
    /// (the point is the path's end and closer than the lookahead) the same law aims at the
    /// goal itself. A point behind the robot turns it in place at the angular limit.
    pub fn control(&self, pose: &Pose) -> Result<[f32; 2]> {
        let s = self.path.length() - self.path.remaining_from(pose)?;
        let ([tx, ty], _) = self.path.point_at(s + self.lookahead);
        let (dx, dy) = (tx - pose.x, ty - pose.y);
        let dist = dx.hypot(dy);
        if dist < 1e-6 {
            return Ok([0.0, 0.0]);
        }
        let alpha = crate::world::angle::wrap_angle(dy.atan2(dx) - pose.yaw);
        if alpha.abs() > std::f32::consts::FRAC_PI_2 {
            return Ok([0.0, self.max_angular.copysign(alpha)]);
        }
        let l = dist.min(self.lookahead).max(1e-3);
        let omega = (2.0 * self.speed * alpha.sin() / l).clamp(-self.max_angular, self.max_angular);
        Ok([self.speed, omega])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(speed: f32, lookahead: f32, max_angular: f32) -> PursuitParams {
        PursuitParams {
            speed,
            lookahead,
            max_angular,
        }
    }

    fn line() -> GlobalPath {
        GlobalPath::from_waypoints(vec![[0.0, 0.0], [4.0, 0.0]], 0.2).unwrap()
    }

    #[test]
    fn on_the_path_and_heading_along_it_it_drives_straight() {
        let pp = PurePursuit::new(line(), params(0.5, 0.4, 1.0)).unwrap();
        let [v, w] = pp.control(&Pose::planar(1.0, 0.0, 0.0, 0.0)).unwrap();
        assert_eq!(v, 0.5);
        assert!(w.abs() < 1e-6, "{w}");
    }

    #[test]
    fn left_of_the_path_it_turns_right_and_right_of_it_left() {
        let pp = PurePursuit::new(line(), params(0.5, 0.4, 1.0)).unwrap();
        let [_, left] = pp.control(&Pose::planar(1.0, 0.1, 0.0, 0.0)).unwrap();
        let [_, right] = pp.control(&Pose::planar(1.0, -0.1, 0.0, 0.0)).unwrap();
        assert!(left < 0.0 && right > 0.0, "{left} {right}");
        // Facing away from the path's direction it turns in place.
        let [v, w] = pp
            .control(&Pose::planar(1.0, 0.0, 0.0, std::f32::consts::PI))
            .unwrap();
        assert_eq!((v, w.abs()), (0.0, 1.0));
    }

    #[test]
    fn a_unicycle_following_it_reaches_the_goal() {
        let path =
            GlobalPath::from_waypoints(vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]], 0.2).unwrap();
        let pp = PurePursuit::new(path, params(0.5, 0.3, 1.5)).unwrap();
        let mut p = Pose::planar(0.0, -0.2, 0.0, 0.3);
        let dt = 1.0 / 30.0;
        for _ in 0..2000 {
            let [v, w] = pp.control(&p).unwrap();
            p = Pose::planar(
                p.x + v * p.yaw.cos() * dt,
                p.y + v * p.yaw.sin() * dt,
                0.0,
                p.yaw + w * dt,
            );
            if (p.x - 2.0).hypot(p.y - 2.0) < 0.1 {
                return;
            }
        }
        panic!("did not reach the goal: {p:?}");
    }

    #[test]
    fn bad_arguments_are_named() {
        let e = PurePursuit::new(line(), params(f32::NAN, 0.4, 1.0)).unwrap_err();
        assert!(
            matches!(e, Error::Input { ref name, .. } if name == "speed"),
            "{e:?}"
        );
        let e = PurePursuit::new(line(), params(0.5, 0.0, 1.0)).unwrap_err();
        assert!(
            matches!(e, Error::Input { ref name, .. } if name == "lookahead"),
            "{e:?}"
        );
    }
}
