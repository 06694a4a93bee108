//! The Shovel-and-Grasp primitive: descend, push, close and lift (see
//! [`GraspConfig`](crate::config::GraspConfig) for the success rule).

use std::f32::consts::FRAC_PI_2;

use rapier3d::prelude::Vector;
use serde::{Deserialize, Serialize};

use crate::config::{SimConfig, WorkspaceConfig, push_direction};
use crate::error::ActionError;
use crate::world::{ObjectIndex, World};

/// Height the finger descends from, above any object a scene can hold.
const DESCENT_START_Z: f32 = 1.0;

/// A Shovel-and-Grasp action `a = (x, y, φ)`: the push ends at `(x, y)` (metres, world frame)
/// after moving along `u(φ) = (−sin φ, cos φ)`; `phi` in radians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Action {
    /// End point x in metres.
    pub x: f32,
    /// End point y in metres.
    pub y: f32,
    /// Rotation φ in radians.
    pub phi: f32,
}

impl Action {
    /// The action at the centre of heightmap pixel `(row, col)` with rotation `phi_deg`.
    pub fn from_pixel(
        workspace: &WorkspaceConfig,
        row: usize,
        col: usize,
        phi_deg: f32,
    ) -> Result<Self, ActionError> {
        let n = workspace.resolution_px;
        if row >= n || col >= n {
            return Err(ActionError::PixelOutOfRange {
                row,
                col,
                resolution: n,
            });
        }
        let (x, y) = workspace.pixel_to_world(row, col);
        Ok(Self {
            x,
            y,
            phi: phi_deg.to_radians(),
        })
    }

    /// Push direction `u(φ)`.
    pub fn direction(&self) -> (f32, f32) {
        push_direction(self.phi)
    }

    pub(crate) fn validate(&self, workspace: &WorkspaceConfig) -> Result<(), ActionError> {
        if !(self.x.is_finite() && self.y.is_finite() && self.phi.is_finite()) {
            return Err(ActionError::NonFinite {
                x: self.x,
                y: self.y,
                phi: self.phi,
            });
        }
        if !workspace.contains(self.x, self.y) {
            return Err(ActionError::OutsideWorkspace {
                x: self.x,
                y: self.y,
                half_size: workspace.half_size(),
            });
        }
        Ok(())
    }
}

/// What one execution of the primitive did, in object indices.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum SagResult {
    /// The finger would have descended into these objects: nothing moved.
    Refused { blocking: Vec<ObjectIndex> },
    /// The primitive ran.
    Executed(PushTrace),
}

/// The course of one push.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct PushTrace {
    /// The first object the finger touched.
    pub acted_on: Option<ObjectIndex>,
    /// Finger travel when it first touched something.
    pub contact_at_m: Option<f32>,
    /// Finger travel when it began to be held back, if it was stopped.
    pub blocked_at_m: Option<f32>,
    /// Finger travel when the push ended.
    pub stopped_at_m: f32,
    /// The body the acted-on object was pinned against, if the lift succeeded.
    pub pinned_by: Option<ObjectIndex>,
    /// The object lifted out of the scene, if any.
    pub lifted: Option<ObjectIndex>,
}

