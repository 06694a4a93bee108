//! SGD with momentum and Adam, written out so that their state (momentum and moment
//! buffers) is plain named tensors that checkpoints save and restore exactly. The update
//! rules are PyTorch's (`torch.optim.SGD` without dampening, `torch.optim.Adam` with L2
//! weight decay).

use std::collections::BTreeMap;

use fa_ddqn_check::{less_than, non_negative, positive};
use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use crate::error::LearnerError;

/// Optimiser choice and hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum OptimiserConfig {
    /// Stochastic gradient descent with momentum (the paper's lineage).
    Sgd {
        /// Learning rate.
        learning_rate: f64,
        /// Momentum factor.
        momentum: f64,
        /// L2 weight decay.
        weight_decay: f64,
    },
    /// Adam.
    Adam {
        /// Learning rate.
        learning_rate: f64,
        /// L2 weight decay.
        weight_decay: f64,
    },
}

impl Default for OptimiserConfig {
    fn default() -> Self {
        Self::Sgd {
            learning_rate: 1e-4,
            momentum: 0.9,
            weight_decay: 2e-5,
        }
    }
}

impl OptimiserConfig {
    /// The configured learning rate (a [`LrSchedule`](crate::LrSchedule) scales it).
    pub fn learning_rate(&self) -> f64 {
        match *self {
            Self::Sgd { learning_rate, .. } | Self::Adam { learning_rate, .. } => learning_rate,
        }
    }

    /// Checks ranges, naming the field by its key in a run config.
    pub fn validate(&self) -> Result<(), LearnerError> {
        let weight_decay = match *self {
            Self::Sgd {
                momentum,
                weight_decay,
                ..
            } => {
                non_negative("learner.optimiser.momentum", momentum)?;
                less_than("learner.optimiser.momentum", momentum, 1.0)?;
                weight_decay
            }
            Self::Adam { weight_decay, .. } => weight_decay,
        };
        positive("learner.optimiser.learning_rate", self.learning_rate())?;
        non_negative("learner.optimiser.weight_decay", weight_decay)?;
        Ok(())
    }
}

const ADAM_BETA1: f64 = 0.9;
const ADAM_BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-8;

/// An optimiser over the trainable variables of one var store.
#[derive(Debug)]
pub struct Optimiser {
    config: OptimiserConfig,
    params: Vec<(String, Tensor)>,
    /// Per-variable state buffers, by `<kind>.<variable name>`.
    state: BTreeMap<String, Tensor>,
    steps: i64,
}

impl Optimiser {
    /// An optimiser for every variable of `vs` that requires a gradient.
    pub fn new(config: &OptimiserConfig, vs: &nn::VarStore) -> Result<Self, LearnerError> {
        config.validate()?;
        let mut params: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let mut state = BTreeMap::new();
        for (name, p) in &params {
            let kinds: &[&str] = match config {
                OptimiserConfig::Sgd { .. } => &["momentum"],
                OptimiserConfig::Adam { .. } => &["m", "v"],
            };
            for kind in kinds {
                state.insert(format!("{kind}.{name}"), p.zeros_like());
            }
        }
        Ok(Self {
            config: config.clone(),
            params,
            state,
            steps: 0,
        })
    }

