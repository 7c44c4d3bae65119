//! Robot poses in the world frame and the integration of the model's body-frame pose deltas.

use bytemuck::{Pod, Zeroable};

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
