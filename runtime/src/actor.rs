//! `fa-ddqn actor`: runs episodes (sim → perception → ε-greedy policy → Shovel-and-Grasp),
//! pushes every transition with an initial priority (`train.initial_priority`: the replay's
//! current maximum, or the TD error under the actor's own network as in Ape-X) to the
//! replay server, and keeps its policy fresh by asking the learner for a newer
//! weight version every `distributed.weight_poll_every` steps (in lockstep,
//! `distributed.lockstep`: by waiting before each step for the weights that learned from
//! the transitions stored so far).
//!
//! The exploration schedule and the curriculum follow the cluster's step count (the
//! replay's insert counter, refreshed at every poll), so an actor that joins late or is
//! restarted acts as the embedded loop would at that point. Each actor writes
//! `actors/actor-<id>.csv` in the run directory, one row per acknowledged step, with the
//! weight version it acted with and the replay key its transition was stored under; a
//! restarted actor appends to it (its `step` column starts again at 0).

use std::fs;
use std::io::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use fa_ddqn_actor::{Acting, ActorDriver, Perceiver, Stepped, run_actor_loop};
use fa_ddqn_experience::{ExperienceError, Transition, TransitionSink};
use fa_ddqn_models::QNetwork;
use fa_ddqn_replay::dial;
use fa_ddqn_replay::shm::ShmPublisher;

use crate::credentials::Credentials;
use crate::error::{Result, RuntimeError};
use crate::metrics::{self, ActorMetrics, count_to};
use crate::remote::RemoteReplay;
use crate::weights::{WeightsFetcher, WeightsId};
use fa_ddqn_training::IoContext as _;
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::config::Transport;
use fa_ddqn_training::{parts, run_dir};

/// Settings of one actor process.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorSettings {
    /// Its index: names it (`actor-<id>`) and offsets its seed.
    pub id: u32,
    /// Stop after this many steps of its own (`None`: when the cluster has done
    /// `train.iterations` steps, or on a signal).
    pub max_steps: Option<u64>,
    /// Serve Prometheus metrics here.
    pub metrics_listen: Option<SocketAddr>,
}

/// What a finished actor did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorSummary {
    /// Steps taken.
    pub steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Of which ended in a grasp.
    pub successes: u64,
    /// The first and the last weight version acted with.
    pub versions: (u64, u64),
    /// Whether it stopped early on request.
    pub interrupted: bool,
}

/// The seed of actor `id`'s episodes and exploration: actor 0 has the run's seed, as the
/// embedded loop's actor does, so that a 1-actor cluster run in lockstep is the embedded run.
pub fn actor_seed(seed: u64, id: u32) -> u64 {
    seed.wrapping_add(1_000_003 * u64::from(id))
}

/// Runs one actor until its steps are done, the cluster's are, or `stop` is raised.
pub fn run_actor(
    config: &RunConfig,
    settings: &ActorSettings,
    stop: &AtomicBool,
) -> Result<ActorSummary> {
    let t = &config.train;
    let d = &config.distributed;
    let system = t.system;
    if !system.learns() {
        return Err(RuntimeError::Refused(format!(
            "system `{system}` has no network for an actor to fetch"
        )));
    }
    let name = format!("actor-{}", settings.id);
    let csv_path = t.run_dir.join("actors").join(format!("{name}.csv"));
    let csv = open_csv(&csv_path)?;
    if t.threads > 0 {
        tch::set_num_threads(t.threads as i32);
    }
    tch::manual_seed(actor_seed(t.seed, settings.id) as i64);
    let device = t.device.device()?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(RuntimeError::AsyncRuntime)?;
    let credentials = Credentials::of(config)?;
    let mut replay = RemoteReplay::for_run(runtime.handle().clone(), config, &credentials)?;
    let shm = shm_publisher(config)?;

    let _runtime_context = runtime.enter();
    let mut fetcher = weights_fetcher(config, &credentials)?;
    let mut net = QNetwork::new(&config.model, &config.qnet_geometry(), device)?;
    let origin = PathBuf::from(format!("{} (weight service)", d.learner));
    let Some((held, held_updates)) =
        first_weights(config, &runtime, &mut fetcher, &mut net, &origin, stop)?
    else {
        tracing::info!(actor = %name, "stopped before the learner published weights");
        return Ok(ActorSummary {
            interrupted: true,
            ..ActorSummary::default()
        });
    };
    let mut acting = acting_with(config, settings.id, &name, net)?;
    let stats = ActorMetrics::new(&name);
    let _metrics = metrics::serve(&runtime, settings.metrics_listen, stats.registry())?;
    stats.weight_version.set(held.version);
    let first_version = held.version;
    tracing::info!(actor = %name, version = held.version, "acting with the learner's weights");

    let cluster_step = replay.info()?.inserts;
    let mut driver = RemoteActor {
        config,
        settings,
        name: &name,
        sink: ActorSink {
            replay,
            shm,
            actor: name.clone(),
            stop,
        },
        runtime: &runtime,
        fetcher,
        origin,
        held,
        held_updates,
        stats,
        csv,
        csv_path,
        began: Instant::now(),
        steps: 0,
        cluster_step,
    };
    act(&mut acting, &mut driver, first_version, stop)
}

