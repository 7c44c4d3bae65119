//! A rigid-body simulator of the rock crawler on an [`ElevationMap`] (feature `sim`), over
//! rapier3d: [`Simulator`] places the vehicle ([`VehicleParams`]) on the map and runs one
//! model action (linear m/s, angular rad/s; SPEC §6) per model step of 1/3 s, returning the
//! [`SimState`]; [`EventMonitor`] says when a run ends ([`Event`]).
//!
//! Physics: `dt` = 1/120 s ([`DT`]), 4 solver iterations, Coulomb friction, 40 physics steps
//! per model step ([`PHYSICS_STEPS_PER_STEP`]). Single-threaded rapier (no `parallel`
//! feature) is deterministic: the same map, parameters, start and actions give the same
//! trajectory bit for bit on the same build and machine. Nothing here draws random numbers.
//!
//! Frames: every input and output is in the map frame (REP 103: x forward, y left, z up;
//! positive pitch is nose down, positive roll lifts the left side); [`frame`] converts to and
//! from rapier's Y-up frame at this boundary only.
//!
//! ```
//! use std::sync::Arc;
//! use vertiformer::world::ElevationMap;
//! use vertiformer::sim::{Event, EventMonitor, EventRules, Simulator, VehicleParams};
//!
//! let map = Arc::new(ElevationMap::flat(0.05, [0.0, 0.0], 41, 41, 0.0)?);
//! let mut sim = Simulator::new(map.clone(), VehicleParams::default(), [0.5, 1.0, 0.0])?;
//! let mut monitor = EventMonitor::new(EventRules::new([1.5, 1.0]), &map)?;
//! let event = loop {
//!     let state = sim.step([1.0, 0.0])?; // 1 m/s straight ahead for 1/3 s
//!     if let Some(event) = monitor.check(&state) {
//!         break event;
//!     }
//! };
//! assert_eq!(event, Event::Goal);
//! # Ok::<(), vertiformer::Error>(())
//! ```

pub mod events;
pub mod frame;
pub mod vehicle;
mod world;

use std::sync::Arc;

use rapier3d::math::Pose as RPose;
use rapier3d::prelude::*;

use crate::error::{Error, Result};
use crate::world::pose::Pose;
use crate::world::terrain::map::ElevationMap;

pub use events::{Event, EventMonitor, EventRules};
pub use vehicle::{Ackermann, Vehicle, VehicleParams, WHEEL_NAMES};

/// Physics time step (s).
pub const DT: f32 = 1.0 / 120.0;
/// Physics steps per model step: 40 × 1/120 s = 1/3 s, the model's 3 Hz.
pub const PHYSICS_STEPS_PER_STEP: u32 = 40;
/// Solver iterations per physics step (at 60 Hz or with fewer iterations the joints pulled
/// centimetres apart).
pub const SOLVER_ITERATIONS: usize = 4;

/// How [`Simulator::with_options`] places the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Simulated seconds the vehicle settles on its suspension, braked, before time 0
    /// (default 0.5 s).
    pub settle_time: f32,
    /// Steepest terrain under the wheels a start may have, the angle between the vehicle's
    /// up axis and the vertical (default 0.6 rad, 34°: the default wheels slide at
    /// `atan(0.9)` = 42°). Tests that start a vehicle on a slope to watch it slide or tip
    /// raise it.
    pub max_start_slope: f32,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            settle_time: 0.5,
            max_start_slope: 0.6,
        }
    }
}

/// The vehicle's state after a step, in the map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimState {
    /// Chassis pose: centre of the chassis box, attitude roll, pitch, yaw (REP 103).
    pub pose: Pose,
    /// Chassis linear velocity in the map frame (m/s).
    pub linvel: [f32; 3],
    /// Chassis angular velocity in the map frame (rad/s).
    pub angvel: [f32; 3],
    /// Whether each wheel touches the ground, in [`WHEEL_NAMES`] order.
    pub wheel_contacts: [bool; 4],
    /// Whether the chassis touches the ground (high-centred on a rock, or rolled).
    pub chassis_contact: bool,
    /// Simulated time since the start, after settling (s).
    pub time: f32,
}

/// The vehicle on one map. See the [module documentation](self).
pub struct Simulator {
    map: Arc<ElevationMap>,
    params: VehicleParams,
    world: PhysicsWorld,
    terrain: ColliderHandle,
    vehicle: world::Vehicle,
    /// Physics steps since time 0.
    steps: u64,
}

impl std::fmt::Debug for Simulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulator")
            .field("params", &self.params)
            .field("state", &self.state())
            .finish_non_exhaustive()
    }
}

impl Simulator {
    /// [`Simulator::with_options`] with the default [`SimOptions`].
    pub fn new(
        map: Arc<ElevationMap>,
        params: VehicleParams,
        start: [f32; 3],
    ) -> Result<Simulator> {
        Simulator::with_options(map, params, start, SimOptions::default())
    }

