//! Episodes: scene → perception → policy → Shovel-and-Grasp → reward (eq. 8) → transition.

use fa_ddqn_check::{at_most, non_negative};
use fa_ddqn_experience::{GridAction, Transition};
use fa_ddqn_perception::FixtureUpdate;
use fa_ddqn_sim::{Action, Env, EpisodeEnd, Role, SceneGenerator, SceneSpec, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;
use tracing::debug;

use crate::error::ActorError;
use crate::perceiver::{Perceived, Perceiver, majority_object};
use crate::policy::{Choice, Policy};

/// How the fixture-likelihood term of the reward is paid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shaping {
    /// Eq. 8 as the paper writes it: `likelihood_change` whenever the acted-on object's
    /// likelihood changes by more than the threshold, each time, whatever the object
    /// (pushing the target off the table included). Can be farmed: every first push of an
    /// object pays, and pin/move cycles pay again.
    Paper,
    /// `likelihood_change` only for the first evidence about an object: the acted-on object
    /// was still at the neutral prior (0.5) and its likelihood changed by more than the
    /// threshold. At most once per object per episode; never for losing the target.
    FirstEvidence,
    /// Potential-based shaping (Ng, Harada and Russell 1999), which leaves the optimal policy
    /// unchanged and so cannot be farmed: `γ·Φ(s') − Φ(s)` with
    /// `Φ(s) = likelihood_change · Σ_o |l_o − 0.5| / 0.5` over the tracked objects, and
    /// `Φ = 0` in terminal states.
    Potential,
    /// No shaping term: +1 for a grasp, 0 otherwise (TO-DQN's sparse reward).
    None,
}

/// Why a step earned its reward (a column of `metrics.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardCause {
    /// The target was grasped.
    Grasp,
    /// The shaping term (eq. 8's likelihood change, or the potential difference).
    Likelihood,
    /// The target left the workspace (`target_lost`).
    TargetLost,
    /// The action moved nothing (`no_effect`).
    NoEffect,
    /// Nothing.
    Nothing,
}

impl RewardCause {
    /// The name written to `metrics.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Grasp => "grasp",
            Self::Likelihood => "likelihood",
            Self::TargetLost => "target-lost",
            Self::NoEffect => "no-effect",
            Self::Nothing => "none",
        }
    }
}

/// The reward of eq. 8 and its variants ([`Shaping`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// For a successful grasp of the target.
    pub grasp_success: f32,
    /// For changing the acted-on object's fixture likelihood by more than the threshold
    /// (the scale of Φ with `shaping = "potential"`).
    pub likelihood_change: f32,
    /// The likelihood-change threshold.
    pub likelihood_threshold: f32,
    /// How the likelihood term is paid.
    pub shaping: Shaping,
    /// The reward of a step that pushes the target out of the workspace, in every mode but
    /// `paper` (which pays eq. 8's likelihood term there, as written). At most 0.
    pub target_lost: f32,
    /// Added to the reward of a step whose action moved nothing (refused, or the heightmap
    /// changed by less than [`NO_EFFECT_HEIGHT_M`] everywhere: the finger pushed an anchored
    /// object head on), in every mode. At most 0; 0 (the default) leaves eq. 8 as written.
    pub no_effect: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            grasp_success: 1.0,
            likelihood_change: 0.25,
            likelihood_threshold: 0.2,
            shaping: Shaping::Paper,
            target_lost: 0.0,
            no_effect: 0.0,
        }
    }
}

/// What the reward of one step is computed from.
#[derive(Debug, Clone, Copy)]
pub struct RewardInputs<'a> {
    /// The target was grasped.
    pub grasp_success: bool,
    /// The target left the workspace.
    pub target_lost: bool,
    /// The action moved nothing (see [`RewardConfig::no_effect`]).
    pub no_effect: bool,
    /// Whether s' is terminal.
    pub terminal: bool,
    /// Algorithm 1's update (`None`: a refused action).
    pub update: Option<&'a FixtureUpdate>,
    /// Fixture likelihoods of the tracked objects before the step.
    pub before: &'a [f32],
    /// ... and after it.
    pub after: &'a [f32],
    /// The discount γ (potential-based shaping).
    pub gamma: f64,
}

