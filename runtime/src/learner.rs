//! `fa-ddqn learner`: samples batches from a remote replay server, does Double-DQN updates,
//! sends the new priorities back, and publishes the online weights on its `Weights` service
//! every `distributed.publish_every` updates. Writes the run directory's `config.toml`,
//! `metrics.csv` (one row per update) and `checkpoints/iter-<updates>/` (the learner's
//! networks and optimiser, `policy.safetensors` for `eval`, and `state.json` with the
//! update count and weight version that `--resume` continues from).
//!
//! Pace: like the embedded loop, the learner does `train.updates_per_step` updates per
//! transition inserted (cluster-wide) once the replay holds `train.learning_starts`, and stops
//! after the updates that `train.iterations` transitions allow. Batches come over one
//! `SampleOnDemand` stream: the next batch's credit (the next `distributed.prefetch_batches`)
//! goes out before the current one is learned (prefetching), so the server draws it
//! meanwhile and its priorities may miss the current update's, as in Ape-X; in lockstep (`distributed.lockstep`) the credit goes out
//! after the update, and the weights are published after every update.

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bytes::Bytes;
use fa_ddqn_proto::learner::v1::weights_server::WeightsServer;
use fa_ddqn_replay::{server_builder, tls_mode};
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;
use tokio::sync::oneshot;

use crate::credentials::Credentials;
use crate::error::{Result, RuntimeError};
use crate::metrics::{self, LearnerMetrics, count_to};
use crate::remote::RemoteReplay;
use crate::weights::{PublishedWeights, WeightBoard, WeightsService};
use fa_ddqn_learner::{Learner, Update, catch_up};
use fa_ddqn_training::IoContext as _;
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::parts::{self, build_learner};
use fa_ddqn_training::run_dir::{
    latest_checkpoint, open_metrics, prepare_run_dir, read_checkpoint_state, restore_learner,
    write_checkpoint,
};
use fa_ddqn_training::systems::System;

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

/// How long the learner waits before asking the replay again when it has nothing to do.
const IDLE: Duration = Duration::from_millis(20);
/// The same in lockstep, where an actor waits for the learner at every step.
const LOCKSTEP_IDLE: Duration = Duration::from_millis(2);

const METRICS_HEADER: &str = "update,loss,mean_q,mean_target,priorities_updated,weight_version,inserts,replay_size,sample_ms,learn_ms,grad_norm,learning_rate,elapsed_s";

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
    let system = t.system;
    if !system.learns() {
        return Err(RuntimeError::Refused(format!(
            "system `{system}` has nothing to learn; evaluate it with `fa-ddqn eval --system {system}`"
        )));
    }
    let (mut learner, version, resume) = restored_learner(config, settings.resume)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(RuntimeError::AsyncRuntime)?;
    let credentials = Credentials::of(config)?;
    let service = WeightService::start(&runtime, config.distributed.learner_listen, &credentials)?;
    let stats = LearnerMetrics::default();
    let _metrics = metrics::serve(&runtime, settings.metrics_listen, stats.registry())?;
    let mut role = LearnerRole {
        config,
        board: Arc::clone(&service.board),
        stats,
        version,
        metrics: open_metrics(
            &t.run_dir,
            resume.then(|| learner.updates() + 1),
            METRICS_HEADER,
        )?,
        began: Instant::now(),
    };
    role.publish(&learner)?;
    let mut replay = RemoteReplay::for_run(runtime.handle().clone(), config, &credentials)?;
    role.learn(&mut learner, &mut replay, stop)?;
    role.metrics
        .flush()
        .io("write", &t.run_dir.join("metrics.csv"))?;
    // The last weights are published before the service closes, so actors may pick them up.
    if !role.publishes_after(learner.updates()) {
        role.publish(&learner)?;
    }
    let last = role.checkpoint(&learner)?;
    service.stop(&runtime);
    let updates = learner.updates();
    Ok(LearnerSummary {
        updates,
        weight_version: role.version,
        checkpoint: last,
        interrupted: updates < parts::pace(config).planned(),
    })
}

