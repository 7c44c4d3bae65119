//! The demonstration policy of `collect`: a seeded stand-in for the paper's teleoperated
//! driving. Mostly goal-seeking towards random waypoints (varied routes), with smooth random
//! throttle and steering perturbations and occasional manoeuvres (reversing, hard turns at full
//! lock, pauses), so that the data holds stalls, large roll and some rollovers; and, like a
//! driver, it backs off a rock it has stalled against and tries another way, so that the data
//! also holds recoveries (rather than stalls that run into the stuck rule and end the episode).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::world::Pose;
use crate::world::angle::wrap_angle;

/// The policy's knobs; the defaults are what `collect` drives with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PolicyParams {
    /// Range of the episode's cruise speed (m/s; default 0.5 to 1.0: from 0.3 a third more of
    /// the climber's episodes on slopes ended stuck).
    pub cruise: [f32; 2],
    /// Heading gain: commanded turn rate per radian of heading error (1/s; default 1.5).
    pub heading_gain: f32,
    /// Largest commanded turn rate (rad/s; default 1.5, about full lock at 1 m/s).
    pub max_angular: f32,
    /// Largest curvature the vehicle steers (1/m; default 1.42, `tan(0.45) / 0.34` of the
    /// default crawler): turn rates are clamped to it times the speed, so that every command is
    /// one the vehicle can follow.
    pub max_curvature: f32,
    /// Standard deviation of the throttle perturbation (m/s; default 0.15).
    pub speed_noise: f32,
    /// Standard deviation of the steering perturbation (rad/s; default 0.4).
    pub turn_noise: f32,
    /// Per-step correlation of both perturbations (an Ornstein–Uhlenbeck process sampled at
    /// 3 Hz; default 0.8: they wander over about 1.5 s).
    pub noise_correlation: f32,
    /// Per-step probability of starting a manoeuvre (reverse, hard turn, pause; default 0.06)
    /// while inside the waypoint area.
    pub manoeuvre_rate: f32,
    /// A waypoint counts as reached within this distance (m; default 0.3).
    pub waypoint_tolerance: f32,
    /// Steps before an unreached waypoint is given up for a new one (default 45, 15 s).
    pub waypoint_patience: usize,
    /// Steps of commanded driving with less than `stall_distance` of progress that count as a
    /// stall, after which the policy backs off for 2 to 5 steps, turning (reversing, or pulling
    /// forward when it stalled reversing), and picks a new waypoint (default 3, 1 s; 0: never).
    pub stall_steps: usize,
    /// Planar progress over `stall_steps` below which the vehicle is stalled (m; default 0.05).
    pub stall_distance: f32,
}

impl Default for PolicyParams {
    fn default() -> Self {
        PolicyParams {
            cruise: [0.5, 1.0],
            heading_gain: 1.5,
            max_angular: 1.5,
            max_curvature: 1.42,
            speed_noise: 0.15,
            turn_noise: 0.4,
            noise_correlation: 0.8,
            manoeuvre_rate: 0.06,
            waypoint_tolerance: 0.3,
            waypoint_patience: 45,
            stall_steps: 3,
            stall_distance: 0.05,
        }
    }
}

/// A manoeuvre in progress: its command and the steps it has left.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Manoeuvre {
    command: [f32; 2],
    steps: usize,
}

/// The policy of one episode. See the [module documentation](self).
#[derive(Debug, Clone)]
pub struct DemoPolicy {
    params: PolicyParams,
    rng: ChaCha8Rng,
    /// Where waypoints are drawn: `[x0, y0, x1, y1]`.
    area: [f32; 4],
    cruise: f32,
    waypoint: [f32; 2],
    waypoint_age: usize,
    noise: [f32; 2],
    manoeuvre: Option<Manoeuvre>,
    /// Where each of the last `stall_steps` commands was given and its linear speed, newest
    /// last.
    recent: std::collections::VecDeque<([f32; 2], f32)>,
}

