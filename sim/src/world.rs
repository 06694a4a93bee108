//! The rapier3d world of one episode: a table, the scene's objects and the finger.
//!
//! World frame: z up, the table top at z = 0, the workspace square centred on the origin.

use std::f32::consts::FRAC_PI_2;

use rapier3d::prelude::{
    ActiveCollisionTypes, ColliderBuilder, ColliderHandle, PhysicsWorld, Pose, RigidBodyBuilder,
    RigidBodyHandle, Rotation, Vector,
};

use crate::config::SimConfig;
use crate::scene::{ObjectSpec, PlacedObject, Shape};

/// Index of an object in its scene (0-based, scene order).
pub type ObjectIndex = usize;

/// Collider user data of the table; objects use `index + 1`, the finger `u128::MAX`.
const TABLE_TAG: u128 = 0;
const FINGER_TAG: u128 = u128::MAX;

/// Height at which the finger waits between actions, far above everything.
const FINGER_PARK_Z: f32 = 2.0;

/// A body the simulation still holds.
#[derive(Debug, Clone, Copy)]
struct Body {
    rigid_body: RigidBodyHandle,
    collider: ColliderHandle,
}

/// The physics state of one episode.
pub(crate) struct World {
    physics: PhysicsWorld,
    objects: Vec<(ObjectSpec, Option<Body>)>,
    finger: Body,
}

/// Pose of an object as the world holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BodyPose {
    pub translation: Vector,
    pub rotation: Rotation,
}

