//! The prioritized replay server of fa-ddqn: tables of transitions with proportional
//! prioritized sampling, importance weights, FIFO eviction, Reverb-style rate limiting,
//! atomic checkpoints, and the gRPC service that actors, the learner and people use.
//!
//! This crate stores the experience types of `fa-ddqn-experience` and converts them from and
//! to the wire contract (`fa-ddqn-proto`) at its edge, refusing bad settings and requests
//! with `fa-ddqn-check`'s `InvalidField`; it knows nothing of torch or the simulator and must
//! not depend on them. The learner uses [`Table`] in process for the embedded single-machine
//! mode and through gRPC in distributed mode.
//!
//! # Layout
//! - [`SumTree`]: the sum/min tree behind proportional sampling.
//! - [`RateLimiterConfig`]: Reverb's samples-per-insert limiter.
//! - [`TransitionWire`], [`SampledItemWire`]: the wire forms of the experience types,
//!   validated at the edge.
//! - [`Table`]: one prioritized table.
//! - [`LocalReplay`]: a table used in process through the experience interfaces
//!   (`TransitionSink`, `ExperienceSource`), as the embedded mode does.
//! - [`ReplayStore`], [`ReplayConfig`], [`RequestLimits`]: the server's tables, settings and
//!   the bounds on one request.
//! - [`Checkpointer`]: atomic, verified checkpoints.
//! - [`ReplayService`], [`ReplayServer`]: the gRPC service, and the server that runs it with
//!   health and reflection (a transition kept in the buffer it arrived in, and sampled
//!   batches sent from those buffers without a copy, `shared_buffers.rs`; a `SampleOnDemand`
//!   batch drawn on the task that reads its credit, `on_demand.rs`).
//! - [`Tokens`], [`AuthConfig`], [`BearerToken`]: bearer-token access to the gRPC services.
//! - [`Tls`], [`TlsConfig`], [`endpoint`], [`generate`]: TLS and mutual TLS of the gRPC
//!   services (rustls), and certificates for them.
//! - [`dial`], [`Dial`], [`UnixSocket`]: how clients reach a server, over TCP or a Unix
//!   socket on the same host, and the socket a server listens on beside its port.
//! - [`shm`]: same-host ingest over iceoryx2 shared memory.
//! - [`metrics`]: Prometheus metrics of the tables and the `GET /metrics` endpoint that
//!   every role serves.
//! - [`bench`](mod@bench): throughput figures of these paths, side by side.
//!
//! Modules are private except those that are namespaces of functions (`bench`, `metrics`,
//! `shm`); every type has one path, at the crate root.

mod auth;
pub mod bench;
mod checkpoint;
mod dial;
mod error;
mod local;
pub mod metrics;
mod on_demand;
mod rate_limiter;
mod server;
mod service;
mod shared_buffers;
pub mod shm;
mod store;
mod sum_tree;
mod table;
mod tls;
mod transition;
mod wire;

pub use auth::{
    Access, AuthConfig, AuthError, BearerToken, MAX_TOKEN_BYTES, READ_TOKEN_ENV, TOKEN_ENV, Tokens,
    client_token,
};
pub use checkpoint::{
    CheckpointStats, CheckpointSummary, Checkpointer, FORMAT_VERSION, RestoreReport,
};
pub use dial::{
    Dial, UNIX_SCHEME, UNIX_SOCKET_PATH_MAX, UnixSocket, UnixSocketError, dial, unix_address,
    unix_socket_of,
};
pub use error::{CheckpointError, ConfigError, ReplayError};
pub use local::LocalReplay;
pub use rate_limiter::{LimiterCounters, RateLimiterConfig};
pub use server::{ReplayServer, ServeError};
pub use service::ReplayService;
pub use store::{ReplayConfig, ReplayStore, RequestLimits};
pub use sum_tree::SumTree;
pub use table::{ItemOrder, Table, TableConfig, TableInfo, TableSnapshot, UpdateReport, WaitStats};
pub use tls::{
    CA_FILE, CERT_FILE, DEFAULT_NAMES, Generated, KEY_FILE, ServerBuilder, TLS_DIR_ENV, Tls,
    TlsConfig, TlsError, endpoint, generate, rewrite_oversize_status, server_builder, tls_mode,
};
pub use transition::TransitionWire;
pub use wire::SampledItemWire;
