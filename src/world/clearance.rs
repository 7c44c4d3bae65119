//! How far the terrain under a pose rises into the chassis: the highest ground above the plane
//! the four wheels stand on, over a grid of points under the chassis box. A pose whose
//! protrusion exceeds the chassis' ground clearance high-centres the vehicle (or drives its
//! nose into a rock face); the planner's cost (its clearance weight in `CostWeights`) charges
//! for it. `shaders/clearance.wgsl` is the GPU twin, with the same operations in the same
//! order (rotation by [`sincos`], bilinear lookups, then the plane). And the attitude of that
//! plane ([`wheel_plane_attitude`]): the roll and pitch the terrain alone gives a pose.

use crate::world::angle::sincos;
use crate::world::pose::Pose;
use crate::world::terrain::ElevationMap;

/// Sample points along the chassis (front to back).
pub const ALONG: usize = 7;
/// Sample points across the chassis.
pub const ACROSS: usize = 5;

/// The vehicle's footprint: the chassis box and where the wheels touch the ground (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Chassis length (default 0.50 m, the simulator's crawler).
    pub length: f32,
    /// Chassis width (default 0.30 m).
    pub width: f32,
    /// Front to rear axle (default 0.34 m).
    pub wheelbase: f32,
    /// Left to right wheel centres (default 0.38 m).
    pub track: f32,
}

impl Default for Body {
    /// The simulator's rock crawler (`sim::VehicleParams::default()`).
    fn default() -> Self {
        Body {
            length: 0.50,
            width: 0.30,
            wheelbase: 0.34,
            track: 0.38,
        }
    }
}

impl Body {
    /// Whether every dimension is finite and positive.
    pub fn is_valid(&self) -> bool {
        [self.length, self.width, self.wheelbase, self.track]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
    }
}

/// The highest terrain above the wheels' plane at a point under the chassis of `pose` (m;
/// negative where all of it lies below the plane). The plane interpolates the terrain heights
/// under the four wheel centres bilinearly; heights come from
/// [`ElevationMap::height_at`] (unknown ground reads the map's fill).
pub fn protrusion(map: &ElevationMap, pose: &Pose, body: &Body) -> f32 {
    let g = Grid::of(body);
    let (s, c) = sincos(pose.yaw);
    let height = |u: f32, v: f32| {
        let x = pose.x + u * c - v * s;
        let y = pose.y + u * s + v * c;
        map.height_at(x, y, pose.z)
    };
    let (a, b) = (g.half_wheelbase, g.half_track);
    // Front left, front right, rear left, rear right.
    let (fl, fr, rl, rr) = (height(a, b), height(a, -b), height(-a, b), height(-a, -b));
    let mut highest = f32::NEG_INFINITY;
    for i in 0..ALONG {
        let u = g.half_length - i as f32 * g.step_length;
        let tu = (u + a) / (2.0 * a);
        let left = rl + (fl - rl) * tu;
        let right = rr + (fr - rr) * tu;
        for j in 0..ACROSS {
            let v = g.half_width - j as f32 * g.step_width;
            let tv = (v + b) / (2.0 * b);
            let plane = right + (left - right) * tv;
            highest = highest.max(height(u, v) - plane);
        }
    }
    highest
}

/// The roll and pitch (rad, REP 103: roll positive with the left side up, pitch positive nose
/// down) of the plane the four wheels of `body` stand on at `pose`'s position and heading, from
/// the terrain heights under the wheel centres ([`ElevationMap::height_at`]): the attitude the
/// terrain alone gives, as the simulator levels a vehicle at its start (`sim`'s placement uses
/// the same formula over its wheels' resting heights).
pub fn wheel_plane_attitude(map: &ElevationMap, pose: &Pose, body: &Body) -> (f32, f32) {
    let (s, c) = sincos(pose.yaw);
    let (a, b) = (0.5 * body.wheelbase, 0.5 * body.track);
    let height =
        |u: f32, v: f32| map.height_at(pose.x + u * c - v * s, pose.y + u * s + v * c, pose.z);
    let (fl, fr, rl, rr) = (height(a, b), height(a, -b), height(-a, b), height(-a, -b));
    let slope_x = ((fl + fr) - (rl + rr)) / (2.0 * body.wheelbase);
    let slope_y = ((fl + rl) - (fr + rr)) / (2.0 * body.track);
    let pitch = -slope_x.atan();
    ((slope_y * pitch.cos()).atan(), pitch)
}

/// The sample grid of a body: what the CPU and the GPU kernel both start from.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Grid {
    pub half_length: f32,
    pub step_length: f32,
    pub half_width: f32,
    pub step_width: f32,
    pub half_wheelbase: f32,
    pub half_track: f32,
}

