//! The `[train]` section: the training loop's schedule (iterations, curriculum, ε), where it
//! runs, its run directory, and the acting choices that the embedded loop and the actors
//! share.

use std::path::PathBuf;

use fa_ddqn_actor::{
    AvoidRepeats, CurriculumConfig, EpsilonConfig, Exploration, GreedyTies, InitialPriority,
    StepLimit,
};
use fa_ddqn_check::{InvalidField, at_least, in_range, require};
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::error::{Result, TrainingError};
use crate::systems::System;

/// Where the networks run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeviceChoice {
    /// The CPU (reproducible).
    Cpu,
    /// The first CUDA GPU (an error when there is none).
    Cuda,
    /// CUDA when available, else the CPU.
    Auto,
}

impl DeviceChoice {
    /// The libtorch device.
    pub fn device(self) -> Result<Device> {
        Ok(match self {
            Self::Cpu => Device::Cpu,
            Self::Cuda => {
                if !tch::Cuda::is_available() {
                    return Err(TrainingError::Refused(
                        "`train.device = \"cuda\"` but libtorch sees no CUDA GPU".into(),
                    ));
                }
                Device::Cuda(0)
            }
            Self::Auto => Device::cuda_if_available(),
        })
    }
}

/// Which checkpoint of a run becomes its policy (`run_dir/policy/`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SelectionKind {
    /// The final checkpoint (the paper's, which reports the network after 4000 iterations).
    Final,
    /// The candidate with the highest greedy success on validation scenes.
    Validation,
    /// The uniform average of the candidates' networks (stochastic weight averaging,
    /// Izmailov et al. 2018; for deep RL, Nikishin et al. 2018): no validation episodes.
    Average,
}

/// `[train.selection]`: which checkpoint becomes the run's policy. With `validation`, every
/// checkpoint from `from_iteration` on (each `checkpoint_every`, and the final one) is a
/// candidate: its network outlives `keep_checkpoints` (only its replay is pruned), and once
/// training is done each candidate plays `known_episodes` known-fixture and `novel_episodes`
/// novel-fixture episodes greedily on scenes of `seed`, which must differ from `eval.seed`
/// so that Table I is never tuned on. The best (the later one on a tie) replaces the final
/// checkpoint if it beats it by more than `min_gain_se` standard errors; the choice is
/// copied to `run_dir/policy/`, the scores to `run_dir/selection.csv`. With `average`, the
/// same candidates are kept and the policy is the mean of their networks (no episodes; the
/// `seed`, `*_episodes` and `min_gain_se` keys are not used).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SelectionConfig {
    /// `final`, `validation` or `average`.
    pub kind: SelectionKind,
    /// The first iteration whose checkpoint is a candidate.
    pub from_iteration: u64,
    /// Seed of the validation scenes (not `eval.seed`).
    pub seed: u64,
    /// Known-fixture validation episodes per candidate.
    pub known_episodes: usize,
    /// Novel-fixture validation episodes per candidate.
    pub novel_episodes: usize,
    /// The final checkpoint stays the policy unless the best candidate's validation success
    /// rate beats the final's by more than this many standard errors of their difference
    /// (two binomial proportions): a near tie is noise, and the final is the most trained.
    /// 0: the best candidate, whatever the margin.
    pub min_gain_se: f64,
}

impl Default for SelectionConfig {
    fn default() -> Self {
        Self {
            kind: SelectionKind::Final,
            from_iteration: 3000,
            seed: 7000,
            known_episodes: 40,
            novel_episodes: 20,
            min_gain_se: 2.0,
        }
    }
}

impl SelectionConfig {
    /// Whether the checkpoint of `iteration` is a candidate (its network is kept).
    pub fn is_candidate(&self, iteration: u64) -> bool {
        self.kind != SelectionKind::Final && iteration >= self.from_iteration
    }
}

