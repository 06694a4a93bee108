//! The systems of Table I, each a named preset over the run config.

use std::fmt;
use std::str::FromStr;

use fa_ddqn_learner::TargetRule;
use fa_ddqn_models::{ActionMask, InputChannels};
use serde::{Deserialize, Serialize};

/// A system of Table I.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum System {
    /// The paper's method: RGB-D-S-F input, occupancy mask, Double DQN, curriculum.
    FaDdqn,
    /// FA-DDQN with the vanilla DQN target.
    FaDqn,
    /// FA-DDQN with S and F forced to zero.
    FaDdqnZero,
    /// FA-DDQN trained without the curriculum (the three phases' scenes mixed throughout).
    FaDdqnNoCurriculum,
    /// TO-DQN: RGB-D input, Q-map masked to the target object, DQN with a target network.
    ToDqn,
    /// A random pixel of the target mask and a random rotation, leaving out the actions the
    /// simulator would refuse (as the learned systems do); nothing to train.
    Random,
    /// The Random baseline without the refusal mask (what `random` was before): it wastes
    /// steps on actions the simulator refuses.
    RandomUnmasked,
}

impl System {
    /// Every system, in Table I's order.
    pub const ALL: [System; 7] = [
        Self::RandomUnmasked,
        Self::Random,
        Self::ToDqn,
        Self::FaDqn,
        Self::FaDdqnNoCurriculum,
        Self::FaDdqnZero,
        Self::FaDdqn,
    ];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::FaDdqn => "fa-ddqn",
            Self::FaDqn => "fa-dqn",
            Self::FaDdqnZero => "fa-ddqn-zero",
            Self::FaDdqnNoCurriculum => "fa-ddqn-no-curriculum",
            Self::ToDqn => "to-dqn",
            Self::Random => "random",
            Self::RandomUnmasked => "random-unmasked",
        }
    }

    /// The name as Table I prints it.
    pub fn title(self) -> &'static str {
        match self {
            Self::FaDdqn => "FA-DDQN",
            Self::FaDqn => "FA-DQN",
            Self::FaDdqnZero => "FA-DDQN-zero",
            Self::FaDdqnNoCurriculum => "FA-DDQN-no-curriculum",
            Self::ToDqn => "TO-DQN",
            Self::Random => "Random",
            Self::RandomUnmasked => "Random (no refusal mask)",
        }
    }

    /// Whether the system has a network to train.
    pub fn learns(self) -> bool {
        !matches!(self, Self::Random | Self::RandomUnmasked)
    }

    /// The input channels its network sees.
    pub fn channels(self) -> InputChannels {
        match self {
            Self::FaDdqnZero | Self::ToDqn => InputChannels::RgbdOnly,
            _ => InputChannels::Full,
        }
    }

    /// The pixels it may act on (and that carry the masked loss).
    pub fn action_mask(self) -> ActionMask {
        match self {
            Self::ToDqn | Self::Random | Self::RandomUnmasked => ActionMask::TargetObject,
            _ => ActionMask::Occupancy,
        }
    }

    /// The TD target it learns with.
    pub fn target_rule(self) -> TargetRule {
        match self {
            Self::FaDqn | Self::ToDqn => TargetRule::Dqn,
            _ => TargetRule::DoubleDqn,
        }
    }

    /// Whether it trains with the three-phase curriculum.
    pub fn curriculum(self) -> bool {
        self != Self::FaDdqnNoCurriculum
    }
}

impl fmt::Display for System {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for System {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|sys| sys.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Self::ALL.iter().map(|s| s.name()).collect();
                format!("unknown system `{s}`; expected one of {}", names.join(", "))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_choices() {
        for system in System::ALL {
            assert_eq!(system.name().parse::<System>(), Ok(system));
        }
        let err = "fa-dddqn".parse::<System>().unwrap_err();
        assert!(
            err.contains("unknown system `fa-dddqn`") && err.contains("to-dqn"),
            "{err}"
        );
    }

    #[test]
    fn presets_set_what_distinguishes_the_ablations() {
        let mut config = crate::config::RunConfig::default();
        config.apply_system(System::FaDqn);
        assert_eq!(config.learner.target_rule, TargetRule::Dqn);
        config.apply_system(System::FaDdqnNoCurriculum);
        assert_eq!(config.learner.target_rule, TargetRule::DoubleDqn);
        assert!(!config.train.curriculum.enabled);
        assert_eq!(System::FaDdqnZero.channels(), InputChannels::RgbdOnly);
        assert_eq!(System::ToDqn.action_mask(), ActionMask::TargetObject);
    }
}
