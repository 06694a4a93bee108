//! Errors of the actor.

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
    /// A configuration value is out of range or inconsistent.
    #[error("{field} {message}")]
    Config {
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        message: String,
    },
}

impl ActorError {
    /// A configuration error for `field`.
    pub fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Config {
            field: field.into(),
            message: message.into(),
        }
    }
}
