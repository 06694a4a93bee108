//! The FA-DDQN learner: the Double-DQN update with the occupancy-masked target (eq. 4–5),
//! importance-weighted per-pixel Huber loss, new priorities, the target network, and
//! optimisers whose state checkpoints restore exactly, with their learning-rate schedule.
//!
//! This crate owns learning. It uses the networks of `fa-ddqn-models`, the experience
//! vocabulary of `fa-ddqn-experience` (sampled items) and the checks of `fa-ddqn-check` (its
//! config); it must not depend on the simulator, on perception, on the replay server or on a
//! transport (no gRPC, async runtime or shared memory at the Cargo level): the training loop
//! hands it batches however they were sampled.

mod dqn;
mod error;
mod learner;
mod optimiser;
mod schedule;
mod updates;

pub use dqn::{TargetRule, TargetUpdate, gather_cells, masked_loss};
pub use error::LearnerError;
pub use learner::{LearnStep, Learner, LearnerConfig};
pub use optimiser::{Optimiser, OptimiserConfig};
pub use schedule::LrSchedule;
pub use updates::{Pace, Update, catch_up};
