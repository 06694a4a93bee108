//! The learning rate over a run: constant (the paper's) or decayed linearly towards the
//! run's end. A schedule is a pure function of the update count and the run's planned
//! updates, so a resumed run continues on the same curve without any state of its own.

use fa_ddqn_check::{in_range, less_than, non_negative};
use serde::{Deserialize, Serialize};

use crate::error::LearnerError;

/// How the optimiser's learning rate changes over the run's planned updates.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum LrSchedule {
    /// `learner.optimiser.learning_rate` throughout (the paper's).
    #[default]
    Constant,
    /// The configured rate until `decay_from` of the planned updates have been made, then
    /// linearly down to `final_factor` × the rate at the last planned update, and that rate
    /// after it.
    Linear {
        /// Fraction of the planned updates (0 ≤ · < 1) after which the decay starts.
        decay_from: f64,
        /// The rate at the end as a fraction of the configured one (0 ≤ · ≤ 1).
        final_factor: f64,
    },
}

impl LrSchedule {
    /// Checks ranges, naming the field by its key in a run config.
    pub fn validate(&self) -> Result<(), LearnerError> {
        if let Self::Linear {
            decay_from,
            final_factor,
        } = *self
        {
            non_negative("learner.lr_schedule.decay_from", decay_from)?;
            less_than("learner.lr_schedule.decay_from", decay_from, 1.0)?;
            in_range("learner.lr_schedule.final_factor", final_factor, 0.0, 1.0)?;
        }
        Ok(())
    }

    /// Whether the rate depends on the run's planned updates.
    pub fn needs_plan(&self) -> bool {
        !matches!(self, Self::Constant)
    }

    /// The factor on the configured learning rate for the step that follows `updates`
    /// updates of a run planned to make `planned` (a plan of 0 updates: the end rate).
    pub fn factor(&self, updates: u64, planned: u64) -> f64 {
        match *self {
            Self::Constant => 1.0,
            Self::Linear {
                decay_from,
                final_factor,
            } => {
                let progress = if planned == 0 {
                    1.0
                } else {
                    (updates as f64 / planned as f64).min(1.0)
                };
                if progress <= decay_from {
                    1.0
                } else {
                    let left = (1.0 - progress) / (1.0 - decay_from);
                    final_factor + (1.0 - final_factor) * left
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn constant_is_one_everywhere() {
        for u in [0, 1, 500, 10_000] {
            assert_eq!(LrSchedule::Constant.factor(u, 1000), 1.0);
        }
    }

    #[test]
    fn linear_holds_then_falls_to_its_final_factor_and_stays() {
        let s = LrSchedule::Linear {
            decay_from: 0.5,
            final_factor: 0.1,
        };
        assert_eq!(s.factor(0, 4000), 1.0);
        assert_eq!(s.factor(2000, 4000), 1.0);
        // Halfway through the decay: 1 − 0.9 × 0.5.
        assert!((s.factor(3000, 4000) - 0.55).abs() < 1e-12);
        assert!((s.factor(4000, 4000) - 0.1).abs() < 1e-12);
        assert!((s.factor(9000, 4000) - 0.1).abs() < 1e-12);
        assert!((s.factor(0, 0) - 0.1).abs() < 1e-12);
        let mut last = f64::INFINITY;
        for u in 0..=4000 {
            let f = s.factor(u, 4000);
            assert!(f <= last && (0.1..=1.0).contains(&f), "update {u}: {f}");
            last = f;
        }
    }

    #[test]
    fn a_config_reads_and_bad_ranges_name_the_field() {
        let s: LrSchedule =
            serde_json::from_str(r#"{"kind": "linear", "decay_from": 0.5, "final_factor": 0.1}"#)
                .unwrap();
        assert_eq!(
            s,
            LrSchedule::Linear {
                decay_from: 0.5,
                final_factor: 0.1
            }
        );
        let s: LrSchedule = serde_json::from_str(r#"{"kind": "constant"}"#).unwrap();
        assert!(serde_json::from_str::<LrSchedule>(r#"{"kind": "cosine"}"#).is_err());
        assert_eq!(s, LrSchedule::Constant);
        let err = LrSchedule::Linear {
            decay_from: 1.0,
            final_factor: 0.1,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(
            err.ends_with("`learner.lr_schedule.decay_from`: must be less than 1, got 1"),
            "{err}"
        );
        let err = LrSchedule::Linear {
            decay_from: 0.5,
            final_factor: 1.5,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(err.contains("`learner.lr_schedule.final_factor`"), "{err}");
    }
}
