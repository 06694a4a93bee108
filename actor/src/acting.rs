//! The actor loop: the one place where steps are taken, stored and handed on. The embedded
//! `train` mode and the distributed `actor` role both run it; they differ only in their
//! [`ActorDriver`]: its [`TransitionSink`] (an in-process table, a replay server, shared
//! memory) and what happens between steps (learning and copying weights in process, or
//! polling the learner's weight service).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use fa_ddqn_experience::{ExperienceError, TransitionSink};

use crate::error::ActorError;
use crate::policy::Policy;
use crate::priority::InitialPriority;
use crate::rollout::{Rollout, SceneSource, StepRecord};
use crate::schedule::CurriculumConfig;

/// What an actor acts with: its episodes and its policy.
pub struct Acting {
    /// Episodes, perception and rewards.
    pub rollout: Rollout,
    /// The ε-greedy policy (its network is what drivers refresh).
    pub policy: Policy,
}

/// How the loop sets each step's exploration rate and priority.
pub struct ActingRules<'a> {
    /// Scene families by step count.
    pub curriculum: &'a CurriculumConfig,
    /// ε at a step count (the schedule, or an Ape-X actor's constant).
    pub epsilon: &'a dyn Fn(u64) -> f64,
    /// The priority each transition is stored with.
    pub initial_priority: InitialPriority,
    /// Discount of a locally computed TD error.
    pub gamma: f64,
    /// Added to a locally computed |δ|.
    pub priority_epsilon: f64,
}

/// One step the loop took and stored, as its driver sees it.
pub struct Stepped<'a> {
    /// The step count the schedule used (the cluster's in distributed mode).
    pub at: u64,
    /// ε of the step.
    pub epsilon: f64,
    /// Where the episode's scene came from.
    pub scenes: &'a SceneSource,
    /// What happened (its transition is the one stored).
    pub record: &'a StepRecord,
    /// Time spent choosing the priority and storing the transition.
    pub storing: Duration,
    /// The key the store acknowledged the transition under (`None` where the store gives
    /// none, as the shared-memory transport).
    pub key: Option<u64>,
}

/// What happens around the steps: where transitions go, where the schedule stands, and what
/// follows each step.
pub trait ActorDriver {
    /// The driver's error; the loop's own failures convert into it.
    type Error: From<ActorError> + From<ExperienceError>;
    /// Where transitions go.
    fn sink(&mut self) -> &mut dyn TransitionSink;
    /// The step count the next step is taken at, or `None` when the actor is done.
    fn next_step(&mut self) -> Result<Option<u64>, Self::Error>;
    /// After each stored step: learning, weight refreshes, metrics, checkpoints.
    fn stepped(&mut self, acting: &mut Acting, step: &Stepped<'_>) -> Result<(), Self::Error>;
}

/// What one run of the loop did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ActingSummary {
    /// Steps taken.
    pub steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Of which ended in a grasp.
    pub successes: u64,
    /// Whether `stop` ended it.
    pub interrupted: bool,
}

/// Runs the actor loop: until the driver says it is done or `stop` is raised, takes a step
/// (a new episode's scene from the curriculum at the current step count), stores its
/// transition in the driver's sink with its initial priority, and hands it to the driver.
pub fn run_actor_loop<D: ActorDriver>(
    acting: &mut Acting,
    rules: &ActingRules<'_>,
    driver: &mut D,
    stop: &AtomicBool,
) -> Result<ActingSummary, D::Error> {
    let mut summary = ActingSummary::default();
    let mut scenes: Option<SceneSource> = None;
    while let Some(at) = driver.next_step()? {
        if stop.load(Ordering::SeqCst) {
            summary.interrupted = true;
            break;
        }
        let source = match scenes.take() {
            Some(source) if acting.rollout.current().is_some() => source,
            _ => SceneSource::Generator(rules.curriculum.generator(at, acting.rollout.episodes())),
        };
        let source = scenes.insert(source);
        let epsilon = (rules.epsilon)(at);
        let record = acting.rollout.step(&acting.policy, epsilon, source)?;
        let storing = Instant::now();
        let sink = driver.sink();
        let priority =
            rules
                .initial_priority
                .of(&record, rules.gamma, rules.priority_epsilon, sink)?;
        // The payloads are reference-counted: this clone copies no image.
        let key = sink.insert(record.transition.clone(), priority)?;
        let storing = storing.elapsed();
        summary.steps += 1;
        if record.end.is_some() {
            summary.episodes += 1;
            summary.successes += u64::from(record.grasp_success);
        }
        let step = Stepped {
            at,
            epsilon,
            scenes: source,
            record: &record,
            storing,
            key,
        };
        driver.stepped(acting, &step)?;
    }
    Ok(summary)
}
