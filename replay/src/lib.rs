//! The prioritized replay server of fa-ddqn: tables of transitions with proportional
//! prioritized sampling, importance weights, FIFO eviction, Reverb-style rate limiting,
//! atomic checkpoints, and the gRPC service that actors, the learner and people use.
//!
//! This crate stores the experience types of `fa-ddqn-experience` and converts them from and
//! to the wire contract (`fa-ddqn-proto`) at its edge; it knows nothing of torch or the
//! simulator and must not depend on them. The learner uses [`Table`] in
//! process for the embedded single-machine mode and through gRPC in distributed mode.
//!
//! # Layout
//! - [`sum_tree`]: the sum/min tree behind proportional sampling.
//! - [`rate_limiter`]: Reverb's samples-per-insert limiter.
//! - [`transition`]: the wire form of transitions ([`TransitionWire`]), validated at the edge.
//! - [`table`]: one prioritized table ([`Table`]).
//! - [`LocalReplay`]: a table used in process through the experience interfaces
//!   (`TransitionSink`, `ExperienceSource`), as the embedded mode does.
//! - [`store`]: the server's tables and settings ([`ReplayConfig`]).
//! - [`checkpoint`]: atomic, verified checkpoints.
//! - [`service`], [`server`]: the gRPC service with health and reflection.
//! - [`shm`]: same-host ingest over iceoryx2 shared memory.
//! - [`metrics`]: Prometheus metrics of the tables and the `GET /metrics` endpoint that
//!   every role serves.
//! - [`bench`](mod@bench): throughput figures of these paths, side by side.

pub mod bench;
pub mod checkpoint;
mod error;
mod local;
pub mod metrics;
pub mod rate_limiter;
pub mod server;
pub mod service;
pub mod shm;
pub mod store;
pub mod sum_tree;
pub mod table;
pub mod transition;
mod wire;

pub use checkpoint::{CheckpointSummary, Checkpointer, RestoreReport};
pub use error::{CheckpointError, ConfigError, ReplayError};
pub use local::LocalReplay;
pub use rate_limiter::RateLimiterConfig;
pub use server::{ReplayServerHandle, ServeError};
pub use store::{ReplayConfig, ReplayStore, RequestLimits};
pub use table::{ItemOrder, Table, TableConfig, TableInfo, UpdateReport};
pub use transition::TransitionWire;
pub use wire::SampledItemWire;
