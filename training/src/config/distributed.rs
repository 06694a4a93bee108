//! The `[distributed]` section: addresses, publication and polling periods, reconnection.

use std::net::SocketAddr;
use std::ops::RangeInclusive;
use std::time::Duration;

use fa_ddqn_check::{InvalidField, at_least, at_most, in_range, non_negative, positive, require};
use serde::{Deserialize, Serialize};

/// Chunk sizes the learner's weight service serves (`FetchRequest.chunk_bytes`; each chunk is
/// one message the server encodes) and `distributed.weight_chunk_bytes` may ask for.
pub const WEIGHT_CHUNK_BYTES: RangeInclusive<u32> = 1024..=16 << 20;

/// How an actor's transitions reach the replay server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// The replay's gRPC `Insert` stream (any host).
    Grpc,
    /// iceoryx2 shared memory (same host; the server runs with `shm_ingest`).
    Shm,
}

/// Ape-X's per-actor exploration: actor `i` of `N` acts with the constant
/// `ε_i = base^(1 + alpha · i / (N − 1))` instead of the decaying schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ApexEpsilon {
    /// ε of actor 0 (Ape-X: 0.4).
    pub base: f64,
    /// Spread exponent (Ape-X: 7).
    pub alpha: f64,
    /// Actors in the cluster (`train --actors N` fills it in).
    pub actors: u32,
}

impl ApexEpsilon {
    /// ε of actor `id`.
    pub fn for_actor(&self, id: u32) -> f64 {
        let spread = if self.actors > 1 {
            f64::from(id.min(self.actors - 1)) / f64::from(self.actors - 1)
        } else {
            0.0
        };
        self.base.powf(1.0 + self.alpha * spread)
    }
}

/// The `[distributed]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistributedConfig {
    /// The replay server, as actors and the learner dial it: `http://HOST:PORT` (`https://`
    /// with TLS) or `unix:PATH`, the socket of a server on this host (`replay serve
    /// --unix-socket PATH`).
    pub replay: String,
    /// The learner's weight service, as actors dial it.
    pub learner: String,
    /// Where the learner serves its weight service and health.
    pub learner_listen: SocketAddr,
    /// How actors push transitions.
    pub transport: Transport,
    /// The learner publishes its weights every this many updates.
    pub publish_every: u64,
    /// Actors ask for newer weights every this many env steps.
    pub weight_poll_every: u64,
    /// Lockstep: before each step an actor waits for the weights that have learned from
    /// every transition stored so far (the learner publishes after every update, samples
    /// each batch after the last one's priorities are in, and actors read the replay's
    /// maximum priority at every insert). With one actor a cluster run then takes the
    /// embedded loop's steps and updates, one for one, at about its speed; without it the
    /// actor runs ahead and acts on weights up to `publish_every` updates old, as in Ape-X.
    pub lockstep: bool,
    /// Largest weight chunk in bytes.
    pub weight_chunk_bytes: u32,
    /// How long one `Sample` call waits for the replay's rate limiter.
    pub sample_timeout_ms: u64,
    /// Batches a free-running learner keeps granted on its sample stream while it learns
    /// on the current one: 1 (the default) draws the next batch one update early, before
    /// the current batch's priority updates are in; `n` draws batch `t + n` before the
    /// updates of `t … t + n − 1`, and keeps `n` batches on their way (Reverb's samples in
    /// flight). At most `replay.limits.max_sample_in_flight`. Lockstep prefetches nothing.
    pub prefetch_batches: u32,
    /// First wait before reconnecting to a peer that went away; doubled per failure.
    pub reconnect_initial_ms: u64,
    /// Longest wait between reconnection attempts.
    pub reconnect_max_ms: u64,
    /// Give up on a peer that has been unreachable this long (0: never).
    pub reconnect_give_up_s: u64,
    /// Ape-X's constant per-actor ε (unset: every actor follows `train.epsilon` at the
    /// cluster's step count).
    pub apex_epsilon: Option<ApexEpsilon>,
    /// A local cluster (`train --actors N`, every role on this host) serves its replay on a
    /// Unix socket in the run directory as well (`<run_dir>/replay.sock`) and has its
    /// learner and actors dial that; false, with TLS, with the shared-memory transport or
    /// where the path is too long for a socket, they dial its loopback TCP port. Timing
    /// only: the bytes are the same.
    pub cluster_unix_socket: bool,
}

