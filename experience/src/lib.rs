//! The experience vocabulary of fa-ddqn: what an actor records and a learner learns from.
//! A [`Transition`] of two [`Observation`]s (the compact stored form of the RGB-D-S-F
//! heightmap), a [`GridAction`], the [`TransitionShape`] a replay table accepts, a
//! [`SampledItem`] with its [`ItemInfo`] and importance weight, and the two interfaces
//! experience moves through: an actor stores into a [`TransitionSink`], a learner samples an
//! [`ExperienceSource`], and either fails with an [`ExperienceError`] that names no
//! transport. Bad experience data (a buffer of the wrong length) is refused with
//! `fa_ddqn_check::InvalidField`, the workspace's one error that names a field.
//!
//! This crate sits at the bottom with the simulator and the wire contract: the networks,
//! the actor, the learner and the replay server all speak it. It must not depend on torch,
//! on gRPC or an async runtime, on shared memory or on the simulator (its dependencies are
//! `fa-ddqn-check`, `bytes`, `half`, `serde` and `thiserror`); the conversions to and from
//! the wire types live in the replay crate, at the edge where requests arrive.

mod sampled;
mod store;
mod transition;

pub use sampled::{ItemInfo, SampledItem};
pub use store::{BoxError, ExperienceError, ExperienceSource, TransitionSink, max_or_one};
pub use transition::{GridAction, Observation, Transition, TransitionShape};