/// Actor `id`'s rollout and its policy on `net`. Ψ_T is loaded after the first weights: the
/// learner has trained it by then (before it publishes, from the run's seed, as the embedded
/// loop does), so actors only load it.
fn acting_with(config: &RunConfig, id: u32, name: &str, net: QNetwork) -> Result<Acting> {
    let similarity = fa_ddqn_training::siamese::load_or_train(config, &config.train.run_dir)?;
    let perceiver = Perceiver::new(&config.perception, &config.sim, similarity)?;
    Ok(Acting {
        rollout: parts::rollout(config, perceiver, actor_seed(config.train.seed, id), name),
        policy: parts::policy(config, net),
    })
}

/// Runs the actor loop with `driver` and reports what it did.
fn act(
    acting: &mut Acting,
    driver: &mut RemoteActor<'_>,
    first_version: u64,
    stop: &AtomicBool,
) -> Result<ActorSummary> {
    let (config, id) = (driver.config, driver.settings.id);
    let epsilon = |at: u64| match &config.distributed.apex_epsilon {
        Some(apex) => apex.for_actor(id),
        None => config.train.epsilon.at(at),
    };
    let acted = run_actor_loop(acting, &parts::rules(config, &epsilon), driver, stop)?;
    driver.csv.flush().io("write", &driver.csv_path)?;
    let held = driver.held;
    tracing::info!(actor = %driver.name, steps = acted.steps, episodes = acted.episodes, successes = acted.successes, version = held.version, "actor finished");
    Ok(ActorSummary {
        steps: acted.steps,
        episodes: acted.episodes,
        successes: acted.successes,
        versions: (first_version, held.version),
        interrupted: acted.interrupted,
    })
}

/// The CSV file at `path` (`actors/<name>.csv` in the run directory), appended to when it
/// was written under this header (a restarted actor keeps its predecessor's rows), else
/// started anew.
fn open_csv(path: &Path) -> Result<fs::File> {
    Ok(run_dir::open_csv(
        path,
        CSV_HEADER,
        run_dir::written_under(path, CSV_HEADER),
    )?)
}

/// A client of the learner's weight service (connecting when first used).
fn weights_fetcher(config: &RunConfig, credentials: &Credentials) -> Result<WeightsFetcher> {
    let d = &config.distributed;
    let channel = dial(&d.learner, credentials.tls.as_ref())
        .map_err(|source| RuntimeError::Address {
            what: "learner",
            addr: d.learner.clone(),
            source,
        })?
        .connect_timeout(Duration::from_secs(2))
        .connect_lazy();
    Ok(WeightsFetcher::new(
        channel,
        d.weight_chunk_bytes,
        credentials.tokens.client(false),
    ))
}

/// The shared-memory publisher of `distributed.transport = "shm"` (none over gRPC).
fn shm_publisher(config: &RunConfig) -> Result<Option<ShmPublisher>> {
    let d = &config.distributed;
    if d.transport == Transport::Grpc {
        return Ok(None);
    }
    let table = config
        .default_table()
        .map(|t| t.name.clone())
        .unwrap_or_default();
    // The replay server names its service after the gRPC port it listens on.
    let port = d
        .replay
        .parse::<tonic::transport::Uri>()
        .ok()
        .and_then(|uri| uri.port_u16())
        .ok_or_else(|| {
            RuntimeError::Refused(format!(
                "the shared-memory transport needs the replay address with its port, got `{}`",
                d.replay
            ))
        })?;
    let shape = config.transition_shape();
    let publisher = ShmPublisher::new(
        &fa_ddqn_replay::shm::service_name(port, &table),
        shape.height,
        shape.width,
        Duration::from_millis(config.replay.insert_timeout_ms),
    )
    .map_err(RuntimeError::Shm)?;
    Ok(Some(publisher))
}

