//! Errors of the actor.

use fa_ddqn_check::InvalidField;
use fa_ddqn_models::ModelError;
use fa_ddqn_perception::PerceptionError;
use fa_ddqn_sim::SimError;

/// What can go wrong while acting.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// From the simulator.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// From perception.
    #[error(transparent)]
    Perception(#[from] PerceptionError),
    /// From the networks.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A stored observation could not be encoded.
    #[error("encoding the observation: {0}")]
    Encode(String),
    /// A configuration value out of range, naming its key (`reward.target_lost`).
    /// Its message includes the field's own, so it has no `source()`: an error chain
    /// (anyhow's `Caused by:`) prints the field once.
    #[error("invalid actor config: {0}")]
    Config(InvalidField),
    /// Something the actor was asked to do and cannot: a greedy choice without a network, a
    /// step with no episode running, a Siamese dataset its scenes cannot give.
    #[error("{what}: {message}")]
    Unable {
        /// What was asked, e.g. `policy` or `siamese dataset`.
        what: &'static str,
        /// Why it cannot be done.
        message: String,
    },
}

impl ActorError {
    /// `what` cannot be done, because of `message`.
    pub(crate) fn unable(what: &'static str, message: impl Into<String>) -> Self {
        Self::Unable {
            what,
            message: message.into(),
        }
    }
}

/// `?` on a failed check (`fa_ddqn_check`) gives the config error.
impl From<InvalidField> for ActorError {
    fn from(invalid: InvalidField) -> Self {
        Self::Config(invalid)
    }
}
