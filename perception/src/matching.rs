//! Correspondence between the masks of consecutive steps (Section IV-D): a linear sum
//! assignment on the distances between mask centres, with a gate.

use fa_ddqn_sim::WorkspaceConfig;

use crate::assignment::best_assignment;
use crate::mask::ObjectMask;

/// Integer units per metre of the assignment gains (micrometres).
const GAIN_PER_M: f32 = 1e6;

/// Which masks of step `t` are which masks of step `t + 1`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Matching {
    /// `(index in previous, index in next)`, sorted by the previous index.
    pub pairs: Vec<(usize, usize)>,
    /// Previous masks with no partner (sorted).
    pub disappeared: Vec<usize>,
    /// Next masks with no partner (sorted).
    pub appeared: Vec<usize>,
}

impl Matching {
    /// Index in the next step of previous mask `prev`, if it was matched.
    pub fn next_of(&self, prev: usize) -> Option<usize> {
        self.pairs
            .iter()
            .find(|&&(p, _)| p == prev)
            .map(|&(_, n)| n)
    }
}

/// Matches `prev` to `next` by minimum total centre distance (metres), never pairing masks
/// whose centres lie `gate_m` or more apart.
///
/// Leaving a mask unmatched costs `gate_m / 2` on each side, so a pair is preferred to two
/// unmatched masks exactly when its centres are closer than the gate. The costs are turned
/// into integer gains `round((gate − distance) · 10⁶)` (micrometres) for
/// `pathfinding::kuhn_munkres`, on a square matrix padded with "unmatched" slots, so more
/// previous than next masks (or the reverse) need no special case.
pub fn match_objects(
    prev: &[ObjectMask],
    next: &[ObjectMask],
    ws: &WorkspaceConfig,
    gate_m: f32,
) -> Matching {
    let pairs = best_assignment(prev.len(), next.len(), |p, n| {
        let distance = prev[p].centre_distance_m(&next[n], ws);
        (distance < gate_m).then(|| ((gate_m - distance) * GAIN_PER_M).round() as i64)
    });
    let mut prev_matched = vec![false; prev.len()];
    let mut next_matched = vec![false; next.len()];
    for &(p, n) in &pairs {
        prev_matched[p] = true;
        next_matched[n] = true;
    }
    let unmatched = |flags: &[bool]| -> Vec<usize> {
        flags
            .iter()
            .enumerate()
            .filter(|(_, matched)| !**matched)
            .map(|(i, _)| i)
            .collect()
    };
    Matching {
        disappeared: unmatched(&prev_matched),
        appeared: unmatched(&next_matched),
        pairs,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A 3 × 3 block centred on pixel `(row, col)` of a 224² image.
    fn blob(row: usize, col: usize) -> ObjectMask {
        let pixels = (row - 1..=row + 1)
            .flat_map(|r| (col - 1..=col + 1).map(move |c| (r * 224 + c) as u32))
            .collect();
        ObjectMask::from_pixels(pixels, 224).unwrap()
    }

    #[test]
    fn swapped_order_is_matched_back() {
        let ws = WorkspaceConfig::default();
        let prev = [blob(20, 20), blob(100, 100), blob(200, 50)];
        let next = [blob(201, 52), blob(22, 19), blob(99, 103)];
        let m = match_objects(&prev, &next, &ws, 0.08);
        assert_eq!(m.pairs, vec![(0, 1), (1, 2), (2, 0)]);
        assert!(m.disappeared.is_empty() && m.appeared.is_empty());
        assert_eq!(m.next_of(2), Some(0));
    }

    #[test]
    fn minimum_total_distance_beats_greedy_nearest() {
        let ws = WorkspaceConfig::default();
        // Greedy would pair prev 0 with next 0 (10 px) and leave prev 1 to next 1 (30 px);
        // the optimum moves both by 20 px.
        let prev = [blob(100, 100), blob(100, 120)];
        let next = [blob(100, 110), blob(100, 90)];
        let m = match_objects(&prev, &next, &ws, 0.08);
        assert_eq!(m.pairs, vec![(0, 1), (1, 0)]);
    }

    #[test]
    fn more_previous_than_next_masks() {
        let ws = WorkspaceConfig::default();
        let prev = [blob(20, 20), blob(100, 100), blob(200, 200)];
        let next = [blob(101, 101)];
        let m = match_objects(&prev, &next, &ws, 0.08);
        assert_eq!(m.pairs, vec![(1, 0)]);
        assert_eq!(m.disappeared, vec![0, 2]);
        assert!(m.appeared.is_empty());
    }

    #[test]
    fn more_next_than_previous_masks() {
        let ws = WorkspaceConfig::default();
        let prev = [blob(100, 100)];
        let next = [blob(20, 20), blob(102, 100), blob(200, 200)];
        let m = match_objects(&prev, &next, &ws, 0.08);
        assert_eq!(m.pairs, vec![(0, 1)]);
        assert_eq!(m.appeared, vec![0, 2]);
    }

    #[test]
    fn the_gate_separates_far_masks() {
        let ws = WorkspaceConfig::default();
        // 30 px = 6 cm apart.
        let prev = [blob(100, 100)];
        let next = [blob(100, 130)];
        assert_eq!(match_objects(&prev, &next, &ws, 0.08).pairs, vec![(0, 0)]);
        let m = match_objects(&prev, &next, &ws, 0.05);
        assert!(m.pairs.is_empty());
        assert_eq!(m.disappeared, vec![0]);
        assert_eq!(m.appeared, vec![0]);
    }

    #[test]
    fn empty_sides() {
        let ws = WorkspaceConfig::default();
        let some = [blob(10, 10), blob(50, 50)];
        let m = match_objects(&[], &some, &ws, 0.08);
        assert_eq!(m.appeared, vec![0, 1]);
        let m = match_objects(&some, &[], &ws, 0.08);
        assert_eq!(m.disappeared, vec![0, 1]);
        assert_eq!(match_objects(&[], &[], &ws, 0.08), Matching::default());
    }
}