/// Waits for the learner's first weights and loads them into `net` (acting on random
/// weights would waste steps); which they are and the learner's updates then, or `None`
/// when `stop` was raised first.
fn first_weights(
    config: &RunConfig,
    runtime: &tokio::runtime::Runtime,
    fetcher: &mut WeightsFetcher,
    net: &mut QNetwork,
    origin: &Path,
    stop: &AtomicBool,
) -> Result<Option<(WeightsId, u64)>> {
    let d = &config.distributed;
    let backoff = d.backoff();
    let waiting = Instant::now();
    let mut attempt = 0;
    loop {
        if stop.load(Ordering::SeqCst) {
            return Ok(None);
        }
        match runtime.block_on(fetcher.fetch_newer(None)) {
            Ok(Some(weights)) => {
                net.load_bytes(&weights.bytes, origin)?;
                return Ok(Some((weights.id, weights.updates)));
            }
            Ok(None) => {}
            Err(e) => tracing::debug!(error = %e, "learner not ready"),
        }
        if backoff.give_up.is_some_and(|g| waiting.elapsed() >= g) {
            return Err(RuntimeError::Refused(format!(
                "the learner at {} published no weights within {:?}",
                d.learner,
                waiting.elapsed()
            )));
        }
        std::thread::sleep(backoff.delay(attempt));
        attempt += 1;
    }
}

const CSV_HEADER: &str = "step,cluster_step,episode,episode_step,epsilon,weight_version,reward,explored,end,grasp_success,reward_cause,acted_on,elapsed_s,key";

/// Where an actor's transitions go: the replay server over gRPC, or its shared-memory
/// service on the same host (priorities still come from the server).
struct ActorSink<'a> {
    replay: RemoteReplay,
    shm: Option<ShmPublisher>,
    actor: String,
    stop: &'a AtomicBool,
}

impl TransitionSink for ActorSink<'_> {
    fn insert(
        &mut self,
        transition: Transition,
        priority: f64,
    ) -> Result<Option<u64>, ExperienceError> {
        match &self.shm {
            Some(publisher) => {
                publisher
                    .publish(&transition, priority, &self.actor)
                    .map_err(|e| ExperienceError::Refused {
                        store: "the replay's shared-memory service".into(),
                        reason: Box::new(e),
                    })?;
                Ok(None)
            }
            // The replay's rate limiter held the insert back for its whole timeout (the
            // learner is behind `samples_per_insert`): backpressure, not a failure, so the
            // same transition is offered again until it is taken or the actor is stopped.
            None => loop {
                match self.replay.insert(transition.clone(), priority) {
                    Err(ExperienceError::RateLimited { reason, .. })
                        if !self.stop.load(Ordering::Relaxed) =>
                    {
                        tracing::info!(actor = %self.actor, %reason, "held back by the replay's rate limiter; offering the transition again");
                    }
                    outcome => return outcome,
                }
            },
        }
    }

    fn initial_priority(&mut self) -> Result<f64, ExperienceError> {
        self.replay.initial_priority()
    }
}

/// The actor role between steps: a CSV row and metrics per step, the cluster's step count,
/// and newer weights from the learner every `distributed.weight_poll_every` steps.
struct RemoteActor<'a> {
    config: &'a RunConfig,
    settings: &'a ActorSettings,
    name: &'a str,
    sink: ActorSink<'a>,
    runtime: &'a tokio::runtime::Runtime,
    fetcher: WeightsFetcher,
    origin: PathBuf,
    held: WeightsId,
    /// The learner's updates when the weights held were published.
    held_updates: u64,
    stats: ActorMetrics,
    csv: fs::File,
    csv_path: PathBuf,
    began: Instant,
    steps: u64,
    cluster_step: u64,
}

