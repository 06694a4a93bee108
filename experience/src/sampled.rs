//! What a prioritized replay hands a learner.

use std::sync::Arc;

use crate::transition::Transition;

/// An item's bookkeeping.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ItemInfo {
    /// Key, unique within the table for its lifetime (keys increase with insertion).
    pub key: u64,
    /// Priority before the α exponent.
    pub priority: f64,
    /// Times handed out by `sample`.
    pub times_sampled: u32,
    /// Unix time of insertion in milliseconds.
    pub inserted_at_ms: u64,
    /// Bytes it occupies.
    pub bytes: u64,
}

/// One sampled item.
#[derive(Debug, Clone)]
pub struct SampledItem {
    /// Its bookkeeping, `times_sampled` counting this draw.
    pub info: ItemInfo,
    /// The transition, shared with the table.
    pub transition: Arc<Transition>,
    /// The probability it was drawn with.
    pub probability: f64,
    /// Importance-sampling weight `(N·P)^−β / max_i (N·P_i)^−β`.
    pub weight: f64,
}
