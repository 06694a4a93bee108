//! The `[distributed]` section: addresses, publication and polling periods, reconnection.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Result, ensure};
use serde::{Deserialize, Serialize};

/// How an actor's transitions reach the replay server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// The replay's gRPC `Insert` stream (any host).
    Grpc,
    /// iceoryx2 shared memory (same host; the server runs with `shm_ingest`).
    Shm,
}

/// The `[distributed]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistributedConfig {
    /// The replay server, as actors and the learner dial it.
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
    /// Largest weight chunk in bytes.
    pub weight_chunk_bytes: u32,
    /// How long one `Sample` call waits for the replay's rate limiter.
    pub sample_timeout_ms: u64,
    /// First wait before reconnecting to a peer that went away; doubled per failure.
    pub reconnect_initial_ms: u64,
    /// Longest wait between reconnection attempts.
    pub reconnect_max_ms: u64,
    /// Give up on a peer that has been unreachable this long (0: never).
    pub reconnect_give_up_s: u64,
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
            weight_chunk_bytes: 1 << 20,
            sample_timeout_ms: 2000,
            reconnect_initial_ms: 100,
            reconnect_max_ms: 5000,
            reconnect_give_up_s: 120,
        }
    }
}

impl DistributedConfig {
    /// Checks ranges, naming the field.
    pub fn validate(&self) -> Result<()> {
        for (field, value) in [
            ("distributed.publish_every", self.publish_every),
            ("distributed.weight_poll_every", self.weight_poll_every),
            (
                "distributed.reconnect_initial_ms",
                self.reconnect_initial_ms,
            ),
        ] {
            ensure!(value >= 1, "{field} must be at least 1");
        }
        ensure!(
            self.reconnect_max_ms >= self.reconnect_initial_ms,
            "distributed.reconnect_max_ms ({}) must be at least reconnect_initial_ms ({})",
            self.reconnect_max_ms,
            self.reconnect_initial_ms
        );
        ensure!(
            self.weight_chunk_bytes >= 1024,
            "distributed.weight_chunk_bytes must be at least 1024, got {}",
            self.weight_chunk_bytes
        );
        for (field, addr) in [
            ("distributed.replay", &self.replay),
            ("distributed.learner", &self.learner),
        ] {
            ensure!(
                addr.starts_with("http://") || addr.starts_with("https://"),
                "{field} must be a URL such as http://127.0.0.1:50051, got `{addr}`"
            );
        }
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
    fn bad_values_name_their_field() {
        let mut c = DistributedConfig {
            publish_every: 0,
            ..DistributedConfig::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("publish_every")
        );
        c.publish_every = 1;
        c.replay = "127.0.0.1:50051".into();
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("distributed.replay")
        );
    }
}
