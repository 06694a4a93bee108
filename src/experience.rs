//! The interfaces between actor, replay and learner, and their in-process implementation.
//!
//! The embedded `train` mode and the distributed roles move experience through the same two
//! traits: an actor pushes into a [`TransitionSink`]; the learner samples from and sends
//! priorities to an [`ExperienceSource`]. [`LocalReplay`] implements both over an
//! in-process replay table.

use std::sync::Arc;
use std::time::Duration;

use fa_ddqn_replay::table::{SampledItem, Table};
use fa_ddqn_replay::transition::Transition;
use fa_ddqn_replay::{ReplayError, ReplayStore};

/// Where an actor's transitions go.
pub trait TransitionSink {
    /// Stores `transition` with an initial `priority`; returns its key.
    fn insert(&mut self, transition: Transition, priority: f64) -> Result<u64, ReplayError>;
    /// The priority new transitions get when the actor computes none (PER: the max so far).
    fn initial_priority(&self) -> f64;
}

/// Where the learner's batches come from.
pub trait ExperienceSource {
    /// Items stored.
    fn len(&self) -> usize;
    /// Whether nothing is stored.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// A prioritized batch of `size` items.
    fn sample(&mut self, size: usize) -> Result<Vec<SampledItem>, ReplayError>;
    /// New priorities by key; returns the keys no longer stored.
    fn update_priorities(&mut self, updates: &[(u64, f64)]) -> Result<Vec<u64>, ReplayError>;
}

/// An in-process replay store used through the two traits (its default table).
#[derive(Clone)]
pub struct LocalReplay {
    store: Arc<ReplayStore>,
    table: Arc<Table>,
    timeout: Duration,
}

impl LocalReplay {
    /// Wraps `store`, using its default table; calls wait at most `timeout`.
    pub fn new(store: Arc<ReplayStore>, timeout: Duration) -> Result<Self, ReplayError> {
        let table = Arc::clone(store.table("")?);
        Ok(Self {
            store,
            table,
            timeout,
        })
    }

    /// The store (for checkpoints).
    pub fn store(&self) -> &ReplayStore {
        &self.store
    }
}

impl TransitionSink for LocalReplay {
    fn insert(&mut self, transition: Transition, priority: f64) -> Result<u64, ReplayError> {
        self.table.insert(transition, priority, self.timeout)
    }

    fn initial_priority(&self) -> f64 {
        let max = self.table.info().max_priority;
        if max > 0.0 { max } else { 1.0 }
    }
}

impl ExperienceSource for LocalReplay {
    fn len(&self) -> usize {
        self.table.info().size
    }

    fn sample(&mut self, size: usize) -> Result<Vec<SampledItem>, ReplayError> {
        self.table.sample(size, self.timeout)
    }

    fn update_priorities(&mut self, updates: &[(u64, f64)]) -> Result<Vec<u64>, ReplayError> {
        Ok(self.table.update_priorities(updates)?.unknown_keys)
    }
}
