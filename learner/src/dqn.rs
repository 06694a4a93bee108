//! The Double-DQN update with the occupancy-masked target of eq. 4–5.
//!
//! Per sampled transition `(s, a, r, s')`, with `a` the executed cell and rotation:
//! - TD target ŷ = r when s' is terminal, otherwise r + γ·Q(s', a*; θ⁻) with
//!   a* = argmax over valid actions of Q(s', ·; θ) (Double DQN) or the plain
//!   max over valid actions of Q(s', ·; θ⁻) (DQN, the FA-DQN ablation and TO-DQN).
//! - Loss on the Q-map of the executed rotation, per pixel: Huber(Q, ŷ) with weight 1 at the
//!   executed cell; Huber(Q, 0) with weight `background_weight` on unoccupied cells; no loss
//!   on the other occupied cells. The per-pixel terms are summed over the map (not averaged,
//!   so the weights act per pixel), multiplied by the importance-sampling weight of prioritized
//!   replay and averaged over the batch.
//! - New priority |ŷ − Q(s, a; θ)|.

use serde::{Deserialize, Serialize};
use tch::{Kind, Reduction, Tensor};

#[cfg(test)]
use fa_ddqn_models::argmax_valid;

/// How the bootstrap value of s' is formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TargetRule {
    /// Online net picks, target net values it (eq. 5).
    DoubleDqn,
    /// The target net's own max (vanilla DQN).
    Dqn,
}

/// How the target network follows the online one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TargetUpdate {
    /// Copy every `updates` learning steps.
    Period {
        /// Learning steps between copies.
        updates: u64,
    },
    /// θ⁻ ← τ·θ + (1 − τ)·θ⁻ after every learning step.
    Polyak {
        /// Mixing factor τ in (0, 1].
        tau: f64,
    },
}

/// The value `maps[i]` (`[B, A, A]`) at flat cell `cells[i]`, as `[B]`.
pub fn gather_cells(maps: &Tensor, cells: &[usize]) -> Tensor {
    let b = maps.size()[0];
    let index: Vec<i64> = cells.iter().map(|&c| c as i64).collect();
    let index = Tensor::from_slice(&index)
        .to_device(maps.device())
        .unsqueeze(1);
    maps.reshape([b, -1])
        .gather(1, &index, false)
        .squeeze_dim(1)
}

