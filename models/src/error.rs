//! Errors of the model crate.

use std::path::PathBuf;

use fa_ddqn_check::InvalidField;

/// Everything that can go wrong building, running, saving or loading a network.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A tensor handed to a network has the wrong shape.
    #[error("{what} has shape {got:?}, expected {expected}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The shape received.
        got: Vec<i64>,
        /// The shape wanted, in words.
        expected: String,
    },
    /// A configuration value out of range, naming its key (`model.qmap_downsample`).
    /// Its message includes the field's own, so it has no `source()`: an error chain
    /// (anyhow's `Caused by:`) prints the field once.
    #[error("invalid network config: {0}")]
    Config(InvalidField),
    /// An argument a network cannot work with (a rotation index it does not have, a
    /// training set too small), naming the argument.
    #[error("invalid argument: {0}")]
    Argument(InvalidField),
    /// A weights file cannot be read or does not fit this network.
    #[error("weights file {path}: {message}")]
    Weights {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// An error from libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A file system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

impl ModelError {
    /// A weights-file error for `path`.
    pub fn weights(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Weights {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// `?` on a failed check (`fa_ddqn_check`) gives the config error.
impl From<InvalidField> for ModelError {
    fn from(invalid: InvalidField) -> Self {
        Self::Config(invalid)
    }
}