impl Default for DistributedConfig {
    fn default() -> Self {
        Self {
            replay: "http://127.0.0.1:50051".into(),
            learner: "http://127.0.0.1:50061".into(),
            learner_listen: SocketAddr::from(([127, 0, 0, 1], 50061)),
            transport: Transport::Grpc,
            publish_every: 10,
            weight_poll_every: 10,
            lockstep: false,
            weight_chunk_bytes: 1 << 20,
            sample_timeout_ms: 2000,
            prefetch_batches: 1,
            reconnect_initial_ms: 100,
            reconnect_max_ms: 5000,
            reconnect_give_up_s: 120,
            apex_epsilon: None,
            cluster_unix_socket: true,
        }
    }
}

impl DistributedConfig {
    /// Checks ranges, naming the field by its key (`distributed.publish_every`).
    pub fn validate(&self) -> Result<(), InvalidField> {
        at_least("distributed.publish_every", self.publish_every, 1)?;
        at_least("distributed.weight_poll_every", self.weight_poll_every, 1)?;
        at_least("distributed.prefetch_batches", self.prefetch_batches, 1)?;
        at_least(
            "distributed.reconnect_initial_ms",
            self.reconnect_initial_ms,
            1,
        )?;
        require(
            self.reconnect_max_ms >= self.reconnect_initial_ms,
            "distributed.reconnect_max_ms",
            format!(
                "must be at least distributed.reconnect_initial_ms ({}), got {}",
                self.reconnect_initial_ms, self.reconnect_max_ms
            ),
        )?;
        in_range(
            "distributed.weight_chunk_bytes",
            self.weight_chunk_bytes,
            *WEIGHT_CHUNK_BYTES.start(),
            *WEIGHT_CHUNK_BYTES.end(),
        )?;
        if let Some(e) = &self.apex_epsilon {
            positive("distributed.apex_epsilon.base", e.base)?;
            at_most("distributed.apex_epsilon.base", e.base, 1.0)?;
            non_negative("distributed.apex_epsilon.alpha", e.alpha)?;
            at_least("distributed.apex_epsilon.actors", e.actors, 1)?;
        }
        let url = |addr: &str| addr.starts_with("http://") || addr.starts_with("https://");
        match fa_ddqn_replay::unix_socket_of(&self.replay) {
            Some(path) => {
                require(
                    !path.as_os_str().is_empty(),
                    "distributed.replay",
                    format!(
                        "names no socket: `{}` needs its path, as in unix:/run/fa-ddqn/replay.sock",
                        self.replay
                    ),
                )?;
                require(
                    self.transport == Transport::Grpc,
                    "distributed.replay",
                    format!(
                        "the shared-memory transport names its service after the replay's TCP \
                         port, and `{}` has none: dial the replay at http://HOST:PORT with \
                         `transport = \"shm\"`",
                        self.replay
                    ),
                )?;
            }
            None => require(
                url(&self.replay),
                "distributed.replay",
                format!(
                    "must be a URL such as http://127.0.0.1:50051 or a socket as unix:PATH, got `{}`",
                    self.replay
                ),
            )?,
        }
        require(
            url(&self.learner),
            "distributed.learner",
            if fa_ddqn_replay::unix_socket_of(&self.learner).is_some() {
                format!(
                    "the learner's weight service listens on TCP only \
                     (distributed.learner_listen): dial it as http://HOST:PORT, got `{}`",
                    self.learner
                )
            } else {
                format!(
                    "must be a URL such as http://127.0.0.1:50061, got `{}`",
                    self.learner
                )
            },
        )?;
        Ok(())
    }