impl Grid {
    pub(crate) fn of(body: &Body) -> Grid {
        Grid {
            half_length: 0.5 * body.length,
            step_length: body.length / (ALONG - 1) as f32,
            half_width: 0.5 * body.width,
            step_width: body.width / (ACROSS - 1) as f32,
            half_wheelbase: 0.5 * body.wheelbase,
            half_track: 0.5 * body.track,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Fill;

    fn pose(x: f32, y: f32, yaw: f32) -> Pose {
        Pose {
            x,
            y,
            z: 0.1,
            roll: 0.0,
            pitch: 0.0,
            yaw,
        }
    }

    /// A 4 × 4 m map at 0.02 m with `h(x, y)`.
    fn map(h: impl Fn(f32, f32) -> f32) -> ElevationMap {
        let (res, n) = (0.02, 201);
        let heights = (0..n)
            .flat_map(|r| (0..n).map(move |c| (c as f32 * res - 2.0, r as f32 * res - 2.0)))
            .map(|(x, y)| h(x, y))
            .collect();
        ElevationMap::new(res, [-2.0, -2.0], n, n, heights, Fill::Min).unwrap()
    }

    #[test]
    fn the_wheels_plane_attitude_turns_the_body_up_axis_to_the_planes_normal() {
        // On h = αx + βy the body's up axis, R(roll, pitch, yaw)·ẑ with R = Rz·Ry·Rx, must be
        // the plane's unit normal (−α, −β, 1)/|·| whatever the heading.
        let (alpha, beta) = (0.3, -0.2);
        let m = map(|x, y| alpha * x + beta * y);
        let n = (alpha * alpha + beta * beta + 1.0f32).sqrt();
        let normal = [-alpha / n, -beta / n, 1.0 / n];
        for yaw in [0.0f32, 0.7, 2.0, -2.5] {
            let (roll, pitch) = wheel_plane_attitude(&m, &pose(0.3, -0.2, yaw), &Body::default());
            let (sr, cr) = roll.sin_cos();
            let (sp, cp) = pitch.sin_cos();
            let (sy, cy) = yaw.sin_cos();
            let up = [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr];
            for (u, w) in up.iter().zip(normal) {
                assert!(
                    (u - w).abs() < 1e-4,
                    "yaw {yaw}: up {up:?}, normal {normal:?}"
                );
            }
        }
        // Climbing straight up a slope is nose up: pitch negative.
        let (_, pitch) =
            wheel_plane_attitude(&map(|x, _| 0.2 * x), &pose(0.0, 0.0, 0.0), &Body::default());
        assert!((pitch + 0.2f32.atan()).abs() < 1e-5, "{pitch}");
    }

    #[test]
    fn a_plane_protrudes_nowhere() {
        let m = map(|x, y| 0.2 * x - 0.1 * y + 0.05);
        for yaw in [0.0, 0.7, -2.5] {
            let p = protrusion(&m, &pose(0.3, -0.2, yaw), &Body::default());
            assert!(p.abs() < 1e-5, "yaw {yaw}: {p}");
        }
    }

    #[test]
    fn a_rock_under_the_chassis_protrudes_by_its_height() {
        // A 0.12 m block 0.1 m across under the middle of the chassis, clear of the wheels.
        let m = map(|x, y| {
            if x.abs() < 0.05 && y.abs() < 0.05 {
                0.12
            } else {
                0.0
            }
        });
        let body = Body::default();
        let p = protrusion(&m, &pose(0.0, 0.0, 0.0), &body);
        assert!((p - 0.12).abs() < 1e-6, "{p}");
        // Turned a quarter, the block is still under the chassis' centre line.
        let p = protrusion(&m, &pose(0.0, 0.0, std::f32::consts::FRAC_PI_2), &body);
        assert!((p - 0.12).abs() < 1e-6, "{p}");
        // Beside the chassis it is not under it.
        let p = protrusion(&m, &pose(0.0, 0.6, 0.0), &body);
        assert!(p.abs() < 1e-6, "{p}");
    }

    #[test]
    fn a_rock_face_ahead_of_the_front_axle_protrudes_at_the_nose() {
        // A step up 0.1 m starting 0.2 m ahead of the centre: past the front wheels (0.17 m),
        // under the nose (0.25 m).
        let m = map(|x, _| if x > 0.2 { 0.1 } else { 0.0 });
        let p = protrusion(&m, &pose(0.0, 0.0, 0.0), &Body::default());
        assert!((p - 0.1).abs() < 1e-6, "{p}");
        // Driving away from it, nothing protrudes.
        let p = protrusion(&m, &pose(-0.3, 0.0, 0.0), &Body::default());
        assert!(p.abs() < 1e-6, "{p}");
    }
}
