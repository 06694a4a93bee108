//! [`RuntimeError`]: why a role or the local cluster failed, naming the address, file,
//! process or setting at fault; the binary adds what it was doing (`anyhow` context).

use std::net::SocketAddr;
use std::path::PathBuf;

use fa_ddqn_actor::ActorError;
use fa_ddqn_experience::ExperienceError;
use fa_ddqn_learner::LearnerError;
use fa_ddqn_models::ModelError;
use fa_ddqn_replay::shm::ShmError;
use fa_ddqn_replay::{AuthError, TlsError};
use fa_ddqn_training::TrainingError;

use crate::weights::FetchError;

/// What can go wrong in a role.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// What was asked cannot be done (a system without a network, no actors, …), or a role
    /// of the local cluster failed (the message shows its log's last lines).
    #[error("{0}")]
    Refused(String),
    /// The role's Tokio runtime could not start.
    #[error("cannot start the async runtime")]
    AsyncRuntime(#[source] std::io::Error),
    /// A listening socket could not be opened.
    #[error("cannot listen {what}on {addr}")]
    Listen {
        /// What would have been served there (`"for metrics "`, or nothing).
        what: &'static str,
        /// The address.
        addr: SocketAddr,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// An address in `[distributed]` is not a gRPC endpoint.
    #[error("bad {what} address `{addr}`")]
    Address {
        /// Whose address (`learner`, `replay`).
        what: &'static str,
        /// The address as given.
        addr: String,
        /// Why.
        #[source]
        source: TlsError,
    },
    /// The weight service cannot be served with the `[tls]` files.
    #[error("cannot serve the weight service over TLS")]
    ServeTls(#[source] TlsError),
    /// The reflection service could not be built from the wire's descriptors.
    #[error("cannot build the gRPC reflection service")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// The `[auth]` tokens could not be read.
    #[error("invalid [auth] tokens")]
    Auth(#[source] AuthError),
    /// The `[tls]` files could not be read.
    #[error("invalid [tls] settings")]
    Tls(#[source] TlsError),
    /// The actor's iceoryx2 publisher could not be opened.
    #[error("cannot open the iceoryx2 publisher (is the replay serving with --shm?)")]
    Shm(#[source] ShmError),
    /// A role process of the local cluster could not be started or watched.
    #[error("cannot {action} the {role} ({})", executable.display())]
    Process {
        /// `start`, `watch` or `stop`.
        action: &'static str,
        /// The role (`learner`, `actor-0`, …).
        role: String,
        /// The binary it runs.
        executable: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The weight service answered with something other than weights.
    #[error(transparent)]
    Fetch(#[from] FetchError),
    /// The run config, the run directory, the parts built from them.
    #[error(transparent)]
    Training(#[from] TrainingError),
    /// The Q-network (loading fetched weights).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Storing or sampling experience (the replay server).
    #[error(transparent)]
    Experience(#[from] ExperienceError),
    /// The learner.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// The actor loop.
    #[error(transparent)]
    Actor(#[from] ActorError),
}

/// This crate's results.
pub type Result<T, E = RuntimeError> = std::result::Result<T, E>;