    /// The vehicle on `map` at `start = [x, y, yaw]` (map frame), settled on the ground.
    ///
    /// The chassis is placed level with the plane through the four wheels resting on the
    /// terrain (each wheel on the highest ground under its footprint), sunk by the
    /// suspension's static sag, and left to settle for `options.settle_time`, braked.
    ///
    /// Errors: bad `params` ([`VehicleParams::validate`]) or `options`, a non-finite `start`,
    /// a start or a wheel's footprint off the map ([`Error::OffMap`]), terrain under the
    /// wheels steeper than `options.max_start_slope`, and terrain that rises into the chassis
    /// box (a start inside a rock face).
    pub fn with_options(
        map: Arc<ElevationMap>,
        params: VehicleParams,
        start: [f32; 3],
        options: SimOptions,
    ) -> Result<Simulator> {
        params.validate()?;
        if !(options.settle_time.is_finite() && options.settle_time >= 0.0) {
            return Err(Error::input(
                "options.settle_time",
                format!("{} s is not a finite time ≥ 0", options.settle_time),
            ));
        }
        if !(options.max_start_slope > 0.0 && options.max_start_slope <= std::f32::consts::PI) {
            return Err(Error::input(
                "options.max_start_slope",
                format!("{} rad is not in (0, π]", options.max_start_slope),
            ));
        }
        if let Some(v) = start.iter().find(|v| !v.is_finite()) {
            return Err(Error::input("start", format!("{start:?} holds {v}")));
        }
        map.check_contains("start", start[0], start[1])?;

        let mut world = PhysicsWorld::new();
        world.integration_parameters.dt = DT;
        world.integration_parameters.num_solver_iterations = SOLVER_ITERATIONS;
        world.integration_parameters.friction_model = FrictionModel::Coulomb;
        let terrain = world::add_terrain(&mut world.colliders, &map);
        let ground = |x: f32, y: f32| world::terrain_height(&world.colliders[terrain], &map, x, y);
        let pose = place(&map, &params, start, &options, ground)?;
        let chassis_pose = RPose::from_parts(
            frame::to_rapier([pose.x, pose.y, pose.z]),
            frame::rotation_to_rapier(pose.roll, pose.pitch, pose.yaw),
        );
        let vehicle = world::Vehicle::add(
            &mut world.bodies,
            &mut world.colliders,
            &mut world.impulse_joints,
            &params,
            chassis_pose,
        );
        let mut sim = Simulator {
            map,
            params,
            world,
            terrain,
            vehicle,
            steps: 0,
        };
        for _ in 0..(options.settle_time / DT).round() as u64 {
            sim.world.step();
        }
        Ok(sim)
    }

    /// Applies one model action `[linear m/s, angular rad/s]` for one model step (1/3 s,
    /// [`PHYSICS_STEPS_PER_STEP`] physics steps) and returns the state after it.
    ///
    /// The action becomes a bicycle-model speed and steering angle
    /// ([`VehicleParams::bicycle`]: curvature `angular / linear` kept, steering clamped to
    /// `±max_steer`, speed to `±max_speed`), and those become per-wheel steering angles and
    /// spin targets ([`Ackermann`]), held for the step. A non-finite action is an error.
    pub fn step(&mut self, action: [f32; 2]) -> Result<SimState> {
        self.tick(action, 1)
    }

    /// Applies `action` for one of `per_step` equal parts of a model step (a log sample at
    /// `per_step × 3` Hz; [`Self::step`] is `per_step = 1`). `per_step` must divide
    /// [`PHYSICS_STEPS_PER_STEP`] (1, 2, 4, 5, 8, 10, 20 or 40).
    pub fn tick(&mut self, action: [f32; 2], per_step: u32) -> Result<SimState> {
        if per_step == 0 || !PHYSICS_STEPS_PER_STEP.is_multiple_of(per_step) {
            return Err(Error::input(
                "log stride",
                format!(
                    "{per_step} samples per model step do not divide its \
                     {PHYSICS_STEPS_PER_STEP} physics steps (1, 2, 4, 5, 8, 10, 20 or 40 do)"
                ),
            ));
        }
        if let Some(v) = action.iter().find(|v| !v.is_finite()) {
            return Err(Error::input("action", format!("{action:?} holds {v}")));
        }
        let (speed, steer) = self.params.bicycle(action);
        let targets = Ackermann::new(&self.params, steer, speed);
        self.vehicle
            .command(&mut self.world.impulse_joints, &self.params, &targets);
        let physics = PHYSICS_STEPS_PER_STEP / per_step;
        for _ in 0..physics {
            self.world.step();
        }
        self.steps += u64::from(physics);
        Ok(self.state())
    }

    /// The vehicle's state now.
    pub fn state(&self) -> SimState {
        let body = &self.world.bodies[self.vehicle.chassis];
        let touches = |c: ColliderHandle| {
            self.world
                .narrow_phase
                .contact_pair(self.terrain, c)
                .is_some_and(|p| p.has_any_active_contact())
        };
        SimState {
            pose: frame::pose_from_rapier(body.translation(), *body.rotation()),
            linvel: frame::from_rapier(body.linvel()),
            angvel: frame::from_rapier(body.angvel()),
            wheel_contacts: self.vehicle.wheel_colliders.map(touches),
            chassis_contact: touches(self.vehicle.chassis_collider),
            time: (self.steps as f64 * f64::from(DT)) as f32,
        }
    }

