//! Scripted scenes shared by the simulator's integration tests.

#![allow(dead_code)]

use fa_ddqn_sim::{ObjectSpec, Placement, Role, SceneSpec, Shape};

/// An object at a fixed pose.
pub fn object(
    name: &str,
    role: Role,
    size: [f32; 3],
    x: f32,
    y: f32,
    anchored: bool,
) -> ObjectSpec {
    ObjectSpec {
        name: name.to_owned(),
        role,
        shape: Shape::Box { size },
        placement: Placement::Fixed { x, y, yaw_deg: 0.0 },
        mass_kg: if role == Role::Decoy { 0.2 } else { 0.15 },
        friction: 0.5,
        color: [200, 200, 200],
        anchored,
    }
}

/// A 10 cm square parcel at the origin.
pub fn target() -> ObjectSpec {
    object("target", Role::Target, [0.10, 0.10, 0.015], 0.0, 0.0, false)
}

/// A wall-like box across +y, 1 cm beyond the target: anchored (a fixture) or free (a decoy).
pub fn box_above_target(anchored: bool) -> ObjectSpec {
    let (name, role) = if anchored {
        ("fixture", Role::Fixture)
    } else {
        ("decoy", Role::Decoy)
    };
    object(
        name,
        role,
        [0.08, 0.08, 0.06],
        0.0,
        0.05 + 0.01 + 0.04,
        anchored,
    )
}

/// A small clutter cube.
pub fn clutter(x: f32, y: f32) -> ObjectSpec {
    object("clutter", Role::Clutter, [0.04, 0.04, 0.04], x, y, false)
}

/// A scene from objects.
pub fn scene(objects: Vec<ObjectSpec>) -> SceneSpec {
    SceneSpec { objects }
}
