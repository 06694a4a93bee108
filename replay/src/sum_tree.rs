//! A sum tree (with a min tree beside it) over a fixed number of slots: O(log n) updates,
//! proportional sampling by prefix sum, the total and the smallest occupied value.
//!
//! Parents are recomputed from their children on every update rather than adjusted by
//! deltas, so the sums do not drift however many updates they see.

/// Sums and minima over `capacity` slots; an empty slot holds 0 and takes no part in the min.
#[derive(Debug, Clone)]
pub struct SumTree {
    capacity: usize,
    leaves: usize,
    sums: Vec<f64>,
    mins: Vec<f64>,
}

impl SumTree {
    /// A tree of `capacity` empty slots.
    pub fn new(capacity: usize) -> Self {
        let leaves = capacity.max(1).next_power_of_two();
        Self {
            capacity,
            leaves,
            sums: vec![0.0; 2 * leaves],
            mins: vec![f64::INFINITY; 2 * leaves],
        }
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sets slot `index` to `value`, which must be finite and non-negative.
    ///
    /// # Panics
    /// If `index` is out of range or `value` is negative or not finite: callers validate.
    pub fn set(&mut self, index: usize, value: f64) {
        assert!(
            index < self.capacity,
            "slot {index} out of range {}",
            self.capacity
        );
        assert!(
            value.is_finite() && value >= 0.0,
            "invalid sum-tree value {value}"
        );
        self.write(index, value, value);
    }

    /// Empties slot `index`.
    pub fn clear(&mut self, index: usize) {
        assert!(
            index < self.capacity,
            "slot {index} out of range {}",
            self.capacity
        );
        self.write(index, 0.0, f64::INFINITY);
    }

    fn write(&mut self, index: usize, sum: f64, min: f64) {
        let mut node = self.leaves + index;
        self.sums[node] = sum;
        self.mins[node] = min;
        while node > 1 {
            node /= 2;
            let (l, r) = (2 * node, 2 * node + 1);
            self.sums[node] = self.sums[l] + self.sums[r];
            self.mins[node] = self.mins[l].min(self.mins[r]);
        }
    }

    /// The value of slot `index` (0 when empty).
    pub fn get(&self, index: usize) -> f64 {
        self.sums[self.leaves + index]
    }

    /// Sum of all slots.
    pub fn total(&self) -> f64 {
        self.sums[1]
    }

    /// Smallest value among occupied slots.
    pub fn min(&self) -> Option<f64> {
        let m = self.mins[1];
        m.is_finite().then_some(m)
    }

    /// The slot whose cumulative range contains `mass`: the first `i` with
    /// `sum(slots[..=i]) > mass`. `mass` is clamped into `[0, total)`; slots of value 0 are
    /// never returned. `None` when the total is 0.
    pub fn find(&self, mass: f64) -> Option<usize> {
        let total = self.total();
        if total <= 0.0 {
            return None;
        }
        let mut mass = if mass.is_finite() {
            mass.clamp(0.0, total)
        } else {
            0.0
        };
        let mut node = 1;
        while node < self.leaves {
            let left = 2 * node;
            if mass < self.sums[left] || self.sums[left + 1] <= 0.0 {
                node = left;
            } else {
                mass -= self.sums[left];
                node = left + 1;
            }
        }
        let index = node - self.leaves;
        if self.get(index) > 0.0 {
            Some(index)
        } else {
            // Rounding at the right edge of a subtree: take the nearest occupied slot before.
            (0..index).rev().find(|&i| self.get(i) > 0.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn finds_by_prefix_sum() {
        let mut t = SumTree::new(5);
        for (i, v) in [1.0, 0.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
            t.set(i, v);
        }
        assert_eq!(t.total(), 10.0);
        assert_eq!(t.min(), Some(0.0));
        assert_eq!(t.find(0.0), Some(0));
        assert_eq!(t.find(0.999), Some(0));
        assert_eq!(t.find(1.0), Some(2), "the empty slot 1 is skipped");
        assert_eq!(t.find(3.0), Some(3));
        assert_eq!(t.find(9.999), Some(4));
        assert_eq!(t.find(10.0), Some(4), "clamped");
        t.clear(1);
        assert_eq!(t.min(), Some(1.0));
        assert_eq!(SumTree::new(3).find(0.5), None);
    }

    proptest! {
        /// Totals equal the plain sum after any sequence of sets and clears, and so do minima.
        #[test]
        fn totals_stay_consistent(ops in prop::collection::vec((0usize..37, prop::option::of(0.0f64..100.0)), 1..400)) {
            let mut tree = SumTree::new(37);
            let mut plain = [None::<f64>; 37];
            for (index, value) in ops {
                match value {
                    Some(v) => tree.set(index, v),
                    None => tree.clear(index),
                }
                plain[index] = value;
                let sum: f64 = plain.iter().flatten().sum();
                prop_assert!((tree.total() - sum).abs() <= 1e-9 * sum.max(1.0));
                let min = plain.iter().flatten().copied().reduce(f64::min);
                prop_assert_eq!(tree.min(), min);
            }
        }

        /// `find` returns a slot whose cumulative range contains the mass.
        #[test]
        fn find_respects_cumulative_ranges(values in prop::collection::vec(0.0f64..10.0, 1..64), u in 0.0f64..1.0) {
            let mut tree = SumTree::new(values.len());
            for (i, &v) in values.iter().enumerate() {
                tree.set(i, v);
            }
            let total = tree.total();
            prop_assume!(total > 0.0);
            let mass = u * total;
            let i = tree.find(mass).unwrap();
            prop_assert!(values[i] > 0.0);
            let before: f64 = values[..i].iter().sum();
            prop_assert!(before <= mass + 1e-9 && mass < before + values[i] + 1e-9);
        }
    }

    /// Draw frequencies match the values: a chi-square statistic below the 0.999 quantile.
    #[test]
    fn sampling_frequencies_match_priorities() {
        let values = [1.0, 2.0, 3.0, 4.0, 0.5, 9.5, 0.0, 5.0];
        let mut tree = SumTree::new(values.len());
        for (i, &v) in values.iter().enumerate() {
            tree.set(i, v);
        }
        let draws = 200_000;
        let mut counts = [0u64; 8];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..draws {
            let mass = rng.random::<f64>() * tree.total();
            counts[tree.find(mass).unwrap()] += 1;
        }
        assert_eq!(counts[6], 0, "a zero-priority slot is never drawn");
        let total: f64 = values.iter().sum();
        let chi2: f64 = values
            .iter()
            .zip(&counts)
            .filter(|(v, _)| **v > 0.0)
            .map(|(v, &c)| {
                let expected = draws as f64 * v / total;
                (c as f64 - expected).powi(2) / expected
            })
            .sum();
        // 6 degrees of freedom: the 0.999 quantile is 22.46.
        assert!(chi2 < 22.46, "chi-square {chi2} with counts {counts:?}");
    }
}
