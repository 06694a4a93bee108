//! The two interfaces through which experience moves: an actor pushes into a
//! [`TransitionSink`]; a learner samples from and sends priorities to an
//! [`ExperienceSource`]. An in-process table and a replay server across the network
//! implement both, so the actor's and the learner's loops do not know which they talk to.

use std::time::Duration;

use thiserror::Error;

use crate::{SampledItem, Transition};

/// Any error a store passes on (its own type stays behind this one).
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Why moving experience failed, in terms that hold for every store (`store` names it: a
/// table, or a server's address).
#[derive(Debug, Error)]
pub enum ExperienceError {
    /// The store refused the call for good: bad data, no such table, too large, shutting
    /// down. Sending it again does not help.
    #[error("{store} refused the call: {reason}")]
    Refused {
        /// The store.
        store: String,
        /// Its answer.
        reason: BoxError,
    },
    /// The store's rate limiter held the call back past its timeout; try again later.
    #[error("{store} held the call back: {reason}")]
    RateLimited {
        /// The store.
        store: String,
        /// Its answer.
        reason: BoxError,
    },
    /// The store stayed unreachable past the give-up time.
    #[error("{store} unreachable for {waited:?}; last error: {last}")]
    Unreachable {
        /// The store.
        store: String,
        /// How long the client tried.
        waited: Duration,
        /// The last failure.
        last: String,
    },
    /// The store's answer broke its contract (a malformed item, a missing field).
    #[error("{store} answered out of contract: {message}")]
    Protocol {
        /// The store.
        store: String,
        /// What was wrong.
        message: String,
    },
}

impl ExperienceError {
    /// Whether the failure is the rate limiter holding a call back (try again later).
    pub fn is_rate_limited(&self) -> bool {
        matches!(self, Self::RateLimited { .. })
    }
}

/// PER's priority for a new transition: the largest stored so far, or 1 while the store
/// holds none (every store answers this way).
pub fn max_or_one(max_priority: f64) -> f64 {
    if max_priority > 0.0 {
        max_priority
    } else {
        1.0
    }
}

/// Where an actor's transitions go.
pub trait TransitionSink {
    /// Stores `transition` with an initial `priority`; returns its key where the store
    /// reports one (shared memory acknowledges none).
    fn insert(
        &mut self,
        transition: Transition,
        priority: f64,
    ) -> Result<Option<u64>, ExperienceError>;
    /// The priority new transitions get when the actor computes none (PER: the max so far).
    fn initial_priority(&mut self) -> Result<f64, ExperienceError>;
}

/// Where the learner's batches come from.
pub trait ExperienceSource {
    /// Items stored.
    fn stored(&mut self) -> Result<usize, ExperienceError>;
    /// A prioritized batch of `size` items.
    fn sample(&mut self, size: usize) -> Result<Vec<SampledItem>, ExperienceError>;
    /// New priorities by key; returns the keys no longer stored.
    fn update_priorities(&mut self, updates: &[(u64, f64)]) -> Result<Vec<u64>, ExperienceError>;
    /// A hint that a batch of `size` will be asked for next: a remote source may start
    /// fetching it while the current one is learned (the in-process table ignores it).
    fn prefetch(&mut self, size: usize) {
        let _ = size;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_rate_limiter_asks_for_a_retry() {
        let reason = || -> BoxError { "held".into() };
        let limited = ExperienceError::RateLimited {
            store: "table ``".into(),
            reason: reason(),
        };
        let refused = ExperienceError::Refused {
            store: "table ``".into(),
            reason: reason(),
        };
        assert!(limited.is_rate_limited());
        assert!(!refused.is_rate_limited());
        assert_eq!(refused.to_string(), "table `` refused the call: held");
    }
}