    /// Height of the simulated terrain (the heightfield's triangles, which may differ from
    /// [`ElevationMap::height_at`]'s bilinear lookup inside a cell) at map `(x, y)`, or `None`
    /// off the map.
    pub fn terrain_height(&self, x: f32, y: f32) -> Option<f32> {
        world::terrain_height(&self.world.colliders[self.terrain], &self.map, x, y)
    }

    /// The map.
    pub fn map(&self) -> &Arc<ElevationMap> {
        &self.map
    }

    /// The vehicle's parameters.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }
}

/// The chassis pose at which the vehicle at `start` rests on the terrain `ground(x, y)`, or
/// why it cannot start there (see [`Simulator::with_options`]).
fn place(
    map: &ElevationMap,
    p: &VehicleParams,
    start: [f32; 3],
    options: &SimOptions,
    ground: impl Fn(f32, f32) -> Option<f32>,
) -> Result<Pose> {
    let [x, y, yaw] = start;
    let (s, c) = yaw.sin_cos();
    let to_map = |u: f32, v: f32| [x + c * u - s * v, y + s * u + c * v];
    let r = p.wheel_radius;
    // Each wheel's centre height: the highest of a ball resting on the ground samples of its
    // footprint (the centre and two rings).
    let mut centres = [0.0f32; 4];
    for (i, m) in p.wheel_mounts().iter().enumerate() {
        let [wx, wy] = to_map(m[0], m[1]);
        map.check_contains(&format!("start ({} wheel)", WHEEL_NAMES[i]), wx, wy)?;
        let mut best = f32::NEG_INFINITY;
        for (d, n) in [(0.0, 1), (0.5 * r, 8), (0.95 * r, 8)] {
            for k in 0..n {
                let a = k as f32 * std::f32::consts::TAU / n as f32;
                if let Some(h) = ground(wx + d * a.cos(), wy + d * a.sin()) {
                    best = best.max(h + (r * r - d * d).sqrt());
                }
            }
        }
        centres[i] = best;
    }
    let [fl, fr, rl, rr] = centres;
    let slope_x = ((fl + fr) - (rl + rr)) / (2.0 * p.wheelbase);
    let slope_y = ((fl + rl) - (fr + rr)) / (2.0 * p.track);
    let pitch = -slope_x.atan();
    let roll = (slope_y * pitch.cos()).atan();
    let tilt = (roll.cos() * pitch.cos()).clamp(-1.0, 1.0).acos();
    if tilt > options.max_start_slope {
        return Err(Error::input(
            "start",
            format!(
                "({x}, {y}): the ground under the wheels slopes {:.1}° (roll {:.1}°, pitch \
                 {:.1}°), steeper than options.max_start_slope ({:.1}°): too steep to stand",
                tilt.to_degrees(),
                roll.to_degrees(),
                pitch.to_degrees(),
                options.max_start_slope.to_degrees()
            ),
        ));
    }
    // Body axes in the map frame (R = Rz(yaw)·Ry(pitch)·Rx(roll)).
    let rot = frame::rotation_to_rapier(roll, pitch, yaw);
    let body = |b: [f32; 3]| frame::from_rapier(rot * frame::to_rapier(b));
    let sag = p.chassis_mass * 9.81 * tilt.cos() / (4.0 * p.suspension_stiffness);
    let lift = body([0.0, 0.0, p.mount_drop - sag]);
    let mean = centres.iter().sum::<f32>() / 4.0;
    // 1 mm above resting contact, so nothing starts interpenetrating.
    let centre = [x + lift[0], y + lift[1], mean + lift[2] + 1e-3];
    // A start inside a rock face: terrain above the chassis floor anywhere under the box.
    let [length, width, height] = p.chassis_size;
    let n = |extent: f32| ((extent / map.resolution().min(0.02)).ceil() as usize).max(1);
    let (nu, nv) = (n(length), n(width));
    for iu in 0..=nu {
        for iv in 0..=nv {
            let u = -length / 2.0 + length * iu as f32 / nu as f32;
            let v = -width / 2.0 + width * iv as f32 / nv as f32;
            let b = body([u, v, -height / 2.0]);
            let (bx, by, bz) = (centre[0] + b[0], centre[1] + b[1], centre[2] + b[2]);
            if let Some(h) = ground(bx, by)
                && h > bz + 2e-3
            {
                return Err(Error::input(
                    "start",
                    format!(
                        "({x}, {y}) is inside a rock face: the terrain at ({bx:.3}, {by:.3}) \
                         rises {:.3} m into the chassis",
                        h - bz
                    ),
                ));
            }
        }
    }
    Ok(Pose {
        x: centre[0],
        y: centre[1],
        z: centre[2],
        roll,
        pitch,
        yaw,
    })
}
