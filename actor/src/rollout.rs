//! Episodes: scene → perception → policy → Shovel-and-Grasp → reward (eq. 8) → transition.

use fa_ddqn_perception::FixtureUpdate;
use fa_ddqn_replay::transition::Transition;
use fa_ddqn_sim::{Action, Env, EpisodeEnd, SceneGenerator, SceneSpec, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;
use tracing::debug;

use crate::error::ActorError;
use crate::perceiver::{Perceived, Perceiver};
use crate::policy::{Choice, Policy};

/// The reward of eq. 8.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// For a successful grasp of the target.
    pub grasp_success: f32,
    /// For changing the acted-on object's fixture likelihood by more than the threshold.
    pub likelihood_change: f32,
    /// The likelihood-change threshold.
    pub likelihood_threshold: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            grasp_success: 1.0,
            likelihood_change: 0.25,
            likelihood_threshold: 0.2,
        }
    }
}

impl RewardConfig {
    /// Eq. 8 for one step.
    pub fn reward(&self, grasp_success: bool, update: Option<&FixtureUpdate>) -> f32 {
        if grasp_success {
            self.grasp_success
        } else if update
            .is_some_and(|u| u.likelihood_changed_by_more_than(self.likelihood_threshold))
        {
            self.likelihood_change
        } else {
            0.0
        }
    }
}

/// Where episodes get their scenes.
#[derive(Debug, Clone)]
pub enum SceneSource {
    /// A built-in generator.
    Generator(SceneGenerator),
    /// A fixed scene spec (random placements still draw from the episode seed).
    Spec(Box<SceneSpec>),
}

impl SceneSource {
    fn env(&self, sim: &SimConfig, seed: u64) -> Result<Env, ActorError> {
        Ok(match self {
            Self::Generator(g) => Env::generate(sim, *g, seed)?,
            Self::Spec(spec) => Env::new(sim, spec, seed)?,
        })
    }
}

/// One executed step.
#[derive(Debug, Clone)]
pub struct StepRecord {
    /// The transition for the replay.
    pub transition: Transition,
    /// How the action was chosen.
    pub choice: Choice,
    /// Whether the target was grasped.
    pub grasp_success: bool,
    /// Set on the episode's last step.
    pub end: Option<EpisodeEnd>,
    /// The acting network's values of this step, when the rollout estimates them
    /// ([`Rollout::estimate_values`]) and the policy has a network.
    pub values: Option<StepValues>,
}

/// The acting network's own view of one transition: what it expected of the action taken
/// and what it expects of the next state. Enough for a locally computed TD error, the
/// initial priority of Ape-X's actors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepValues {
    /// Q(s, a) of the executed action.
    pub taken: f32,
    /// max over valid a' of Q(s', a'); `None` when s' is terminal or has no valid action.
    pub next: Option<f32>,
}

impl StepValues {
    /// The one-step TD error r + γ·max Q(s', ·) − Q(s, a) (the bootstrap term left out
    /// where `next` is `None`).
    pub fn td_error(&self, reward: f32, gamma: f64) -> f64 {
        let bootstrap = self.next.map_or(0.0, |v| gamma * f64::from(v));
        f64::from(reward) + bootstrap - f64::from(self.taken)
    }
}

/// One actor's running episode.
pub struct Rollout {
    sim: SimConfig,
    perceiver: Perceiver,
    reward: RewardConfig,
    rng: ChaCha8Rng,
    name: String,
    episode: u64,
    current: Option<(Env, Perceived)>,
    estimate_values: bool,
    /// The policy's Q-maps of the current perception, computed for the last step's
    /// [`StepValues::next`] and reused by the next choice.
    current_maps: Option<Tensor>,
}

impl std::fmt::Debug for Rollout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Rollout")
            .field("name", &self.name)
            .field("episode", &self.episode)
            .field("running", &self.current.is_some())
            .finish_non_exhaustive()
    }
}

