//! The parts every role builds from the run config the same way: the actor's rollout and
//! policy, and the learner. The embedded loop, the actor role and the learner role call
//! these, so a setting reaches all three modes or none.

use fa_ddqn_actor::{ActingRules, InitialPriority, Perceiver, Policy, Rollout};
use fa_ddqn_learner::{Learner, Pace};
use fa_ddqn_models::QNetwork;
use tch::Device;

use crate::config::RunConfig;
use crate::error::Result;

/// The rollout of an actor named `name` whose episodes and exploration draw from `seed`.
pub fn rollout(config: &RunConfig, perceiver: Perceiver, seed: u64, name: &str) -> Rollout {
    let t = &config.train;
    Rollout::new(&config.sim, perceiver, &config.reward, seed, name)
        .estimate_values(t.initial_priority == InitialPriority::LocalTd)
        .discount(config.learner.gamma)
        .avoid_repeats(t.avoid_repeats)
        .step_limit(t.step_limit)
}

/// How the actor loop sets priorities, ε (`epsilon` at a step count) and scenes.
pub fn rules<'a>(config: &'a RunConfig, epsilon: &'a dyn Fn(u64) -> f64) -> ActingRules<'a> {
    ActingRules {
        curriculum: &config.train.curriculum,
        epsilon,
        initial_priority: config.train.initial_priority,
        gamma: config.learner.gamma,
        priority_epsilon: config.learner.priority_epsilon,
    }
}

/// How many updates the stored transitions allow (`train.learning_starts`,
/// `train.updates_per_step`, `train.iterations`), in every mode.
pub fn pace(config: &RunConfig) -> Pace {
    let t = &config.train;
    Pace {
        learning_starts: t.learning_starts as u64,
        updates_per_step: t.updates_per_step as u64,
        iterations: t.iterations,
    }
}

/// The ε-greedy policy of the configured system over `net`.
pub fn policy(config: &RunConfig, net: QNetwork) -> Policy {
    let system = config.train.system;
    Policy::q_network(
        net,
        system.channels(),
        system.action_mask(),
        config.descent_footprint(),
    )
    .with_exploration(config.train.exploration)
    .with_ties(config.train.greedy_ties)
}

/// The learner of `config`'s system, its learning-rate schedule spanning the run's planned
/// updates ([`pace`]).
pub fn build_learner(config: &RunConfig, device: Device) -> Result<Learner> {
    let system = config.train.system;
    Ok(Learner::new(
        &config.learner,
        &config.model,
        &config.qnet_geometry(),
        system.channels(),
        system.action_mask(),
        config.descent_footprint(),
        device,
    )?
    .with_planned_updates(pace(config).planned()))
}
