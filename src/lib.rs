//! The `fa-ddqn` application library: the run config, the Table I systems, the embedded
//! training loop, the distributed roles, Siamese training and evaluation (the interfaces that connect actor, replay and
//! learner are `fa-ddqn-experience`'s). The `fa-ddqn` binary parses flags and calls into it.
//!
//! It sits at the top of the workspace: it may use every crate below it, and nothing
//! depends on it.

pub mod bench;
pub mod ceiling;
pub mod config;
pub mod curves;
pub mod distributed;
pub mod evaluation;
pub mod images;
pub mod parts;
pub mod qmap;
pub mod run_dir;
pub mod scenes;
pub mod siamese;
pub mod systems;
pub mod train;
