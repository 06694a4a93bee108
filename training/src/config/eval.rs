//! The `[eval]` section: Table I's protocol (trials, episodes, the seed of its scenes, the
//! generators' variety they are drawn with, where the novel set's cylinder stands).

use fa_ddqn_check::{InvalidField, in_range};
use fa_ddqn_sim::{GeneratorVariety, NovelFixturePlacement};
use serde::{Deserialize, Serialize};

/// The `[eval]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Trials on the known-fixture scenes.
    pub known_trials: usize,
    /// Episodes per known-fixture trial.
    pub known_episodes: usize,
    /// Trials with the novel (cylindrical) fixture.
    pub novel_trials: usize,
    /// Episodes per novel-fixture trial.
    pub novel_episodes: usize,
    /// Seed of the evaluation scenes (shared by all systems).
    pub seed: u64,
    /// Exploration during evaluation (0: greedy).
    pub epsilon: f64,
    /// The variety Table I's scenes are drawn with, whatever `[sim.generators]` trains on
    /// (default `standard`: a policy trained on randomised scenes is scored on the same sets
    /// as every other). Checkpoint selection validates on the training's own variety.
    pub generators: GeneratorVariety,
    /// Where the novel set's cylinder stands, whatever `sim.generators.novel_fixture` says
    /// (default `anywhere`: uniformly over the workspace, the paper's Fig. 4; `beside`: a
    /// small gap from the target like the known fixtures, Table I's set until round 36).
    pub novel_fixture: NovelFixturePlacement,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            known_trials: 4,
            known_episodes: 50,
            novel_trials: 1,
            novel_episodes: 50,
            seed: 1000,
            epsilon: 0.0,
            generators: GeneratorVariety::Standard,
            novel_fixture: NovelFixturePlacement::Anywhere,
        }
    }
}

impl EvalConfig {
    /// Checks ranges, naming the field by its key (`eval.epsilon`).
    pub fn validate(&self) -> Result<(), InvalidField> {
        in_range("eval.epsilon", self.epsilon, 0.0, 1.0)
    }
}
