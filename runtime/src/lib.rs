//! The distributed runtime of fa-ddqn: many actor processes push transitions to the replay
//! server, the learner samples from it, sends priorities back and broadcasts weights
//! (Ape-X's shape), and `train --actors N` runs them all as processes on one machine.
//!
//! - [`Credentials`]: a role's bearer tokens and TLS settings.
//! - [`RemoteReplay`]: the replay server over gRPC behind the experience crate's interfaces.
//! - [`WeightsService`], [`WeightsFetcher`]: the learner's `Weights` service and the
//!   actors' fetcher.
//! - [`run_learner`], [`run_actor`]: the two roles, wiring around the one learner loop
//!   (`fa_ddqn_learner::catch_up`) and the one actor loop (`fa_ddqn_actor::run_actor_loop`).
//! - The learner's and actors' Prometheus metrics, served by the endpoint that every role
//!   shares (`fa_ddqn_replay::metrics::serve`).
//! - [`run_cluster`]: the local multi-process cluster.
//! - [`bench`](mod@bench): embedded vs. cluster throughput.
//! - [`RuntimeError`]: every failure of a role, naming the address, file or process at fault.
//!
//! It sits on `fa-ddqn-training` (the run config, the parts, the run directory) and the
//! replay crate's gRPC service; only the binary depends on it.

mod actor;
pub mod bench;
mod cluster;
mod credentials;
mod error;
mod learner;
mod metrics;
mod remote;
mod weights;

pub use actor::{ActorSettings, ActorSummary, actor_seed, run_actor};
pub use cluster::{ClusterSettings, ClusterSummary, run_cluster};
pub use credentials::Credentials;
pub use error::{Result, RuntimeError};
pub use learner::{LearnerSettings, LearnerState, LearnerSummary, Resume, run_learner};
pub use remote::{RemoteReplay, RemoteStats};
pub use weights::{
    DEFAULT_CHUNK_BYTES, FetchError, FetchedWeights, MAX_WEIGHTS_BYTES, PublishedWeights,
    WeightBoard, WeightsFetcher, WeightsId, WeightsService,
};
