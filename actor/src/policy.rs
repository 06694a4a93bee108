//! Action selection: ε-greedy over masked Q-maps (eq. 7) or the Random baseline.

use fa_ddqn_experience::GridAction;
use fa_ddqn_models::argmax_valid;
use fa_ddqn_models::{
    ActionMask, ActionValidity, DescentFootprint, InputChannels, input_batch, stored_planes,
};
use fa_ddqn_models::{ModelError, QNetwork};
use rand::Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::error::ActorError;
use crate::perceiver::Perceived;

/// One chosen action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// The action on the heightmap grid.
    pub action: GridAction,
    /// Whether it was drawn at random (exploration or the Random baseline).
    pub explored: bool,
    /// The Q-value of the chosen action, when a network chose it.
    pub q: Option<f32>,
}

/// How an exploring step draws its random action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Exploration {
    /// Uniformly over every valid (pixel, rotation) pair: large objects (walls) take most
    /// random actions. What the earlier versions did.
    #[default]
    UniformValid,
    /// A segmented object uniformly among those with a valid action, then one of its
    /// pixels, then a rotation valid there: every object gets the same share of random
    /// actions whatever its size. Uses the segmentation only (no ground truth, no S).
    PerObject,
}

/// How a greedy step picks among equally valued best actions.
///
/// An untrained Q-network's maps are flat: the zero-initialised output layer gives exactly
/// 0 everywhere, and with no nonzero reward stored yet every TD error is 0, so they stay
/// flat until the first success is learned from. Taking the first of the tied cells then
/// repeats one degenerate action (the first valid cell at rotation 0) at every greedy
/// step; a run whose random actions find no early success can spend its whole first
/// phase so (measured: `experiments/NOTES.md`, round 10).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GreedyTies {
    /// The first tied cell in (rotation, row, column) order, as libtorch's argmax gives:
    /// what earlier versions did.
    #[default]
    First,
    /// A tied cell uniformly at random (the actor's RNG is drawn from only on a tie, so a
    /// run without ties is unchanged).
    Random,
}

/// How a policy picks actions.
#[derive(Debug)]
enum Chooser {
    /// Greedy over a Q-network's masked Q-maps, ε-greedy with exploration.
    Network(Box<QNetwork>),
    /// A random pixel of the mask and a random rotation, always (`angles_deg` for the
    /// refusal mask).
    Random { angles_deg: Vec<f32> },
}

/// A policy: a chooser, the channels it reads and the pixels it may act on.
#[derive(Debug)]
pub struct Policy {
    chooser: Chooser,
    channels: InputChannels,
    mask: ActionMask,
    footprint: Option<DescentFootprint>,
    exploration: Exploration,
    ties: GreedyTies,
}

impl Policy {
    /// ε-greedy over `net`'s Q-maps, restricted to `mask` and, with a `footprint`, to
    /// actions whose finger would not land on an object (the simulator refuses those).
    pub fn q_network(
        net: QNetwork,
        channels: InputChannels,
        mask: ActionMask,
        footprint: Option<DescentFootprint>,
    ) -> Self {
        Self {
            chooser: Chooser::Network(Box::new(net)),
            channels,
            mask,
            footprint,
            exploration: Exploration::default(),
            ties: GreedyTies::default(),
        }
    }

    /// The Random baseline of Table I: a random pixel of the target mask (the object of
    /// highest similarity) and a uniformly random rotation, leaving out, with a
    /// `footprint`, the actions the simulator would refuse (as every learned system does):
    /// a pixel uniformly among the mask's pixels with at least one valid rotation, then a
    /// rotation uniformly among those valid there.
    pub fn random(angles_deg: Vec<f32>, footprint: Option<DescentFootprint>) -> Self {
        Self {
            chooser: Chooser::Random { angles_deg },
            channels: InputChannels::Full,
            mask: ActionMask::TargetObject,
            footprint,
            exploration: Exploration::default(),
            ties: GreedyTies::default(),
        }
    }

    /// Draws exploring actions as `exploration` says.
    pub fn with_exploration(mut self, exploration: Exploration) -> Self {
        self.exploration = exploration;
        self
    }

    /// Breaks ties between the best greedy actions as `ties` says.
    pub fn with_ties(mut self, ties: GreedyTies) -> Self {
        self.ties = ties;
        self
    }

