//! Small transitions for the replay tests.

#![allow(dead_code, clippy::unwrap_used)]

use fa_ddqn_experience::{GridAction, Observation, Transition, TransitionShape};
use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_replay::{TableConfig, TransitionWire};

/// The shape used by the tests: 8×6 pixels, 19 rotations.
pub const SHAPE: TransitionShape = TransitionShape {
    height: 8,
    width: 6,
    rotations: 19,
};

/// A shape whose planes are long enough to leave a server shared rather than copied
/// (`fa_ddqn_proto::codec::SHARE_AT`, 16 KiB): 128×160 pixels, 16 rotations.
pub const LARGE: TransitionShape = TransitionShape {
    height: 128,
    width: 160,
    rotations: 16,
};

/// A table config of `capacity` items for [`SHAPE`].
pub fn table_config(capacity: usize) -> TableConfig {
    TableConfig {
        capacity,
        shape: SHAPE,
        ..TableConfig::default()
    }
}

fn observation(shape: TransitionShape, seed: u32) -> Observation {
    let n = (shape.height * shape.width) as usize;
    let rgb: Vec<u8> = (0..3 * n).map(|i| (i as u32 * 7 + seed) as u8).collect();
    let depth: Vec<f32> = (0..n)
        .map(|i| ((i as u32 + seed) % 40) as f32 * 0.002)
        .collect();
    let s: Vec<f32> = (0..n)
        .map(|i| ((i as u32 + seed) % 5) as f32 / 4.0)
        .collect();
    let g: Vec<bool> = (0..n)
        .map(|i| (i as u32 + seed).is_multiple_of(2))
        .collect();
    Observation::encode(shape.height, shape.width, &rgb, &depth, &s, &s, &g).unwrap()
}

/// A distinct transition for each `id`, of [`SHAPE`].
pub fn transition(id: u32) -> Transition {
    transition_of(SHAPE, id)
}

/// A distinct transition of `shape` for each `id`.
pub fn transition_of(shape: TransitionShape, id: u32) -> Transition {
    Transition {
        state: observation(shape, id),
        action: GridAction {
            row: id % shape.height,
            col: id % shape.width,
            rotation: id % shape.rotations,
        },
        reward: if id.is_multiple_of(3) { 1.0 } else { 0.0 },
        next_state: observation(shape, id + 1),
        terminal: id.is_multiple_of(3),
        actor: format!("actor-{}", id % 2),
        episode: u64::from(id / 8),
        step: id % 8,
    }
}

/// The wire form of [`transition`].
pub fn wire_transition(id: u32) -> pb::Transition {
    transition(id).to_proto()
}
