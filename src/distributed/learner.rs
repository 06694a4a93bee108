//! `fa-ddqn learner`: samples batches from a remote replay server, does Double-DQN updates,
//! sends the new priorities back, and publishes the online weights on its `Weights` service
//! every `distributed.publish_every` updates. Writes the run directory's `config.toml`,
//! `metrics.csv` (one row per update) and `checkpoints/iter-<updates>/` (the learner's
//! networks and optimiser, `policy.safetensors` for `eval`, and `state.json` with the
//! update count and weight version that `--resume` continues from).
//!
//! Pace: like the embedded loop, the learner does `train.updates_per_step` updates per
//! transition inserted (cluster-wide) once the replay holds `train.learning_starts`, and stops
//! after the updates that `train.iterations` transitions allow. The next batch is sampled
//! in the background while the current one is learned (prefetching), so its priorities may
//! miss the current update's, as in Ape-X.

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, ensure};
use bytes::Bytes;
use fa_ddqn_proto::learner::v1::weights_server::WeightsServer;
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::oneshot;

use super::metrics::{self, LearnerMetrics, count_to};
use super::remote::RemoteReplay;
use super::weights::{PublishedWeights, WeightBoard, WeightsService};
use crate::config::RunConfig;
use crate::parts::build_learner;
use crate::run_dir::{
    latest_checkpoint, open_metrics, prepare_run_dir, read_checkpoint_state, restore_learner,
    write_checkpoint,
};
use crate::systems::System;
use fa_ddqn_experience::ExperienceSource;

/// What a learner checkpoint's `state.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerState {
    /// Updates done.
    pub updates: u64,
    /// The last weight version published.
    pub weight_version: u64,
    /// The system trained.
    pub system: System,
}

/// What a finished learner did.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerSummary {
    /// Updates done in all (across resumes).
    pub updates: u64,
    /// The last weight version published.
    pub weight_version: u64,
    /// The last checkpoint written.
    pub checkpoint: PathBuf,
    /// Whether it stopped early on request.
    pub interrupted: bool,
}

/// The update count `config` trains for: `updates_per_step` per transition from the one
/// that brings the replay to `learning_starts` up to `iterations`.
pub fn planned_updates(config: &RunConfig) -> u64 {
    let t = &config.train;
    (t.iterations + 1).saturating_sub(t.learning_starts as u64) * t.updates_per_step as u64
}

const METRICS_HEADER: &str = "update,loss,mean_q,mean_target,priorities_updated,weight_version,inserts,replay_size,sample_ms,learn_ms,elapsed_s";

/// Whether a learner continues from a checkpoint of its run directory.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Resume {
    /// Start from fresh weights.
    #[default]
    Fresh,
    /// Continue from the newest complete checkpoint; fail when there is none (`--resume`).
    Required,
    /// Continue from the newest complete checkpoint when there is one, else start fresh
    /// (`--resume-if-present`: what a container restarted in place wants).
    IfPresent,
}

/// Settings of the learner process.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LearnerSettings {
    /// Whether to continue from the run directory's newest learner checkpoint.
    pub resume: Resume,
    /// Serve Prometheus metrics here.
    pub metrics_listen: Option<SocketAddr>,
}

