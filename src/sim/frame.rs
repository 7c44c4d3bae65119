//! The one conversion between the project's map frame (REP 103: x forward, y left, z up) and
//! rapier's Y-up frame: map `(x, y, z)` is rapier `(x, z, −y)`, a rotation of −90° about x
//! (right-handed both ways). Body frames convert the same way: the chassis' forward, left and
//! up axes are rapier's local `+X`, `−Z` and `+Y`.
//!
//! A heightfield's rows run along rapier's `Z` and its columns along `X`, centred on the
//! collider's origin, so map row `r` of a map with `rows` rows is heightfield row
//! `rows − 1 − r` (map rows grow with `y`, rapier's `Z` is `−y`).

use rapier3d::math::{Rotation, Vector};

use crate::world::pose::Pose;

/// A map-frame point or vector in rapier's frame.
pub fn to_rapier(v: [f32; 3]) -> Vector {
    Vector::new(v[0], v[2], -v[1])
}

/// A rapier-frame point or vector in the map frame.
pub fn from_rapier(v: Vector) -> [f32; 3] {
    [v.x, -v.z, v.y]
}

/// The rapier rotation of a body with map-frame attitude `roll`, `pitch`, `yaw` (REP 103:
/// `R = Rz(yaw)·Ry(pitch)·Rx(roll)`).
pub fn rotation_to_rapier(roll: f32, pitch: f32, yaw: f32) -> Rotation {
    // Rotations about the map's x, y, z axes are rotations about rapier's X, −Z, Y.
    Rotation::from_axis_angle(Vector::Y, yaw)
        * Rotation::from_axis_angle(-Vector::Z, pitch)
        * Rotation::from_axis_angle(Vector::X, roll)
}

/// The map-frame pose of a body at rapier position `translation` and rotation `rotation`:
/// roll, pitch and yaw read from the body's axes (`roll = atan2(left.z, up.z)`, `pitch =
/// −asin(forward.z)`, `yaw = atan2(forward.y, forward.x)`).
pub fn pose_from_rapier(translation: Vector, rotation: Rotation) -> Pose {
    let [x, y, z] = from_rapier(translation);
    let f = from_rapier(rotation * Vector::X);
    let l = from_rapier(rotation * -Vector::Z);
    let u = from_rapier(rotation * Vector::Y);
    Pose {
        x,
        y,
        z,
        roll: l[2].atan2(u[2]),
        pitch: -f[2].clamp(-1.0, 1.0).asin(),
        yaw: f[1].atan2(f[0]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_and_attitudes_round_trip() {
        let p = [1.0, -2.0, 0.5];
        assert_eq!(from_rapier(to_rapier(p)), p);
        // Map up is rapier up; map left is rapier −Z.
        assert_eq!(to_rapier([0.0, 0.0, 1.0]), Vector::Y);
        assert_eq!(to_rapier([0.0, 1.0, 0.0]), -Vector::Z);
        for &(r, pi, y) in &[(0.1, -0.2, 0.3), (-0.5, 0.4, -2.5), (0.0, 0.0, 3.0)] {
            let q = rotation_to_rapier(r, pi, y);
            let pose = pose_from_rapier(to_rapier(p), q);
            assert!((pose.roll - r).abs() < 1e-5, "{pose:?}");
            assert!((pose.pitch - pi).abs() < 1e-5, "{pose:?}");
            assert!((pose.yaw - y).abs() < 1e-5, "{pose:?}");
            assert!((pose.x - 1.0).abs() < 1e-6 && (pose.y + 2.0).abs() < 1e-6);
        }
        // REP 103: positive pitch turns the nose down; positive roll lifts the left side.
        let nose = from_rapier(rotation_to_rapier(0.0, 0.3, 0.0) * Vector::X);
        assert!(nose[2] < 0.0);
        let left = from_rapier(rotation_to_rapier(0.3, 0.0, 0.0) * -Vector::Z);
        assert!(left[2] > 0.0);
        // Yaw turns forward towards +y.
        let f = from_rapier(rotation_to_rapier(0.0, 0.0, 0.3) * Vector::X);
        assert!(f[1] > 0.0);
    }
}
