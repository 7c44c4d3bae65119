//! The simulated vehicle: [`VehicleParams`], a 1/10-scale four-wheel rock crawler like the
//! VertiFormer paper's V4W (a modified 1/10 crawler, wheelbase about 0.31 m), and the Ackermann
//! geometry that turns one bicycle-model steering angle into per-wheel steering angles and
//! speed targets ([`Ackermann`]).
//!
//! The defaults are the values a rapier3d 0.36 feasibility prototype found to behave
//! (`shared/SIM_NOTES.md`), checked again by `tests/sim.rs`: it climbs a step of one wheel
//! radius, stalls at two, circles at full steering on the bicycle model's radius, and tips
//! over sideways at about the static tipping angle `atan(track / 2 / centre-of-mass height)`.

use std::f32::consts::FRAC_PI_2;

use crate::error::{Error, Result};
use crate::named::Named;
use crate::world::clearance::Body;

/// Wheel order of every per-wheel array: front left, front right, rear left, rear right.
pub const WHEEL_NAMES: [&str; 4] = ["front_left", "front_right", "rear_left", "rear_right"];

/// The vehicle's dimensions, masses, suspension, steering and drive. Lengths in metres, masses
/// in kilograms, angles in radians, body frame x forward, y left, z up (REP 103).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleParams {
    /// Chassis mass (default 2.4 kg: with the wheels and hubs the vehicle weighs 3.0 kg, a
    /// 1/10 crawler with its battery).
    pub chassis_mass: f32,
    /// Chassis box `[length, width, height]` (default 0.50 × 0.30 × 0.08 m).
    pub chassis_size: [f32; 3],
    /// Distance between the front and rear axles (default 0.34 m).
    pub wheelbase: f32,
    /// Distance between the left and right wheel centres (default 0.38 m).
    pub track: f32,
    /// How far below the chassis centre the wheel centres are mounted, at zero suspension
    /// travel (default 0.06 m: with 0.06 m wheels the chassis floor clears flat ground by
    /// 0.08 m, less the suspension's sag).
    pub mount_drop: f32,
    /// Wheel radius (default 0.06 m; the wheels are balls, which roll over heightfield edges
    /// without bumps and keep their grip on slopes).
    pub wheel_radius: f32,
    /// Mass of one wheel (default 0.12 kg).
    pub wheel_mass: f32,
    /// Mass of one hub, the body between the chassis and a wheel that carries the suspension
    /// and steering (default 0.03 kg).
    pub hub_mass: f32,
    /// Principal inertia of a hub about each axis (default 1e-3 kg·m²: far more than a 30 g
    /// part has, but at 2e-5 the solver left three of four drive motors ineffective).
    pub hub_inertia: f32,
    /// Suspension travel either side of the mount (default 0.03 m).
    pub suspension_travel: f32,
    /// Suspension spring, a force-based position motor (default 800 N/m: 9 mm of sag under the
    /// vehicle's weight).
    pub suspension_stiffness: f32,
    /// Suspension damper (default 25 N·s/m).
    pub suspension_damping: f32,
    /// Top speed, also the clamp on the commanded linear velocity (default 1.5 m/s: 25 rad/s
    /// of wheel spin).
    pub max_speed: f32,
    /// Largest steering angle of the bicycle model (one virtual front wheel on the centre
    /// line; default 0.45 rad): the turning radius of the rear axle's centre is at least
    /// `wheelbase / tan(max_steer)` (0.70 m). The inner front wheel turns further (0.58 rad
    /// at full steering with the default geometry).
    pub max_steer: f32,
    /// Steering servo stiffness, a force-based position motor on each front hub (default
    /// 20 N·m/rad).
    pub steer_stiffness: f32,
    /// Steering servo damping (default 0.5 N·m·s/rad).
    pub steer_damping: f32,
    /// Largest drive torque per wheel (default 0.6 N·m: 10 N of traction per wheel at the
    /// contact, enough to lift the vehicle up a step of one wheel radius).
    pub motor_torque: f32,
    /// Gain of each wheel's force-based velocity motor, torque per rad/s of speed error
    /// (default 5 N·m·s/rad: the torque limit is reached at 0.12 rad/s of error).
    pub motor_gain: f32,
    /// Coulomb friction coefficient between a wheel and the ground (default 0.9, rubber on
    /// rock; a car slides sideways on slopes steeper than `atan(friction)`, 42°).
    pub friction: f32,
    /// Friction coefficient between the chassis and the ground (default 0.5).
    pub chassis_friction: f32,
}