impl DemoPolicy {
    /// A policy drawing waypoints inside `area = [x0, y0, x1, y1]`, every random draw from
    /// `seed`.
    pub fn new(params: PolicyParams, area: [f32; 4], seed: u64) -> DemoPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cruise = rng.random_range(params.cruise[0]..=params.cruise[1]);
        let mut policy = DemoPolicy {
            params,
            rng,
            area,
            cruise,
            waypoint: [0.0, 0.0],
            waypoint_age: 0,
            noise: [0.0, 0.0],
            manoeuvre: None,
            recent: std::collections::VecDeque::new(),
        };
        policy.waypoint = policy.draw_waypoint();
        policy
    }

    /// The current waypoint.
    pub fn waypoint(&self) -> [f32; 2] {
        self.waypoint
    }

    fn draw_waypoint(&mut self) -> [f32; 2] {
        let [x0, y0, x1, y1] = self.area;
        [
            self.rng.random_range(x0..=x1),
            self.rng.random_range(y0..=y1),
        ]
    }

    fn normal(&mut self) -> f32 {
        StandardNormal.sample(&mut self.rng)
    }

    /// The command `[linear m/s, angular rad/s]` at `pose`, advancing the policy by one step.
    pub fn action(&mut self, pose: &Pose) -> [f32; 2] {
        let u = self.decide(pose);
        if self.params.stall_steps > 0 {
            self.recent.push_back(([pose.x, pose.y], u[0]));
            if self.recent.len() > self.params.stall_steps {
                self.recent.pop_front();
            }
        }
        u
    }

    /// The direction of travel (±1) of the last `stall_steps` commands when they all drove
    /// the same way (|linear| ≥ 0.1 m/s) and moved the vehicle less than `stall_distance`.
    fn stalled(&self, pose: &Pose) -> Option<f32> {
        let p = self.params;
        let ([x, y], first) = *self.recent.front()?;
        let same = |&(_, v): &([f32; 2], f32)| v.abs() >= 0.1 && v.signum() == first.signum();
        let stuck = self.recent.len() == p.stall_steps
            && self.recent.iter().all(same)
            && (pose.x - x).hypot(pose.y - y) < p.stall_distance;
        stuck.then_some(first.signum())
    }

    fn decide(&mut self, pose: &Pose) -> [f32; 2] {
        let p = self.params;
        if let Some(direction) = self.stalled(pose) {
            // Back off (or, stalled reversing, pull forward) turning, and look for another way.
            let side = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            self.manoeuvre = Some(Manoeuvre {
                command: [
                    -direction * self.rng.random_range(0.25..0.5),
                    side * self.rng.random_range(0.5..=1.0) * p.max_angular,
                ],
                steps: self.rng.random_range(2..=5),
            });
            self.waypoint = self.draw_waypoint();
            self.waypoint_age = 0;
            self.recent.clear();
        }
        let (dx, dy) = (self.waypoint[0] - pose.x, self.waypoint[1] - pose.y);
        self.waypoint_age += 1;
        if dx.hypot(dy) < p.waypoint_tolerance || self.waypoint_age > p.waypoint_patience {
            self.waypoint = self.draw_waypoint();
            self.waypoint_age = 0;
        }
        let rho = p.noise_correlation;
        let kick = (1.0 - rho * rho).sqrt();
        let (n0, n1) = (self.normal(), self.normal());
        self.noise = [
            rho * self.noise[0] + kick * p.speed_noise * n0,
            rho * self.noise[1] + kick * p.turn_noise * n1,
        ];
        // Near the edge (outside the waypoint area) the driver stops fooling about and heads
        // back in.
        let [x0, y0, x1, y1] = self.area;
        let inside = (x0..=x1).contains(&pose.x) && (y0..=y1).contains(&pose.y);
        if !inside {
            self.manoeuvre = None;
        } else if self.manoeuvre.is_none() && self.rng.random::<f32>() < p.manoeuvre_rate {
            self.manoeuvre = Some(self.draw_manoeuvre());
        }
        if let Some(m) = &mut self.manoeuvre {
            let command = m.command;
            m.steps -= 1;
            if m.steps == 0 {
                self.manoeuvre = None;
            }
            return self.feasible(command);
        }
        let (dx, dy) = (self.waypoint[0] - pose.x, self.waypoint[1] - pose.y);
        let error = wrap_angle(dy.atan2(dx) - pose.yaw);
        if !inside && error.abs() > 1.8 {
            // Facing out near the edge: back up turning towards the waypoint (a three-point
            // turn) rather than drive on.
            return self.feasible([-0.3, error.signum() * p.max_angular]);
        }
        // Slow down for sharp turns, as a driver does.
        let speed = self.cruise * (1.0 - 0.5 * error.abs() / std::f32::consts::PI) + self.noise[0];
        let turn = p.heading_gain * error + self.noise[1];
        self.feasible([speed.max(0.0), turn])
    }

    /// `u` with its turn rate clamped to what the vehicle steers at its speed.
    fn feasible(&self, u: [f32; 2]) -> [f32; 2] {
        let p = self.params;
        let limit = p.max_angular.min(p.max_curvature * u[0].abs());
        [u[0], u[1].clamp(-limit, limit)]
    }

    fn draw_manoeuvre(&mut self) -> Manoeuvre {
        let max = self.params.max_angular;
        let side = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
        match self.rng.random_range(0..5) {
            // Reversing, straight or curving.
            0 | 1 => Manoeuvre {
                command: [
                    -self.rng.random_range(0.2..0.5),
                    self.rng.random_range(-0.5..=0.5) * max,
                ],
                steps: self.rng.random_range(2..=6),
            },
            // A hard turn at full lock.
            2 | 3 => Manoeuvre {
                command: [self.rng.random_range(0.3..0.9), side * max],
                steps: self.rng.random_range(2..=6),
            },
            // A pause.
            _ => Manoeuvre {
                command: [0.0, 0.0],
                steps: self.rng.random_range(1..=4),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_commands_and_commands_stay_bounded() {
        let area = [-1.0, -1.0, 1.0, 1.0];
        // A pose that never changes would be a stall: recovery off here (tested below).
        let params = PolicyParams {
            stall_steps: 0,
            ..PolicyParams::default()
        };
        let mut a = DemoPolicy::new(params, area, 5);
        let mut b = DemoPolicy::new(params, area, 5);
        let mut c = DemoPolicy::new(params, area, 6);
        let pose = Pose::planar(0.0, 0.0, 0.0, 0.3);
        let (mut reversed, mut differs) = (0, false);
        for _ in 0..600 {
            let (ua, ub, uc) = (a.action(&pose), b.action(&pose), c.action(&pose));
            assert_eq!(ua, ub);
            differs |= ua != uc;
            assert!(ua[0].abs() <= 1.6 && ua[1].abs() <= 1.5 + 1e-6, "{ua:?}");
            reversed += usize::from(ua[0] < 0.0);
        }
        assert!(differs);
        // Manoeuvres at 6 % per step, two in five reversing for 2 to 6 steps: some reversing.
        assert!(reversed > 10 && reversed < 300, "{reversed}");
    }

    /// The default policy without perturbations or manoeuvres: every command is the
    /// goal-seeking (or recovering) one.
    fn steady() -> PolicyParams {
        PolicyParams {
            manoeuvre_rate: 0.0,
            speed_noise: 0.0,
            turn_noise: 0.0,
            ..PolicyParams::default()
        }
    }

    #[test]
    fn it_heads_for_its_waypoint() {
        let mut p = DemoPolicy::new(steady(), [1.0, 1.0, 1.0, 1.0], 0);
        assert_eq!(p.waypoint(), [1.0, 1.0]);
        // Waypoint up and to the left of a robot facing +x: a left turn, forward.
        let u = p.action(&Pose::planar(0.0, 0.0, 0.0, 0.0));
        assert!(u[0] > 0.0 && u[1] > 0.0, "{u:?}");
        let u = p.action(&Pose::planar(0.0, 2.0, 0.0, 0.0));
        assert!(u[1] < 0.0, "{u:?}");
    }

    #[test]
    fn it_backs_off_a_stall_and_pulls_forward_from_a_stalled_reverse() {
        let mut p = DemoPolicy::new(steady(), [-5.0, -5.0, 5.0, 5.0], 1);
        // Moving freely: no recovery.
        for k in 0..10 {
            let u = p.action(&Pose::planar(0.2 * k as f32, 0.0, 0.0, 0.0));
            assert!(u[0] > 0.0, "step {k}: {u:?}");
        }
        // Against a rock: three forward commands without progress, then reversing.
        let rock = Pose::planar(2.0, 0.0, 0.0, 0.0);
        let forward: Vec<[f32; 2]> = (0..3).map(|_| p.action(&rock)).collect();
        assert!(forward.iter().all(|u| u[0] > 0.1), "{forward:?}");
        let back = p.action(&rock);
        assert!(back[0] <= -0.25 && back[1] != 0.0, "{back:?}");
        // Stalled reversing too (the rear against something): it pulls forward.
        let mut u = back;
        for _ in 0..8 {
            u = p.action(&rock);
            if u[0] > 0.0 {
                break;
            }
        }
        assert!(u[0] > 0.0, "{u:?}");
    }
}