/// The learner of the run, restored from its newest checkpoint where `resume` asks, with
/// the last weight version published and whether it was restored.
fn restored_learner(config: &RunConfig, resume: Resume) -> Result<(Learner, u64, bool)> {
    let t = &config.train;
    let run_dir = &t.run_dir;
    let resume_from = match resume {
        Resume::Fresh => None,
        Resume::Required => Some(latest_checkpoint(run_dir)?.ok_or_else(|| {
            RuntimeError::Refused(format!(
                "--resume: `{}` holds no complete checkpoint",
                run_dir.join("checkpoints").display()
            ))
        })?),
        Resume::IfPresent => latest_checkpoint(run_dir)?,
    };
    prepare_run_dir(config)?;
    // The actors load the run's Siamese weights: make sure they are there before serving.
    fa_ddqn_training::siamese::load_or_train(config, run_dir)?;
    let mut learner = build_learner(config, t.device.device()?)?;
    let mut version = 0;
    if let Some(dir) = &resume_from {
        let state: LearnerState = read_checkpoint_state(dir, "a learner checkpoint's state")?;
        restore_learner(&mut learner, dir, state.system, t.system)?;
        version = state.weight_version;
        tracing::info!(checkpoint = %dir.display(), updates = state.updates, version, "learner resumed");
    }
    Ok((learner, version, resume_from.is_some()))
}

/// The learner's `Weights` service (with health and reflection) on its own task.
struct WeightService {
    board: Arc<WeightBoard>,
    health: tonic_health::server::HealthReporter,
    closing: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
}

impl WeightService {
    /// Listens on `listen` and serves the board's newest weights (to callers with the
    /// tokens, over TLS, of `credentials`).
    fn start(
        runtime: &tokio::runtime::Runtime,
        listen: SocketAddr,
        credentials: &Credentials,
    ) -> Result<Self> {
        let mut builder =
            server_builder(credentials.tls.as_ref()).map_err(RuntimeError::ServeTls)?;
        let tokens = &credentials.tokens;
        let board = Arc::new(WeightBoard::default());
        let (listener, bound) = runtime
            .block_on(TcpListener::bind(listen))
            .and_then(|listener| {
                let bound = listener.local_addr()?;
                Ok((listener, bound))
            })
            .map_err(|source| RuntimeError::Listen {
                what: "",
                addr: listen,
                source,
            })?;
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
        let task = runtime.spawn(
            builder
                .add_service(health_service)
                .add_service(reflection)
                .add_service(WeightsServer::new(WeightsService::new(
                    Arc::clone(&board),
                    tokens.clone(),
                )))
                .serve_with_incoming_shutdown(
                    tokio_stream::wrappers::TcpListenerStream::new(listener),
                    async {
                        let _ = closed.await;
                    },
                ),
        );
        tracing::info!(addr = %bound, authenticated = tokens.required(), tls = tls_mode(credentials.tls.as_ref()), "learner weight service listening");
        Ok(Self {
            board,
            health,
            closing,
            task,
        })
    }

    /// Reports NOT_SERVING, then stops the server.
    fn stop(self, runtime: &tokio::runtime::Runtime) {
        let Self {
            health,
            closing,
            task,
            ..
        } = self;
        runtime.block_on(async {
            health
                .set_not_serving::<WeightsServer<WeightsService>>()
                .await;
        });
        let _ = closing.send(());
        match runtime.block_on(task) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => tracing::warn!(error = %e, "weight service ended with an error"),
            Err(e) => tracing::warn!(error = %e, "weight service task failed"),
        }
    }
}

/// The learner role around the learner loop: metrics, publications, checkpoints.
struct LearnerRole<'a> {
    config: &'a RunConfig,
    board: Arc<WeightBoard>,
    stats: LearnerMetrics,
    /// The last weight version published.
    version: u64,
    metrics: std::fs::File,
    began: Instant,
}