impl RewardConfig {
    /// Checks ranges, naming the field by its key in a run config (`reward.target_lost`).
    pub fn validate(&self) -> Result<(), ActorError> {
        non_negative("reward.grasp_success", self.grasp_success)?;
        non_negative("reward.likelihood_change", self.likelihood_change)?;
        non_negative("reward.likelihood_threshold", self.likelihood_threshold)?;
        at_most("reward.target_lost", self.target_lost, 0.0)
            .map_err(|e| e.because("losing the target is never rewarded"))?;
        at_most("reward.no_effect", self.no_effect, 0.0)
            .map_err(|e| e.because("moving nothing is never rewarded"))?;
        Ok(())
    }

    /// Eq. 8 as the paper writes it, for one step.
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

    /// The reward of one step under the configured [`Shaping`] plus the `no_effect` term,
    /// and why (the no-effect cause only where nothing else paid).
    pub fn reward_of(&self, step: RewardInputs<'_>) -> (f32, RewardCause) {
        let (r, cause) = self.shaped_reward_of(step);
        if step.no_effect && !step.grasp_success && self.no_effect != 0.0 {
            let cause = if cause == RewardCause::Nothing {
                RewardCause::NoEffect
            } else {
                cause
            };
            return (r + self.no_effect, cause);
        }
        (r, cause)
    }

    /// [`Self::reward_of`] without the `no_effect` term.
    fn shaped_reward_of(&self, step: RewardInputs<'_>) -> (f32, RewardCause) {
        if step.grasp_success {
            let mut r = self.grasp_success;
            if self.shaping == Shaping::Potential {
                r -= self.potential(step.before);
            }
            return (r, RewardCause::Grasp);
        }
        if self.shaping == Shaping::Paper {
            let r = self.reward(false, step.update);
            let cause = if r != 0.0 {
                RewardCause::Likelihood
            } else if step.target_lost {
                RewardCause::TargetLost
            } else {
                RewardCause::Nothing
            };
            return (r, cause);
        }
        if step.target_lost {
            let mut r = self.target_lost;
            if self.shaping == Shaping::Potential {
                r -= self.potential(step.before);
            }
            return (r, RewardCause::TargetLost);
        }
        let shaped = match self.shaping {
            Shaping::Paper | Shaping::None => 0.0,
            Shaping::FirstEvidence => {
                let first = step.update.is_some_and(|u| {
                    u.acted_on_before
                        .is_some_and(|l| (l - fa_ddqn_perception::PRIOR_LIKELIHOOD).abs() < 1e-6)
                        && u.likelihood_changed_by_more_than(self.likelihood_threshold)
                });
                if first { self.likelihood_change } else { 0.0 }
            }
            Shaping::Potential => {
                let next = if step.terminal {
                    0.0
                } else {
                    self.potential(step.after)
                };
                (step.gamma * f64::from(next)) as f32 - self.potential(step.before)
            }
        };
        let cause = if shaped.abs() > 1e-6 {
            RewardCause::Likelihood
        } else {
            RewardCause::Nothing
        };
        (shaped, cause)
    }

    /// Φ of potential-based shaping: `likelihood_change · Σ_o |l_o − 0.5| / 0.5`.
    fn potential(&self, likelihoods: &[f32]) -> f32 {
        let prior = fa_ddqn_perception::PRIOR_LIKELIHOOD;
        self.likelihood_change
            * likelihoods
                .iter()
                .map(|l| (l - prior).abs() / prior)
                .sum::<f32>()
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
    /// Why the step earned its reward.
    pub reward_cause: RewardCause,
    /// The ground-truth role of the object the finger acted on (`None`: it touched nothing
    /// or the action was refused). A diagnostic from the simulator: the policy never sees it.
    pub acted_on: Option<Role>,
    /// Whether the simulator refused the action.
    pub refused: bool,
    /// What Algorithm 1 holds after the step, object by object, beside each segmented
    /// object's ground-truth role. A diagnostic from the simulator: the policy never sees it.
    pub beliefs: Vec<Belief>,
}

/// A step's `acted_on` word in CSV files: `refused`, the acted-on object's role
/// (`target`, `fixture`, `decoy`, `clutter`) or `none`.
pub fn acted_on_name(acted_on: Option<Role>, refused: bool) -> &'static str {
    if refused {
        return "refused";
    }
    acted_on.map_or("none", Role::name)
}