    /// The reconnection schedule.
    pub fn backoff(&self) -> Backoff {
        Backoff {
            initial: Duration::from_millis(self.reconnect_initial_ms),
            max: Duration::from_millis(self.reconnect_max_ms),
            give_up: (self.reconnect_give_up_s > 0)
                .then(|| Duration::from_secs(self.reconnect_give_up_s)),
        }
    }
}

/// Exponential backoff between reconnection attempts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backoff {
    /// First wait.
    pub initial: Duration,
    /// Longest wait.
    pub max: Duration,
    /// Total time after which to give up (`None`: never).
    pub give_up: Option<Duration>,
}

impl Backoff {
    /// The wait before attempt `attempt` (0-based): `initial · 2^attempt`, at most `max`.
    pub fn delay(&self, attempt: u32) -> Duration {
        self.initial
            .saturating_mul(1u32.checked_shl(attempt.min(31)).unwrap_or(u32::MAX))
            .min(self.max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_its_cap() {
        let b = DistributedConfig::default().backoff();
        assert_eq!(b.delay(0), Duration::from_millis(100));
        assert_eq!(b.delay(1), Duration::from_millis(200));
        assert_eq!(b.delay(5), Duration::from_millis(3200));
        assert_eq!(b.delay(6), Duration::from_millis(5000));
        assert_eq!(b.delay(40), Duration::from_millis(5000));
    }

    #[test]
    fn apex_epsilons_spread_from_base_to_base_to_the_one_plus_alpha() {
        let e = ApexEpsilon {
            base: 0.4,
            alpha: 7.0,
            actors: 8,
        };
        assert!((e.for_actor(0) - 0.4).abs() < 1e-12);
        assert!((e.for_actor(7) - 0.4f64.powi(8)).abs() < 1e-12);
        assert!(e.for_actor(3) < e.for_actor(2));
        let single = ApexEpsilon { actors: 1, ..e };
        assert!((single.for_actor(0) - 0.4).abs() < 1e-12);
    }

    #[test]
    fn bad_values_name_their_field() {
        let mut c = DistributedConfig {
            publish_every: 0,
            ..DistributedConfig::default()
        };
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`distributed.publish_every`: must be at least 1, got 0"
        );
        c.publish_every = 1;
        c.replay = "127.0.0.1:50051".into();
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`distributed.replay`: must be a URL such as http://127.0.0.1:50051 or a socket as \
             unix:PATH, got `127.0.0.1:50051`"
        );
        c.replay = "unix:/run/fa-ddqn/replay.sock".into();
        c.validate().unwrap();
        c.replay = "unix:".into();
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("needs its path"),
            "{:?}",
            c.validate()
        );
        c.replay = "unix:/run/fa-ddqn/replay.sock".into();
        c.transport = Transport::Shm;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("shared-memory transport names its service after the replay's TCP port"),
            "{:?}",
            c.validate()
        );
        c.transport = Transport::Grpc;
        c.learner = "unix:/run/fa-ddqn/learner.sock".into();
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`distributed.learner`: the learner's weight service listens on TCP only \
             (distributed.learner_listen): dial it as http://HOST:PORT, got \
             `unix:/run/fa-ddqn/learner.sock`"
        );
        c.learner = DistributedConfig::default().learner;
        c.replay = DistributedConfig::default().replay;
        c.reconnect_max_ms = 50;
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`distributed.reconnect_max_ms`: must be at least distributed.reconnect_initial_ms \
             (100), got 50"
        );
        c.reconnect_max_ms = 5000;
        c.apex_epsilon = Some(ApexEpsilon {
            base: 0.4,
            alpha: f64::NAN,
            actors: 2,
        });
        assert_eq!(
            c.validate().unwrap_err().field,
            "distributed.apex_epsilon.alpha"
        );
    }
}
