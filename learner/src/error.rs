//! Errors of the learner.

use fa_ddqn_check::InvalidField;
use fa_ddqn_experience::ExperienceError;
use fa_ddqn_models::ModelError;

/// What can go wrong in a learning step, in the configuration or with a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// A configuration value out of range, naming its key (`learner.gamma`).
    /// Its message includes the field's own, so it has no `source()`: an error chain
    /// (anyhow's `Caused by:`) prints the field once.
    #[error("invalid learner config: {0}")]
    Config(InvalidField),
    /// An argument the learner cannot work with (an empty batch), naming the argument.
    #[error("invalid argument: {0}")]
    Argument(InvalidField),
    /// A learning step's loss is NaN or infinite: the weights diverged.
    #[error("the loss became {loss}; lower `learner.optimiser.learning_rate`")]
    Diverged {
        /// The loss value.
        loss: f64,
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
    /// A checkpoint error.
    pub fn checkpoint(message: impl Into<String>) -> Self {
        Self::Checkpoint(message.into())
    }
}

/// `?` on a failed check (`fa_ddqn_check`) gives the config error.
impl From<InvalidField> for LearnerError {
    fn from(invalid: InvalidField) -> Self {
        Self::Config(invalid)
    }
}
