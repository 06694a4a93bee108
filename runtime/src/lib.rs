//! The distributed roles: many actor processes push transitions to the replay server, the
//! learner samples from it, sends priorities back and broadcasts weights (Ape-X's shape),
//! and `train --actors N` runs them all as processes on one machine.
//!
//! - [`config`]: the `[distributed]` section (addresses, periods, reconnection backoff).
//! - [`remote`]: the replay server over gRPC behind the embedded mode's interfaces.
//! - [`weights`]: the learner's `Weights` service and the actors' fetcher.
//! - [`learner`], [`actor`]: the two roles' loops.
//! - [`metrics`]: the learner's and actors' Prometheus metrics, served by the endpoint
//!   that every role shares (`fa_ddqn_replay::metrics::serve`).
//! - [`cluster`]: the local multi-process cluster.
//! - [`bench`](mod@bench): embedded vs. cluster throughput.

pub mod actor;
pub mod bench;
pub mod cluster;
pub mod config;
pub mod learner;
pub mod metrics;
pub mod remote;
pub mod weights;