    /// The network, if this policy has one (to load newer weights).
    pub fn network_mut(&mut self) -> Option<&mut QNetwork> {
        match &mut self.chooser {
            Chooser::Network(net) => Some(net),
            Chooser::Random { .. } => None,
        }
    }

    /// The network, if this policy has one.
    pub fn network(&self) -> Option<&QNetwork> {
        match &self.chooser {
            Chooser::Network(net) => Some(net),
            Chooser::Random { .. } => None,
        }
    }

    /// Q-maps `[R, A, A]` of `perceived` (networks only).
    pub fn q_maps(&self, perceived: &Perceived) -> Result<Option<Tensor>, ModelError> {
        let Some(net) = self.network() else {
            return Ok(None);
        };
        let state = input_batch(
            &[stored_planes(&perceived.stored, self.channels)],
            net.device(),
        );
        let maps = tch::no_grad(|| net.forward_all(&state))?;
        Ok(Some(maps.squeeze_dim(0).to_device(Device::Cpu)))
    }

    /// Chooses an action for `perceived`: with probability `epsilon` (always for Random) a
    /// random valid pixel and rotation, otherwise the argmax of the Q-maps over valid cells
    /// and all rotations.
    pub fn choose(
        &self,
        perceived: &Perceived,
        epsilon: f64,
        rng: &mut impl Rng,
    ) -> Result<Choice, ActorError> {
        self.choose_with_maps(perceived, None, epsilon, rng, &[])
    }

    /// [`Policy::choose`] with `perceived`'s Q-maps already computed by this policy's network
    /// (`None`: computed here when the choice is greedy). The random draws are the same
    /// either way. The Q-map cells of the `refused` actions (at their rotations) are left
    /// out: the simulator refused them in this episode's current state, and would again.
    pub fn choose_with_maps(
        &self,
        perceived: &Perceived,
        maps: Option<&Tensor>,
        epsilon: f64,
        rng: &mut impl Rng,
        refused: &[GridAction],
    ) -> Result<Choice, ActorError> {
        let side = perceived.stored.width as usize;
        let pixels = side * side;
        let (net, rotations) = match &self.chooser {
            Chooser::Network(net) => (Some(net), net.rotations()),
            Chooser::Random { angles_deg } => (None, angles_deg.len()),
        };
        let validity = self.validity(perceived);
        let explore = net.is_none() || rng.random_bool(epsilon.clamp(0.0, 1.0));
        // A greedy step needs the valid Q-map cells, and then the pixels of the cell it
        // takes; an exploring one every valid pixel.
        let cells = match net {
            Some(net) if !explore => Some(self.valid_cells_without(&validity, net, refused)),
            _ => None,
        };
        if let Some(cells) = cells.filter(|cells| cells.contains(&true)) {
            return self.greedy(perceived, &validity, &cells, maps, rng);
        }
        // valid[r · pixels + p]: pixel p at rotation r.
        let valid = self.valid_pixels_without(&validity, side, refused);
        let any_valid = valid.contains(&true);
        if !explore && any_valid {
            return Err(ActorError::unable(
                "policy",
                "no valid cell although pixels are valid",
            ));
        }
        let (rotation, pixel) = if !any_valid {
            (rng.random_range(0..rotations), rng.random_range(0..pixels))
        } else if net.is_none() {
            // Random baseline: a pixel of the mask, then a rotation, uniformly.
            let all: Vec<u32> = (0..pixels as u32).collect();
            random_at_pixels(&all, &valid, pixels, rotations, rng)
        } else {
            match self.exploration {
                Exploration::UniformValid => {
                    let choices: Vec<usize> = (0..valid.len()).filter(|&i| valid[i]).collect();
                    let i = choices[rng.random_range(0..choices.len())];
                    (i / pixels, i % pixels)
                }
                Exploration::PerObject => {
                    let usable: Vec<&[u32]> = perceived
                        .objects
                        .iter()
                        .map(|o| o.pixels.as_slice())
                        .filter(|px| {
                            px.iter()
                                .any(|&p| (0..rotations).any(|r| valid[r * pixels + p as usize]))
                        })
                        .collect();
                    if usable.is_empty() {
                        let all: Vec<u32> = (0..pixels as u32).collect();
                        random_at_pixels(&all, &valid, pixels, rotations, rng)
                    } else {
                        let object = usable[rng.random_range(0..usable.len())];
                        random_at_pixels(object, &valid, pixels, rotations, rng)
                    }
                }
            }
        };
        Ok(Choice {
            action: grid_action(pixel, side, rotation),
            explored: true,
            q: None,
        })
    }

