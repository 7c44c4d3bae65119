//! The rapier world: the terrain, a heightfield collider built from an [`ElevationMap`], and
//! the vehicle's bodies and joints ([`Vehicle`]).
//!
//! The vehicle is nine rigid bodies: the chassis (a box), four hubs and four wheels (balls).
//! Each hub hangs from the chassis on a joint whose only free axes are the suspension (a
//! linear axis along the chassis' up axis, limited to ±`suspension_travel`, sprung by a
//! force-based position motor) and, on the front hubs, the steering (an angular axis about the
//! chassis' up axis, limited to the inner wheel's full-lock angle, turned by a force-based
//! position motor). Each wheel spins on its hub about the left axis, driven by a force-based
//! velocity motor with a torque limit. The hubs carry no collider; the terrain and the
//! vehicle's colliders are in separate collision groups, so the wheels never touch the chassis
//! (or each other), only the ground.

use rapier3d::math::{Pose as RPose, Vector};
use rapier3d::parry::utils::Array2;
use rapier3d::prelude::*;

use crate::sim::frame::to_rapier;
use crate::sim::vehicle::{Ackermann, VehicleParams};
use crate::world::terrain::map::ElevationMap;

/// Terrain colliders' collision group.
const TERRAIN_GROUP: Group = Group::GROUP_1;
/// Vehicle colliders' collision group.
const VEHICLE_GROUP: Group = Group::GROUP_2;
/// Margin on the steering joints' limits beyond the inner wheel's full-lock angle (rad), so
/// the servo, not the limit, holds full lock.
const STEER_LIMIT_MARGIN: f32 = 0.02;

/// The heightfield's heights: map cell `(r, c)` at heightfield row `rows − 1 − r`, column `c`
/// (see [`crate::sim::frame`]). Unknown (NaN) cells take the map's fill height, with
/// [`Fill::RobotHeight`](crate::world::terrain::map::Fill::RobotHeight) (there is no robot
/// height for a world) read as the lowest known height: unknown ground is neither a hole nor a
/// wall.
fn heightfield_heights(map: &ElevationMap) -> Array2<f32> {
    let (rows, cols) = (map.rows(), map.cols());
    let fill = map.fill_value(map.height_range().0);
    Array2::from_fn(rows, cols, |i, j| {
        map.cell((rows - 1 - i) as isize, j as isize, fill)
    })
}

/// Adds the terrain of `map` to `bodies`/`colliders` as a fixed heightfield with
/// [`HeightFieldFlags::FIX_INTERNAL_EDGES`] (no bumps where wheels cross triangle edges),
/// friction 1 combined by multiplication (a contact takes the vehicle part's friction).
pub(crate) fn add_terrain(colliders: &mut ColliderSet, map: &ElevationMap) -> ColliderHandle {
    let res = map.resolution();
    let [x0, y0, x1, y1] = map.bounds();
    let scale = Vector::new(
        (map.cols() - 1) as f32 * res,
        1.0,
        (map.rows() - 1) as f32 * res,
    );
    let collider = ColliderBuilder::heightfield_with_flags(
        heightfield_heights(map),
        scale,
        HeightFieldFlags::FIX_INTERNAL_EDGES,
    )
    .translation(to_rapier([(x0 + x1) / 2.0, (y0 + y1) / 2.0, 0.0]))
    .friction(1.0)
    .friction_combine_rule(CoefficientCombineRule::Multiply)
    .collision_groups(InteractionGroups::new(
        TERRAIN_GROUP,
        VEHICLE_GROUP,
        InteractionTestMode::And,
    ))
    .build();
    colliders.insert(collider)
}

/// Height of the terrain collider under map `(x, y)` (a vertical ray cast), or `None` off it.
pub(crate) fn terrain_height(
    collider: &Collider,
    map: &ElevationMap,
    x: f32,
    y: f32,
) -> Option<f32> {
    let (lo, hi) = map.height_range();
    let top = hi.max(map.fill_value(lo)) + 1.0;
    let ray = Ray::new(to_rapier([x, y, top]), -Vector::Y);
    let depth = top - lo.min(map.fill_value(lo)) + 2.0;
    collider
        .shape()
        .cast_ray(collider.position(), &ray, depth, true)
        .map(|t| top - t)
}

/// The vehicle's bodies, colliders and joints in the world.
#[derive(Debug, Clone)]
pub(crate) struct Vehicle {
    /// The chassis body.
    pub chassis: RigidBodyHandle,
    /// The chassis collider.
    pub chassis_collider: ColliderHandle,
    /// Wheel colliders, in wheel order.
    pub wheel_colliders: [ColliderHandle; 4],
    /// Chassis-to-hub joints (suspension and steering), in wheel order.
    hub_joints: [ImpulseJointHandle; 4],
    /// Hub-to-wheel joints (spin), in wheel order.
    spin_joints: [ImpulseJointHandle; 4],
}

