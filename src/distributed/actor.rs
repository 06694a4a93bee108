//! `fa-ddqn actor`: runs episodes (sim → perception → ε-greedy policy → Shovel-and-Grasp),
//! pushes every transition with an initial priority (`train.initial_priority`: the replay's
//! current maximum, or the TD error under the actor's own network as in Ape-X) to the
//! replay server, and keeps its policy fresh by asking the learner for a newer
//! weight version every `distributed.weight_poll_every` steps.
//!
//! The exploration schedule and the curriculum follow the cluster's step count (the
//! replay's insert counter, refreshed at every poll), so an actor that joins late or is
//! restarted acts as the embedded loop would at that point. Each actor writes
//! `actors/actor-<id>.csv` in the run directory, one row per step, with the weight version
//! it acted with.

use std::fs;
use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use fa_ddqn_actor::{InitialPriority, Perceiver, Policy, Rollout, SceneSource};
use fa_ddqn_experience::TransitionSink;
use fa_ddqn_models::QNetwork;
use fa_ddqn_replay::shm::ShmPublisher;
use tonic::transport::Endpoint;

use super::config::Transport;
use super::metrics::{self, ActorMetrics, count_to};
use super::remote::RemoteReplay;
use super::weights::WeightsFetcher;
use crate::config::RunConfig;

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
#[derive(Debug, Clone, PartialEq)]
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