impl LearnerRole<'_> {
    /// Publishes the online weights as the next version.
    fn publish(&mut self, learner: &Learner) -> Result<()> {
        self.version += 1;
        let bytes = learner.online().to_bytes()?;
        self.board.publish(PublishedWeights {
            version: self.version,
            updates: learner.updates(),
            bytes: Bytes::from(bytes),
        });
        self.stats.weight_version.set(self.version);
        tracing::debug!(
            version = self.version,
            updates = learner.updates(),
            "weights published"
        );
        Ok(())
    }

    /// Whether the weights are published after update `updates`: every
    /// `distributed.publish_every` updates, or after every one in lockstep.
    fn publishes_after(&self, updates: u64) -> bool {
        let d = &self.config.distributed;
        d.lockstep || updates.is_multiple_of(d.publish_every)
    }

    /// Writes checkpoint `iter-<updates>`.
    fn checkpoint(&self, learner: &Learner) -> Result<PathBuf> {
        let t = &self.config.train;
        let state = LearnerState {
            updates: learner.updates(),
            weight_version: self.version,
            system: t.system,
        };
        write_checkpoint(
            &t.run_dir,
            learner.updates(),
            t.keep_checkpoints,
            &|n| t.selection.is_candidate(n),
            &state,
            |dir| Ok(learner.save(dir)?),
        )
        .map_err(Into::into)
    }

    /// After each update: metrics, a `metrics.csv` row, publications and checkpoints when
    /// due; whether to go on.
    fn updated(
        &mut self,
        learner: &Learner,
        update: &Update,
        info: &fa_ddqn_proto::replay::v1::TableInfo,
        stop: &AtomicBool,
    ) -> Result<bool> {
        let (t, updates) = (&self.config.train, learner.updates());
        count_to(&self.stats.updates, updates);
        self.stats.loss.set(update.step.loss);
        self.stats.mean_q.set(update.step.mean_q);
        self.stats.sample_seconds.inc_by(update.sample_ms / 1e3);
        self.stats.learn_seconds.inc_by(update.learn_ms / 1e3);
        if self.publishes_after(updates) {
            self.publish(learner)?;
        }
        // One write per row (`run_dir::open_csv`): whole or absent if the process is killed.
        let row = format!(
            "{updates},{:.6},{:.6},{:.6},{},{},{},{},{:.2},{:.2},{:.6},{:e},{:.3}\n",
            update.step.loss,
            update.step.mean_q,
            update.step.mean_target,
            update.priorities_updated,
            self.version,
            info.inserts,
            info.size,
            update.sample_ms,
            update.learn_ms,
            update.step.grad_norm,
            update.step.learning_rate,
            self.began.elapsed().as_secs_f64()
        );
        self.metrics
            .write_all(row.as_bytes())
            .io("write", &t.run_dir.join("metrics.csv"))?;
        let planned = parts::pace(self.config).planned();
        if t.checkpoint_every > 0 && updates.is_multiple_of(t.checkpoint_every) && updates < planned
        {
            self.checkpoint(learner)?;
        }
        Ok(!stop.load(Ordering::SeqCst))
    }

    /// The learner loop against the replay server: catches up with the cluster's inserts
    /// whenever the replay has grown, until the planned updates are done or `stop`.
    fn learn(
        &mut self,
        learner: &mut Learner,
        replay: &mut RemoteReplay,
        stop: &AtomicBool,
    ) -> Result<()> {
        let config = self.config;
        let pace = parts::pace(config);
        while learner.updates() < pace.planned() && !stop.load(Ordering::SeqCst) {
            let info = replay.info()?;
            self.stats.replay_items.set(info.size);
            let done = catch_up(
                learner,
                replay,
                &pace,
                info.inserts,
                config.learner.batch_size,
                &mut |learner, update| self.updated(learner, update, &info, stop),
            )?;
            count_to(&self.stats.replay_reconnects, replay.stats().reconnects);
            if done == 0 {
                let waiting = Instant::now();
                // In lockstep the actor waits for this learner at every step.
                std::thread::sleep(if config.distributed.lockstep {
                    LOCKSTEP_IDLE
                } else {
                    IDLE
                });
                self.stats
                    .wait_seconds
                    .inc_by(waiting.elapsed().as_secs_f64());
            }
        }
        Ok(())
    }
}
