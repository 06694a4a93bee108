//! Errors of the learner.

use fa_ddqn_experience::ExperienceError;
use fa_ddqn_models::ModelError;

/// What can go wrong in a learning step, in the configuration or with a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// A configuration value is out of range.
    #[error("{field} {message}")]
    Config {
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A sampled transition cannot be learned from.
    #[error("transition {key}: {message}")]
    Transition {
        /// Replay key of the item.
        key: u64,
        /// What is wrong.
        message: String,
    },
    /// A checkpoint is missing, corrupt or of another architecture.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// From the networks.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// From libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// Sampling or sending priorities failed.
    #[error(transparent)]
    Experience(#[from] ExperienceError),
}

impl LearnerError {
    /// A configuration error for `field`.
    pub fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Config {
            field: field.into(),
            message: message.into(),
        }
    }

    /// A checkpoint error.
    pub fn checkpoint(message: impl Into<String>) -> Self {
        Self::Checkpoint(message.into())
    }
}
