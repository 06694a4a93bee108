//! `fa-ddqn train`, embedded mode: the actor, the replay and the learner in one process,
//! connected through the experience interfaces (`fa_ddqn_experience::TransitionSink`,
//! `ExperienceSource`) the distributed roles use. Writes a run directory:
//!
//! ```text
//! <run_dir>/config.toml            resolved config (every value)
//! <run_dir>/siamese.safetensors    Ψ_T (trained first when none is configured)
//! <run_dir>/metrics.csv            one row per iteration
//! <run_dir>/checkpoints/iter-NNNNNNNN/
//!     policy.safetensors           the online Q-network (what `eval` and actors load)
//!     learner.safetensors          online + target networks + optimiser state
//!     replay/                      replay checkpoint (items, priorities, counters)
//!     state.json                   iteration, episode, ε, random-generator states
//! ```

use std::collections::VecDeque;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use fa_ddqn_actor::{
    Acting, ActorDriver, Perceiver, Rollout, SceneSource, Stepped, run_actor_loop,
};
use fa_ddqn_experience::{ExperienceSource, TransitionSink};
use fa_ddqn_learner::{LearnStep, Learner, catch_up};
use fa_ddqn_models::QNetwork;
use fa_ddqn_models::weights::copy_variables;
use fa_ddqn_replay::{Checkpointer, LocalReplay, ReplayStore};
use fa_ddqn_sim::EpisodeEnd;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{RunConfig, SelectionConfig};
use crate::error::{IoContext as _, Result, TrainingError, corrupt_state, report};
use crate::parts::{self, build_learner};
use crate::run_dir::{
    REPLAY_DIR, latest_checkpoint, open_metrics, prepare_run_dir, read_checkpoint_state,
    restore_learner, write_checkpoint,
};
use crate::systems::System;

/// What a finished (or interrupted) run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Iterations done in all (across resumes).
    pub iterations: u64,
    /// Episodes finished in this invocation.
    pub episodes: u64,
    /// Of which ended in a grasp.
    pub successes: u64,
    /// The last checkpoint written.
    pub checkpoint: PathBuf,
    /// Whether it stopped early on request.
    pub interrupted: bool,
}

/// Counters a checkpoint restores besides the networks and the replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RunState {
    iteration: u64,
    episodes: u64,
    system: System,
    rng_seed: Vec<u8>,
    rng_stream: u64,
    rng_word_pos: String,
}

impl RunState {
    fn rng(&self) -> Result<ChaCha8Rng> {
        use rand::SeedableRng;
        let seed: [u8; 32] = self
            .rng_seed
            .clone()
            .try_into()
            .map_err(|_| corrupt_state("rng_seed must be 32 bytes"))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.rng_stream);
        rng.set_word_pos(
            self.rng_word_pos
                .parse()
                .map_err(|_| corrupt_state("bad rng_word_pos"))?,
        );
        Ok(rng)
    }
}

/// Called with each iteration's metrics (progress bars, logs).
pub trait Progress {
    /// After each iteration.
    fn iteration(&mut self, row: &MetricsRow);
    /// When finished.
    fn finish(&mut self) {}
}

/// Progress reporting that shows nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn iteration(&mut self, _row: &MetricsRow) {}
}

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricsRow {
    /// Iteration (from 0).
    pub iteration: u64,
    /// Scene family of the episode.
    pub scenes: &'static str,
    /// ε used.
    pub epsilon: f64,
    /// Episode number (from 1).
    pub episode: u64,
    /// Step within the episode.
    pub step: u32,
    /// Reward (eq. 8).
    pub reward: f32,
    /// Whether the action was random.
    pub explored: bool,
    /// Episode end, when this step ended it.
    pub end: &'static str,
    /// Whether the target was grasped.
    pub grasp_success: bool,
    /// Why the step earned its reward: `grasp`, `likelihood`, `target-lost` or `none`.
    pub reward_cause: &'static str,
    /// The ground-truth role of the object acted on (`target`, `fixture`, `decoy`,
    /// `clutter`), `refused`, or `none` (touched nothing): a diagnostic the policy never sees.
    pub acted_on: &'static str,
    /// The acting network's Q-value of a greedy action (empty for a random one): compare
    /// it with the return the episode then earned.
    pub q_chosen: Option<f64>,
    /// Learning loss (empty before learning starts).
    pub loss: Option<f64>,
    /// Global gradient norm of the last update, before clipping.
    pub grad_norm: Option<f64>,
    /// Mean Q(s, a) of the batch.
    pub mean_q: Option<f64>,
    /// Replay size.
    pub replay_size: usize,
    /// Success rate of the last 20 finished episodes.
    pub recent_success: f64,
    /// The learning rate of the last update (`[learner.lr_schedule]` applied; empty before
    /// learning starts).
    pub learning_rate: Option<f64>,
    /// Seconds since the start of this invocation.
    pub elapsed_s: f64,
}