/// Algorithm 1's view of one segmented object after a step, beside the simulator's role of
/// the object its mask mostly shows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Belief {
    /// The role of the object most of the mask shows (`None`: no instance ids, or only the
    /// table).
    pub role: Option<Role>,
    /// Its fixture likelihood (Algorithm 1's, whatever the F channel shows).
    pub likelihood: f32,
    /// Whether Algorithm 1 saw it move by at least δ in this step (likelihood now 0).
    pub moved: bool,
    /// Whether Algorithm 1 counted it in the way of the acted-on object, and it stayed.
    pub in_way: bool,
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

/// Which actions a rollout leaves out of its next choice because they would do again what
/// they just did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AvoidRepeats {
    /// Nothing is left out: a greedy policy may repeat a refused action to the step limit.
    Off,
    /// The Q-map cells (at their rotations) the simulator refused since the scene last
    /// changed: a refused action moves nothing, so it would be refused again.
    #[default]
    Refused,
    /// Also the cells of actions that moved nothing (the heightmap changed by less than
    /// [`NO_EFFECT_HEIGHT_M`] everywhere: the finger pushed an anchored object head on, or
    /// nothing), until the scene changes.
    NoEffect,
}

/// What the step limit K is to the learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StepLimit {
    /// A truncation: the last transition bootstraps from its next state like any other
    /// (the paper is silent; the state does not show the step count).
    #[default]
    Bootstrap,
    /// The end of the task: the last transition is terminal, so the values learn that
    /// steps run out (an action that changes nothing can no longer hold its value up by
    /// bootstrapping from the same state forever).
    Terminal,
}

/// A heightmap that changed by less than this everywhere did not change (`NoEffect`).
pub const NO_EFFECT_HEIGHT_M: f32 = 0.002;

/// What an episode remembers of its actions that changed nothing, so that the next choices
/// leave them out ([`AvoidRepeats`]): the rollout's, and a policy-service session's (which
/// learns whether an action ran from its client rather than from the simulator).
#[derive(Debug, Clone, Default)]
pub struct RepeatMemory {
    avoid: AvoidRepeats,
    compare_heights: bool,
    repeats: Vec<GridAction>,
    /// The scene's heightmap after the last step (when heights are compared).
    heights: Vec<f32>,
}

impl RepeatMemory {
    /// A memory that leaves out what `avoid` says; with `compare_heights` (implied by
    /// [`AvoidRepeats::NoEffect`]) it also finds the actions that moved nothing.
    pub fn new(avoid: AvoidRepeats, compare_heights: bool) -> Self {
        Self {
            avoid,
            compare_heights: compare_heights || avoid == AvoidRepeats::NoEffect,
            ..Self::default()
        }
    }

    /// Starts an episode whose first heightmap is `heights`.
    pub fn reset(&mut self, heights: &[f32]) {
        self.repeats.clear();
        if self.compare_heights {
            // Only then: no heightmap copy per step otherwise.
            self.heights.clear();
            self.heights.extend_from_slice(heights);
        } else {
            self.heights.clear();
        }
    }

    /// Forgets the episode (nothing is left out until the next [`Self::reset`]).
    pub fn clear(&mut self) {
        self.repeats.clear();
    }

    /// Records that `action` was `refused` (not executed) or ran, leaving the scene at
    /// `heights`; returns whether it moved nothing (heights within [`NO_EFFECT_HEIGHT_M`]
    /// everywhere; always false when heights are not compared).
    pub fn record(&mut self, action: GridAction, refused: bool, heights: &[f32]) -> bool {
        let moved_nothing = self.compare_heights
            && self.heights.len() == heights.len()
            && self
                .heights
                .iter()
                .zip(heights)
                .all(|(a, b)| (a - b).abs() < NO_EFFECT_HEIGHT_M);
        let repeat = match self.avoid {
            AvoidRepeats::Off => false,
            AvoidRepeats::Refused => refused,
            AvoidRepeats::NoEffect => refused || moved_nothing,
        };
        if repeat {
            self.repeats.push(action);
        } else {
            self.repeats.clear();
        }
        if self.compare_heights {
            self.heights.clear();
            self.heights.extend_from_slice(heights);
        }
        moved_nothing
    }