/// Runs the primitive on `world`. The action must already be validated.
pub(crate) fn shovel_and_grasp(world: &mut World, config: &SimConfig, action: Action) -> SagResult {
    let g = &config.grasp;
    let (ux, uy) = action.direction();
    let u = Vector::new(ux, uy, 0.0);
    let yaw = action.phi + FRAC_PI_2;
    let start = Vector::new(action.x, action.y, 0.0) - u * g.push_distance_m;

    // The finger descends from above to its pushing height: anything under it stops that.
    let blocking = world.objects_in_column(
        start.x,
        start.y,
        yaw,
        [g.finger_thickness_m / 2.0, g.finger_width_m / 2.0],
        g.finger_clearance_m,
        DESCENT_START_Z,
    );
    if !blocking.is_empty() {
        return SagResult::Refused { blocking };
    }

    let starts: Vec<Option<Vector>> = (0..world.object_count())
        .map(|i| world.pose(i).map(|p| p.translation))
        .collect();
    world.place_finger(
        start.x,
        start.y,
        g.finger_clearance_m,
        yaw,
        g.finger_height_m,
    );

    let step_m = g.push_speed_m_s * config.physics.timestep_s;
    let steps = (g.push_distance_m / step_m).ceil() as usize;
    let mut trace = PushTrace::default();
    let mut held_back_steps = 0;
    let action_point = Vector::new(action.x, action.y, 0.0);
    for k in 1..=steps {
        let travel = (k as f32 * step_m).min(g.push_distance_m);
        let at = start + u * travel;
        world.drive_finger(at.x, at.y);
        world.step();
        trace.stopped_at_m = travel;

        let touched = world.finger_contacts(g.contact_tolerance_m);
        if trace.acted_on.is_none() && !touched.is_empty() {
            trace.acted_on = nearest_to(world, &touched, action_point);
            trace.contact_at_m = Some(travel);
        }
        // Only bodies the finger presses into can hold it back: one still approaching
        // within the touching tolerance has not been pushed yet.
        let held_back = world
            .finger_contacts(0.0)
            .iter()
            .any(|&i| world.velocity(i).dot(u) < g.block_speed_ratio * g.push_speed_m_s);
        if held_back {
            if held_back_steps == 0 {
                trace.blocked_at_m = Some(travel);
            }
            held_back_steps += 1;
            if held_back_steps >= g.block_steps {
                break;
            }
        } else {
            held_back_steps = 0;
            trace.blocked_at_m = None;
        }
    }
    let stopped_early = held_back_steps >= g.block_steps;
    if !stopped_early {
        trace.blocked_at_m = None;
    }

    if let Some(object) = trace.acted_on {
        trace.pinned_by = pinning_body(world, config, object, u, &trace, &starts);
        if trace.pinned_by.is_some() {
            trace.lifted = Some(object);
        }
    }
    world.park_finger();
    if let Some(lifted) = trace.lifted {
        world.remove(lifted);
    }
    SagResult::Executed(trace)
}

/// The body that pins `object` for a successful lift, following the documented rule.
fn pinning_body(
    world: &World,
    config: &SimConfig,
    object: ObjectIndex,
    u: Vector,
    trace: &PushTrace,
    starts: &[Option<Vector>],
) -> Option<ObjectIndex> {
    let g = &config.grasp;
    if world.spec(object).anchored {
        return None;
    }
    // Rule 4: the push must have been stopped with enough of it left to scoop.
    let scoop = g.push_distance_m - trace.blocked_at_m?;
    if scoop < g.min_scoop_depth_m {
        return None;
    }
    // Rule 1: the finger is pushing the object.
    if !world
        .finger_contacts(g.contact_tolerance_m)
        .contains(&object)
    {
        return None;
    }
    let cos_tolerance = g.pin_normal_tolerance_deg.to_radians().cos();
    world
        .object_contacts(object, g.contact_tolerance_m)
        .into_iter()
        .filter(|&(other, normal)| {
            // Rule 2: on the far side of the push.
            let facing = normal.dot(u) >= cos_tolerance * normal.length();
            // Rule 3: the other body stayed put during the push.
            let moved = match (starts[other], world.pose(other)) {
                (Some(a), Some(b)) => (b.translation - a).truncate().length(),
                _ => f32::INFINITY,
            };
            facing && moved <= g.pin_motion_tolerance_m
        })
        .map(|(other, _)| other)
        .min()
}

fn nearest_to(world: &World, candidates: &[ObjectIndex], point: Vector) -> Option<ObjectIndex> {
    candidates.iter().copied().min_by(|&a, &b| {
        let da = world.pose(a).map_or(f32::INFINITY, |p| {
            (p.translation - point).truncate().length()
        });
        let db = world.pose(b).map_or(f32::INFINITY, |p| {
            (p.translation - point).truncate().length()
        });
        da.total_cmp(&db)
    })
}
