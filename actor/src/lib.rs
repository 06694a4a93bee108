//! The actor side of FA-DDQN: runs simulator episodes through perception (segmentation,
//! Λ_F, the Siamese S channel), chooses Shovel-and-Grasp actions ε-greedily from the
//! Q-network (or at random, for the baseline), computes the reward of eq. 8 and produces
//! replay transitions; and the Table I evaluation protocol.
//!
//! This crate owns acting, on the simulator, perception, the networks, the experience types
//! and the checks of `fa-ddqn-check` (its reward config). It must not depend on gRPC,
//! shared memory or the learner: transports and the training loop sit above it and move its
//! [`StepRecord`]s.

mod acting;
mod error;
pub mod eval;
mod perceiver;
mod policy;
mod priority;
mod rollout;
mod schedule;
pub mod siamese_data;

pub use acting::{Acting, ActingRules, ActingSummary, ActorDriver, Stepped, run_actor_loop};
pub use error::ActorError;
pub use perceiver::{Perceived, Perceiver, majority_object};
pub use policy::{Choice, Exploration, GreedyTies, Policy};
pub use priority::InitialPriority;
pub use rollout::{
    AvoidRepeats, Belief, DEFAULT_GAMMA, NO_EFFECT_HEIGHT_M, RepeatMemory, RewardCause,
    RewardConfig, RewardInputs, Rollout, SceneSource, Shaping, StepLimit, StepRecord, StepValues,
    acted_on_name,
};
pub use schedule::{CurriculumConfig, EpsilonConfig};