const CSV_HEADER: &str = "iteration,scenes,epsilon,episode,step,reward,explored,end,grasp_success,reward_cause,acted_on,q_chosen,loss,grad_norm,mean_q,replay_size,recent_success,learning_rate,elapsed_s";

impl MetricsRow {
    fn csv(&self) -> String {
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
        format!(
            "{},{},{:.5},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{:.2}",
            self.iteration,
            self.scenes,
            self.epsilon,
            self.episode,
            self.step,
            self.reward,
            self.explored,
            self.end,
            self.grasp_success,
            self.reward_cause,
            self.acted_on,
            opt(self.q_chosen),
            opt(self.loss),
            opt(self.grad_norm),
            opt(self.mean_q),
            self.replay_size,
            self.recent_success,
            self.learning_rate
                .map(|v| format!("{v:e}"))
                .unwrap_or_default(),
            self.elapsed_s
        )
    }
}

/// Runs (or, with `resume`, continues) training as `config` says until its iterations are
/// done or `stop` is raised; checkpoints at the end either way.
pub fn train(
    config: &RunConfig,
    resume: bool,
    stop: &AtomicBool,
    progress: &mut dyn Progress,
) -> Result<TrainSummary> {
    let t = &config.train;
    let system = t.system;
    if !system.learns() {
        return Err(TrainingError::Refused(format!(
            "system `{system}` has nothing to train; evaluate it directly with `fa-ddqn eval --system {system}`"
        )));
    }
    let run_dir = &t.run_dir;
    let resume_from = if resume {
        Some(resume_point(run_dir)?)
    } else {
        None
    };
    prepare_run_dir(config)?;
    let (mut acting, learner, replay, start) = build_parts(config, resume_from.as_deref())?;

    let mut driver = Embedded {
        config,
        learner,
        replay,
        metrics: open_metrics(run_dir, resume.then_some(start), CSV_HEADER)?,
        progress,
        checkpoints: CheckpointPlan {
            run_dir,
            system,
            keep: t.keep_checkpoints,
            selection: &t.selection,
        },
        iteration: start,
        began: Instant::now(),
        recent: VecDeque::new(),
    };
    let epsilon = |at: u64| t.epsilon.at(at);
    let acted = run_actor_loop(
        &mut acting,
        &parts::rules(config, &epsilon),
        &mut driver,
        stop,
    )?;
    driver
        .metrics
        .flush()
        .io("write", &run_dir.join("metrics.csv"))?;
    let iteration = driver.iteration;
    let last_checkpoint =
        driver
            .checkpoints
            .write(iteration, &driver.learner, &driver.replay, &acting.rollout)?;
    write_curves(run_dir, config, !acted.interrupted);
    driver.progress.finish();
    Ok(TrainSummary {
        run_dir: run_dir.clone(),
        iterations: iteration,
        episodes: acted.episodes,
        successes: acted.successes,
        checkpoint: last_checkpoint,
        interrupted: acted.interrupted,
    })
}

/// The newest complete checkpoint of `run_dir`, for `--resume`.
fn resume_point(run_dir: &Path) -> Result<PathBuf> {
    latest_checkpoint(run_dir)?.ok_or_else(|| {
        TrainingError::Refused(format!(
            "--resume: `{}` holds no complete checkpoint",
            run_dir.join("checkpoints").display()
        ))
    })
}