/// Runs the learner role until its updates are done or `stop` is raised.
pub fn run_learner(
    config: &RunConfig,
    settings: &LearnerSettings,
    stop: &AtomicBool,
) -> Result<LearnerSummary> {
    let t = &config.train;
    let d = &config.distributed;
    let system = t.system;
    ensure!(
        system.learns(),
        "system `{system}` has nothing to learn; evaluate it with `fa-ddqn eval --system {system}`"
    );
    let run_dir = &t.run_dir;
    let resume_from = match settings.resume {
        Resume::Fresh => None,
        Resume::Required => Some(latest_checkpoint(run_dir)?.with_context(|| {
            format!(
                "--resume: `{}` holds no complete checkpoint",
                run_dir.join("checkpoints").display()
            )
        })?),
        Resume::IfPresent => latest_checkpoint(run_dir)?,
    };
    let resume = resume_from.is_some();
    prepare_run_dir(config)?;
    // The actors load the run's Siamese weights: make sure they are there before serving.
    crate::siamese::load_or_train(config, run_dir)?;
    let device = t.device.device()?;
    let mut learner = build_learner(config, device)?;
    let mut version = 0;
    if let Some(dir) = &resume_from {
        let state: LearnerState = read_checkpoint_state(dir, "a learner checkpoint's state")?;
        restore_learner(&mut learner, dir, state.system, system)?;
        version = state.weight_version;
        tracing::info!(checkpoint = %dir.display(), updates = state.updates, version, "learner resumed");
    }

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let board = Arc::new(WeightBoard::default());
    let listener = runtime
        .block_on(TcpListener::bind(d.learner_listen))
        .with_context(|| format!("cannot listen on {}", d.learner_listen))?;
    let bound = listener.local_addr()?;
    let (closing, closed) = oneshot::channel::<()>();
    let (health, health_service) = runtime.block_on(async {
        let (health, service) = tonic_health::server::health_reporter();
        health.set_serving::<WeightsServer<WeightsService>>().await;
        (health, service)
    });
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(fa_ddqn_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let server = runtime.spawn(
        tonic::transport::Server::builder()
            .add_service(health_service)
            .add_service(reflection)
            .add_service(WeightsServer::new(WeightsService::new(Arc::clone(&board))))
            .serve_with_incoming_shutdown(
                tokio_stream::wrappers::TcpListenerStream::new(listener),
                async {
                    let _ = closed.await;
                },
            ),
    );
    tracing::info!(addr = %bound, "learner weight service listening");
    let stats = LearnerMetrics::default();
    let _metrics = metrics::serve(&runtime, settings.metrics_listen, stats.registry())?;

    let publish = |learner: &fa_ddqn_learner::Learner, version: u64| -> Result<()> {
        let bytes = learner.online().to_bytes()?;
        board.publish(PublishedWeights {
            version,
            updates: learner.updates(),
            bytes: Bytes::from(bytes),
        });
        stats.weight_version.set(version);
        tracing::debug!(version, updates = learner.updates(), "weights published");
        Ok(())
    };
    version += 1;
    publish(&learner, version)?;

    let mut replay = RemoteReplay::for_run(runtime.handle().clone(), config)?;

    let mut metrics = open_metrics(run_dir, resume, METRICS_HEADER)?;

    let planned = planned_updates(config);
    let checkpoint = |learner: &fa_ddqn_learner::Learner, version: u64| {
        let state = LearnerState {
            updates: learner.updates(),
            weight_version: version,
            system,
        };
        write_checkpoint(
            run_dir,
            learner.updates(),
            t.keep_checkpoints,
            &state,
            |dir| Ok(learner.save(dir)?),
        )
    };
    let began = Instant::now();
    let mut interrupted = false;
    let mut allowed = 0u64;
    let mut info = replay.info()?;
    while learner.updates() < planned {
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        if learner.updates() >= allowed {
            info = replay.info()?;
            let usable = (info.inserts + 1).saturating_sub(t.learning_starts as u64);
            allowed = usable.min(t.iterations) * t.updates_per_step as u64;
            stats.replay_items.set(info.size);
            if learner.updates() >= allowed || (info.size as usize) < t.learning_starts {
                let waiting = Instant::now();
                std::thread::sleep(Duration::from_millis(20));
                stats.wait_seconds.inc_by(waiting.elapsed().as_secs_f64());
                continue;
            }
        }
        let sampling = Instant::now();
        let batch = match replay.sample(config.learner.batch_size) {
            Ok(batch) => batch,
            Err(e) if e.is_rate_limited() => continue,
            Err(e) => return Err(e.into()),
        };
        let sample_ms = sampling.elapsed().as_secs_f64() * 1e3;
        if learner.updates() + 1 < allowed.min(planned) {
            replay.prefetch(config.learner.batch_size);
        }
        let learning = Instant::now();
        let step = learner.learn(&batch)?;
        let learn_ms = learning.elapsed().as_secs_f64() * 1e3;
        let unknown = replay.update_priorities(&step.priorities)?;
        let priorities_updated = step.priorities.len().saturating_sub(unknown.len());
        let updates = learner.updates();
        count_to(&stats.updates, updates);
        stats.loss.set(step.loss);
        stats.mean_q.set(step.mean_q);
        stats.sample_seconds.inc_by(sample_ms / 1e3);
        stats.learn_seconds.inc_by(learn_ms / 1e3);
        count_to(&stats.replay_reconnects, replay.stats().reconnects);
        if updates.is_multiple_of(d.publish_every) {
            version += 1;
            publish(&learner, version)?;
            // A learner that keeps up never runs out of allowance: look at the replay here
            // too, so that the gauge and the metrics rows follow its size.
            info = replay.info()?;
            stats.replay_items.set(info.size);
        }
        writeln!(
            metrics,
            "{updates},{:.6},{:.6},{:.6},{priorities_updated},{version},{},{},{sample_ms:.2},{learn_ms:.2},{:.3}",
            step.loss,
            step.mean_q,
            step.mean_target,
            info.inserts,
            info.size,
            began.elapsed().as_secs_f64()
        )?;
        if t.checkpoint_every > 0 && updates.is_multiple_of(t.checkpoint_every) && updates < planned
        {
            checkpoint(&learner, version)?;
        }
    }
    metrics.flush()?;
    // The last weights are published before the service closes, so actors may pick them up.
    if !learner.updates().is_multiple_of(d.publish_every) {
        version += 1;
        publish(&learner, version)?;
    }
    let last = checkpoint(&learner, version)?;
    runtime.block_on(async {
        health
            .set_not_serving::<WeightsServer<WeightsService>>()
            .await;
    });
    let _ = closing.send(());
    match runtime.block_on(server) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => tracing::warn!(error = %e, "weight service ended with an error"),
        Err(e) => tracing::warn!(error = %e, "weight service task failed"),
    }
    Ok(LearnerSummary {
        updates: learner.updates(),
        weight_version: version,
        checkpoint: last,
        interrupted,
    })
}
