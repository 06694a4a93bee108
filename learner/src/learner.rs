//! The learner: online and target Q-networks, the optimiser, and one update per call.

use std::collections::HashMap;
use std::path::Path;

use fa_ddqn_check::{InvalidField, at_least, in_range, require};
use fa_ddqn_experience::SampledItem;
use fa_ddqn_models::argmax_valid;
use fa_ddqn_models::weights::{self, ARCHITECTURE_KEY, WeightsFile};
use fa_ddqn_models::{
    ActionMask, DescentFootprint, InputChannels, StoredPlanes, action_mask, input_batch,
    mask_to_grid, stored_planes, valid_cells,
};
use fa_ddqn_models::{QNetConfig, QNetGeometry, QNetwork};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::dqn::{TargetRule, TargetUpdate, gather_cells, masked_loss};
use crate::error::LearnerError;
use crate::optimiser::{Optimiser, OptimiserConfig};
use crate::schedule::LrSchedule;

/// Learning hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Discount factor γ.
    pub gamma: f64,
    /// Double DQN (eq. 5) or vanilla DQN.
    pub target_rule: TargetRule,
    /// How θ⁻ follows θ.
    pub target_update: TargetUpdate,
    /// Loss weight of unoccupied cells regressing to 0 ("a small scale factor", eq. 4).
    pub background_weight: f64,
    /// Huber loss threshold.
    pub huber_delta: f64,
    /// Transitions per learning step.
    pub batch_size: usize,
    /// Added to |δ| so that no priority is zero.
    pub priority_epsilon: f64,
    /// Optimiser and learning rate.
    pub optimiser: OptimiserConfig,
    /// The learning rate over the run's planned updates (constant: the paper's).
    pub lr_schedule: LrSchedule,
    /// Gradients are scaled down to this global L2 norm before each step (0: no clipping,
    /// the paper's).
    pub max_grad_norm: f64,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            gamma: 0.95,
            target_rule: TargetRule::DoubleDqn,
            target_update: TargetUpdate::Period { updates: 20 },
            background_weight: 0.01,
            huber_delta: 1.0,
            batch_size: 4,
            priority_epsilon: 1e-3,
            optimiser: OptimiserConfig::default(),
            lr_schedule: LrSchedule::Constant,
            max_grad_norm: 0.0,
        }
    }
}

impl LearnerConfig {
    /// Checks every range, naming the field by its key in a run config (`learner.gamma`).
    pub fn validate(&self) -> Result<(), LearnerError> {
        in_range("learner.gamma", self.gamma, 0.0, 1.0)?;
        in_range(
            "learner.background_weight",
            self.background_weight,
            0.0,
            1.0,
        )?;
        in_range("learner.huber_delta", self.huber_delta, 1e-6, 1e6)?;
        in_range("learner.priority_epsilon", self.priority_epsilon, 0.0, 1.0)?;
        in_range("learner.max_grad_norm", self.max_grad_norm, 0.0, 1e9)?;
        at_least("learner.batch_size", self.batch_size, 1)?;
        match self.target_update {
            TargetUpdate::Period { updates } => {
                at_least("learner.target_update.updates", updates, 1)?;
            }
            TargetUpdate::Polyak { tau } => in_range("learner.target_update.tau", tau, 1e-9, 1.0)?,
        }
        self.lr_schedule.validate()?;
        self.optimiser.validate()
    }
}

/// What one learning step did.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnStep {
    /// The loss value.
    pub loss: f64,
    /// New priorities `(key, |δ| + ε)`.
    pub priorities: Vec<(u64, f64)>,
    /// Mean Q(s, a) of the batch before the step.
    pub mean_q: f64,
    /// Mean TD target ŷ.
    pub mean_target: f64,
    /// Global L2 norm of the gradient before clipping.
    pub grad_norm: f64,
    /// The learning rate of this step (the configured one under a constant schedule).
    pub learning_rate: f64,
}

/// Online and target networks with their optimiser.
#[derive(Debug)]
pub struct Learner {
    config: LearnerConfig,
    channels: InputChannels,
    mask: ActionMask,
    footprint: Option<DescentFootprint>,
    online: QNetwork,
    target: QNetwork,
    optimiser: Optimiser,
    updates: u64,
    /// The run's planned updates, which a non-constant `lr_schedule` spans.
    planned_updates: Option<u64>,
}