    /// The greedy choice among the valid Q-map `cells` (`valid[r · A² + cell]`, at least
    /// one set) of `perceived`, with its `maps` or computing them: the best cell, a tied one
    /// at random under [`GreedyTies::Random`], and there the valid pixel nearest the cell's
    /// centre.
    fn greedy(
        &self,
        perceived: &Perceived,
        validity: &ActionValidity,
        cells: &[bool],
        maps: Option<&Tensor>,
        rng: &mut impl Rng,
    ) -> Result<Choice, ActorError> {
        let Some(net) = self.network() else {
            return Err(ActorError::unable(
                "policy",
                "a greedy choice needs a network",
            ));
        };
        let computed;
        let maps = match maps {
            Some(maps) => maps,
            None => {
                computed = self.q_maps(perceived)?.ok_or_else(|| {
                    ActorError::unable("policy", "a greedy choice needs a network")
                })?;
                &computed
            }
        };
        let grid_valid = valid_grid(cells, net);
        let Some((mut rotation, mut best_cell, q)) = best_valid_cell(&grid_valid, net, maps) else {
            return Err(ActorError::unable(
                "policy",
                "the Q-maps have no best value among the valid cells",
            ));
        };
        if self.ties == GreedyTies::Random {
            let tied = valid_cells_valued(&grid_valid, net, maps, q);
            if tied.len() > 1 {
                (rotation, best_cell) = tied[rng.random_range(0..tied.len())];
            }
        }
        let side = perceived.stored.width as usize;
        let pixel = self.pixel_of_cell(validity, net, rotation, best_cell, side);
        Ok(Choice {
            action: grid_action(pixel, side, rotation),
            explored: false,
            q: Some(q),
        })
    }

    /// The valid pixel nearest the centre of Q-map cell `cell` of `net` at `rotation`.
    fn pixel_of_cell(
        &self,
        validity: &ActionValidity,
        net: &QNetwork,
        rotation: usize,
        cell: usize,
        side: usize,
    ) -> usize {
        let size = net.config().qmap_downsample;
        let phi = net.geometry().angles_deg[rotation];
        let inside = validity.cell_pixels(phi, size, cell);
        pixel_in_cell(cell, net.qmap_side(), size, side, &inside)
    }

    /// The value in `maps` (`[R, A, A]`, this policy's network) of the Q-map cell that holds
    /// `action`; `None` for a policy without a network.
    pub fn value_of(&self, maps: &Tensor, action: GridAction) -> Option<f32> {
        let net = self.network()?;
        let cell = net.config().qmap_downsample;
        Some(maps.double_value(&[
            i64::from(action.rotation),
            (action.row as usize / cell) as i64,
            (action.col as usize / cell) as i64,
        ]) as f32)
    }

    /// The largest value in `maps` (`[R, A, A]` of `perceived`) over the actions this policy
    /// may take there, the bootstrap value of eq. 4; `None` without a network or a valid
    /// action.
    pub fn best_value(&self, perceived: &Perceived, maps: &Tensor) -> Option<f32> {
        let net = self.network()?;
        let cells = self
            .validity(perceived)
            .cells(&net.geometry().angles_deg, net.config().qmap_downsample);
        best_valid_cell(&valid_grid(&cells, net), net, maps).map(|(_, _, value)| value)
    }

