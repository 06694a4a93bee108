//! The learner loop: how many updates the stored experience allows, and the one place where
//! an update is made (a prioritized batch from an [`ExperienceSource`], the Double-DQN
//! step, the new priorities sent back). The embedded `train` mode catches up after each
//! actor step; the distributed learner role catches up whenever the replay has grown.

use std::time::Instant;

use fa_ddqn_experience::ExperienceSource;

use crate::error::LearnerError;
use crate::learner::{LearnStep, Learner};

/// Updates per stored transition: `updates_per_step` for each transition from the one that
/// brings the replay to `learning_starts` up to `iterations`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pace {
    /// Transitions stored before the first update.
    pub learning_starts: u64,
    /// Updates per transition after that.
    pub updates_per_step: u64,
    /// Transitions in the whole run.
    pub iterations: u64,
}

impl Pace {
    /// Updates allowed once `inserts` transitions have been stored.
    pub fn allowed(&self, inserts: u64) -> u64 {
        (inserts + 1)
            .saturating_sub(self.learning_starts)
            .min(self.iterations)
            * self.updates_per_step
    }

    /// Updates in the whole run.
    pub fn planned(&self) -> u64 {
        self.allowed(self.iterations)
    }
}

/// One update and what it cost.
#[derive(Debug, Clone)]
pub struct Update {
    /// The learning step (loss, values, new priorities).
    pub step: LearnStep,
    /// Priorities the source applied (keys evicted meanwhile are not).
    pub priorities_updated: usize,
    /// Time to get the batch, milliseconds.
    pub sample_ms: f64,
    /// Time of the learning step, milliseconds.
    pub learn_ms: f64,
}

/// Does the updates that `inserts` stored transitions allow under `pace` (none while the
/// source holds fewer than `learning_starts`), each on a batch of `batch_size`, calling
/// `after` after each one; `after` returns whether to go on. Returns the updates done. A
/// sample the source's rate limiter holds back ends the call early (try again later).
pub fn catch_up<E: From<LearnerError>>(
    learner: &mut Learner,
    source: &mut dyn ExperienceSource,
    pace: &Pace,
    inserts: u64,
    batch_size: usize,
    after: &mut dyn FnMut(&Learner, &Update) -> Result<bool, E>,
) -> Result<u64, E> {
    let allowed = pace.allowed(inserts);
    let mut done = 0;
    if learner.updates() >= allowed
        || source.stored().map_err(LearnerError::from)? < pace.learning_starts as usize
    {
        return Ok(0);
    }
    while learner.updates() < allowed {
        let sampling = Instant::now();
        let batch = match source.sample(batch_size) {
            Ok(batch) => batch,
            Err(e) if e.is_rate_limited() => break,
            Err(e) => return Err(LearnerError::from(e).into()),
        };
        let sample_ms = sampling.elapsed().as_secs_f64() * 1e3;
        if learner.updates() + 1 < allowed {
            source.prefetch(batch_size);
        }
        let learning = Instant::now();
        let step = learner.learn(&batch)?;
        let learn_ms = learning.elapsed().as_secs_f64() * 1e3;
        let unknown = source
            .update_priorities(&step.priorities)
            .map_err(LearnerError::from)?;
        let update = Update {
            priorities_updated: step.priorities.len().saturating_sub(unknown.len()),
            step,
            sample_ms,
            learn_ms,
        };
        done += 1;
        if !after(learner, &update)? {
            break;
        }
    }
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pace_starts_at_learning_starts_and_ends_with_the_run() {
        let pace = Pace {
            learning_starts: 4,
            updates_per_step: 2,
            iterations: 10,
        };
        assert_eq!(pace.allowed(3), 0);
        assert_eq!(
            pace.allowed(4),
            2,
            "the transition that reaches learning_starts"
        );
        assert_eq!(pace.allowed(5), 4);
        assert_eq!(pace.allowed(10), 14);
        assert_eq!(
            pace.allowed(1_000),
            20,
            "never more than the run's iterations allow"
        );
        assert_eq!(pace.planned(), 14);
    }
}
