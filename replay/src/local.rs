//! An in-process table used through the experience interfaces of `fa-ddqn-experience`
//! ([`TransitionSink`], [`ExperienceSource`]): what the embedded single-machine mode moves
//! its experience through, where the distributed roles use a replay server.

use std::sync::Arc;
use std::time::Duration;

use fa_ddqn_experience::{
    ExperienceError, ExperienceSource, SampledItem, Transition, TransitionSink,
};

use crate::error::ReplayError;
use crate::store::ReplayStore;
use crate::table::Table;

impl ReplayError {
    /// This error as one of the store-independent kinds, with `store` naming the table.
    pub fn into_experience(self, store: impl Into<String>) -> ExperienceError {
        let store = store.into();
        match self {
            Self::RateLimited { .. } => ExperienceError::RateLimited {
                store,
                reason: Box::new(self),
            },
            other => ExperienceError::Refused {
                store,
                reason: Box::new(other),
            },
        }
    }
}

/// A replay store's default table used through the two interfaces.
#[derive(Clone)]
pub struct LocalReplay {
    store: Arc<ReplayStore>,
    table: Arc<Table>,
    timeout: Duration,
}

impl LocalReplay {
    /// Wraps `store`, using its default table; calls wait at most `timeout` for the rate
    /// limiter.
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

    fn error(&self, e: ReplayError) -> ExperienceError {
        e.into_experience(format!("replay table `{}`", self.table.name()))
    }
}

impl TransitionSink for LocalReplay {
    fn insert(
        &mut self,
        transition: Transition,
        priority: f64,
    ) -> Result<Option<u64>, ExperienceError> {
        self.table
            .insert(transition, priority, self.timeout)
            .map(Some)
            .map_err(|e| self.error(e))
    }

    fn initial_priority(&mut self) -> Result<f64, ExperienceError> {
        Ok(fa_ddqn_experience::max_or_one(
            self.table.info().max_priority,
        ))
    }
}

impl ExperienceSource for LocalReplay {
    fn stored(&mut self) -> Result<usize, ExperienceError> {
        Ok(self.table.info().size)
    }

    fn sample(&mut self, size: usize) -> Result<Vec<SampledItem>, ExperienceError> {
        self.table
            .sample(size, self.timeout)
            .map_err(|e| self.error(e))
    }

    fn update_priorities(&mut self, updates: &[(u64, f64)]) -> Result<Vec<u64>, ExperienceError> {
        self.table
            .update_priorities(updates)
            .map(|report| report.unknown_keys)
            .map_err(|e| self.error(e))
    }
}