impl Learner {
    /// A learner with freshly initialised networks (θ⁻ = θ). Valid actions of s' are the
    /// `mask` pixels, less those whose finger would land on an object when a `footprint`
    /// is given (the simulator refuses them).
    pub fn new(
        config: &LearnerConfig,
        model: &QNetConfig,
        geometry: &QNetGeometry,
        channels: InputChannels,
        mask: ActionMask,
        footprint: Option<DescentFootprint>,
        device: Device,
    ) -> Result<Self, LearnerError> {
        config.validate()?;
        let online = QNetwork::new(model, geometry, device)?;
        let mut target = QNetwork::new(model, geometry, device)?;
        weights::copy_variables(online.var_store(), target.var_store_mut())?;
        let optimiser = Optimiser::new(&config.optimiser, online.var_store())?;
        Ok(Self {
            config: config.clone(),
            channels,
            mask,
            footprint,
            online,
            target,
            optimiser,
            updates: 0,
            planned_updates: None,
        })
    }

    /// The same learner with `lr_schedule` spanning `planned` updates (a run's
    /// `train.iterations × train.updates_per_step`); a non-constant schedule needs it.
    #[must_use]
    pub fn with_planned_updates(mut self, planned: u64) -> Self {
        self.planned_updates = Some(planned);
        self
    }

    /// The learning rate of the next step.
    pub fn learning_rate(&self) -> Result<f64, LearnerError> {
        Ok(self.config.optimiser.learning_rate() * self.lr_factor()?)
    }

    /// The next step's factor on the configured learning rate.
    fn lr_factor(&self) -> Result<f64, LearnerError> {
        let schedule = self.config.lr_schedule;
        Ok(match self.planned_updates {
            Some(planned) => schedule.factor(self.updates, planned),
            None if !schedule.needs_plan() => 1.0,
            None => {
                return Err(LearnerError::Argument(InvalidField::new(
                    "learner.lr_schedule",
                    "spans the run's planned updates, and this learner was given none \
                     (Learner::with_planned_updates)",
                )));
            }
        })
    }

    /// The online network (the policy actors run).
    pub fn online(&self) -> &QNetwork {
        &self.online
    }

    /// Learning steps taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }

    /// One Double-DQN step on `batch`; returns the loss and the new priorities.
    pub fn learn(&mut self, batch: &[SampledItem]) -> Result<LearnStep, LearnerError> {
        require(
            !batch.is_empty(),
            "batch",
            "must hold at least one sampled item, got none",
        )
        .map_err(LearnerError::Argument)?;
        let device = self.online.device();
        let geometry = self.online.geometry().clone();
        let cell = self.online.config().qmap_downsample;
        let side = geometry.heightmap;
        let grid = self.online.qmap_side();
        let rotations = self.online.rotations();
        let mut rewards = Vec::with_capacity(batch.len());
        let mut cells = Vec::with_capacity(batch.len());
        let mut rots = Vec::with_capacity(batch.len());
        let mut states = Vec::with_capacity(batch.len());
        let mut occupied = Vec::with_capacity(batch.len());
        for item in batch {
            let t = &item.transition;
            let key = item.info.key;
            let a = &t.action;
            for (what, obs) in [("state", &t.state), ("next state", &t.next_state)] {
                if obs.height as usize != side || obs.width as usize != side {
                    return Err(LearnerError::Transition {
                        key,
                        message: format!(
                            "{what} is {}x{}, the network expects {side}x{side}",
                            obs.height, obs.width
                        ),
                    });
                }
            }
            if a.row as usize >= side || a.col as usize >= side || a.rotation as usize >= rotations
            {
                return Err(LearnerError::Transition {
                    key,
                    message: format!(
                        "action (row {}, col {}, rotation {}) is outside {side}x{side}x{rotations}",
                        a.row, a.col, a.rotation
                    ),
                });
            }
            if !t.reward.is_finite() {
                return Err(LearnerError::Transition {
                    key,
                    message: format!("reward {} is not finite", t.reward),
                });
            }
            rewards.push(f64::from(t.reward));
            cells.push((a.row as usize / cell) * grid + a.col as usize / cell);
            rots.push(a.rotation as usize);
            states.push(stored_planes(&t.state, self.channels));
            occupied.push(mask_to_grid(&action_mask(&t.state, self.mask), side, cell));
        }
        let lr_factor = self.lr_factor()?;
        let values = self.bootstrap_values(batch)?;
        let target_values: Vec<f32> = rewards
            .iter()
            .zip(&values)
            .map(|(r, v)| (r + self.config.gamma * v) as f32)
            .collect();
        let targets = Tensor::from_slice(&target_values).to_device(device);
        let occupied_flat: Vec<u8> = occupied.concat().into_iter().map(u8::from).collect();
        let b = batch.len() as i64;
        let occupied = Tensor::from_slice(&occupied_flat)
            .reshape([b, grid as i64, grid as i64])
            .to_kind(Kind::Bool)
            .to_device(device);
        let is_weights: Vec<f32> = batch.iter().map(|i| i.weight as f32).collect();
        let is_weights = Tensor::from_slice(&is_weights).to_device(device);

        let states = input_batch(&states, device);
        self.optimiser.zero_grad();
        let q = self.online.forward_pairs(&states, &rots)?;
        let (loss, td) = masked_loss(
            &q,
            &cells,
            &targets,
            &occupied,
            &is_weights,
            self.config.background_weight,
            self.config.huber_delta,
        );
        loss.backward();
        let grad_norm = self.optimiser.clip_grad_norm(self.config.max_grad_norm);
        self.optimiser.step(lr_factor);
        self.updates += 1;
        self.follow_online()?;

        let td = Vec::<f32>::try_from(td.to_device(Device::Cpu))?;
        let loss_value = loss.double_value(&[]);
        if !loss_value.is_finite() {
            return Err(LearnerError::Diverged { loss: loss_value });
        }
        let n = batch.len() as f64;
        let mean_target = target_values.iter().map(|&y| f64::from(y)).sum::<f64>() / n;
        // Q(s, a) = ŷ − δ.
        let mean_q = target_values
            .iter()
            .zip(&td)
            .map(|(&y, &d)| f64::from(y) - f64::from(d))
            .sum::<f64>()
            / n;
        Ok(LearnStep {
            loss: loss_value,
            priorities: batch
                .iter()
                .zip(&td)
                .map(|(item, d)| {
                    (
                        item.info.key,
                        f64::from(d.abs()) + self.config.priority_epsilon,
                    )
                })
                .collect(),
            mean_q,
            mean_target,
            grad_norm,
            learning_rate: self.config.optimiser.learning_rate() * lr_factor,
        })
    }

    /// Bootstrap values Q(s', a*; θ⁻) per item (0 for terminal s' or no valid action).
    fn bootstrap_values(&self, batch: &[SampledItem]) -> Result<Vec<f64>, LearnerError> {
        let device = self.online.device();
        let cell = self.online.config().qmap_downsample;
        let grid = self.online.qmap_side() as i64;
        let live: Vec<&SampledItem> = batch.iter().filter(|i| !i.transition.terminal).collect();
        let mut values = vec![0.0; batch.len()];
        if live.is_empty() {
            return Ok(values);
        }
        let next: Vec<StoredPlanes> = live
            .iter()
            .map(|i| stored_planes(&i.transition.next_state, self.channels))
            .collect();
        let angles = &self.online.geometry().angles_deg;
        let valid: Vec<u8> = live
            .iter()
            .flat_map(|i| {
                valid_cells(
                    &i.transition.next_state,
                    self.mask,
                    angles,
                    self.footprint.as_ref(),
                    cell,
                )
            })
            .map(u8::from)
            .collect();
        let n = live.len() as i64;
        let r = angles.len() as i64;
        let next = input_batch(&next, device);
        let valid = Tensor::from_slice(&valid)
            .reshape([n, r, grid, grid])
            .to_kind(Kind::Bool)
            .to_device(device);
        let live_values: Vec<Option<f64>> = tch::no_grad(|| -> Result<_, LearnerError> {
            let picker = match self.config.target_rule {
                TargetRule::DoubleDqn => &self.online,
                TargetRule::Dqn => &self.target,
            };
            let choices = argmax_valid(&picker.forward_all(&next)?, &valid);
            let rows: Vec<i64> = (0..n).filter(|&i| choices[i as usize].is_some()).collect();
            let mut out = vec![None; live.len()];
            if rows.is_empty() {
                return Ok(out);
            }
            let index = Tensor::from_slice(&rows).to_device(device);
            let chosen: Vec<(usize, usize)> =
                rows.iter().filter_map(|&i| choices[i as usize]).collect();
            let rot: Vec<usize> = chosen.iter().map(|c| c.0).collect();
            let cells: Vec<usize> = chosen.iter().map(|c| c.1).collect();
            let maps = self
                .target
                .forward_pairs(&next.index_select(0, &index), &rot)?;
            let v = Vec::<f32>::try_from(gather_cells(&maps, &cells).to_device(Device::Cpu))?;
            for (&row, value) in rows.iter().zip(v) {
                out[row as usize] = Some(f64::from(value));
            }
            Ok(out)
        })?;
        let mut live_iter = live_values.into_iter();
        for (slot, item) in values.iter_mut().zip(batch) {
            if !item.transition.terminal {
                *slot = live_iter.next().flatten().unwrap_or(0.0);
            }
        }
        Ok(values)
    }