/// The occupancy-masked, importance-weighted Huber loss described in the module docs.
///
/// `q` is `[B, A, A]` (executed rotation), `cells` the executed flat cells, `targets` ŷ `[B]`,
/// `occupied` `[B, A, A]` (bool), `is_weights` `[B]`. Returns the scalar loss and the TD
/// errors ŷ − Q(s, a) `[B]` (detached).
pub fn masked_loss(
    q: &Tensor,
    cells: &[usize],
    targets: &Tensor,
    occupied: &Tensor,
    is_weights: &Tensor,
    background_weight: f64,
    huber_delta: f64,
) -> (Tensor, Tensor) {
    let b = q.size()[0];
    let flat_q = q.reshape([b, -1]);
    let index: Vec<i64> = cells.iter().map(|&c| c as i64).collect();
    let index = Tensor::from_slice(&index)
        .to_device(q.device())
        .unsqueeze(1);
    let action = Tensor::zeros_like(&flat_q)
        .scatter_value(1, &index, 1.0)
        .to_kind(Kind::Bool);
    let free = occupied.reshape([b, -1]).logical_not();
    let weights = action.to_kind(Kind::Float)
        + free.logical_and(&action.logical_not()).to_kind(Kind::Float) * background_weight;
    let label = Tensor::zeros_like(&flat_q).scatter(
        1,
        &index,
        &targets.unsqueeze(1).to_kind(flat_q.kind()),
    );
    let per_pixel = flat_q.huber_loss(&label.detach(), Reduction::None, huber_delta);
    let per_sample =
        (per_pixel * weights.detach()).sum_dim_intlist(&[1i64][..], false, Kind::Float);
    let loss = (per_sample * is_weights.detach()).mean(Kind::Float);
    let predicted = flat_q.gather(1, &index, false).squeeze_dim(1);
    let td = (targets - predicted).detach();
    (loss, td)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use tch::Device;

    #[test]
    fn dqn_and_double_dqn_targets_differ_in_a_constructed_case() {
        // One state, two rotations, 2×2 cells; only cells 0 and 3 are valid.
        let online =
            Tensor::from_slice(&[0.1f32, 9.0, 0.0, 0.2, 0.9, 9.0, 0.0, 0.3]).reshape([1, 2, 2, 2]);
        let target =
            Tensor::from_slice(&[0.5f32, 0.0, 0.0, 0.8, 0.4, 0.0, 0.0, 0.6]).reshape([1, 2, 2, 2]);
        let valid = Tensor::from_slice(&[true, false, false, true]).reshape([1, 2, 2]);
        // Double DQN: online picks rotation 1, cell 0 (0.9); the target net values it 0.4.
        let pick = argmax_valid(&online, &valid);
        assert_eq!(pick, vec![Some((1, 0))]);
        let (rot, cell) = pick[0].unwrap();
        let ddqn = gather_cells(&target.select(1, rot as i64), &[cell]).double_value(&[0]);
        assert!((ddqn - 0.4).abs() < 1e-6);
        // DQN: the target net's own valid max: rotation 0, cell 3 (0.8).
        let dqn_pick = argmax_valid(&target, &valid)[0].unwrap();
        assert_eq!(dqn_pick, (0, 3));
        let dqn =
            gather_cells(&target.select(1, dqn_pick.0 as i64), &[dqn_pick.1]).double_value(&[0]);
        assert!((dqn - 0.8).abs() < 1e-6);
        let none = Tensor::zeros([1, 2, 2], (Kind::Bool, Device::Cpu));
        assert_eq!(argmax_valid(&online, &none), vec![None]);
    }

    #[test]
    fn loss_gradient_is_zero_on_occupied_non_action_cells_only() {
        let q = Tensor::from_slice(&[0.5f32, -0.3, 0.7, 0.2, 0.4, 0.1, 0.9, -0.6, 0.3])
            .reshape([1, 3, 3])
            .set_requires_grad(true);
        // Occupied: cells 0, 1, 4; action at 4.
        let occupied =
            Tensor::from_slice(&[true, true, false, false, true, false, false, false, false])
                .reshape([1, 3, 3]);
        let targets = Tensor::from_slice(&[1.0f32]);
        let is_w = Tensor::from_slice(&[0.5f32]);
        let (loss, td) = masked_loss(&q, &[4], &targets, &occupied, &is_w, 0.01, 1.0);
        loss.backward();
        let grad = Vec::<f32>::try_from(q.grad().flatten(0, -1)).unwrap();
        assert_eq!(grad[0], 0.0);
        assert_eq!(grad[1], 0.0);
        // Action: Huber'(0.4 − 1) = −0.6, times the IS weight 0.5.
        assert!((grad[4] + 0.3).abs() < 1e-6, "{grad:?}");
        // Unoccupied cell 2 pulls towards 0 with the background weight: 0.7·0.01·0.5.
        assert!((grad[2] - 0.0035).abs() < 1e-6, "{grad:?}");
        assert!((td.double_value(&[0]) - 0.6).abs() < 1e-6);
        // Per-pixel weights act per pixel: the loss is the weighted sum, not a mean.
        let expected = 0.5
            * (0.5 * 0.6f64.powi(2)
                + 0.01
                    * 0.5
                    * (0.7f64.powi(2)
                        + 0.2f64.powi(2)
                        + 0.1f64.powi(2)
                        + 0.9f64.powi(2)
                        + 0.6f64.powi(2)
                        + 0.3f64.powi(2)));
        assert!((loss.double_value(&[]) - expected).abs() < 1e-6);
    }
}