    /// The actions to leave out of the next choice.
    pub fn repeats(&self) -> &[GridAction] {
        &self.repeats
    }
}

/// The paper's γ, the discount a rollout assumes unless told ([`Rollout::discount`]).
pub const DEFAULT_GAMMA: f64 = 0.95;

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
    gamma: f64,
    /// Actions that changed nothing since the scene last changed, as `avoid_repeats` says
    /// (left out of the next choices: they would change nothing again), and the heights
    /// that tell (for `AvoidRepeats::NoEffect` and `reward.no_effect`).
    memory: RepeatMemory,
    step_limit: StepLimit,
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
            gamma: DEFAULT_GAMMA,
            memory: RepeatMemory::new(AvoidRepeats::default(), reward.no_effect != 0.0),
            step_limit: StepLimit::default(),
            current_maps: None,
        }
    }

    /// Which repeated actions the rollout avoids (default: refused ones).
    pub fn avoid_repeats(mut self, avoid: AvoidRepeats) -> Self {
        self.memory = RepeatMemory::new(avoid, self.reward.no_effect != 0.0);
        self
    }

    /// Whether the step limit ends the task for the learner (default: it bootstraps).
    pub fn step_limit(mut self, limit: StepLimit) -> Self {
        self.step_limit = limit;
        self
    }

    /// The discount γ the learner uses (potential-based shaping needs it; default 0.95,
    /// the paper's).
    pub fn discount(mut self, gamma: f64) -> Self {
        self.gamma = gamma;
        self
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
        self.memory.clear();
    }

    /// Starts an episode from `scenes` with seed `seed` and returns its first perception.
    pub fn start_episode(
        &mut self,
        scenes: &SceneSource,
        seed: u64,
    ) -> Result<&Perceived, ActorError> {
        let env = scenes.env(&self.sim, seed)?;
        let (obs, perceived) = self.perceiver.start(&env)?;
        self.memory.reset(&obs.height);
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
            return Err(ActorError::unable("rollout", "no episode is running"));
        };
        let maps = match (self.estimate_values, self.current_maps.take()) {
            (false, _) => None,
            (true, Some(maps)) => Some(maps),
            (true, None) => policy.q_maps(&before)?,
        };
        let choice = policy.choose_with_maps(
            &before,
            maps.as_ref(),
            epsilon,
            &mut self.rng,
            self.memory.repeats(),
        )?;
        let a = choice.action;
        let angle = self.sim.rotations.angle_deg(a.rotation as usize);
        let action = Action::from_pixel(&self.sim.workspace, a.row as usize, a.col as usize, angle)
            .map_err(fa_ddqn_sim::SimError::from)?;
        let outcome = env.step(action)?;
        let obs = self.perceiver.observe(&env)?;
        let moved_nothing = self
            .memory
            .record(a, outcome.refused.is_some(), &obs.height);
        let (after, update) = if outcome.refused.is_some() {
            // Nothing was touched: no evidence for Algorithm 1.
            (self.perceiver.refresh(&obs)?, None)
        } else {
            let (after, update) = self.perceiver.after_action(&action, &obs)?;
            (after, Some(update))
        };
        let terminal = match outcome.end {
            Some(EpisodeEnd::GraspSuccess | EpisodeEnd::TargetOutOfWorkspace) => true,
            Some(EpisodeEnd::StepLimit) => self.step_limit == StepLimit::Terminal,
            None => false,
        };
        let (reward, reward_cause) = self.reward.reward_of(RewardInputs {
            grasp_success: outcome.grasp_success,
            target_lost: outcome.end == Some(EpisodeEnd::TargetOutOfWorkspace),
            no_effect: outcome.refused.is_some() || moved_nothing,
            terminal,
            update: update.as_ref(),
            before: &before.likelihoods,
            after: &after.likelihoods,
            gamma: self.gamma,
        });
        let acted_on = outcome
            .acted_on
            .and_then(|id| env.scene().objects.get(id.index()))
            .map(|o| o.role);
        let roles = &env.scene().objects;
        let beliefs = after
            .objects
            .iter()
            .zip(&after.likelihoods)
            .enumerate()
            .map(|(i, (mask, &likelihood))| Belief {
                role: majority_object(&obs, mask, roles.len())
                    .and_then(|o| roles.get(o))
                    .map(|o| o.role),
                likelihood,
                moved: update.as_ref().is_some_and(|u| u.moved.contains(&i)),
                in_way: update.as_ref().is_some_and(|u| u.in_way.contains(&i)),
            })
            .collect();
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
            reward_cause,
            acted_on,
            refused: outcome.refused.is_some(),
            beliefs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn update(before: Option<f32>, after: Option<f32>) -> FixtureUpdate {
        FixtureUpdate {
            acted_on: after.map(|_| 0),
            acted_on_before: before,
            acted_on_after: after,
            ..FixtureUpdate::default()
        }
    }

    fn inputs<'a>(
        update: Option<&'a FixtureUpdate>,
        before: &'a [f32],
        after: &'a [f32],
    ) -> RewardInputs<'a> {
        RewardInputs {
            grasp_success: false,
            target_lost: false,
            no_effect: false,
            terminal: false,
            update,
            before,
            after,
            gamma: 0.95,
        }
    }

    fn with(shaping: Shaping) -> RewardConfig {
        RewardConfig {
            shaping,
            ..RewardConfig::default()
        }
    }

    #[test]
    fn repeat_memory_leaves_out_what_moved_nothing_until_the_scene_changes() {
        let a = GridAction {
            row: 1,
            col: 2,
            rotation: 3,
        };
        let b = GridAction { row: 4, ..a };
        let flat = vec![0.0; 4];
        let mut moved = flat.clone();
        moved[2] = 0.01;
        let mut memory = RepeatMemory::new(AvoidRepeats::NoEffect, false);
        memory.reset(&flat);
        assert!(
            memory.record(a, false, &flat),
            "heights within 2 mm: moved nothing"
        );
        assert!(memory.record(b, true, &flat));
        assert_eq!(
            memory.repeats(),
            &[a, b],
            "refused and ineffective both left out"
        );
        assert!(!memory.record(a, false, &moved));
        assert!(
            memory.repeats().is_empty(),
            "the scene changed: nothing left out"
        );
        // Refused only: an action that ran but moved nothing stays available.
        let mut memory = RepeatMemory::new(AvoidRepeats::Refused, false);
        memory.reset(&flat);
        assert!(!memory.record(a, false, &flat), "heights are not compared");
        assert!(memory.repeats().is_empty());
        memory.record(b, true, &flat);
        assert_eq!(memory.repeats(), &[b]);
        memory.reset(&flat);
        assert!(memory.repeats().is_empty(), "a new episode forgets");
        // reward.no_effect compares heights without leaving anything out.
        let mut memory = RepeatMemory::new(AvoidRepeats::Off, true);
        memory.reset(&flat);
        assert!(memory.record(a, true, &flat));
        assert!(memory.repeats().is_empty());
    }

    #[test]
    fn paper_mode_pays_every_change_and_first_evidence_only_the_first() {
        let first = update(Some(0.5), Some(0.75));
        let again = update(Some(0.75), Some(1.0));
        let paper = with(Shaping::Paper);
        assert_eq!(
            paper.reward_of(inputs(Some(&first), &[0.5], &[0.75])).0,
            0.25
        );
        assert_eq!(
            paper.reward_of(inputs(Some(&again), &[0.75], &[1.0])).0,
            0.25
        );
        let once = with(Shaping::FirstEvidence);
        assert_eq!(
            once.reward_of(inputs(Some(&first), &[0.5], &[0.75])),
            (0.25, RewardCause::Likelihood)
        );
        assert_eq!(
            once.reward_of(inputs(Some(&again), &[0.75], &[1.0])),
            (0.0, RewardCause::Nothing)
        );
        let none = with(Shaping::None);
        assert_eq!(none.reward_of(inputs(Some(&first), &[0.5], &[0.75])).0, 0.0);
    }

    #[test]
    fn losing_the_target_is_never_rewarded_outside_paper_mode() {
        // The target left tracking: eq. 8 counts it as a change to 0 and pays.
        let lost = update(Some(0.5), None);
        let mut step = inputs(Some(&lost), &[0.5, 0.5], &[0.5]);
        step.target_lost = true;
        step.terminal = true;
        assert_eq!(with(Shaping::Paper).reward_of(step).0, 0.25);
        for shaping in [Shaping::FirstEvidence, Shaping::Potential, Shaping::None] {
            let (r, cause) = with(shaping).reward_of(step);
            assert!(r <= 0.0, "{shaping:?} paid {r} for losing the target");
            assert_eq!(cause, RewardCause::TargetLost);
        }
        let bad = RewardConfig {
            target_lost: 0.5,
            ..RewardConfig::default()
        };
        let err = bad.validate().unwrap_err().to_string();
        assert_eq!(
            err,
            "invalid actor config: `reward.target_lost`: must be at most 0, got 0.5 (losing the \
             target is never rewarded)"
        );
    }

    #[test]
    fn potential_shaping_telescopes_to_nothing_over_an_episode_that_ends() {
        let r = with(Shaping::Potential);
        let gamma = 0.95f64;
        // Φ: 0 → pin a wall (0.75) → pin it again (1.0) → push the target (moves: 0) → grasp.
        let states: [&[f32]; 4] = [&[0.5, 0.5], &[0.75, 0.5], &[1.0, 0.5], &[1.0, 0.0]];
        let mut discounted = 0.0f64;
        for (t, pair) in states.windows(2).enumerate() {
            let (reward, _) = r.reward_of(inputs(None, pair[0], pair[1]));
            discounted += gamma.powi(t as i32) * f64::from(reward);
        }
        let mut grasp = inputs(None, states[3], &[]);
        grasp.grasp_success = true;
        grasp.terminal = true;
        let (last, cause) = r.reward_of(grasp);
        assert_eq!(cause, RewardCause::Grasp);
        discounted += gamma.powi(3) * f64::from(last);
        // The shaping terms cancel: what is left is the discounted grasp reward.
        assert!((discounted - gamma.powi(3)).abs() < 1e-5, "{discounted}");
    }

    #[test]
    fn moving_nothing_costs_no_effect_in_every_mode_but_never_on_a_grasp() {
        let l = [0.5f32];
        for shaping in [
            Shaping::Paper,
            Shaping::FirstEvidence,
            Shaping::Potential,
            Shaping::None,
        ] {
            let config = RewardConfig {
                shaping,
                no_effect: -0.1,
                ..RewardConfig::default()
            };
            let idle = RewardInputs {
                no_effect: true,
                ..inputs(None, &l, &l)
            };
            let (r, cause) = config.reward_of(idle);
            assert!((r + 0.1).abs() < 1e-6, "{shaping:?}: {r}");
            assert_eq!(cause, RewardCause::NoEffect, "{shaping:?}");
            let grasp = RewardInputs {
                grasp_success: true,
                ..idle
            };
            assert_eq!(config.reward_of(grasp).1, RewardCause::Grasp);
            assert!(config.reward_of(grasp).0 > 0.5);
            // The default leaves eq. 8 alone.
            let plain = RewardConfig {
                shaping,
                ..RewardConfig::default()
            };
            assert_eq!(plain.reward_of(idle), plain.reward_of(inputs(None, &l, &l)));
        }
        let bad = RewardConfig {
            no_effect: 0.5,
            ..RewardConfig::default()
        };
        let err = bad.validate().unwrap_err().to_string();
        assert!(
            err.ends_with(
                "`reward.no_effect`: must be at most 0, got 0.5 (moving nothing is never rewarded)"
            ),
            "{err}"
        );
        let bad = RewardConfig {
            grasp_success: f32::NAN,
            ..RewardConfig::default()
        };
        let err = bad.validate().unwrap_err().to_string();
        assert!(
            err.ends_with("`reward.grasp_success`: must be a non-negative number, got NaN"),
            "{err}"
        );
    }
}