    fn follow_online(&mut self) -> Result<(), LearnerError> {
        match self.config.target_update {
            TargetUpdate::Period { updates } => {
                if self.updates.is_multiple_of(updates) {
                    weights::copy_variables(self.online.var_store(), self.target.var_store_mut())?;
                }
            }
            TargetUpdate::Polyak { tau } => {
                let source = self.online.var_store().variables();
                tch::no_grad(|| {
                    for (name, mut var) in self.target.var_store().variables() {
                        if let Some(src) = source.get(&name) {
                            let mixed = src * tau + &var * (1.0 - tau);
                            var.copy_(&mixed);
                        }
                    }
                });
            }
        }
        Ok(())
    }

    /// Writes online, target and optimiser state into `dir` (one safetensors file).
    pub fn save(&self, dir: &Path) -> Result<(), LearnerError> {
        let mut tensors: Vec<(String, Tensor)> = Vec::new();
        for (prefix, net) in [("online", &self.online), ("target", &self.target)] {
            tensors.extend(
                net.var_store()
                    .variables()
                    .into_iter()
                    .map(|(k, v)| (format!("{prefix}.{k}"), v)),
            );
        }
        tensors.extend(self.optimiser.state_tensors());
        let metadata = [
            (ARCHITECTURE_KEY.to_string(), self.online.architecture()),
            (
                "fa_ddqn.learner_updates".to_string(),
                self.updates.to_string(),
            ),
        ]
        .into();
        let bytes = weights::to_bytes(&tensors, &metadata)?;
        weights::write_atomic(&dir.join("learner.safetensors"), &bytes)?;
        self.online.save(&dir.join("policy.safetensors"))?;
        Ok(())
    }

    /// Restores a learner written by [`save`](Self::save); everything is checked first.
    pub fn restore(&mut self, dir: &Path) -> Result<(), LearnerError> {
        let path = dir.join("learner.safetensors");
        let file = WeightsFile::read(&path)?;
        file.check_architecture(&self.online.architecture(), &path)?;
        let updates: u64 = file
            .require("fa_ddqn.learner_updates", &path)?
            .parse()
            .map_err(|_| {
                LearnerError::checkpoint(format!("{}: bad update count", path.display()))
            })?;
        let split = |prefix: &str| WeightsFile {
            metadata: file.metadata.clone(),
            tensors: file
                .tensors
                .iter()
                .filter_map(|(k, v)| {
                    k.strip_prefix(&format!("{prefix}."))
                        .map(|rest| (rest.to_string(), v.shallow_clone()))
                })
                .collect::<HashMap<_, _>>(),
        };
        split("online").load_into(self.online.var_store_mut(), &path)?;
        split("target").load_into(self.target.var_store_mut(), &path)?;
        self.optimiser.restore(&file.tensors)?;
        self.updates = updates;
        Ok(())
    }
}
