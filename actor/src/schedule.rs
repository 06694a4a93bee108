//! What an actor's step count decides: the scene family of a new episode (the three-phase
//! curriculum) and the exploration rate ε.

use fa_ddqn_sim::SceneGenerator;
use serde::{Deserialize, Serialize};

/// The three-phase curriculum (Section V-A.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurriculumConfig {
    /// Phases switch at fixed iterations; off: every episode draws one of the three phases'
    /// scene families uniformly (FA-DDQN-no-curriculum).
    pub enabled: bool,
    /// First iteration of phase 2 (two fixtures).
    pub phase2_at: u64,
    /// First iteration of phase 3 (anchored box and decoy).
    pub phase3_at: u64,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            phase2_at: 1000,
            phase3_at: 2000,
        }
    }
}

const PHASES: [SceneGenerator; 3] = [
    SceneGenerator::Phase1,
    SceneGenerator::Phase2,
    SceneGenerator::Phase3,
];

impl CurriculumConfig {
    /// The scene family of an episode starting at `iteration` (`draw` picks the phase when
    /// the curriculum is off).
    pub fn generator(&self, iteration: u64, draw: u64) -> SceneGenerator {
        if !self.enabled {
            PHASES[(draw % 3) as usize]
        } else if iteration >= self.phase3_at {
            SceneGenerator::Phase3
        } else if iteration >= self.phase2_at {
            SceneGenerator::Phase2
        } else {
            SceneGenerator::Phase1
        }
    }
}

/// ε-greedy exploration: ε = max(floor, start · decay^(t − decay_after)) once t > decay_after.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpsilonConfig {
    /// ε for the first iterations.
    pub start: f64,
    /// Factor per iteration (paper: 0.997).
    pub decay: f64,
    /// Iterations before decay starts (paper: 100).
    pub decay_after: u64,
    /// Lower bound.
    pub floor: f64,
}

impl Default for EpsilonConfig {
    fn default() -> Self {
        Self {
            start: 0.5,
            decay: 0.997,
            decay_after: 100,
            floor: 0.05,
        }
    }
}

impl EpsilonConfig {
    /// ε at `iteration`.
    pub fn at(&self, iteration: u64) -> f64 {
        let decays = iteration.saturating_sub(self.decay_after);
        (self.start * self.decay.powf(decays as f64)).max(self.floor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epsilon_decays_after_the_first_iterations_down_to_the_floor() {
        let e = EpsilonConfig::default();
        assert_eq!(e.at(0), 0.5);
        assert_eq!(e.at(100), 0.5);
        assert!((e.at(101) - 0.5 * 0.997).abs() < 1e-12);
        assert_eq!(e.at(100_000), 0.05);
    }

    #[test]
    fn curriculum_switches_at_fixed_iterations_or_mixes_when_off() {
        let mut c = CurriculumConfig::default();
        assert_eq!(c.generator(0, 0), SceneGenerator::Phase1);
        assert_eq!(c.generator(1000, 0), SceneGenerator::Phase2);
        assert_eq!(c.generator(3999, 0), SceneGenerator::Phase3);
        c.enabled = false;
        let drawn: std::collections::HashSet<_> = (0..3).map(|d| c.generator(0, d)).collect();
        assert_eq!(drawn.len(), 3);
    }
}
