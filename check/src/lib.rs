//! How every fa-ddqn crate checks a value it was configured with or received, and the one
//! error that names the offending field: [`InvalidField`], the field's path (a dotted path
//! of the run config such as `learner.gamma`, or of a request such as
//! `transition.state.rgb`) with what is wrong, the value found included.
//!
//! The checks are plain functions over any [`Value`] (the integer and float types), one line
//! each ending in `?`: [`positive`], [`non_negative`], [`at_least`], [`at_most`],
//! [`greater_than`], [`less_than`] and the closed [`in_range`] for one value, and
//! [`require`] for a relation between fields. A float passes a check only when it is
//! finite: NaN and ±∞ fail every one. Each crate's error enum wraps [`InvalidField`] in one
//! variant whose message names its section (`invalid sim config: …`).
//!
//! This crate sits below every other crate of the workspace. It must not depend on any of
//! them (no `fa-ddqn-*` crate), nor on torch, gRPC, an async runtime, shared memory or
//! physics: its one dependency is `thiserror`.
//!
//! # Example
//! ```
//! use fa_ddqn_check::{InvalidField, at_least, in_range, require};
//!
//! fn validate(gamma: f64, batch: usize, floor: f64, start: f64) -> Result<(), InvalidField> {
//!     in_range("learner.gamma", gamma, 0.0, 1.0)?;
//!     at_least("learner.batch_size", batch, 1)?;
//!     require(
//!         floor <= start,
//!         "train.epsilon.floor",
//!         format!("must not exceed train.epsilon.start ({start}), got {floor}"),
//!     )
//! }
//!
//! assert!(validate(0.95, 32, 0.05, 0.5).is_ok());
//! let err = validate(1.5, 32, 0.05, 0.5).unwrap_err();
//! assert_eq!(err.field, "learner.gamma");
//! assert_eq!(err.to_string(), "`learner.gamma`: must be in [0, 1], got 1.5");
//! assert!(validate(f64::NAN, 32, 0.05, 0.5).is_err());
//! ```

mod checks;
mod field;

pub use checks::{
    Value, at_least, at_most, greater_than, in_range, less_than, non_negative, positive, require,
};
pub use field::InvalidField;
