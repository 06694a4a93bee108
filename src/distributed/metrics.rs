//! Prometheus metrics of the learner and actor roles, served at `GET /metrics` with
//! `--metrics-listen ADDR` (the replay server exports its own).

use std::fmt::Write as _;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result};
use tokio::runtime::Runtime;
use tokio::sync::oneshot;

/// A float value updated from one thread and read by the endpoint.
#[derive(Debug, Default)]
pub struct Value(AtomicU64);

impl Value {
    /// Sets it.
    pub fn set(&self, v: f64) {
        self.0.store(v.to_bits(), Ordering::Relaxed);
    }

    /// Adds to it.
    pub fn add(&self, v: f64) {
        self.set(self.get() + v);
    }

    /// Its value.
    pub fn get(&self) -> f64 {
        f64::from_bits(self.0.load(Ordering::Relaxed))
    }
}

/// One metric: name, Prometheus type, help, value.
type Family<'a> = (&'a str, &'a str, &'a str, &'a Value);

fn render(families: &[Family<'_>], labels: &str) -> String {
    let mut out = String::new();
    for (name, kind, help, value) in families {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} {kind}");
        let _ = writeln!(out, "{name}{{{labels}}} {}", value.get());
    }
    out
}

/// The learner's metrics.
#[derive(Debug, Default)]
pub struct LearnerMetrics {
    /// Updates done.
    pub updates: Value,
    /// Loss of the last update.
    pub loss: Value,
    /// Mean Q(s, a) of the last batch.
    pub mean_q: Value,
    /// The newest weight version published.
    pub weight_version: Value,
    /// Seconds spent in `Sample` calls.
    pub sample_seconds: Value,
    /// Seconds spent learning.
    pub learn_seconds: Value,
    /// Seconds spent waiting for inserts (the pace of `train.updates_per_step`).
    pub wait_seconds: Value,
    /// Items in the replay at the last look.
    pub replay_items: Value,
    /// Reconnections to the replay server.
    pub replay_reconnects: Value,
}

impl LearnerMetrics {
    /// The Prometheus text.
    pub fn render(&self) -> String {
        render(
            &[
                (
                    "fa_ddqn_learner_updates_total",
                    "counter",
                    "Double-DQN updates done.",
                    &self.updates,
                ),
                (
                    "fa_ddqn_learner_loss",
                    "gauge",
                    "Loss of the last update.",
                    &self.loss,
                ),
                (
                    "fa_ddqn_learner_mean_q",
                    "gauge",
                    "Mean Q(s,a) of the last batch.",
                    &self.mean_q,
                ),
                (
                    "fa_ddqn_learner_weight_version",
                    "gauge",
                    "Newest weight version published.",
                    &self.weight_version,
                ),
                (
                    "fa_ddqn_learner_sample_seconds_total",
                    "counter",
                    "Time in replay Sample calls (divide by updates for the mean latency).",
                    &self.sample_seconds,
                ),
                (
                    "fa_ddqn_learner_learn_seconds_total",
                    "counter",
                    "Time in learning steps.",
                    &self.learn_seconds,
                ),
                (
                    "fa_ddqn_learner_wait_seconds_total",
                    "counter",
                    "Time waiting for actors' inserts.",
                    &self.wait_seconds,
                ),
                (
                    "fa_ddqn_learner_replay_items",
                    "gauge",
                    "Items in the replay at the last look.",
                    &self.replay_items,
                ),
                (
                    "fa_ddqn_learner_replay_reconnects_total",
                    "counter",
                    "Reconnections to the replay server.",
                    &self.replay_reconnects,
                ),
            ],
            "role=\"learner\"",
        )
    }
}

/// An actor's metrics.
#[derive(Debug, Default)]
pub struct ActorMetrics {
    /// Env steps taken.
    pub steps: Value,
    /// Episodes finished.
    pub episodes: Value,
    /// Of which ended in a grasp.
    pub grasps: Value,
    /// The weight version acted with.
    pub weight_version: Value,
    /// Steps since the weights last changed.
    pub weight_staleness_steps: Value,
    /// Seconds spent pushing transitions.
    pub insert_seconds: Value,
    /// Reconnections to the replay server.
    pub replay_reconnects: Value,
    /// Transitions sent again after a reconnection.
    pub resent: Value,
}

impl ActorMetrics {
    /// The Prometheus text, labelled with the actor's name.
    pub fn render(&self, actor: &str) -> String {
        render(
            &[
                (
                    "fa_ddqn_actor_steps_total",
                    "counter",
                    "Env steps taken.",
                    &self.steps,
                ),
                (
                    "fa_ddqn_actor_episodes_total",
                    "counter",
                    "Episodes finished.",
                    &self.episodes,
                ),
                (
                    "fa_ddqn_actor_grasps_total",
                    "counter",
                    "Episodes ended in a grasp (success rate: grasps / episodes).",
                    &self.grasps,
                ),
                (
                    "fa_ddqn_actor_weight_version",
                    "gauge",
                    "Weight version acted with.",
                    &self.weight_version,
                ),
                (
                    "fa_ddqn_actor_weight_staleness_steps",
                    "gauge",
                    "Steps since the weights last changed.",
                    &self.weight_staleness_steps,
                ),
                (
                    "fa_ddqn_actor_insert_seconds_total",
                    "counter",
                    "Time pushing transitions.",
                    &self.insert_seconds,
                ),
                (
                    "fa_ddqn_actor_replay_reconnects_total",
                    "counter",
                    "Reconnections to the replay server.",
                    &self.replay_reconnects,
                ),
                (
                    "fa_ddqn_actor_resent_total",
                    "counter",
                    "Transitions sent again after a reconnection.",
                    &self.resent,
                ),
            ],
            &format!("role=\"actor\",actor=\"{actor}\""),
        )
    }
}

/// A running metrics endpoint; dropping it stops it.
pub struct MetricsEndpoint {
    stop: Option<oneshot::Sender<()>>,
}

impl Drop for MetricsEndpoint {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

/// Serves `render` at `http://addr/metrics` on `runtime` when `addr` is given.
pub fn serve(
    runtime: &Runtime,
    addr: Option<SocketAddr>,
    render: impl Fn() -> String + Send + Sync + 'static,
) -> Result<Option<MetricsEndpoint>> {
    let Some(addr) = addr else {
        return Ok(None);
    };
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind(addr))
        .with_context(|| format!("cannot listen for metrics on {addr}"))?;
    let (stop, stopped) = oneshot::channel::<()>();
    runtime.spawn(fa_ddqn_replay::metrics::serve_text(
        listener,
        Arc::new(render),
        async {
            let _ = stopped.await;
        },
    ));
    Ok(Some(MetricsEndpoint { stop: Some(stop) }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_render_as_prometheus_text() {
        let m = ActorMetrics::default();
        m.steps.add(2.0);
        m.steps.add(1.0);
        m.weight_version.set(7.0);
        let text = m.render("actor-3");
        assert!(text.contains("# TYPE fa_ddqn_actor_steps_total counter"));
        assert!(text.contains("fa_ddqn_actor_steps_total{role=\"actor\",actor=\"actor-3\"} 3\n"));
        assert!(
            text.contains("fa_ddqn_actor_weight_version{role=\"actor\",actor=\"actor-3\"} 7\n")
        );
    }
}