impl Default for VehicleParams {
    fn default() -> Self {
        VehicleParams {
            chassis_mass: 2.4,
            chassis_size: [0.50, 0.30, 0.08],
            wheelbase: 0.34,
            track: 0.38,
            mount_drop: 0.06,
            wheel_radius: 0.06,
            wheel_mass: 0.12,
            hub_mass: 0.03,
            hub_inertia: 1e-3,
            suspension_travel: 0.03,
            suspension_stiffness: 800.0,
            suspension_damping: 25.0,
            max_speed: 1.5,
            max_steer: 0.45,
            steer_stiffness: 20.0,
            steer_damping: 0.5,
            motor_torque: 0.6,
            motor_gain: 5.0,
            friction: 0.9,
            chassis_friction: 0.5,
        }
    }
}

impl VehicleParams {
    /// A crawler that climbs ([`Vehicle::Climber`]): the default with grippier tyres
    /// (friction 1.2), 2.5× the drive torque (1.5 N·m a wheel), a chassis 0.42 m long that
    /// ends inside the front wheels' reach (the default 0.50 m box reaches 2 cm past them and
    /// meets a step's face first) and mounted 2 cm higher (`mount_drop` 0.08 m). At 0.5 m/s it
    /// climbs a step of one wheel diameter (0.12 m), stalls at 0.15 m with its front wheels
    /// up, and crosses rounded rocks of 0.10–0.15 m under one side; a rock of 0.10 m between
    /// its wheels high-centres it (tests/sim.rs). Not yet the default: the bundled model was
    /// trained on the default crawler's data.
    pub fn climber() -> VehicleParams {
        let d = VehicleParams::default();
        VehicleParams {
            chassis_size: [0.42, d.chassis_size[1], d.chassis_size[2]],
            mount_drop: 0.08,
            motor_torque: 1.5,
            friction: 1.2,
            ..d
        }
    }

