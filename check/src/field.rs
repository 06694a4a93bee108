//! The error that names a bad field.

use std::fmt;

use thiserror::Error;

/// A value that failed a check, naming its field (a path such as `learner.gamma` or
/// `transition.state.rgb`) and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("`{field}`: {message}")]
pub struct InvalidField {
    /// Path of the field.
    pub field: String,
    /// What is wrong, with the value found.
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

    /// The same error with the field's path under `prefix`: `rate_limiter.error_buffer`
    /// within `tables` is `tables.rate_limiter.error_buffer`, `[2]` within `updates` is
    /// `updates[2]`. An empty prefix changes nothing.
    pub fn within(mut self, prefix: impl AsRef<str>) -> Self {
        let prefix = prefix.as_ref();
        if prefix.is_empty() {
            return self;
        }
        self.field = if self.field.is_empty() {
            prefix.to_owned()
        } else if self.field.starts_with('[') {
            format!("{prefix}{}", self.field)
        } else {
            format!("{prefix}.{}", self.field)
        };
        self
    }

    /// The same error with why the rule exists appended to its message:
    /// `must be at most 0, got 0.5 (losing the target is never rewarded)`.
    pub fn because(mut self, reason: impl fmt::Display) -> Self {
        self.message = format!("{} ({reason})", self.message);
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_message_names_the_field_first() {
        let err = InvalidField::new("transition.reward", "must be finite, got NaN");
        assert_eq!(
            err.to_string(),
            "`transition.reward`: must be finite, got NaN"
        );
    }

    #[test]
    fn within_prefixes_the_path() {
        let err = InvalidField::new("rate_limiter.error_buffer", "x");
        assert_eq!(
            err.clone().within("tables").field,
            "tables.rate_limiter.error_buffer"
        );
        assert_eq!(err.clone().within("").field, "rate_limiter.error_buffer");
        assert_eq!(
            InvalidField::new("[2].priority", "x")
                .within("updates")
                .field,
            "updates[2].priority"
        );
        assert_eq!(InvalidField::new("", "x").within("sim").field, "sim");
        assert_eq!(
            InvalidField::new("priority", "x")
                .within("[1]")
                .within("updates")
                .field,
            "updates[1].priority"
        );
    }

    #[test]
    fn because_appends_the_reason() {
        let err = InvalidField::new("reward.no_effect", "must be at most 0, got 0.5")
            .because("moving nothing is never rewarded");
        assert_eq!(
            err.to_string(),
            "`reward.no_effect`: must be at most 0, got 0.5 (moving nothing is never rewarded)"
        );
    }
}
