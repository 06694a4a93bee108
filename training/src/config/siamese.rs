//! The `[siamese]` section: the target-similarity net Ψ_T, its weights and its training set.

use std::path::PathBuf;

use fa_ddqn_models::SiameseConfig;
use serde::{Deserialize, Serialize};

/// The `[siamese]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SiameseSection {
    /// Trained weights to use. Unset: `train` looks for `siamese.safetensors` in the run
    /// directory and trains one there when it is missing.
    pub weights: Option<PathBuf>,
    /// Training crops per class (3 classes: 60 gives the paper's 180 images).
    pub train_per_class: usize,
    /// Held-out crops per class for the similarity matrix.
    pub heldout_per_class: usize,
    /// Seed of the dataset and of the initial weights.
    pub seed: u64,
    /// The network and its optimisation.
    pub net: SiameseConfig,
}

impl Default for SiameseSection {
    fn default() -> Self {
        Self {
            weights: None,
            train_per_class: 60,
            heldout_per_class: 30,
            seed: 0,
            net: SiameseConfig::default(),
        }
    }
}