impl ActorDriver for RemoteActor<'_> {
    type Error = RuntimeError;

    fn sink(&mut self) -> &mut dyn TransitionSink {
        &mut self.sink
    }

    fn next_step(&mut self) -> Result<Option<u64>> {
        let done = self.settings.max_steps.is_some_and(|m| self.steps >= m)
            || self.cluster_step >= self.config.train.iterations;
        Ok((!done).then_some(self.cluster_step))
    }

    fn stepped(&mut self, acting: &mut Acting, stepped: &Stepped<'_>) -> Result<()> {
        let (record, tr) = (stepped.record, &stepped.record.transition);
        // One write per row, so that a row is whole or absent when the process is killed.
        let row = format!(
            "{},{},{},{},{:.4},{},{},{},{},{},{},{},{:.3},{}\n",
            self.steps,
            stepped.at,
            tr.episode,
            tr.step,
            stepped.epsilon,
            self.held.version,
            tr.reward,
            u8::from(record.choice.explored),
            record.end.map(|e| e.name()).unwrap_or_default(),
            u8::from(record.grasp_success),
            record.reward_cause.name(),
            fa_ddqn_actor::acted_on_name(record.acted_on, record.refused),
            self.began.elapsed().as_secs_f64(),
            stepped.key.map(|k| k.to_string()).unwrap_or_default()
        );
        self.csv
            .write_all(row.as_bytes())
            .io("write", &self.csv_path)?;
        let stats = &self.stats;
        stats.insert_seconds.inc_by(stepped.storing.as_secs_f64());
        self.steps += 1;
        self.cluster_step += 1;
        stats.steps.inc();
        if record.end.is_some() {
            stats.episodes.inc();
            if record.grasp_success {
                stats.grasps.inc();
            }
        }
        let recovered = self.sink.replay.stats();
        stats.weight_staleness_steps.inc();
        count_to(&stats.replay_reconnects, recovered.reconnects);
        count_to(&stats.resent, recovered.resent);
        if self.config.distributed.lockstep {
            self.cluster_step = self.cluster_step.max(self.sink.replay.info()?.inserts);
            if self.cluster_step < self.config.train.iterations {
                self.await_learner(acting)?;
            }
        } else if self
            .steps
            .is_multiple_of(self.config.distributed.weight_poll_every)
        {
            self.cluster_step = self.cluster_step.max(self.sink.replay.info()?.inserts);
            self.refresh_weights(acting)?;
        }
        Ok(())
    }
}

impl RemoteActor<'_> {
    /// Loads the learner's newest weights if they are newer than the ones held; whether
    /// the learner answered.
    fn refresh_weights(&mut self, acting: &mut Acting) -> Result<bool> {
        match self
            .runtime
            .block_on(self.fetcher.fetch_newer(Some(self.held)))
        {
            Ok(Some(weights)) => {
                if let Some(net) = acting.policy.network_mut() {
                    net.load_bytes(&weights.bytes, &self.origin)?;
                    acting.rollout.weights_changed();
                    if weights.id.incarnation != self.held.incarnation {
                        tracing::info!(actor = %self.name, version = weights.id.version, "a new learner process publishes; following it");
                    }
                    self.held = weights.id;
                    self.held_updates = weights.updates;
                    self.stats.weight_version.set(self.held.version);
                    self.stats.weight_staleness_steps.set(0);
                }
                Ok(true)
            }
            Ok(None) => Ok(true),
            // A learner that is away (restarting) costs staleness, not the actor.
            Err(e) => {
                tracing::warn!(
                    actor = %self.name,
                    error = %e,
                    "cannot refresh weights; acting on version {}",
                    self.held.version
                );
                Ok(false)
            }
        }
    }

    /// Lockstep: waits until the learner has published weights that have done every update
    /// the cluster's stored transitions allow (those that learned from this actor's last
    /// step), or `stop`. A learner that is away is waited for with the reconnection backoff.
    fn await_learner(&mut self, acting: &mut Acting) -> Result<()> {
        let pace = parts::pace(self.config);
        let needed = pace.allowed(self.cluster_step).min(pace.planned());
        let (backoff, mut failures) = (self.config.distributed.backoff(), 0);
        while self.held_updates < needed && !self.sink.stop.load(Ordering::SeqCst) {
            if self.refresh_weights(acting)? {
                failures = 0;
                if self.held_updates < needed {
                    std::thread::sleep(LOCKSTEP_POLL);
                }
            } else {
                std::thread::sleep(backoff.delay(failures));
                failures += 1;
            }
        }
        Ok(())
    }
}

/// How often a lockstep actor asks for the weights it waits for.
const LOCKSTEP_POLL: Duration = Duration::from_millis(2);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restarted_actor_appends_to_its_csv_and_closes_a_row_cut_short() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("actor-0.csv");
        let mut csv = open_csv(&path).unwrap();
        csv.write_all(b"0,1\n1,2").unwrap(); // killed in the middle of its second row
        drop(csv);
        let mut csv = open_csv(&path).unwrap();
        csv.write_all(b"0,3\n").unwrap();
        drop(csv);
        let text = fs::read_to_string(&path).unwrap();
        assert_eq!(text, format!("{CSV_HEADER}\n0,1\n1,2\n0,3\n"));
    }

    #[test]
    fn a_csv_under_another_header_is_started_afresh() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("actor-1.csv");
        fs::write(&path, "step,elapsed_s\n0,0.5\n").unwrap();
        drop(open_csv(&path).unwrap());
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            format!("{CSV_HEADER}\n")
        );
    }
}