impl Rollout {
    /// An actor called `name` whose episodes and exploration draw from `seed`.
    pub fn new(
        sim: &SimConfig,
        perceiver: Perceiver,
        reward: &RewardConfig,
        seed: u64,
        name: &str,
    ) -> Self {
        Self {
            sim: sim.clone(),
            perceiver,
            reward: reward.clone(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            name: name.to_string(),
            episode: 0,
            current: None,
            estimate_values: false,
            current_maps: None,
        }
    }

    /// Makes every step also report the acting network's [`StepValues`] (one more forward
    /// pass on the next state per step, whose Q-maps the next choice then reuses).
    pub fn estimate_values(mut self, on: bool) -> Self {
        self.estimate_values = on;
        self
    }

    /// Forgets Q-maps computed with the policy's previous weights; call it after loading
    /// new weights into the policy's network.
    pub fn weights_changed(&mut self) {
        self.current_maps = None;
    }

    /// Episodes started so far.
    pub fn episodes(&self) -> u64 {
        self.episode
    }

    /// The random generator (its state is part of a training checkpoint).
    pub fn rng(&self) -> &ChaCha8Rng {
        &self.rng
    }

    /// Replaces the random generator (when resuming).
    pub fn set_rng(&mut self, rng: ChaCha8Rng) {
        self.rng = rng;
    }

    /// Sets the episode counter (when resuming).
    pub fn set_episodes(&mut self, episodes: u64) {
        self.episode = episodes;
    }

    /// The perceiver.
    pub fn perceiver_mut(&mut self) -> &mut Perceiver {
        &mut self.perceiver
    }

    /// Abandons the running episode; the next step starts a new one.
    pub fn abandon_episode(&mut self) {
        self.current = None;
        self.current_maps = None;
    }

    /// Starts an episode from `scenes` with seed `seed` and returns its first perception.
    pub fn start_episode(
        &mut self,
        scenes: &SceneSource,
        seed: u64,
    ) -> Result<&Perceived, ActorError> {
        let env = scenes.env(&self.sim, seed)?;
        let perceived = self.perceiver.reset(&env.observe())?;
        self.episode += 1;
        self.current_maps = None;
        let (_, perceived) = self.current.insert((env, perceived));
        Ok(perceived)
    }

    /// The current episode's environment and perception, if one is running.
    pub fn current(&self) -> Option<(&Env, &Perceived)> {
        self.current.as_ref().map(|(e, p)| (e, p))
    }

    /// Runs one step of the current episode (starting one from `scenes` if none runs).
    pub fn step(
        &mut self,
        policy: &Policy,
        epsilon: f64,
        scenes: &SceneSource,
    ) -> Result<StepRecord, ActorError> {
        if self.current.is_none() {
            let seed = self.rng.random();
            self.start_episode(scenes, seed)?;
        }
        let Some((mut env, before)) = self.current.take() else {
            return Err(ActorError::config("rollout", "no episode is running"));
        };
        let maps = match (self.estimate_values, self.current_maps.take()) {
            (false, _) => None,
            (true, Some(maps)) => Some(maps),
            (true, None) => policy.q_maps(&before)?,
        };
        let choice = policy.choose_with_maps(&before, maps.as_ref(), epsilon, &mut self.rng)?;
        let a = choice.action;
        let angle = self.sim.rotations.angle_deg(a.rotation as usize);
        let action = Action::from_pixel(&self.sim.workspace, a.row as usize, a.col as usize, angle)
            .map_err(fa_ddqn_sim::SimError::from)?;
        let outcome = env.step(action)?;
        let obs = env.observe();
        let (after, update) = if outcome.refused.is_some() {
            // Nothing was touched: no evidence for Algorithm 1.
            (self.perceiver.refresh(&obs)?, None)
        } else {
            let (after, update) = self.perceiver.after_action(&action, &obs)?;
            (after, Some(update))
        };
        let reward = self.reward.reward(outcome.grasp_success, update.as_ref());
        let terminal = matches!(
            outcome.end,
            Some(EpisodeEnd::GraspSuccess | EpisodeEnd::TargetOutOfWorkspace)
        );
        debug!(
            actor = %self.name,
            episode = self.episode,
            step = outcome.step,
            row = a.row,
            col = a.col,
            rotation = a.rotation,
            explored = choice.explored,
            reward,
            end = ?outcome.end,
            "actor step"
        );
        let values = match maps {
            Some(maps) => {
                let taken = policy.value_of(&maps, a).unwrap_or(0.0);
                let next = if terminal {
                    None
                } else {
                    let next_maps = policy.q_maps(&after)?;
                    let next = next_maps
                        .as_ref()
                        .and_then(|m| policy.best_value(&after, m));
                    if outcome.end.is_none() {
                        self.current_maps = next_maps;
                    }
                    next
                };
                Some(StepValues { taken, next })
            }
            None => None,
        };
        let transition = Transition {
            state: before.stored,
            action: a,
            reward,
            next_state: after.stored.clone(),
            terminal,
            actor: self.name.clone(),
            episode: self.episode,
            step: outcome.step,
        };
        if outcome.end.is_none() {
            self.current = Some((env, after));
        }
        Ok(StepRecord {
            transition,
            choice,
            grasp_success: outcome.grasp_success,
            end: outcome.end,
            values,
        })
    }
}