/// The seed of actor `id`'s episodes and exploration.
pub fn actor_seed(seed: u64, id: u32) -> u64 {
    seed.wrapping_add(1_000_003 * (u64::from(id) + 1))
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
        bail!("system `{system}` has no network for an actor to fetch");
    }
    let name = format!("actor-{}", settings.id);
    let run_dir = &t.run_dir;
    let actors_dir = run_dir.join("actors");
    fs::create_dir_all(&actors_dir)
        .with_context(|| format!("cannot create `{}`", actors_dir.display()))?;
    if t.threads > 0 {
        tch::set_num_threads(t.threads as i32);
    }
    tch::manual_seed(actor_seed(t.seed, settings.id) as i64);
    let device = t.device.device()?;
    let similarity = crate::siamese::load_or_train(config, run_dir)?;
    let perceiver = Perceiver::new(&config.perception, &config.sim, similarity)?;
    let mut rollout = Rollout::new(
        &config.sim,
        perceiver,
        &config.reward,
        actor_seed(t.seed, settings.id),
        &name,
    )
    .estimate_values(t.initial_priority == InitialPriority::LocalTd)
    .discount(config.learner.gamma)
    .avoid_repeats(t.avoid_repeats)
    .step_limit(t.step_limit);

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let mut replay = RemoteReplay::for_run(runtime.handle().clone(), config)?;
    let shm = match d.transport {
        Transport::Grpc => None,
        Transport::Shm => {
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
                .with_context(|| {
                    format!(
                        "the shared-memory transport needs the replay address with its port, got `{}`",
                        d.replay
                    )
                })?;
            let shape = config.transition_shape();
            Some(
                ShmPublisher::new(
                    &fa_ddqn_replay::shm::service_name(port, &table),
                    shape.height,
                    shape.width,
                    Duration::from_millis(config.replay.insert_timeout_ms),
                )
                .context(
                    "cannot open the iceoryx2 publisher (is the replay serving with --shm?)",
                )?,
            )
        }
    };

    let _runtime_context = runtime.enter();
    let channel = Endpoint::from_shared(d.learner.clone())
        .with_context(|| format!("bad learner address `{}`", d.learner))?
        .connect_timeout(Duration::from_secs(2))
        .connect_lazy();
    let mut fetcher = WeightsFetcher::new(channel, d.weight_chunk_bytes);
    let mut net = QNetwork::new(&config.model, &config.qnet_geometry(), device)?;
    let origin = PathBuf::from(format!("{} (weight service)", d.learner));
    // Wait for the learner's first version: acting on random weights would waste steps.
    let backoff = d.backoff();
    let waiting = Instant::now();
    let mut attempt = 0;
    let mut held = loop {
        if stop.load(Ordering::SeqCst) {
            tracing::info!(actor = %name, "stopped before the learner published weights");
            return Ok(ActorSummary {
                steps: 0,
                episodes: 0,
                successes: 0,
                versions: (0, 0),
                interrupted: true,
            });
        }
        match runtime.block_on(fetcher.fetch_newer(None)) {
            Ok(Some(weights)) => {
                net.load_bytes(&weights.bytes, &origin)?;
                break weights.id;
            }
            Ok(None) => {}
            Err(e) => tracing::debug!(error = %e, "learner not ready"),
        }
        if backoff.give_up.is_some_and(|g| waiting.elapsed() >= g) {
            bail!(
                "the learner at {} published no weights within {:?}",
                d.learner,
                waiting.elapsed()
            );
        }
        std::thread::sleep(backoff.delay(attempt));
        attempt += 1;
    };
    let stats = ActorMetrics::new(&name);
    let _metrics = metrics::serve(&runtime, settings.metrics_listen, stats.registry())?;
    stats.weight_version.set(held.version);
    let first_version = held.version;
    tracing::info!(actor = %name, version = held.version, "acting with the learner's weights");
    let mut policy = Policy::q_network(
        net,
        system.channels(),
        system.action_mask(),
        config.descent_footprint(),
    )
    .with_exploration(t.exploration);

    let csv_path = actors_dir.join(format!("{name}.csv"));
    let mut csv = fs::File::create(&csv_path)
        .with_context(|| format!("cannot create `{}`", csv_path.display()))?;
    writeln!(
        csv,
        "step,cluster_step,episode,episode_step,epsilon,weight_version,reward,explored,end,grasp_success,reward_cause,acted_on,elapsed_s"
    )?;

    let began = Instant::now();
    let mut cluster_step = replay.info()?.inserts;
    let (mut steps, mut episodes, mut successes) = (0u64, 0u64, 0u64);
    let mut interrupted = false;
    let mut scenes =
        SceneSource::Generator(t.curriculum.generator(cluster_step, rollout.episodes()));
    loop {
        if settings.max_steps.is_some_and(|m| steps >= m) || cluster_step >= t.iterations {
            break;
        }
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        if rollout.current().is_none() {
            scenes =
                SceneSource::Generator(t.curriculum.generator(cluster_step, rollout.episodes()));
        }
        let epsilon = match &d.apex_epsilon {
            Some(apex) => apex.for_actor(settings.id),
            None => t.epsilon.at(cluster_step),
        };
        let record = rollout.step(&policy, epsilon, &scenes)?;
        let tr = &record.transition;
        let row = format!(
            "{steps},{cluster_step},{},{},{epsilon:.4},{},{},{},{},{},{},{},{:.3}",
            tr.episode,
            tr.step,
            held.version,
            tr.reward,
            u8::from(record.choice.explored),
            record.end.map(|e| e.to_string()).unwrap_or_default(),
            u8::from(record.grasp_success),
            record.reward_cause.name(),
            crate::run_dir::acted_on_name(&record),
            began.elapsed().as_secs_f64()
        );
        let inserting = Instant::now();
        let priority = t.initial_priority.of(
            &record,
            config.learner.gamma,
            config.learner.priority_epsilon,
            &mut replay,
        )?;
        match &shm {
            Some(publisher) => publisher
                .publish(&record.transition, priority, &name)
                .context("cannot push the transition over shared memory")?,
            None => {
                replay.insert(record.transition, priority)?;
            }
        }
        stats
            .insert_seconds
            .inc_by(inserting.elapsed().as_secs_f64());
        writeln!(csv, "{row}")?;
        steps += 1;
        cluster_step += 1;
        if record.end.is_some() {
            episodes += 1;
            successes += u64::from(record.grasp_success);
        }
        let recovered = replay.stats();
        count_to(&stats.steps, steps);
        count_to(&stats.episodes, episodes);
        count_to(&stats.grasps, successes);
        stats.weight_staleness_steps.inc();
        count_to(&stats.replay_reconnects, recovered.reconnects);
        count_to(&stats.resent, recovered.resent);
        if steps.is_multiple_of(d.weight_poll_every) {
            cluster_step = cluster_step.max(replay.info()?.inserts);
            match runtime.block_on(fetcher.fetch_newer(Some(held))) {
                Ok(Some(weights)) => {
                    if let Some(net) = policy.network_mut() {
                        net.load_bytes(&weights.bytes, &origin)?;
                        rollout.weights_changed();
                        if weights.id.incarnation != held.incarnation {
                            tracing::info!(actor = %name, version = weights.id.version, "a new learner process publishes; following it");
                        }
                        held = weights.id;
                        stats.weight_version.set(held.version);
                        stats.weight_staleness_steps.set(0);
                    }
                }
                Ok(None) => {}
                // A learner that is away (restarting) costs staleness, not the actor.
                Err(e) => tracing::warn!(
                    actor = %name,
                    error = %e,
                    "cannot refresh weights; acting on version {}",
                    held.version
                ),
            }
        }
    }
    csv.flush()?;
    tracing::info!(actor = %name, steps, episodes, successes, version = held.version, "actor finished");
    Ok(ActorSummary {
        steps,
        episodes,
        successes,
        versions: (first_version, held.version),
        interrupted,
    })
}
