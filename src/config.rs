//! The run config file: one TOML document whose tables configure each library.

use std::path::Path;

use anyhow::{Context, Result};
use fa_ddqn_actor::RewardConfig;
use fa_ddqn_experience::TransitionShape;
use fa_ddqn_learner::LearnerConfig;
use fa_ddqn_models::{DescentFootprint, QNetConfig};
use fa_ddqn_perception::PerceptionConfig;
use fa_ddqn_replay::{ReplayConfig, TableConfig};
use fa_ddqn_sim::SimConfig;
use serde::{Deserialize, Serialize};

use crate::distributed::config::DistributedConfig;
use crate::evaluation::EvalConfig;
use crate::siamese::SiameseSection;
use crate::train::TrainConfig;

/// The whole run config. Every table and key is optional; defaults are the paper's settings
/// where the paper gives them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// The simulator (`[sim]`, `[sim.grasp]`, …).
    pub sim: SimConfig,
    /// The replay server (`[replay]`, `[[replay.tables]]`).
    pub replay: ReplayConfig,
    /// Segmentation, Algorithm 1 and object crops (`[perception]`).
    pub perception: PerceptionConfig,
    /// The Siamese target-similarity net and its training (`[siamese]`, `[siamese.net]`).
    pub siamese: SiameseSection,
    /// The Q-network (`[model]`).
    pub model: QNetConfig,
    /// The Double-DQN learner (`[learner]`, `[learner.optimiser]`, `[learner.target_update]`).
    pub learner: LearnerConfig,
    /// The reward of eq. 8 (`[reward]`).
    pub reward: RewardConfig,
    /// The training loop (`[train]`).
    pub train: TrainConfig,
    /// The Table I evaluation protocol (`[eval]`).
    pub eval: EvalConfig,
    /// The distributed roles (`[distributed]`).
    pub distributed: DistributedConfig,
}

impl RunConfig {
    /// Reads the config at `path`, or the defaults when there is none; validates it.
    pub fn load(path: Option<&Path>) -> Result<Self> {
        let config = match path {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read config file `{}`", path.display()))?;
                toml::from_str(&text)
                    .with_context(|| format!("invalid config file `{}`", path.display()))?
            }
            None => RunConfig::default(),
        };
        let context = || match path {
            Some(path) => format!("invalid config file `{}`", path.display()),
            None => "invalid default config".to_owned(),
        };
        config.sim.validate().with_context(context)?;
        config.replay.validate().with_context(context)?;
        config.perception.validate().with_context(context)?;
        config.siamese.net.validate().with_context(context)?;
        config.learner.validate().with_context(context)?;
        config.reward.validate().with_context(context)?;
        config.train.validate().with_context(context)?;
        config.eval.validate().with_context(context)?;
        config.distributed.validate().with_context(context)?;
        config.check_consistency().with_context(context)?;
        Ok(config)
    }

    /// Checks that the sections agree: replay tables hold transitions of the simulator's
    /// heightmap size and rotation count.
    fn check_consistency(&self) -> Result<()> {
        let side = self.sim.workspace.resolution_px as u32;
        let rotations = self.sim.rotations.count() as u32;
        for table in &self.replay.tables {
            let shape = table.shape;
            anyhow::ensure!(
                shape.height == side && shape.width == side,
                "replay table `{}`: `shape` is {}x{} but `sim.workspace.resolution_px` is {side}",
                table.name,
                shape.height,
                shape.width
            );
            anyhow::ensure!(
                shape.rotations == rotations,
                "replay table `{}`: `shape.rotations` is {} but `sim.rotations` has {rotations}",
                table.name,
                shape.rotations
            );
        }
        let side = self.sim.workspace.resolution_px;
        anyhow::ensure!(
            side.is_multiple_of(self.model.qmap_downsample.max(1)),
            "`model.qmap_downsample` ({}) must divide `sim.workspace.resolution_px` ({side})",
            self.model.qmap_downsample
        );
        Ok(())
    }

    /// The finger's descent footprint in heightmap pixels, when refused actions are masked
    /// (`train.mask_refused_actions`).
    pub fn descent_footprint(&self) -> Option<DescentFootprint> {
        let px = self.sim.workspace.pixel_size();
        let g = &self.sim.grasp;
        self.train.mask_refused_actions.then(|| DescentFootprint {
            push_px: g.push_distance_m / px,
            along_px: g.finger_thickness_m / px,
            across_px: g.finger_width_m / px,
        })
    }

    /// The replay's default table: its first (the server's when a request names none).
    pub fn default_table(&self) -> Option<&TableConfig> {
        self.replay.tables.first()
    }

    /// The transitions' shape: the default table's.
    pub fn transition_shape(&self) -> TransitionShape {
        self.default_table()
            .map(|table| table.shape)
            .unwrap_or_default()
    }

    /// Writes the resolved config (every value, defaults included) to `path`.
    pub fn write_resolved(&self, path: &Path) -> Result<()> {
        let text = toml::to_string(self).context("cannot serialise the config")?;
        // Atomically: the roles of a local cluster read the run's config.toml while the
        // learner writes its own resolved copy there (a reader once saw it truncated, and
        // ran on the defaults).
        fa_ddqn_models::weights::write_atomic(path, text.as_bytes())
            .with_context(|| format!("cannot write resolved config `{}`", path.display()))
    }
}
