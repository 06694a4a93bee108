//! The priority an actor gives each transition it stores.

use fa_ddqn_experience::{ExperienceError, TransitionSink};
use serde::{Deserialize, Serialize};

use crate::rollout::StepRecord;

/// How an actor sets the priority of a transition it pushes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InitialPriority {
    /// The replay's largest priority so far (prioritized replay's rule): every new
    /// transition is sampled soon.
    #[default]
    ReplayMax,
    /// |δ| + `priority_epsilon`, with δ the one-step TD error under the actor's own network
    /// (Ape-X): Q(s, a) and max Q(s', ·) over valid actions, no target network. Costs the
    /// actor one forward pass per step on the next state, which the next choice reuses.
    LocalTd,
}

impl InitialPriority {
    /// The priority of `record`'s transition: its local TD error (discount `gamma`, plus
    /// `priority_epsilon`) where asked for and `record` carries the values (a rollout with
    /// [`estimate_values`](crate::Rollout::estimate_values)), otherwise the sink's.
    pub fn of(
        self,
        record: &StepRecord,
        gamma: f64,
        priority_epsilon: f64,
        sink: &mut dyn TransitionSink,
    ) -> Result<f64, ExperienceError> {
        match (self, &record.values) {
            (Self::LocalTd, Some(values)) => {
                Ok(values.td_error(record.transition.reward, gamma).abs() + priority_epsilon)
            }
            _ => sink.initial_priority(),
        }
    }
}