/// The embedded run's actor side, learner and in-process replay, restored from
/// `resume_from` when given, and the iteration to start from.
fn build_parts(
    config: &RunConfig,
    resume_from: Option<&Path>,
) -> Result<(Acting, Learner, LocalReplay, u64)> {
    let t = &config.train;
    let device = t.device.device()?;
    let similarity = crate::siamese::load_or_train(config, &t.run_dir)?;
    let perceiver = Perceiver::new(&config.perception, &config.sim, similarity)?;
    let mut learner = build_learner(config, device)?;
    let mut policy_net = QNetwork::new(&config.model, &config.qnet_geometry(), device)?;
    let mut rollout = parts::rollout(config, perceiver, t.seed, "actor-0");
    let store = Arc::new(ReplayStore::new(&config.replay_config())?);
    let replay = LocalReplay::new(
        Arc::clone(&store),
        Duration::from_millis(config.replay.insert_timeout_ms),
    )?;
    let mut start = 0;
    if let Some(dir) = resume_from {
        let state: RunState = read_checkpoint_state(dir, "an embedded run's checkpoint state")?;
        restore_learner(&mut learner, dir, state.system, t.system)?;
        Checkpointer::restore(&store, &dir.join(REPLAY_DIR)).map_err(|source| {
            TrainingError::RestoreReplay {
                dir: dir.to_owned(),
                source,
            }
        })?;
        rollout.set_rng(state.rng()?);
        rollout.set_episodes(state.episodes);
        start = state.iteration;
        tracing::info!(checkpoint = %dir.display(), iteration = start, "resumed");
    }
    copy_variables(learner.online().var_store(), policy_net.var_store_mut())?;
    let acting = Acting {
        rollout,
        policy: parts::policy(config, policy_net),
    };
    Ok((acting, learner, replay, start))
}

/// The embedded loop between actor steps: learning on the in-process replay, copying the
/// weights into the actor's policy, a metrics row per step, periodic checkpoints.
struct Embedded<'a> {
    config: &'a RunConfig,
    learner: Learner,
    replay: LocalReplay,
    metrics: fs::File,
    progress: &'a mut dyn Progress,
    checkpoints: CheckpointPlan<'a>,
    iteration: u64,
    began: Instant,
    /// Successes of the last 20 episodes, for the progress display.
    recent: VecDeque<bool>,
}

