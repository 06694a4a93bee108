//! The evaluation protocol of Table I: trials of greedy episodes on a scene family.

use fa_ddqn_sim::{EpisodeEnd, Role, SceneSpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::error::ActorError;
use crate::policy::Policy;
use crate::rollout::{Belief, Rollout, SceneSource};

/// The outcome of one trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialResult {
    /// Trial number from 0.
    pub trial: usize,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that ended in a grasp of the target.
    pub successes: usize,
    /// Mean number of steps per episode.
    pub mean_steps: f64,
    /// Each episode, in order.
    pub per_episode: Vec<EpisodeResult>,
}

/// One evaluated episode: its scene's fixture layout, how it ended and what the policy's
/// pushes acted on (the simulator's ground-truth roles, which the policy never sees).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeResult {
    /// Episode number within its trial, from 0.
    pub episode: usize,
    /// The scene's fixtures and decoys ([`layout`]).
    pub layout: String,
    /// Whether it ended in a grasp of the target.
    pub success: bool,
    /// Steps taken.
    pub steps: usize,
    /// How it ended.
    pub end: EpisodeEnd,
    /// Steps by what the finger acted on.
    pub acted_on: ActedOn,
    /// Each step in order: what it acted on and what Algorithm 1 held afterwards.
    pub trace: Vec<StepTrace>,
}

/// One evaluated step: what the finger acted on and Algorithm 1's beliefs after it (ground
/// truth beside them; the policy never sees it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepTrace {
    /// The role of the object the finger acted on (`None`: nothing, or refused).
    pub acted_on: Option<Role>,
    /// Whether the simulator refused the action.
    pub refused: bool,
    /// Each segmented object after the step.
    pub beliefs: Vec<Belief>,
}

/// Steps of an episode counted by what the finger acted on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ActedOn {
    /// The target.
    pub target: usize,
    /// An anchored fixture.
    pub fixture: usize,
    /// A decoy (looks like a fixture, slides).
    pub decoy: usize,
    /// Clutter.
    pub clutter: usize,
    /// Nothing: the push touched no object.
    pub nothing: usize,
    /// The simulator refused the action.
    pub refused: usize,
}

impl ActedOn {
    /// Counts one step.
    fn count(&mut self, role: Option<Role>, refused: bool) {
        let slot = match (refused, role) {
            (true, _) => &mut self.refused,
            (false, None) => &mut self.nothing,
            (false, Some(Role::Target)) => &mut self.target,
            (false, Some(Role::Fixture)) => &mut self.fixture,
            (false, Some(Role::Decoy)) => &mut self.decoy,
            (false, Some(Role::Clutter)) => &mut self.clutter,
        };
        *slot += 1;
    }
}

/// The fixture layout of a scene in words, from its objects' roles: "1 fixture",
/// "2 fixtures", "1 fixture + 1 decoy" (Table I's known set draws the three curriculum
/// layouts), "no fixture".
pub fn layout(scene: &SceneSpec) -> String {
    let count = |role| scene.objects.iter().filter(|o| o.role == role).count();
    let (fixtures, decoys) = (count(Role::Fixture), count(Role::Decoy));
    let plural = |n: usize, what: &str| match n {
        1 => format!("1 {what}"),
        n => format!("{n} {what}s"),
    };
    match (fixtures, decoys) {
        (0, 0) => "no fixture".to_string(),
        (f, 0) => plural(f, "fixture"),
        (f, d) => format!("{} + {}", plural(f, "fixture"), plural(d, "decoy")),
    }
}

impl TrialResult {
    /// Success rate in percent.
    pub fn success_percent(&self) -> f64 {
        100.0 * self.successes as f64 / self.episodes.max(1) as f64
    }
}

/// Seed of episode `episode` of trial `trial`: the same scenes for every system.
pub fn episode_seed(seed: u64, trial: usize, episode: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((trial as u64) << 32)
        .wrapping_add(episode as u64)
}

