//! A training run of fa-ddqn, whatever runs it: the run config file and its sections
//! ([`config`], the `[distributed]` section included), the systems of Table I as presets
//! over it ([`systems`]), the actor's and learner's parts built from it ([`parts`]), the run
//! directory's checkpoints, metrics and restore ([`run_dir`]), the Siamese net's training
//! ([`siamese`]), the embedded training loop ([`train`]) and the learning curves and
//! TensorBoard files every run writes ([`curves`]). Its errors are one type,
//! [`TrainingError`], that names the file or key at fault; the binary adds its context.
//!
//! It sits above the domain crates (sim, perception, models, actor, learner, replay's local
//! table, and `fa-ddqn-check`, whose checks its config sections use) and below the distributed runtime (`fa-ddqn-runtime`) and the binary; it must not
//! depend on either, nor on gRPC or an async runtime of its own (`cargo tree -p
//! fa-ddqn-training -e normal` names tonic only through `fa-ddqn-replay`).

pub mod config;
pub mod curves;
mod error;
pub mod images;
pub mod parts;
pub mod run_dir;
pub mod siamese;
pub mod systems;
pub mod train;

pub use error::{IoContext, Result, TrainingError, report};
