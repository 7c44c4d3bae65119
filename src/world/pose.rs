//! Robot poses in the world frame and the integration of the model's body-frame pose deltas.

use bytemuck::{Pod, Zeroable};

use crate::world::angle::{sincos, wrap_angle};

/// Values in a pose or a pose delta: `x, y, z, roll, pitch, yaw` (the model's pose width).
pub const POSE_DIM: usize = 6;

/// A 6-DoF pose: position in metres, attitude in radians (roll about x, pitch about y, yaw
/// about z). Laid out as six `f32` in this order, as the model's pose vectors and GPU buffers.
#[derive(Debug, Clone, Copy, PartialEq, Default, Pod, Zeroable)]
#[repr(C)]
pub struct Pose {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
    /// z (m).
    pub z: f32,
    /// Roll (rad).
    pub roll: f32,
    /// Pitch (rad).
    pub pitch: f32,
    /// Yaw (rad), 0 along +x, counter-clockwise.
    pub yaw: f32,
}

impl Pose {
    /// A pose on the ground plane: position `(x, y)` at height `z`, heading `yaw`.
    pub fn planar(x: f32, y: f32, z: f32, yaw: f32) -> Pose {
        Pose {
            x,
            y,
            z,
            yaw,
            ..Pose::default()
        }
    }

    /// The six components in order.
    pub fn to_array(self) -> [f32; 6] {
        [self.x, self.y, self.z, self.roll, self.pitch, self.yaw]
    }

    /// From six components in order.
    pub fn from_array(a: [f32; 6]) -> Pose {
        Pose {
            x: a[0],
            y: a[1],
            z: a[2],
            roll: a[3],
            pitch: a[4],
            yaw: a[5],
        }
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// In which frame the model's predicted `dx, dy` are expressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeltaFrame {
    /// In the robot's frame at the start of the step: rotated by its yaw (SPEC §7's default).
    #[default]
    Body,
    /// Already in the world frame.
    World,
}

impl Pose {
    /// The pose after one step of `delta = (dx, dy, dz, droll, dpitch, dyaw)` (metres and
    /// radians); `frame` says how `dx, dy` are oriented.
    #[inline]
    pub fn integrate(&self, delta: [f32; 6], frame: DeltaFrame) -> Pose {
        let [dx, dy, dz, dr, dp, dyaw] = delta;
        let (wx, wy) = match frame {
            DeltaFrame::Body => {
                // The portable sin/cos the WGSL kernels repeat, so GPU rollouts match.
                let (s, c) = sincos(self.yaw);
                (c * dx - s * dy, s * dx + c * dy)
            }
            DeltaFrame::World => (dx, dy),
        };
        Pose {
            x: self.x + wx,
            y: self.y + wy,
            z: self.z + dz,
            roll: self.roll + dr,
            pitch: self.pitch + dp,
            yaw: wrap_angle(self.yaw + dyaw),
        }
    }

    /// The delta that [`Pose::integrate`] turns `self` into `next` with (the inverse step).
    pub fn delta_to(&self, next: &Pose, frame: DeltaFrame) -> [f32; 6] {
        let (wx, wy) = (next.x - self.x, next.y - self.y);
        let (dx, dy) = match frame {
            DeltaFrame::Body => {
                let (s, c) = sincos(self.yaw);
                (c * wx + s * wy, -s * wx + c * wy)
            }
            DeltaFrame::World => (wx, wy),
        };
        [
            dx,
            dy,
            next.z - self.z,
            next.roll - self.roll,
            next.pitch - self.pitch,
            wrap_angle(next.yaw - self.yaw),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrate_and_delta_are_inverse() {
        let p = Pose {
            x: 1.0,
            y: -2.0,
            z: 0.1,
            roll: 0.05,
            pitch: -0.1,
            yaw: 3.0,
        };
        let d = [0.2, -0.05, 0.01, 0.02, -0.03, 0.4];
        for frame in [DeltaFrame::Body, DeltaFrame::World] {
            let q = p.integrate(d, frame);
            let back = p.delta_to(&q, frame);
            for (a, b) in back.iter().zip(d) {
                assert!((a - b).abs() < 1e-5, "{frame:?}: {back:?} vs {d:?}");
            }
        }
        // Body frame: heading 3.0 rad (almost -x), forward 0.2 m moves x by 0.2·cos(3).
        let q = p.integrate([0.2, 0.0, 0.0, 0.0, 0.0, 0.0], DeltaFrame::Body);
        assert!((q.x - (1.0 + 0.2 * 3f32.cos())).abs() < 1e-6);
        assert!((q.y - (-2.0 + 0.2 * 3f32.sin())).abs() < 1e-6);
        assert!((wrap_angle(3.0 + 0.4) - (3.4 - std::f32::consts::TAU)).abs() < 1e-6);
    }
}
