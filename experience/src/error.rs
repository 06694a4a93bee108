//! The error of bad experience data.

use thiserror::Error;

/// Invalid data, naming the field (a path such as `transition.state.rgb`).
#[derive(Debug, Clone, PartialEq, Error)]
#[error("`{field}`: {message}")]
pub struct InvalidField {
    /// Path of the field.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl InvalidField {
    /// An error about `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}