impl Vehicle {
    /// Adds the vehicle with its chassis at rapier pose `chassis_pose`, suspension at rest,
    /// wheels straight and braked.
    pub fn add(
        bodies: &mut RigidBodySet,
        colliders: &mut ColliderSet,
        joints: &mut ImpulseJointSet,
        p: &VehicleParams,
        chassis_pose: RPose,
    ) -> Vehicle {
        let groups = InteractionGroups::new(VEHICLE_GROUP, TERRAIN_GROUP, InteractionTestMode::And);
        let [length, width, height] = p.chassis_size;
        let chassis = bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(chassis_pose)
                .can_sleep(false),
        );
        let chassis_collider = colliders.insert_with_parent(
            ColliderBuilder::cuboid(length / 2.0, height / 2.0, width / 2.0)
                .mass(p.chassis_mass)
                .friction(p.chassis_friction)
                .collision_groups(groups),
            chassis,
            bodies,
        );
        let steer_limit = p.max_wheel_steer() + STEER_LIMIT_MARGIN;
        let mut wheel_colliders = [ColliderHandle::invalid(); 4];
        let mut hub_joints = [ImpulseJointHandle::invalid(); 4];
        let mut spin_joints = [ImpulseJointHandle::invalid(); 4];
        for (i, mount) in p.wheel_mounts().into_iter().enumerate() {
            let local = to_rapier(mount);
            let at = RPose::from_parts(chassis_pose.transform_point(local), chassis_pose.rotation);
            let hub = bodies.insert(
                RigidBodyBuilder::dynamic()
                    .pose(at)
                    .can_sleep(false)
                    .additional_mass_properties(MassProperties::new(
                        Vector::ZERO,
                        p.hub_mass,
                        Vector::splat(p.hub_inertia),
                    )),
            );
            let wheel = bodies.insert(RigidBodyBuilder::dynamic().pose(at).can_sleep(false));
            wheel_colliders[i] = colliders.insert_with_parent(
                ColliderBuilder::ball(p.wheel_radius)
                    .mass(p.wheel_mass)
                    .friction(p.friction)
                    .collision_groups(groups),
                wheel,
                bodies,
            );
            let front = i < 2;
            let mut free = JointAxesMask::LIN_Y;
            if front {
                free |= JointAxesMask::ANG_Y;
            }
            let mut hub_joint = GenericJointBuilder::new(JointAxesMask::LOCKED_FIXED_AXES - free)
                .local_anchor1(local)
                .local_anchor2(Vector::ZERO)
                .limits(JointAxis::LinY, [-p.suspension_travel, p.suspension_travel])
                .motor_model(JointAxis::LinY, MotorModel::ForceBased)
                .motor_position(
                    JointAxis::LinY,
                    0.0,
                    p.suspension_stiffness,
                    p.suspension_damping,
                );
            if front {
                hub_joint = hub_joint
                    .limits(JointAxis::AngY, [-steer_limit, steer_limit])
                    .motor_model(JointAxis::AngY, MotorModel::ForceBased)
                    .motor_position(JointAxis::AngY, 0.0, p.steer_stiffness, p.steer_damping);
            }
            hub_joints[i] = joints.insert(chassis, hub, hub_joint.build(), true);
            // Positive spin about the left axis (rapier −Z) rolls the wheel forward.
            let spin = RevoluteJointBuilder::new(-Vector::Z)
                .motor_model(MotorModel::ForceBased)
                .motor_velocity(0.0, p.motor_gain)
                .motor_max_force(p.motor_torque);
            spin_joints[i] = joints.insert(hub, wheel, spin.build(), true);
        }
        Vehicle {
            chassis,
            chassis_collider,
            wheel_colliders,
            hub_joints,
            spin_joints,
        }
    }

    /// Sets the front hubs' steering targets and every wheel's spin target.
    pub fn command(&self, joints: &mut ImpulseJointSet, p: &VehicleParams, a: &Ackermann) {
        for i in 0..2 {
            if let Some(j) = joints.get_mut(self.hub_joints[i], true) {
                j.data.set_motor_position(
                    JointAxis::AngY,
                    a.steer[i],
                    p.steer_stiffness,
                    p.steer_damping,
                );
            }
        }
        for i in 0..4 {
            if let Some(j) = joints.get_mut(self.spin_joints[i], true) {
                j.data
                    .set_motor_velocity(JointAxis::AngX, a.spin[i], p.motor_gain);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::terrain::map::Fill;

    #[test]
    fn heightfield_rows_are_map_rows_reversed_and_unknown_cells_filled() {
        // Map rows grow with y; heightfield rows grow with rapier Z = −y.
        let h = vec![0.0, 1.0, 2.0, 10.0, f32::NAN, 12.0];
        let map = ElevationMap::new(0.5, [0.0, 0.0], 2, 3, h.clone(), Fill::Max).unwrap();
        let a = heightfield_heights(&map);
        assert_eq!((a.nrows(), a.ncols()), (2, 3));
        assert_eq!([a[(1, 0)], a[(1, 1)], a[(1, 2)]], [0.0, 1.0, 2.0]);
        assert_eq!([a[(0, 0)], a[(0, 1)], a[(0, 2)]], [10.0, 12.0, 12.0]);
        // RobotHeight has no robot here: the lowest known height.
        let map = map.with_fill(Fill::RobotHeight);
        assert_eq!(heightfield_heights(&map)[(0, 1)], 0.0);
    }
}
