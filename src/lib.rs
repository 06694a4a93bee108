//! The `fa-ddqn` application library: the run config, the Table I systems, the embedded
//! training loop, the distributed roles, Siamese training, evaluation and the interfaces that
//! connect actor, replay and learner. The `fa-ddqn` binary parses flags and calls into it.
//!
//! It sits at the top of the workspace: it may use every crate below it, and nothing
//! depends on it.

pub mod bench;
pub mod ceiling;
pub mod config;
pub mod curves;
pub mod distributed;
pub mod evaluation;
pub mod experience;
pub mod images;
pub mod qmap;
pub mod scenes;
pub mod siamese;
pub mod systems;
pub mod train;