    /// The `count` best actions of `perceived` by their value in `maps` (`[R, A, A]` of this
    /// policy's network), best first, one per Q-map cell and rotation, among the valid
    /// actions less the cells of `excluded` (as [`Policy::choose_with_maps`] leaves them
    /// out); equal values in (rotation, row, column) order, so the first is the greedy
    /// choice with [`GreedyTies::First`]. Empty without a network.
    pub fn ranked(
        &self,
        perceived: &Perceived,
        maps: &Tensor,
        excluded: &[GridAction],
        count: usize,
    ) -> Vec<(GridAction, f32)> {
        let Some(net) = self.network() else {
            return Vec::new();
        };
        let side = perceived.stored.width as usize;
        let validity = self.validity(perceived);
        let grid_valid = self.valid_cells_without(&validity, net, excluded);
        let cells = net.qmap_side().pow(2);
        let values = Vec::<f32>::try_from(maps.flatten(0, -1)).unwrap_or_default();
        let mut order: Vec<usize> = (0..grid_valid.len().min(values.len()))
            .filter(|&i| grid_valid[i])
            .collect();
        // Stable: ties (0.0 and -0.0 among them, as for argmax) keep (rotation, row,
        // column) order.
        order.sort_by(|&a, &b| {
            values[b]
                .partial_cmp(&values[a])
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        order
            .into_iter()
            .take(count)
            .map(|i| {
                let (rotation, flat) = (i / cells, i % cells);
                let pixel = self.pixel_of_cell(&validity, net, rotation, flat, side);
                (grid_action(pixel, side, rotation), values[i])
            })
            .collect()
    }

    /// What decides which of `perceived`'s actions this policy may take.
    fn validity(&self, perceived: &Perceived) -> ActionValidity {
        ActionValidity::new(&perceived.stored, self.mask, self.footprint.as_ref())
    }

    /// The angles of the rotations this policy chooses among.
    fn angles_deg(&self) -> &[f32] {
        match &self.chooser {
            Chooser::Network(net) => &net.geometry().angles_deg,
            Chooser::Random { angles_deg } => angles_deg,
        }
    }

    /// Valid pixels per rotation, `valid[r · pixels + p]`, less the Q-map cells (at their
    /// rotations) of `excluded`.
    fn valid_pixels_without(
        &self,
        validity: &ActionValidity,
        side: usize,
        excluded: &[GridAction],
    ) -> Vec<bool> {
        let pixels = side * side;
        let mut valid = validity.pixels(self.angles_deg());
        let cell = self.network().map_or(1, |n| n.config().qmap_downsample);
        for a in excluded {
            let (r0, c0) = (
                (a.row as usize / cell) * cell,
                (a.col as usize / cell) * cell,
            );
            let base = a.rotation as usize * pixels;
            for r in r0..(r0 + cell).min(side) {
                for c in c0..(c0 + cell).min(side) {
                    if let Some(v) = valid.get_mut(base + r * side + c) {
                        *v = false;
                    }
                }
            }
        }
        valid
    }

    /// Valid Q-map cells of `net` per rotation, `valid[r · A² + cell]`, less the cells (at
    /// their rotations) of `excluded`.
    fn valid_cells_without(
        &self,
        validity: &ActionValidity,
        net: &QNetwork,
        excluded: &[GridAction],
    ) -> Vec<bool> {
        let (grid, cell) = (net.qmap_side(), net.config().qmap_downsample);
        let mut valid = validity.cells(&net.geometry().angles_deg, cell);
        for a in excluded {
            let (row, col) = (a.row as usize / cell, a.col as usize / cell);
            if row < grid && col < grid {
                let at = a.rotation as usize * grid * grid + row * grid + col;
                if let Some(v) = valid.get_mut(at) {
                    *v = false;
                }
            }
        }
        valid
    }
}

/// The Q-map cells of `net` (`[R, A, A]`, `Kind::Bool`) from their validity
/// (`valid[r · A² + cell]`).
fn valid_grid(valid: &[bool], net: &QNetwork) -> Tensor {
    let (rotations, grid) = (net.rotations() as i64, net.qmap_side() as i64);
    let cells: Vec<u8> = valid.iter().map(|&v| u8::from(v)).collect();
    Tensor::from_slice(&cells)
        .reshape([rotations, grid, grid])
        .to_kind(Kind::Bool)
}

/// The best Q-map cell of `maps` (`[R, A, A]` of `net`) among the `valid` cells (from
/// [`valid_grid`]): its rotation, flat cell index and value.
fn best_valid_cell(valid: &Tensor, net: &QNetwork, maps: &Tensor) -> Option<(usize, usize, f32)> {
    let grid = net.qmap_side();
    let (rotation, cell) = argmax_valid(&maps.unsqueeze(0), &valid.unsqueeze(0))[0]?;
    let value = maps.double_value(&[rotation as i64, (cell / grid) as i64, (cell % grid) as i64]);
    Some((rotation, cell, value as f32))
}

/// The `valid` Q-map cells (from [`valid_grid`]) of `maps` (`[R, A, A]` of `net`) whose
/// value is exactly `value`, as `(rotation, flat cell index)` in (rotation, row, column)
/// order.
fn valid_cells_valued(
    valid: &Tensor,
    net: &QNetwork,
    maps: &Tensor,
    value: f32,
) -> Vec<(usize, usize)> {
    let grid = net.qmap_side();
    let tied = maps
        .eq(f64::from(value))
        .logical_and(valid)
        .reshape([-1])
        .nonzero()
        .reshape([-1]);
    let cells = grid * grid;
    Vec::<i64>::try_from(&tied)
        .unwrap_or_default()
        .into_iter()
        .map(|i| (i as usize / cells, i as usize % cells))
        .collect()
}

/// A pixel uniformly among `candidates` that have a valid rotation, then a rotation
/// uniformly among those valid there (`valid[r · pixels + p]`); `(rotation, pixel)`.
/// At least one candidate must have a valid rotation.
fn random_at_pixels(
    candidates: &[u32],
    valid: &[bool],
    pixels: usize,
    rotations: usize,
    rng: &mut impl Rng,
) -> (usize, usize) {
    let usable: Vec<usize> = candidates
        .iter()
        .map(|&p| p as usize)
        .filter(|&p| (0..rotations).any(|r| valid[r * pixels + p]))
        .collect();
    if usable.is_empty() {
        return (rng.random_range(0..rotations), rng.random_range(0..pixels));
    }
    let pixel = usable[rng.random_range(0..usable.len())];
    let rots: Vec<usize> = (0..rotations)
        .filter(|&r| valid[r * pixels + pixel])
        .collect();
    (rots[rng.random_range(0..rots.len())], pixel)
}

fn grid_action(pixel: usize, side: usize, rotation: usize) -> GridAction {
    GridAction {
        row: (pixel / side) as u32,
        col: (pixel % side) as u32,
        rotation: rotation as u32,
    }
}

/// The pixel of Q-map cell `cell` (of a `grid`² grid of `size`² pixel cells on a `side`²
/// image) nearest the cell's centre among those `inside` sets (the cell's own `size`²
/// pixels, row-major); the cell's first pixel if none is.
fn pixel_in_cell(cell: usize, grid: usize, size: usize, side: usize, inside: &[bool]) -> usize {
    let (r0, c0) = ((cell / grid) * size, (cell % grid) * size);
    let centre = (size as f32 - 1.0) / 2.0;
    let mut best = (f32::INFINITY, r0 * side + c0);
    for (i, _) in inside.iter().enumerate().filter(|(_, v)| **v) {
        let (dr, dc) = (i / size, i % size);
        let d = (dr as f32 - centre).powi(2) + (dc as f32 - centre).powi(2);
        if d < best.0 {
            best = (d, (r0 + dr) * side + c0 + dc);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_actions_take_a_pixel_with_a_valid_rotation_then_a_valid_rotation() {
        use rand::SeedableRng;
        // 4 pixels, 3 rotations: pixel 1 is valid at rotation 2 only, pixel 3 at 0 and 1.
        let (pixels, rotations) = (4, 3);
        let mut valid = vec![false; pixels * rotations];
        valid[2 * pixels + 1] = true;
        valid[3] = true;
        valid[pixels + 3] = true;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut seen = std::collections::HashMap::new();
        for _ in 0..400 {
            let (r, p) = random_at_pixels(&[0, 1, 2, 3], &valid, pixels, rotations, &mut rng);
            assert!(valid[r * pixels + p], "drew invalid ({r}, {p})");
            *seen.entry(p).or_insert(0) += 1;
        }
        // Pixels are drawn uniformly (each about half the time), whatever their number of
        // valid rotations.
        assert!((150..250).contains(&seen[&1]), "{seen:?}");
        assert!((150..250).contains(&seen[&3]), "{seen:?}");
        // Candidates without a valid rotation are never taken.
        let (r, p) = random_at_pixels(&[1], &valid, pixels, rotations, &mut rng);
        assert_eq!((r, p), (2, 1));
    }

    #[test]
    fn the_chosen_pixel_is_valid_and_nearest_the_cell_centre() {
        let side = 8;
        // Cell (1, 1) of a 2×2 grid of 4×4 cells: its pixels (0, 3) and (2, 1), image
        // pixels (4, 7) and (6, 5).
        let mut inside = vec![false; 16];
        inside[3] = true;
        inside[2 * 4 + 1] = true;
        assert_eq!(pixel_in_cell(3, 2, 4, side, &inside), 6 * side + 5);
        inside[2 * 4 + 1] = false;
        assert_eq!(pixel_in_cell(3, 2, 4, side, &inside), 4 * side + 7);
    }
}