    /// Clears the gradients.
    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            let mut grad = p.grad();
            if grad.defined() {
                let _ = grad.detach_().zero_();
            }
        }
    }

    /// Scales the gradients down so that their global L2 norm is at most `max_norm`
    /// (`max_norm` ≤ 0: no clipping); returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        tch::no_grad(|| {
            let mut total = 0.0;
            for (_, p) in &self.params {
                let grad = p.grad();
                if grad.defined() {
                    total += grad
                        .pow_tensor_scalar(2)
                        .sum(tch::Kind::Double)
                        .double_value(&[]);
                }
            }
            let norm = total.sqrt();
            if max_norm > 0.0 && norm > max_norm {
                let scale = max_norm / (norm + 1e-6);
                for (_, p) in &mut self.params {
                    let mut grad = p.grad();
                    if grad.defined() {
                        let _ = grad.g_mul_scalar_(scale);
                    }
                }
            }
            norm
        })
    }

    /// Applies one update from the current gradients, at `lr_factor` × the configured
    /// learning rate (1: the rate as configured; a [`LrSchedule`](crate::LrSchedule) gives
    /// the others).
    pub fn step(&mut self, lr_factor: f64) {
        self.steps += 1;
        let t = self.steps as f64;
        tch::no_grad(|| {
            for (name, p) in &mut self.params {
                let grad = p.grad();
                if !grad.defined() {
                    continue;
                }
                match self.config {
                    OptimiserConfig::Sgd {
                        learning_rate,
                        momentum,
                        weight_decay,
                    } => {
                        let g = &grad + &*p * weight_decay;
                        let buf = self.state.get_mut(&format!("momentum.{name}"));
                        let direction = match buf {
                            Some(buf) if momentum > 0.0 => {
                                let first = self.steps == 1;
                                if first {
                                    buf.copy_(&g);
                                } else {
                                    let _ = buf.g_mul_scalar_(momentum).g_add_(&g);
                                }
                                buf.shallow_clone()
                            }
                            _ => g,
                        };
                        let _ = p.g_sub_(&(direction * (learning_rate * lr_factor)));
                    }
                    OptimiserConfig::Adam {
                        learning_rate,
                        weight_decay,
                    } => {
                        let g = &grad + &*p * weight_decay;
                        if let Some(m) = self.state.get_mut(&format!("m.{name}")) {
                            let _ = m
                                .g_mul_scalar_(ADAM_BETA1)
                                .g_add_(&(&g * (1.0 - ADAM_BETA1)));
                        }
                        if let Some(v) = self.state.get_mut(&format!("v.{name}")) {
                            let _ = v
                                .g_mul_scalar_(ADAM_BETA2)
                                .g_add_(&(&g * &g * (1.0 - ADAM_BETA2)));
                        }
                        let (Some(m), Some(v)) = (
                            self.state.get(&format!("m.{name}")),
                            self.state.get(&format!("v.{name}")),
                        ) else {
                            continue;
                        };
                        let m_hat = m / (1.0 - ADAM_BETA1.powf(t));
                        let v_hat = v / (1.0 - ADAM_BETA2.powf(t));
                        let update =
                            m_hat / (v_hat.sqrt() + ADAM_EPS) * (learning_rate * lr_factor);
                        let _ = p.g_sub_(&update);
                    }
                }
            }
        });
    }

    /// Steps taken.
    pub fn steps(&self) -> i64 {
        self.steps
    }

    /// The state buffers as named tensors (names prefixed `optimiser.`), plus the step count.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> = self
            .state
            .iter()
            .map(|(k, v)| (format!("optimiser.{k}"), v.shallow_clone()))
            .collect();
        out.push((
            "optimiser.steps".to_string(),
            Tensor::from_slice(&[self.steps as f32]),
        ));
        out
    }

    /// Restores the buffers from `tensors` (as written by [`state_tensors`](Self::state_tensors));
    /// checks every name and shape before changing anything.
    pub fn restore(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), LearnerError> {
        for (key, buf) in &self.state {
            let name = format!("optimiser.{key}");
            let source = tensors.get(&name).ok_or_else(|| {
                LearnerError::checkpoint(format!("optimiser tensor `{name}` is missing"))
            })?;
            if source.size() != buf.size() {
                return Err(LearnerError::checkpoint(format!(
                    "optimiser tensor `{name}` has shape {:?}, expected {:?}",
                    source.size(),
                    buf.size()
                )));
            }
        }
        let steps = tensors.get("optimiser.steps").ok_or_else(|| {
            LearnerError::checkpoint("optimiser tensor `optimiser.steps` is missing")
        })?;
        tch::no_grad(|| {
            for (key, buf) in &mut self.state {
                buf.copy_(&tensors[&format!("optimiser.{key}")].to_device(buf.device()));
            }
        });
        self.steps = steps.double_value(&[0]) as i64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use tch::{Device, Kind};

    fn quadratic_step(config: OptimiserConfig, steps: usize) -> f64 {
        quadratic_scaled(config, steps, 1.0)
    }

    /// x after `steps` steps on x² from x = 3, each at `lr_factor` × the configured rate.
    fn quadratic_scaled(config: OptimiserConfig, steps: usize, lr_factor: f64) -> f64 {
        let vs = nn::VarStore::new(Device::Cpu);
        let x = vs.root().var("x", &[1], nn::Init::Const(3.0));
        let mut opt = Optimiser::new(&config, &vs).unwrap();
        for _ in 0..steps {
            opt.zero_grad();
            let loss = (&x * &x).sum(Kind::Float);
            loss.backward();
            opt.step(lr_factor);
        }
        x.double_value(&[0])
    }

    #[test]
    fn sgd_with_momentum_matches_the_pytorch_rule() {
        // x0 = 3, lr 0.1, m 0.9, grad = 2x: b1 = 6, x1 = 2.4; b2 = 0.9·6 + 4.8 = 10.2, x2 = 1.38.
        let config = OptimiserConfig::Sgd {
            learning_rate: 0.1,
            momentum: 0.9,
            weight_decay: 0.0,
        };
        assert!((quadratic_step(config.clone(), 1) - 2.4).abs() < 1e-6);
        assert!((quadratic_step(config, 2) - 1.38).abs() < 1e-6);
    }

    #[test]
    fn adam_first_step_moves_by_the_learning_rate() {
        let config = OptimiserConfig::Adam {
            learning_rate: 0.01,
            weight_decay: 0.0,
        };
        assert!((quadratic_step(config, 1) - 2.99).abs() < 1e-6);
    }

    #[test]
    fn a_factor_scales_the_step_of_either_rule() {
        // SGD without momentum: x1 = 3 − 0.25 · 0.1 · 6.
        let sgd = OptimiserConfig::Sgd {
            learning_rate: 0.1,
            momentum: 0.0,
            weight_decay: 0.0,
        };
        assert!((quadratic_scaled(sgd, 1, 0.25) - 2.85).abs() < 1e-6);
        // Adam's first step moves by the rate, so by a quarter of it here.
        let adam = OptimiserConfig::Adam {
            learning_rate: 0.01,
            weight_decay: 0.0,
        };
        assert!((quadratic_scaled(adam, 1, 0.25) - 2.9975).abs() < 1e-6);
    }

    #[test]
    fn out_of_range_settings_name_the_field() {
        let err = OptimiserConfig::Sgd {
            learning_rate: -1.0,
            momentum: 0.9,
            weight_decay: 0.0,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert_eq!(
            err,
            "invalid learner config: `learner.optimiser.learning_rate`: must be a positive \
             number, got -1"
        );
        let err = OptimiserConfig::Sgd {
            learning_rate: 1e-4,
            momentum: 1.0,
            weight_decay: 0.0,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(
            err.ends_with("`learner.optimiser.momentum`: must be less than 1, got 1"),
            "{err}"
        );
        let err = OptimiserConfig::Adam {
            learning_rate: 1e-4,
            weight_decay: f64::NAN,
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(err.contains("learner.optimiser.weight_decay"), "{err}");
    }
}