    /// Checks every field: finite and positive, a steering angle below π/2 whose tightest
    /// turn keeps the inner wheels on the near side of the turn's centre
    /// (`wheelbase / tan(max_steer) > track / 2`). Errors name the field (`params.<field>`).
    pub fn validate(&self) -> Result<()> {
        let [length, width, height] = self.chassis_size;
        let fields = [
            ("chassis_mass", self.chassis_mass),
            ("chassis_size[0] (length)", length),
            ("chassis_size[1] (width)", width),
            ("chassis_size[2] (height)", height),
            ("wheelbase", self.wheelbase),
            ("track", self.track),
            ("mount_drop", self.mount_drop),
            ("wheel_radius", self.wheel_radius),
            ("wheel_mass", self.wheel_mass),
            ("hub_mass", self.hub_mass),
            ("hub_inertia", self.hub_inertia),
            ("suspension_travel", self.suspension_travel),
            ("suspension_stiffness", self.suspension_stiffness),
            ("suspension_damping", self.suspension_damping),
            ("max_speed", self.max_speed),
            ("max_steer", self.max_steer),
            ("steer_stiffness", self.steer_stiffness),
            ("steer_damping", self.steer_damping),
            ("motor_torque", self.motor_torque),
            ("motor_gain", self.motor_gain),
            ("friction", self.friction),
            ("chassis_friction", self.chassis_friction),
        ];
        for (name, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::input(
                    format!("params.{name}"),
                    format!("{v} is not a positive finite number"),
                ));
            }
        }
        if self.max_steer >= FRAC_PI_2 {
            return Err(Error::input(
                "params.max_steer",
                format!("{} rad is not below π/2", self.max_steer),
            ));
        }
        let radius = self.min_turn_radius();
        if radius <= self.track / 2.0 {
            return Err(Error::input(
                "params.max_steer",
                format!(
                    "{} rad turns the rear axle on a radius of {radius} m, inside half the \
                     track ({} m): the inner wheels would cross the turn's centre",
                    self.max_steer,
                    self.track / 2.0
                ),
            ));
        }
        Ok(())
    }

    /// The footprint the planner's clearance cost checks ([`Body`]): the chassis box and the
    /// wheels' contact points.
    pub fn body(&self) -> Body {
        Body {
            length: self.chassis_size[0],
            width: self.chassis_size[1],
            wheelbase: self.wheelbase,
            track: self.track,
        }
    }

    /// The turning radius of the rear axle's centre at full steering, `wheelbase /
    /// tan(max_steer)` (the bicycle model's).
    pub fn min_turn_radius(&self) -> f32 {
        self.wheelbase / self.max_steer.tan()
    }

    /// The steering angle the inner front wheel reaches at full steering: the hubs' joint
    /// limit (plus a margin the simulator adds).
    pub fn max_wheel_steer(&self) -> f32 {
        Ackermann::new(self, self.max_steer, 0.0).steer[0]
    }

    /// Total mass: chassis, four hubs and four wheels.
    pub fn total_mass(&self) -> f32 {
        self.chassis_mass + 4.0 * (self.hub_mass + self.wheel_mass)
    }

    /// Wheel centres in the body frame at zero suspension travel, in [`WHEEL_NAMES`] order.
    pub fn wheel_mounts(&self) -> [[f32; 3]; 4] {
        let (x, y, z) = (self.wheelbase / 2.0, self.track / 2.0, -self.mount_drop);
        [[x, y, z], [x, -y, z], [-x, y, z], [-x, -y, z]]
    }

    /// The bicycle-model steering angle and clamped speed for a model action `(linear m/s,
    /// angular rad/s)`: the path curvature `angular / linear` is kept, so the steering angle
    /// is `atan(wheelbase · angular / linear)`, clamped to `±max_steer`; at a standstill
    /// (|linear| < 1 mm/s) any turn asks for full steering to its side. The speed is clamped
    /// to `±max_speed`. Returns `(speed, steer)`.
    pub fn bicycle(&self, action: [f32; 2]) -> (f32, f32) {
        let [v, w] = action;
        let steer = if v.abs() < 1e-3 {
            if w == 0.0 {
                0.0
            } else {
                self.max_steer.copysign(w)
            }
        } else {
            (self.wheelbase * w / v).atan()
        };
        (
            v.clamp(-self.max_speed, self.max_speed),
            steer.clamp(-self.max_steer, self.max_steer),
        )
    }
}

/// A vehicle by name (the CLI's `--vehicle`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Vehicle {
    /// [`VehicleParams::default`]: climbs one wheel radius.
    #[default]
    Crawler,
    /// [`VehicleParams::climber`]: climbs one wheel diameter.
    Climber,
}

impl Named for Vehicle {
    const WHAT: &'static str = "vehicle";
    const ALL: &'static [Vehicle] = &[Vehicle::Crawler, Vehicle::Climber];
    fn name(self) -> &'static str {
        match self {
            Vehicle::Crawler => "crawler",
            Vehicle::Climber => "climber",
        }
    }
}
crate::named!(Vehicle);

impl Vehicle {
    /// Its parameters.
    pub fn params(self) -> VehicleParams {
        match self {
            Vehicle::Crawler => VehicleParams::default(),
            Vehicle::Climber => VehicleParams::climber(),
        }
    }
}

/// Per-wheel steering angles and spin targets for one bicycle-model steering angle and speed:
/// every wheel rolls about the one centre of the turn, on the rear axle's line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ackermann {
    /// Steering angle of each wheel (rad, positive turns left; the rear wheels' are 0), in
    /// [`WHEEL_NAMES`] order.
    pub steer: [f32; 4],
    /// Spin target of each wheel (rad/s, positive rolls forward), in [`WHEEL_NAMES`] order.
    pub spin: [f32; 4],
}