impl ActorDriver for Embedded<'_> {
    type Error = TrainingError;

    fn sink(&mut self) -> &mut dyn TransitionSink {
        &mut self.replay
    }

    fn next_step(&mut self) -> Result<Option<u64>> {
        Ok((self.iteration < self.config.train.iterations).then_some(self.iteration))
    }

    fn stepped(&mut self, acting: &mut Acting, stepped: &Stepped<'_>) -> Result<()> {
        let (config, t) = (self.config, &self.config.train);
        let record = stepped.record;
        let iteration = self.iteration;
        // The last update's figures for the metrics row (none before learning starts).
        let mut last: Option<LearnStep> = None;
        catch_up::<TrainingError>(
            &mut self.learner,
            &mut self.replay,
            &parts::pace(config),
            iteration + 1,
            config.learner.batch_size,
            &mut |_, update| {
                last = Some(update.step.clone());
                Ok(true)
            },
        )?;
        let replay_size = self.replay.stored()?;
        if (iteration + 1).is_multiple_of(t.weight_sync_every)
            && let Some(net) = acting.policy.network_mut()
        {
            copy_variables(self.learner.online().var_store(), net.var_store_mut())?;
            acting.rollout.weights_changed();
        }
        if record.end.is_some() {
            self.recent.push_back(record.grasp_success);
            if self.recent.len() > 20 {
                self.recent.pop_front();
            }
        }
        let tr = &record.transition;
        let row = MetricsRow {
            iteration,
            scenes: match stepped.scenes {
                SceneSource::Generator(g) => g.name(),
                SceneSource::Spec(_) => "file",
            },
            epsilon: stepped.epsilon,
            episode: tr.episode,
            step: tr.step,
            reward: tr.reward,
            explored: record.choice.explored,
            end: record.end.map(EpisodeEnd::name).unwrap_or_default(),
            grasp_success: record.grasp_success,
            reward_cause: record.reward_cause.name(),
            acted_on: fa_ddqn_actor::acted_on_name(record.acted_on, record.refused),
            q_chosen: record.choice.q.map(f64::from),
            loss: last.as_ref().map(|l| l.loss),
            grad_norm: last.as_ref().map(|l| l.grad_norm),
            mean_q: last.as_ref().map(|l| l.mean_q),
            replay_size,
            recent_success: if self.recent.is_empty() {
                0.0
            } else {
                self.recent.iter().filter(|&&s| s).count() as f64 / self.recent.len() as f64
            },
            learning_rate: last.as_ref().map(|l| l.learning_rate),
            elapsed_s: self.began.elapsed().as_secs_f64(),
        };
        // One write per row (`open_csv`): whole or absent if the process is killed.
        let line = format!("{}\n", row.csv());
        self.metrics
            .write_all(line.as_bytes())
            .io("write", &t.run_dir.join("metrics.csv"))?;
        self.progress.iteration(&row);
        self.iteration += 1;
        let done = self.iteration;
        if t.checkpoint_every > 0 && done.is_multiple_of(t.checkpoint_every) && done < t.iterations
        {
            self.checkpoints
                .write(done, &self.learner, &self.replay, &acting.rollout)?;
            write_curves(&t.run_dir, config, false);
        }
        Ok(())
    }
}

/// The run's learning curves from its `metrics.csv`: `learning-curves.png` and the
/// TensorBoard scalars of the windows completed since the last call under `tensorboard/`
/// (the last partial window too when `finished`). A failure is logged, not fatal: the
/// curves are a view of the metrics.
pub(crate) fn write_curves(run_dir: &Path, config: &RunConfig, finished: bool) {
    let (gamma, window) = (config.learner.gamma, config.train.curve_window);
    let csv = run_dir.join("metrics.csv");
    let (png, tb) = (
        run_dir.join("learning-curves.png"),
        run_dir.join("tensorboard"),
    );
    let warn = |what: &str, e: TrainingError| {
        tracing::warn!(error = %report(&e), "cannot write the {what}");
    };
    match crate::curves::write_curves_and_tensorboard(&csv, &png, &tb, gamma, window, finished) {
        Ok((drawn, scalars)) => {
            if let Err(e) = drawn {
                warn("learning curves", e);
            }
            if let Err(e) = scalars {
                warn("TensorBoard scalars", e);
            }
        }
        Err(e) => warn("learning curves", e),
    }
}

/// Where and how a run writes its checkpoints.
struct CheckpointPlan<'a> {
    run_dir: &'a Path,
    system: System,
    keep: usize,
    selection: &'a SelectionConfig,
}

impl CheckpointPlan<'_> {
    fn write(
        &self,
        iteration: u64,
        learner: &Learner,
        replay: &LocalReplay,
        rollout: &Rollout,
    ) -> Result<PathBuf> {
        let rng = rollout.rng();
        let state = RunState {
            iteration,
            episodes: rollout.episodes(),
            system: self.system,
            rng_seed: rng.get_seed().to_vec(),
            rng_stream: rng.get_stream(),
            rng_word_pos: rng.get_word_pos().to_string(),
        };
        let retained = |n: u64| self.selection.is_candidate(n);
        write_checkpoint(
            self.run_dir,
            iteration,
            self.keep,
            &retained,
            &state,
            |tmp| {
                learner.save(tmp)?;
                Checkpointer::new(tmp.join(REPLAY_DIR), 1).write(replay.store())?;
                Ok(())
            },
        )
    }
}

/// Raises `stop` on Ctrl-C or SIGTERM.
pub fn stop_on_signal() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || {
        flag.store(true, Ordering::SeqCst);
    })
    .map_err(TrainingError::Signal)?;
    Ok(stop)
}
