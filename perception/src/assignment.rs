//! Optimal partial assignment by the Kuhn–Munkres algorithm (`pathfinding::kuhn_munkres`).
//!
//! `kuhn_munkres` assigns every row of a matrix with at most as many rows as columns. Our
//! problems may have more rows than columns and must be free to leave anything unassigned,
//! so the `rows × cols` gain matrix is embedded in a square `(rows + cols)²` one:
//!
//! ```text
//!              cols            row "unassigned" slots
//! rows     [ gain(r, c)   |   0 on the diagonal, forbidden elsewhere ]
//! col slots[ 0 diagonal   |   0                                      ]
//! ```
//!
//! Leaving a row or a column unassigned is worth 0, so a pair is only taken when its gain is
//! positive, and the optimum over the square matrix is the best partial assignment. Being
//! square, the matrix satisfies `rows <= columns` in either original order.

use pathfinding::matrix::Matrix;
use pathfinding::prelude::kuhn_munkres;

/// Weight of a forbidden cell: far below any sum of real gains, far from overflowing `i64`
/// (`kuhn_munkres` sums at most `rows + cols` cells).
const FORBIDDEN: i64 = -(1 << 40);

/// The assignment of rows to columns with the largest total gain, where `gain(r, c)` is the
/// integer gain of pairing `r` with `c`, or `None` when the pair is not allowed. Pairs with a
/// gain of 0 or less are never returned. The result is sorted by row.
pub(crate) fn best_assignment(
    rows: usize,
    cols: usize,
    gain: impl Fn(usize, usize) -> Option<i64>,
) -> Vec<(usize, usize)> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let size = rows + cols;
    let weights = Matrix::from_fn(size, size, |(r, c)| match (r < rows, c < cols) {
        (true, true) => gain(r, c)
            .filter(|&g| g > 0)
            .map_or(FORBIDDEN, |g| g.min(-FORBIDDEN / 2)),
        // Row r left unassigned uses its own slot.
        (true, false) => {
            if c - cols == r {
                0
            } else {
                FORBIDDEN
            }
        }
        // Column slot k stands for column k left unassigned.
        (false, true) => {
            if r - rows == c {
                0
            } else {
                FORBIDDEN
            }
        }
        (false, false) => 0,
    });
    let (_, assigned) = kuhn_munkres(&weights);
    assigned
        .into_iter()
        .take(rows)
        .enumerate()
        .filter(|&(r, c)| c < cols && gain(r, c).is_some_and(|g| g > 0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_table<'a>(table: &'a [&'a [i64]]) -> impl Fn(usize, usize) -> Option<i64> + 'a {
        |r, c| Some(table[r][c]).filter(|&g| g > 0)
    }

    #[test]
    fn square_problem_finds_the_optimum_not_the_greedy_choice() {
        // Greedy would take (0, 0) = 10 and then (1, 1) = 1; the optimum is 9 + 9.
        let table: &[&[i64]] = &[&[10, 9], &[9, 1]];
        assert_eq!(
            best_assignment(2, 2, from_table(table)),
            vec![(0, 1), (1, 0)]
        );
    }

    #[test]
    fn more_rows_than_columns_leaves_the_worst_row_out() {
        let table: &[&[i64]] = &[&[5], &[8], &[2]];
        assert_eq!(best_assignment(3, 1, from_table(table)), vec![(1, 0)]);
    }

    #[test]
    fn more_columns_than_rows() {
        let table: &[&[i64]] = &[&[1, 7, 3]];
        assert_eq!(best_assignment(1, 3, from_table(table)), vec![(0, 1)]);
    }

    #[test]
    fn forbidden_and_non_positive_pairs_stay_unassigned() {
        let table: &[&[i64]] = &[&[0, -3], &[-1, 4]];
        assert_eq!(best_assignment(2, 2, from_table(table)), vec![(1, 1)]);
        assert_eq!(best_assignment(2, 2, |_, _| None), vec![]);
    }

    #[test]
    fn empty_sides_give_nothing() {
        assert!(best_assignment(0, 3, |_, _| Some(1)).is_empty());
        assert!(best_assignment(3, 0, |_, _| Some(1)).is_empty());
    }
}