impl Ackermann {
    /// The wheels' angles and spins for steering angle `steer` (rad) and rear-axle speed
    /// `speed` (m/s). With curvature `κ = tan(steer) / wheelbase` and half track `h`, the left
    /// wheels run on radius `1/κ − h` and the right on `1/κ + h` (negative radii turn right).
    pub fn new(params: &VehicleParams, steer: f32, speed: f32) -> Ackermann {
        let k = steer.tan() / params.wheelbase;
        let (h, l) = (params.track / 2.0, params.wheelbase);
        let (left, right) = (1.0 - k * h, 1.0 + k * h);
        let steer = [(l * k / left).atan(), (l * k / right).atan(), 0.0, 0.0];
        let spin = [
            left.hypot(k * l),
            right.hypot(k * l),
            left.abs(),
            right.abs(),
        ]
        .map(|f| speed * f / params.wheel_radius);
        Ackermann { steer, spin }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_ackermann_is_consistent() {
        let p = VehicleParams::default();
        p.validate().unwrap();
        // The planner's default clearance footprint is this vehicle's.
        assert_eq!(p.body(), Body::default());
        assert!((p.total_mass() - 3.0).abs() < 1e-6);
        // Straight: no steering, equal spins.
        let a = Ackermann::new(&p, 0.0, 1.2);
        assert_eq!(a.steer, [0.0; 4]);
        assert!(a.spin.iter().all(|&s| (s - 20.0).abs() < 1e-4), "{a:?}");
        // Left turn: inner (left) wheel turns further and spins slower.
        let a = Ackermann::new(&p, p.max_steer, 1.0);
        assert!(
            a.steer[0] > p.max_steer && p.max_steer > a.steer[1],
            "{a:?}"
        );
        assert!(a.spin[2] < a.spin[3] && a.spin[0] < a.spin[1], "{a:?}");
        // Every wheel's spin is its radius about the turn's centre times the yaw rate.
        let r = p.min_turn_radius();
        let yaw_rate = 1.0 / r;
        let want_rl = yaw_rate * (r - p.track / 2.0) / p.wheel_radius;
        assert!((a.spin[2] - want_rl).abs() < 1e-4, "{a:?}");
        // Right turns mirror left turns.
        let b = Ackermann::new(&p, -p.max_steer, 1.0);
        assert!((b.steer[1] + a.steer[0]).abs() < 1e-6 && (b.spin[1] - a.spin[0]).abs() < 1e-4);
        assert!(
            (p.max_wheel_steer() - 0.58).abs() < 0.01,
            "{}",
            p.max_wheel_steer()
        );
    }

    #[test]
    fn vehicles_by_name() {
        assert_eq!("climber".parse::<Vehicle>(), Ok(Vehicle::Climber));
        assert_eq!(Vehicle::default().params(), VehicleParams::default());
        let c = Vehicle::Climber.params();
        c.validate().unwrap();
        // Its chassis ends inside the front wheels' reach.
        assert!(c.chassis_size[0] / 2.0 < c.wheelbase / 2.0 + c.wheel_radius);
        assert!(
            "truck"
                .parse::<Vehicle>()
                .unwrap_err()
                .to_string()
                .contains("climber")
        );
    }

    #[test]
    fn bicycle_keeps_curvature_and_clamps() {
        let p = VehicleParams::default();
        let (v, s) = p.bicycle([1.0, 0.5]);
        assert_eq!(v, 1.0);
        assert!((s - (0.34f32 * 0.5).atan()).abs() < 1e-6);
        let (v, s) = p.bicycle([3.0, 30.0]);
        assert_eq!((v, s), (1.5, 0.45));
        assert_eq!(p.bicycle([0.0, -1.0]), (0.0, -0.45));
        assert_eq!(p.bicycle([0.0, 0.0]), (0.0, 0.0));
        // Reversing with a left yaw rate steers right.
        assert!(p.bicycle([-0.5, 0.3]).1 < 0.0);
    }

    #[test]
    fn bad_params_name_the_field() {
        let mut p = VehicleParams {
            wheel_radius: 0.0,
            ..VehicleParams::default()
        };
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("params.wheel_radius"), "{e}");
        p.wheel_radius = 0.06;
        p.chassis_size[2] = f32::NAN;
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("height"), "{e}");
        p.chassis_size[2] = 0.08;
        p.max_steer = 1.2;
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("params.max_steer"), "{e}");
    }
}
