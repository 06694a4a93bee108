//! The interfaces between actor, replay and learner, and their in-process implementation.
//!
//! The embedded `train` mode and the distributed roles move experience through the same two
//! traits: an actor pushes into a [`TransitionSink`]; the learner samples from and sends
//! priorities to an [`ExperienceSource`]. [`LocalReplay`] implements both over an
//! in-process replay table.

use std::sync::Arc;
use std::time::Duration;

use fa_ddqn_actor::StepRecord;
use fa_ddqn_learner::LearnerConfig;
use serde::{Deserialize, Serialize};
use tonic::Status;

use fa_ddqn_experience::{SampledItem, Transition};
use fa_ddqn_replay::table::Table;
use fa_ddqn_replay::{ReplayError, ReplayStore};

/// Why moving experience failed.
#[derive(Debug, thiserror::Error)]
pub enum ExperienceError {
    /// The in-process table refused the call.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// The replay server refused the call (bad data, rate-limited, shutting down…).
    #[error("replay server {endpoint} refused the call: {status}")]
    Refused {
        /// The server.
        endpoint: String,
        /// Its answer.
        status: Status,
    },
    /// The replay server stayed unreachable past the give-up time.
    #[error("replay server {endpoint} unreachable for {waited:?}; last error: {last}")]
    Unreachable {
        /// The server.
        endpoint: String,
        /// How long the client tried.
        waited: Duration,
        /// The last failure.
        last: String,
    },
    /// The server's answer broke the contract of `replay.proto`.
    #[error("replay server {endpoint} answered out of contract: {message}")]
    Protocol {
        /// The server.
        endpoint: String,
        /// What was wrong.
        message: String,
    },
}

impl ExperienceError {
    /// Whether the failure is the rate limiter holding a call back (try again later).
    pub fn is_rate_limited(&self) -> bool {
        match self {
            Self::Replay(ReplayError::RateLimited { .. }) => true,
            Self::Refused { status, .. } => status.code() == tonic::Code::DeadlineExceeded,
            _ => false,
        }
    }
}

/// How an actor sets the priority of a transition it pushes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitialPriority {
    /// The replay's largest priority so far (prioritized replay's rule): every new
    /// transition is sampled soon.
    #[default]
    ReplayMax,
    /// |δ| + `learner.priority_epsilon`, with δ the one-step TD error under the actor's own
    /// network (Ape-X): Q(s, a) and max Q(s', ·) over valid actions, no target network.
    /// Costs the actor one forward pass per step on the next state, which the next choice
    /// reuses.
    LocalTd,
}

impl InitialPriority {
    /// The priority of `record`'s transition: its local TD error where asked for and
    /// `record` carries the values (a rollout with
    /// [`estimate_values`](fa_ddqn_actor::Rollout::estimate_values)), otherwise the sink's.
    pub fn of(
        self,
        record: &StepRecord,
        learner: &LearnerConfig,
        sink: &mut dyn TransitionSink,
    ) -> Result<f64, ExperienceError> {
        match (self, &record.values) {
            (Self::LocalTd, Some(values)) => Ok(values
                .td_error(record.transition.reward, learner.gamma)
                .abs()
                + learner.priority_epsilon),
            _ => sink.initial_priority(),
        }
    }
}

/// Where an actor's transitions go.
pub trait TransitionSink {
    /// Stores `transition` with an initial `priority`; returns its key.
    fn insert(&mut self, transition: Transition, priority: f64) -> Result<u64, ExperienceError>;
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
    fn insert(&mut self, transition: Transition, priority: f64) -> Result<u64, ExperienceError> {
        Ok(self.table.insert(transition, priority, self.timeout)?)
    }

    fn initial_priority(&mut self) -> Result<f64, ExperienceError> {
        let max = self.table.info().max_priority;
        Ok(if max > 0.0 { max } else { 1.0 })
    }
}

impl ExperienceSource for LocalReplay {
    fn stored(&mut self) -> Result<usize, ExperienceError> {
        Ok(self.table.info().size)
    }

    fn sample(&mut self, size: usize) -> Result<Vec<SampledItem>, ExperienceError> {
        Ok(self.table.sample(size, self.timeout)?)
    }

    fn update_priorities(&mut self, updates: &[(u64, f64)]) -> Result<Vec<u64>, ExperienceError> {
        Ok(self.table.update_priorities(updates)?.unknown_keys)
    }
}
