//! The `fa-ddqn` binary's own library: what only its commands need — Table I's evaluation
//! protocol ([`evaluation`]), which checkpoint becomes a run's policy ([`selection`]), the supervised ceiling check ([`ceiling`]), Q-map sheets
//! ([`qmap`]), the policy service of `serve-policy` ([`policy_service`]), the network-time benchmark ([`bench`](mod@bench)) and scene arguments ([`scenes`]). A
//! training run (config, systems, embedded loop) is `fa-ddqn-training`'s, the distributed
//! roles are `fa-ddqn-runtime`'s; the interfaces that connect actor, replay and learner are
//! `fa-ddqn-experience`'s. The `fa-ddqn` binary parses flags and calls into them.
//!
//! It sits at the top of the workspace: it may use every crate below it, and nothing
//! depends on it.

pub mod bench;
pub mod ceiling;
pub mod evaluation;
pub mod policy_service;
pub mod qmap;
pub mod scenes;
pub mod selection;