impl World {
    /// Builds the table, places the objects resting on it, and parks the finger.
    pub fn new(config: &SimConfig, placed: &[PlacedObject]) -> Self {
        let mut physics = PhysicsWorld::default();
        physics.gravity = Vector::new(0.0, 0.0, -config.physics.gravity_m_s2);
        physics.integration_parameters.dt = config.physics.timestep_s;
        physics.integration_parameters.num_solver_iterations = config.physics.solver_iterations;
        // Objects are a few centimetres in size; tell the solver the length scale.
        physics.integration_parameters.length_unit = 0.05;

        let half = config.workspace.half_size();
        let table_thickness = 0.05;
        physics.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -table_thickness / 2.0)),
            ColliderBuilder::cuboid(half, half, table_thickness / 2.0)
                .friction(config.physics.table_friction)
                .user_data(TABLE_TAG),
        );

        let objects = placed
            .iter()
            .enumerate()
            .map(|(index, p)| {
                let body = if p.spec.anchored {
                    RigidBodyBuilder::fixed()
                } else {
                    RigidBodyBuilder::dynamic()
                }
                .translation(Vector::new(p.x, p.y, p.spec.shape.height() / 2.0))
                .rotation(Vector::new(0.0, 0.0, p.yaw));
                let collider = object_collider(&p.spec)
                    .friction(p.spec.friction)
                    .mass(p.spec.mass_kg)
                    .user_data(index as u128 + 1);
                let (rigid_body, collider) = physics.insert(body, collider);
                (
                    p.spec.clone(),
                    Some(Body {
                        rigid_body,
                        collider,
                    }),
                )
            })
            .collect();

        let g = &config.grasp;
        let (rigid_body, collider) = physics.insert(
            RigidBodyBuilder::kinematic_position_based().translation(Vector::new(
                0.0,
                0.0,
                FINGER_PARK_Z,
            )),
            ColliderBuilder::cuboid(
                g.finger_thickness_m / 2.0,
                g.finger_width_m / 2.0,
                g.finger_height_m / 2.0,
            )
            // Contacts with anchored objects are needed to see the finger blocked by them.
            .active_collision_types(ActiveCollisionTypes::all())
            .user_data(FINGER_TAG),
        );
        Self {
            physics,
            objects,
            finger: Body {
                rigid_body,
                collider,
            },
        }
    }

    /// Advances the simulation by one timestep.
    pub fn step(&mut self) {
        self.physics.step();
    }

    /// Number of objects in the scene, including removed ones.
    pub fn object_count(&self) -> usize {
        self.objects.len()
    }

    /// The spec of object `index`.
    pub fn spec(&self, index: ObjectIndex) -> &ObjectSpec {
        &self.objects[index].0
    }

    /// Pose of object `index`, or `None` once removed.
    pub fn pose(&self, index: ObjectIndex) -> Option<BodyPose> {
        let body = self.objects[index].1?;
        let rb = &self.physics.bodies[body.rigid_body];
        Some(BodyPose {
            translation: rb.translation(),
            rotation: *rb.rotation(),
        })
    }

    /// Linear velocity of object `index` (zero for anchored or removed objects).
    pub fn velocity(&self, index: ObjectIndex) -> Vector {
        self.objects[index]
            .1
            .map_or(Vector::ZERO, |b| self.physics.bodies[b.rigid_body].linvel())
    }

    /// Takes object `index` out of the simulation (lifted away, or fallen off the table).
    pub fn remove(&mut self, index: ObjectIndex) {
        if let Some(body) = self.objects[index].1.take() {
            self.physics.remove_body(body.rigid_body);
        }
    }

    /// Teleports the finger (with zero velocity) so that its centre is at `(x, y)` and its
    /// thickness axis points along yaw `yaw`; `bottom` is the height of its lower face.
    pub fn place_finger(&mut self, x: f32, y: f32, bottom: f32, yaw: f32, height: f32) {
        let pose = Pose::from_parts(
            Vector::new(x, y, bottom + height / 2.0),
            Rotation::from_rotation_z(yaw),
        );
        self.physics.bodies[self.finger.rigid_body].set_position(pose, true);
    }

    /// Moves the finger's centre to `(x, y)` by the end of the next step, keeping its height.
    pub fn drive_finger(&mut self, x: f32, y: f32) {
        let rb = &mut self.physics.bodies[self.finger.rigid_body];
        let z = rb.translation().z;
        rb.set_next_kinematic_translation(Vector::new(x, y, z));
    }

    /// Sends the finger back above the scene.
    pub fn park_finger(&mut self) {
        let pose = Pose::from_translation(Vector::new(0.0, 0.0, FINGER_PARK_Z));
        self.physics.bodies[self.finger.rigid_body].set_position(pose, true);
    }

    /// Objects whose solid overlaps a vertical box: centre `(x, y)`, yaw, half extents
    /// `(hx, hy)`, from height `bottom` up to `top`. Used to refuse a descent into an object.
    pub fn objects_in_column(
        &self,
        x: f32,
        y: f32,
        yaw: f32,
        half: [f32; 2],
        bottom: f32,
        top: f32,
    ) -> Vec<ObjectIndex> {
        use rapier3d::parry::query::intersection_test;
        use rapier3d::parry::shape::Cuboid;
        let column = Cuboid::new(Vector::new(half[0], half[1], (top - bottom) / 2.0));
        let column_pose = Pose::from_parts(
            Vector::new(x, y, (top + bottom) / 2.0),
            Rotation::from_rotation_z(yaw),
        );
        (0..self.objects.len())
            .filter(|&i| {
                self.objects[i].1.is_some_and(|b| {
                    let collider = &self.physics.colliders[b.collider];
                    intersection_test(&column_pose, &column, collider.position(), collider.shape())
                        .is_ok_and(|hit| hit.intersecting)
                })
            })
            .collect()
    }

    /// Objects the finger touches (a contact point within `tolerance`), in ascending order.
    pub fn finger_contacts(&self, tolerance: f32) -> Vec<ObjectIndex> {
        let mut touched: Vec<ObjectIndex> = self
            .touching(self.finger.collider, tolerance)
            .into_iter()
            .map(|(index, _)| index)
            .collect();
        touched.sort_unstable();
        touched.dedup();
        touched
    }

    /// Contacts of object `index` with other objects: `(other, unit normal pointing from
    /// the object towards the other)`, for contact points within `tolerance`.
    pub fn object_contacts(
        &self,
        index: ObjectIndex,
        tolerance: f32,
    ) -> Vec<(ObjectIndex, Vector)> {
        match self.objects[index].1 {
            Some(body) => self.touching(body.collider, tolerance),
            None => Vec::new(),
        }
    }

    /// Deepest penetration between any two objects, in metres (0 when none overlap).
    pub fn max_penetration(&self) -> f32 {
        self.physics
            .contact_pairs()
            .filter(|pair| {
                object_tag(self.tag(pair.collider1)).is_some()
                    && object_tag(self.tag(pair.collider2)).is_some()
            })
            .filter_map(|pair| pair.find_deepest_contact().map(|(_, c)| (-c.dist).max(0.0)))
            .fold(0.0, f32::max)
    }

    fn tag(&self, collider: ColliderHandle) -> u128 {
        self.physics
            .colliders
            .get(collider)
            .map_or(TABLE_TAG, |c| c.user_data)
    }

    fn touching(&self, collider: ColliderHandle, tolerance: f32) -> Vec<(ObjectIndex, Vector)> {
        self.physics
            .contact_pairs_with(collider)
            .filter_map(|pair| {
                let (other, sign) = if pair.collider1 == collider {
                    (pair.collider2, 1.0)
                } else {
                    (pair.collider1, -1.0)
                };
                let other = object_tag(self.tag(other))?;
                let (manifold, contact) = pair.find_deepest_contact()?;
                (contact.dist <= tolerance).then(|| (other, manifold.data.normal * sign))
            })
            .collect()
    }
}

fn object_tag(tag: u128) -> Option<ObjectIndex> {
    (tag != TABLE_TAG && tag != FINGER_TAG).then(|| (tag - 1) as ObjectIndex)
}

fn object_collider(spec: &ObjectSpec) -> ColliderBuilder {
    match spec.shape {
        Shape::Box { size } => ColliderBuilder::cuboid(size[0] / 2.0, size[1] / 2.0, size[2] / 2.0),
        // parry's cylinders stand along local y; turn them upright (local y → world z).
        Shape::Cylinder { radius, height } => ColliderBuilder::cylinder(height / 2.0, radius)
            .rotation(Vector::new(FRAC_PI_2, 0.0, 0.0)),
        Shape::Disk { radius, thickness } => ColliderBuilder::cylinder(thickness / 2.0, radius)
            .rotation(Vector::new(FRAC_PI_2, 0.0, 0.0)),
    }
}
