//! Prometheus metrics of the learner and actor roles: `prometheus-client` counters and
//! gauges in one registry per role, labelled `role` (and `actor`), served at `GET /metrics`
//! with `--metrics-listen ADDR` by the endpoint that every role shares
//! ([`fa_ddqn_replay::metrics::serve`]; the replay server exports its tables' own).

use std::borrow::Cow;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::{Registry, Unit};
use tokio::runtime::Runtime;
use tokio::sync::oneshot;

use crate::error::{Result, RuntimeError};

/// A count that only grows (exposed as `<name>_total`).
pub type Count = Counter<u64>;
/// Seconds spent, summed (exposed as `<name>_seconds_total`).
pub type Seconds = Counter<f64, AtomicU64>;
/// A whole number that may go down.
pub type Level = Gauge<u64, AtomicU64>;
/// A real number that may go down.
pub type Reading = Gauge<f64, AtomicU64>;

/// Raises `counter` to `total`, a running total kept elsewhere (it never goes down).
pub fn count_to(counter: &Count, total: u64) {
    let now = counter.get();
    if total > now {
        counter.inc_by(total - now);
    }
}

/// A registry whose every sample carries `labels`.
fn labelled(labels: &[(&'static str, String)]) -> Registry {
    Registry::with_labels(
        labels
            .iter()
            .map(|(k, v)| (Cow::Borrowed(*k), Cow::Owned(v.clone()))),
    )
}

/// The learner's metrics (label `role="learner"`).
#[derive(Debug)]
pub struct LearnerMetrics {
    /// Updates done.
    pub updates: Count,
    /// Loss of the last update.
    pub loss: Reading,
    /// Mean Q(s, a) of the last batch.
    pub mean_q: Reading,
    /// The newest weight version published.
    pub weight_version: Level,
    /// Seconds spent in `Sample` calls.
    pub sample_seconds: Seconds,
    /// Seconds spent learning.
    pub learn_seconds: Seconds,
    /// Seconds spent waiting for inserts (the pace of `train.updates_per_step`).
    pub wait_seconds: Seconds,
    /// Items in the replay at the last look.
    pub replay_items: Level,
    /// Reconnections to the replay server.
    pub replay_reconnects: Count,
    registry: Arc<Registry>,
}

impl Default for LearnerMetrics {
    fn default() -> Self {
        let (updates, replay_reconnects) = (Count::default(), Count::default());
        let (loss, mean_q) = (Reading::default(), Reading::default());
        let (weight_version, replay_items) = (Level::default(), Level::default());
        let (sample_seconds, learn_seconds, wait_seconds): (Seconds, Seconds, Seconds) =
            Default::default();
        let mut r = labelled(&[("role", "learner".to_owned())]);
        r.register(
            "fa_ddqn_learner_updates",
            "Double-DQN updates done",
            updates.clone(),
        );
        r.register(
            "fa_ddqn_learner_loss",
            "Loss of the last update",
            loss.clone(),
        );
        r.register(
            "fa_ddqn_learner_mean_q",
            "Mean Q(s,a) of the last batch",
            mean_q.clone(),
        );
        r.register(
            "fa_ddqn_learner_weight_version",
            "Newest weight version published",
            weight_version.clone(),
        );
        r.register_with_unit(
            "fa_ddqn_learner_sample",
            "Time in replay Sample calls (divide by updates for the mean latency)",
            Unit::Seconds,
            sample_seconds.clone(),
        );
        r.register_with_unit(
            "fa_ddqn_learner_learn",
            "Time in learning steps",
            Unit::Seconds,
            learn_seconds.clone(),
        );
        r.register_with_unit(
            "fa_ddqn_learner_wait",
            "Time waiting for actors' inserts",
            Unit::Seconds,
            wait_seconds.clone(),
        );
        r.register(
            "fa_ddqn_learner_replay_items",
            "Items in the replay at the last look",
            replay_items.clone(),
        );
        r.register(
            "fa_ddqn_learner_replay_reconnects",
            "Reconnections to the replay server",
            replay_reconnects.clone(),
        );
        Self {
            updates,
            loss,
            mean_q,
            weight_version,
            sample_seconds,
            learn_seconds,
            wait_seconds,
            replay_items,
            replay_reconnects,
            registry: Arc::new(r),
        }
    }
}

impl LearnerMetrics {
    /// The registry the endpoint serves.
    pub fn registry(&self) -> Arc<Registry> {
        Arc::clone(&self.registry)
    }
}

/// An actor's metrics (labels `role="actor"` and `actor=<name>`).
#[derive(Debug)]
pub struct ActorMetrics {
    /// Env steps taken.
    pub steps: Count,
    /// Episodes finished.
    pub episodes: Count,
    /// Of which ended in a grasp.
    pub grasps: Count,
    /// The weight version acted with.
    pub weight_version: Level,
    /// Steps since the weights last changed.
    pub weight_staleness_steps: Level,
    /// Seconds spent pushing transitions.
    pub insert_seconds: Seconds,
    /// Reconnections to the replay server.
    pub replay_reconnects: Count,
    /// Transitions sent again after a reconnection.
    pub resent: Count,
    registry: Arc<Registry>,
}

impl ActorMetrics {
    /// The metrics of the actor called `actor`.
    pub fn new(actor: &str) -> Self {
        let (steps, episodes, grasps): (Count, Count, Count) = Default::default();
        let (replay_reconnects, resent): (Count, Count) = Default::default();
        let (weight_version, weight_staleness_steps): (Level, Level) = Default::default();
        let insert_seconds = Seconds::default();
        let mut r = labelled(&[("role", "actor".to_owned()), ("actor", actor.to_owned())]);
        r.register("fa_ddqn_actor_steps", "Env steps taken", steps.clone());
        r.register(
            "fa_ddqn_actor_episodes",
            "Episodes finished",
            episodes.clone(),
        );
        r.register(
            "fa_ddqn_actor_grasps",
            "Episodes ended in a grasp (success rate: grasps / episodes)",
            grasps.clone(),
        );
        r.register(
            "fa_ddqn_actor_weight_version",
            "Weight version acted with",
            weight_version.clone(),
        );
        r.register(
            "fa_ddqn_actor_weight_staleness_steps",
            "Steps since the weights last changed",
            weight_staleness_steps.clone(),
        );
        r.register_with_unit(
            "fa_ddqn_actor_insert",
            "Time pushing transitions",
            Unit::Seconds,
            insert_seconds.clone(),
        );
        r.register(
            "fa_ddqn_actor_replay_reconnects",
            "Reconnections to the replay server",
            replay_reconnects.clone(),
        );
        r.register(
            "fa_ddqn_actor_resent",
            "Transitions sent again after a reconnection",
            resent.clone(),
        );
        Self {
            steps,
            episodes,
            grasps,
            weight_version,
            weight_staleness_steps,
            insert_seconds,
            replay_reconnects,
            resent,
            registry: Arc::new(r),
        }
    }

    /// The registry the endpoint serves.
    pub fn registry(&self) -> Arc<Registry> {
        Arc::clone(&self.registry)
    }
}

/// A running metrics endpoint; dropping it stops it.
pub struct MetricsEndpoint {
    #[cfg(test)]
    addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
}

#[cfg(test)]
impl MetricsEndpoint {
    fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for MetricsEndpoint {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

/// Serves `registry` at `http://addr/metrics` on `runtime` when `addr` is given.
pub fn serve(
    runtime: &Runtime,
    addr: Option<SocketAddr>,
    registry: Arc<Registry>,
) -> Result<Option<MetricsEndpoint>> {
    let Some(addr) = addr else {
        return Ok(None);
    };
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind(addr))
        .and_then(|listener| Ok((listener.local_addr()?, listener)))
        .map_err(|source| RuntimeError::Listen {
            what: "for metrics ",
            addr,
            source,
        })?;
    let (addr, listener) = listener;
    let (stop, stopped) = oneshot::channel::<()>();
    runtime.spawn(fa_ddqn_replay::metrics::serve(listener, registry, async {
        let _ = stopped.await;
    }));
    tracing::info!(%addr, "metrics at http://{addr}/metrics");
    Ok(Some(MetricsEndpoint {
        #[cfg(test)]
        addr,
        stop: Some(stop),
    }))
}

#[cfg(test)]
mod tests {
    use std::io::{Read, Write};
    use std::time::{Duration, Instant};

    use super::*;

    fn get(addr: SocketAddr, path: &str) -> String {
        let mut stream = std::net::TcpStream::connect(addr).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        write!(stream, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut response = String::new();
        stream.read_to_string(&mut response).unwrap();
        response
    }

    fn local() -> Option<SocketAddr> {
        Some("127.0.0.1:0".parse().unwrap())
    }

    #[test]
    fn the_actor_endpoint_serves_its_counters_and_gauges() {
        let runtime = Runtime::new().unwrap();
        let m = ActorMetrics::new("actor-3");
        let endpoint = serve(&runtime, local(), m.registry()).unwrap().unwrap();
        count_to(&m.steps, 2);
        count_to(&m.steps, 3);
        count_to(&m.steps, 1);
        m.weight_version.set(7);
        m.weight_staleness_steps.inc();
        m.insert_seconds.inc_by(0.25);
        m.insert_seconds.inc_by(0.25);
        let response = get(endpoint.addr(), "/metrics");
        assert!(response.starts_with("HTTP/1.1 200 OK"), "{response}");
        assert!(
            response.contains(fa_ddqn_replay::metrics::OPENMETRICS_CONTENT_TYPE),
            "{response}"
        );
        for line in [
            "# TYPE fa_ddqn_actor_steps counter\n",
            "fa_ddqn_actor_steps_total{role=\"actor\",actor=\"actor-3\"} 3\n",
            "fa_ddqn_actor_episodes_total{role=\"actor\",actor=\"actor-3\"} 0\n",
            "# TYPE fa_ddqn_actor_weight_version gauge\n",
            "fa_ddqn_actor_weight_version{role=\"actor\",actor=\"actor-3\"} 7\n",
            "fa_ddqn_actor_weight_staleness_steps{role=\"actor\",actor=\"actor-3\"} 1\n",
            "fa_ddqn_actor_insert_seconds_total{role=\"actor\",actor=\"actor-3\"} 0.5\n",
            "fa_ddqn_actor_resent_total{role=\"actor\",actor=\"actor-3\"} 0\n",
        ] {
            assert!(response.contains(line), "{line} missing from\n{response}");
        }
        // Dropping the endpoint stops it.
        let addr = endpoint.addr();
        drop(endpoint);
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(addr).is_ok() {
            assert!(Instant::now() < deadline, "still serving after the drop");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn the_learner_endpoint_serves_its_metrics_and_404_elsewhere() {
        let runtime = Runtime::new().unwrap();
        let m = LearnerMetrics::default();
        let endpoint = serve(&runtime, local(), m.registry()).unwrap().unwrap();
        count_to(&m.updates, 5);
        m.loss.set(0.125);
        m.sample_seconds.inc_by(1.5);
        let response = get(endpoint.addr(), "/metrics");
        for line in [
            "fa_ddqn_learner_updates_total{role=\"learner\"} 5\n",
            "fa_ddqn_learner_loss{role=\"learner\"} 0.125\n",
            "# HELP fa_ddqn_learner_mean_q Mean Q(s,a) of the last batch.\n",
            "# UNIT fa_ddqn_learner_sample_seconds seconds\n",
            "fa_ddqn_learner_sample_seconds_total{role=\"learner\"} 1.5\n",
            "fa_ddqn_learner_wait_seconds_total{role=\"learner\"} 0.0\n",
            "fa_ddqn_learner_replay_reconnects_total{role=\"learner\"} 0\n",
        ] {
            assert!(response.contains(line), "{line} missing from\n{response}");
        }
        let response = get(endpoint.addr(), "/");
        assert!(response.starts_with("HTTP/1.1 404 Not Found"), "{response}");
        assert!(serve(&runtime, None, m.registry()).unwrap().is_none());
    }
}
