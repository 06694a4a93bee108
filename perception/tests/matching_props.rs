//! Property: a shuffled, slightly jittered copy of a set of masks is matched back to itself.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use fa_ddqn_perception::{ObjectMask, match_objects};
use fa_ddqn_sim::WorkspaceConfig;
use proptest::prelude::*;

const N: usize = 224;

/// A filled square of side `side` with its top-left corner at `(row, col)`.
fn square(row: usize, col: usize, side: usize) -> ObjectMask {
    let pixels = (row..row + side)
        .flat_map(|r| (col..col + side).map(move |c| (r * N + c) as u32))
        .collect();
    ObjectMask::from_pixels(pixels, N).unwrap()
}

/// Squares as `(row, col, side)`, per-square jitter `(rows, cols)`, and the order in which
/// the next step lists them (`next[k]` is `prev[order[k]]`).
type Scene = (Vec<(usize, usize, usize)>, Vec<(i32, i32)>, Vec<usize>);

/// Up to 8 squares on a 4 × 4 grid of 50 px cells (centres at least 50 px = 10 cm apart),
/// each with its own side, and jitters of up to ±4 px (±8 mm).
fn scene() -> impl Strategy<Value = Scene> {
    (1usize..=8)
        .prop_flat_map(|count| {
            (
                proptest::sample::subsequence((0..16).collect::<Vec<usize>>(), count),
                proptest::collection::vec(10usize..30, count),
                proptest::collection::vec((-4i32..=4, -4i32..=4), count),
                Just((0..count).collect::<Vec<usize>>()).prop_shuffle(),
            )
        })
        .prop_map(|(cells, sides, jitter, order)| {
            let squares = cells
                .iter()
                .zip(&sides)
                .map(|(&cell, &side)| (10 + 50 * (cell / 4), 10 + 50 * (cell % 4), side))
                .collect();
            (squares, jitter, order)
        })
}

proptest! {
    #[test]
    fn shuffled_jittered_masks_match_back_to_the_identity((squares, jitter, order) in scene()) {
        let ws = WorkspaceConfig::default();
        let prev: Vec<ObjectMask> = squares.iter().map(|&(r, c, s)| square(r, c, s)).collect();
        // next[k] is prev[order[k]], moved by its jitter.
        let next: Vec<ObjectMask> = order
            .iter()
            .map(|&i| {
                let (r, c, s) = squares[i];
                let (dr, dc) = jitter[i];
                square((r as i32 + dr) as usize, (c as i32 + dc) as usize, s)
            })
            .collect();
        let m = match_objects(&prev, &next, &ws, 0.08);
        prop_assert!(m.disappeared.is_empty() && m.appeared.is_empty());
        prop_assert_eq!(m.pairs.len(), prev.len());
        for (p, n) in m.pairs {
            prop_assert_eq!(order[n], p);
        }
    }
}