/// The `[train]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Which system of Table I to train.
    pub system: System,
    /// Iterations (env steps) in all (paper: 4000).
    pub iterations: u64,
    /// Seed of the run: scenes, exploration, initial weights, replay sampling.
    pub seed: u64,
    /// The curriculum.
    pub curriculum: CurriculumConfig,
    /// Exploration.
    pub epsilon: EpsilonConfig,
    /// Learning starts once the replay holds this many transitions.
    pub learning_starts: usize,
    /// Learning steps per env step.
    pub updates_per_step: usize,
    /// Copy the learner's weights to the actor's policy every this many iterations.
    pub weight_sync_every: u64,
    /// Checkpoint every this many iterations (0: only at the end and on Ctrl-C).
    pub checkpoint_every: u64,
    /// Checkpoints kept (with their replay, for `--resume`).
    pub keep_checkpoints: usize,
    /// Which checkpoint becomes the run's policy.
    pub selection: SelectionConfig,
    /// Iterations per window of the learning curves (`learning-curves.png` and the
    /// TensorBoard scalars under `tensorboard/`), drawn at every checkpoint.
    pub curve_window: u64,
    /// Where the networks run.
    pub device: DeviceChoice,
    /// libtorch intra-op threads (0: libtorch's default).
    pub threads: usize,
    /// The run directory.
    pub run_dir: PathBuf,
    /// Leave out actions whose finger would come down on an object (the simulator refuses
    /// them, so they change nothing) when acting and when bootstrapping.
    pub mask_refused_actions: bool,
    /// How the actor sets a new transition's priority: `replay-max` or `local-td`.
    pub initial_priority: InitialPriority,
    /// How an exploring step draws its action: `uniform-valid` (every valid pixel and
    /// rotation alike) or `per-object` (an object first, so walls do not take most of them).
    pub exploration: Exploration,
    /// How a greedy step picks among equally valued best actions: `first` (libtorch's
    /// argmax: an untrained network's flat maps repeat one action) or `random`.
    pub greedy_ties: GreedyTies,
    /// Which actions the actor leaves out after they changed nothing: `off`, `refused`
    /// (refused by the simulator) or `no-effect` (also those that moved nothing).
    pub avoid_repeats: AvoidRepeats,
    /// What the step limit K is to the learner: `bootstrap` (a truncation; the last
    /// transition bootstraps from its next state) or `terminal` (the end of the task).
    pub step_limit: StepLimit,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            system: System::FaDdqn,
            iterations: 4000,
            seed: 0,
            curriculum: CurriculumConfig::default(),
            epsilon: EpsilonConfig::default(),
            learning_starts: 4,
            updates_per_step: 1,
            weight_sync_every: 1,
            checkpoint_every: 500,
            keep_checkpoints: 3,
            selection: SelectionConfig::default(),
            curve_window: 100,
            device: DeviceChoice::Cpu,
            threads: 0,
            run_dir: PathBuf::from("runs/fa-ddqn"),
            mask_refused_actions: true,
            initial_priority: InitialPriority::ReplayMax,
            exploration: Exploration::UniformValid,
            greedy_ties: GreedyTies::First,
            avoid_repeats: AvoidRepeats::Refused,
            step_limit: StepLimit::Bootstrap,
        }
    }
}

impl TrainConfig {
    /// Checks ranges, naming the field by its key (`train.curve_window`).
    pub fn validate(&self) -> Result<(), InvalidField> {
        let e = &self.epsilon;
        in_range("train.epsilon.start", e.start, 0.0, 1.0)?;
        in_range("train.epsilon.floor", e.floor, 0.0, 1.0)?;
        in_range("train.epsilon.decay", e.decay, 0.0, 1.0)?;
        require(
            e.floor <= e.start,
            "train.epsilon.floor",
            format!(
                "must not exceed train.epsilon.start ({}), got {}",
                e.start, e.floor
            ),
        )?;
        let c = &self.curriculum;
        require(
            c.phase2_at <= c.phase3_at,
            "train.curriculum.phase2_at",
            format!(
                "must not come after train.curriculum.phase3_at ({}), got {}",
                c.phase3_at, c.phase2_at
            ),
        )?;
        at_least("train.curve_window", self.curve_window, 1)?;
        at_least("train.updates_per_step", self.updates_per_step, 1)?;
        at_least("train.weight_sync_every", self.weight_sync_every, 1)?;
        at_least("train.keep_checkpoints", self.keep_checkpoints, 1)?;
        at_least("train.learning_starts", self.learning_starts, 1)?;
        let v = &self.selection;
        if v.kind == SelectionKind::Validation {
            require(
                v.known_episodes + v.novel_episodes > 0,
                "train.selection.known_episodes",
                "with train.selection.novel_episodes, at least one validation episode is needed",
            )?;
            in_range("train.selection.min_gain_se", v.min_gain_se, 0.0, 10.0)?;
        }
        if v.kind != SelectionKind::Final {
            require(
                v.from_iteration <= self.iterations,
                "train.selection.from_iteration",
                format!(
                    "is after the last iteration (train.iterations = {}), got {}",
                    self.iterations, v.from_iteration
                ),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_name_their_key_and_value() {
        TrainConfig::default().validate().unwrap();
        let mut c = TrainConfig::default();
        c.epsilon.decay = 1.5;
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`train.epsilon.decay`: must be in [0, 1], got 1.5"
        );
        let mut c = TrainConfig::default();
        c.epsilon.floor = 0.6;
        c.epsilon.start = 0.5;
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`train.epsilon.floor`: must not exceed train.epsilon.start (0.5), got 0.6"
        );
        let c = TrainConfig {
            curve_window: 0,
            ..TrainConfig::default()
        };
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "`train.curve_window`: must be at least 1, got 0"
        );
        let mut c = TrainConfig::default();
        c.curriculum.phase2_at = c.curriculum.phase3_at + 1;
        assert_eq!(
            c.validate().unwrap_err().field,
            "train.curriculum.phase2_at"
        );
    }
}
