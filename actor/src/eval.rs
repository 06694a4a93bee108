//! The evaluation protocol of Table I: trials of greedy episodes on a scene family.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::error::ActorError;
use crate::policy::Policy;
use crate::rollout::{Rollout, SceneSource};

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
    let mut successes = 0;
    let mut steps = 0usize;
    for episode in 0..episodes {
        rollout.abandon_episode();
        rollout.start_episode(scenes, episode_seed(seed, trial, episode))?;
        loop {
            let record = rollout.step(policy, epsilon, scenes)?;
            steps += 1;
            if record.end.is_some() {
                successes += usize::from(record.grasp_success);
                break;
            }
        }
    }
    Ok(TrialResult {
        trial,
        episodes,
        successes,
        mean_steps: steps as f64 / episodes.max(1) as f64,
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
    fn episode_seeds_differ_across_trials_and_episodes() {
        let a = episode_seed(1, 0, 0);
        assert_ne!(a, episode_seed(1, 0, 1));
        assert_ne!(a, episode_seed(1, 1, 0));
        assert_ne!(a, episode_seed(2, 0, 0));
    }
}