/// Runs `episodes` episodes of `scenes` with `policy` at exploration `epsilon`.
pub fn run_trial(
    rollout: &mut Rollout,
    policy: &Policy,
    scenes: &SceneSource,
    trial: usize,
    episodes: usize,
    seed: u64,
    epsilon: f64,
) -> Result<TrialResult, ActorError> {
    rollout.set_rng(ChaCha8Rng::seed_from_u64(episode_seed(
        seed,
        trial,
        usize::MAX,
    )));
    let mut per_episode = Vec::with_capacity(episodes);
    for episode in 0..episodes {
        rollout.abandon_episode();
        rollout.start_episode(scenes, episode_seed(seed, trial, episode))?;
        let layout = rollout
            .current()
            .map(|(env, _)| layout(env.scene()))
            .unwrap_or_default();
        let mut steps = 0;
        let mut acted_on = ActedOn::default();
        let mut trace = Vec::new();
        loop {
            let record = rollout.step(policy, epsilon, scenes)?;
            steps += 1;
            acted_on.count(record.acted_on, record.refused);
            trace.push(StepTrace {
                acted_on: record.acted_on,
                refused: record.refused,
                beliefs: record.beliefs,
            });
            if let Some(end) = record.end {
                per_episode.push(EpisodeResult {
                    episode,
                    layout,
                    success: record.grasp_success,
                    steps,
                    end,
                    acted_on,
                    trace,
                });
                break;
            }
        }
    }
    let successes = per_episode.iter().filter(|e| e.success).count();
    let steps: usize = per_episode.iter().map(|e| e.steps).sum();
    Ok(TrialResult {
        trial,
        episodes,
        successes,
        mean_steps: steps as f64 / episodes.max(1) as f64,
        per_episode,
    })
}

/// Mean and standard deviation (population) of the trials' success rates in percent; for a
/// single trial the deviation is the binomial one, 100·√(p(1 − p)/n).
pub fn success_summary(trials: &[TrialResult]) -> (f64, f64) {
    let rates: Vec<f64> = trials.iter().map(TrialResult::success_percent).collect();
    let n = rates.len().max(1) as f64;
    let mean = rates.iter().sum::<f64>() / n;
    let std = if let [only] = trials {
        let p = only.successes as f64 / only.episodes.max(1) as f64;
        100.0 * (p * (1.0 - p) / only.episodes.max(1) as f64).sqrt()
    } else {
        (rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt()
    };
    (mean, std)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(successes: usize) -> TrialResult {
        TrialResult {
            trial: 0,
            episodes: 50,
            successes,
            mean_steps: 3.0,
            per_episode: Vec::new(),
        }
    }

    #[test]
    fn summary_is_mean_and_spread_of_trials() {
        let (mean, std) = success_summary(&[trial(20), trial(30)]);
        assert!((mean - 50.0).abs() < 1e-9 && (std - 10.0).abs() < 1e-9);
        let (mean, std) = success_summary(&[trial(25)]);
        assert!((mean - 50.0).abs() < 1e-9 && (std - 100.0 * (0.25f64 / 50.0).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn the_layout_names_the_fixtures_and_decoys_of_each_curriculum_scene() {
        use fa_ddqn_sim::{SceneGenerator, SimConfig};
        let config = SimConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let of =
            |g: SceneGenerator, rng: &mut ChaCha8Rng| layout(&g.generate(&config, rng).unwrap());
        assert_eq!(of(SceneGenerator::Phase1, &mut rng), "1 fixture");
        assert_eq!(of(SceneGenerator::Phase2, &mut rng), "2 fixtures");
        assert_eq!(of(SceneGenerator::Phase3, &mut rng), "1 fixture + 1 decoy");
        let mut bare = SceneGenerator::Phase1.generate(&config, &mut rng).unwrap();
        bare.objects.retain(|o| o.role == Role::Target);
        assert_eq!(layout(&bare), "no fixture");
    }

    #[test]
    fn a_refused_step_counts_as_refused_whatever_it_touched() {
        let mut acted = ActedOn::default();
        acted.count(Some(Role::Decoy), false);
        acted.count(Some(Role::Decoy), true);
        acted.count(None, false);
        acted.count(Some(Role::Target), false);
        assert_eq!(
            acted,
            ActedOn {
                target: 1,
                decoy: 1,
                nothing: 1,
                refused: 1,
                ..ActedOn::default()
            }
        );
    }

    #[test]
    fn episode_seeds_differ_across_trials_and_episodes() {
        let a = episode_seed(1, 0, 0);
        assert_ne!(a, episode_seed(1, 0, 1));
        assert_ne!(a, episode_seed(1, 1, 0));
        assert_ne!(a, episode_seed(2, 0, 0));
    }
}
