//! Ψ_T, the Siamese target-similarity network (Section IV-C, eq. 6).
//!
//! A convolutional trunk over a masked RGB-D object crop, global average pooling, the crop's
//! summary statistics (mean colour and height, peak height, coverage) and a linear layer give
//! an L2-normalised embedding; the similarity of two crops is `max(cos, 0)`. The
//! net is trained with a triplet loss on the cosine distance `1 − cos` (not clipped) over
//! three classes (target, fixture, clutter), as in Section V-A.2.

use std::path::Path;

use fa_ddqn_check::{at_least, at_most, in_range, positive, require};
use rand::Rng;
use rand::seq::IndexedRandom;
use serde::{Deserialize, Serialize};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::error::ModelError;
use crate::layers::{Trunk, TrunkKind};
use crate::weights::{self, ARCHITECTURE_KEY, WeightsFile};

/// Channels of a crop: R, G, B, height.
pub const CROP_CHANNELS: i64 = 4;

/// Whole-crop statistics appended to the pooled trunk features: the mean R, G, B and
/// height over the object's pixels, its peak height, and the fraction of the crop it covers.
pub const CROP_STATISTICS: i64 = 6;

/// Name of the reference crop tensor inside a Siamese weights file.
pub const REFERENCE_KEY: &str = "reference.crop";

/// Settings of the Siamese network and its training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SiameseConfig {
    /// Feature trunk.
    pub trunk: TrunkKind,
    /// Embedding length.
    pub embedding_dim: i64,
    /// Triplet-loss margin on the cosine distance.
    pub margin: f64,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Optimisation steps.
    pub steps: usize,
    /// Triplets per step.
    pub batch: usize,
    /// Probability that a training crop is repainted in a random flat colour, so that the
    /// net also learns shape and height and can rank a target it never saw (the zero-shot
    /// reference swap of Section IV-C) instead of keying on the training colours alone.
    pub recolour_probability: f64,
}

impl Default for SiameseConfig {
    fn default() -> Self {
        Self {
            trunk: TrunkKind::Small,
            embedding_dim: 32,
            margin: 1.0,
            learning_rate: 1e-3,
            steps: 300,
            batch: 32,
            recolour_probability: 0.5,
        }
    }
}

impl SiameseConfig {
    /// Checks ranges, naming the field by its key in a run config (`siamese.net.margin`).
    pub fn validate(&self) -> Result<(), ModelError> {
        at_least("siamese.net.embedding_dim", self.embedding_dim, 2)?;
        positive("siamese.net.margin", self.margin)?;
        at_most("siamese.net.margin", self.margin, 2.0)
            .map_err(|e| e.because("cosine distances lie in [0, 2]"))?;
        positive("siamese.net.learning_rate", self.learning_rate)?;
        in_range(
            "siamese.net.recolour_probability",
            self.recolour_probability,
            0.0,
            1.0,
        )?;
        at_least("siamese.net.batch", self.batch, 1)?;
        Ok(())
    }
}

/// The embedding network.
#[derive(Debug)]
pub struct SiameseNet {
    vs: nn::VarStore,
    config: SiameseConfig,
    crop_side: i64,
    trunk: Trunk,
    projection: nn::Linear,
}

impl SiameseNet {
    /// A freshly initialised net for crops of `crop_side`² pixels.
    pub fn new(
        config: &SiameseConfig,
        crop_side: usize,
        device: Device,
    ) -> Result<Self, ModelError> {
        config.validate()?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let trunk = Trunk::new(&(&root / "trunk"), config.trunk, CROP_CHANNELS);
        let projection = nn::linear(
            &root / "projection",
            config.trunk.channels() + CROP_STATISTICS,
            config.embedding_dim,
            Default::default(),
        );
        Ok(Self {
            vs,
            config: config.clone(),
            crop_side: crop_side as i64,
            trunk,
            projection,
        })
    }

    /// Crop side in pixels.
    pub fn crop_side(&self) -> usize {
        self.crop_side as usize
    }

    /// The architecture string of weights files.
    pub fn architecture(&self) -> String {
        serde_json::json!({
            "network": "fa-ddqn-siamese",
            "trunk": self.config.trunk.name(),
            "embedding_dim": self.config.embedding_dim,
            "crop_side": self.crop_side,
            "crop_statistics": CROP_STATISTICS,
        })
        .to_string()
    }

    /// Stacks flat CHW crops into `[N, 4, c, c]`, checking their length.
    pub fn crops_tensor(&self, crops: &[Vec<f32>]) -> Result<Tensor, ModelError> {
        let want = (CROP_CHANNELS * self.crop_side * self.crop_side) as usize;
        if let Some((i, bad)) = crops.iter().enumerate().find(|(_, c)| c.len() != want) {
            return Err(ModelError::Shape {
                what: "crop",
                got: vec![bad.len() as i64],
                expected: format!(
                    "{want} values (crop {i} should be {CROP_CHANNELS}×{0}×{0})",
                    self.crop_side
                ),
            });
        }
        let flat: Vec<f32> = crops.concat();
        Ok(Tensor::from_slice(&flat)
            .reshape([
                crops.len() as i64,
                CROP_CHANNELS,
                self.crop_side,
                self.crop_side,
            ])
            .to_device(self.vs.device()))
    }

    /// L2-normalised embeddings `[N, D]` of crops `[N, 4, c, c]`.
    pub fn embed(&self, crops: &Tensor) -> Result<Tensor, ModelError> {
        let size = crops.size();
        if size.len() != 4
            || size[1] != CROP_CHANNELS
            || size[2] != self.crop_side
            || size[3] != self.crop_side
        {
            return Err(ModelError::Shape {
                what: "crops",
                got: size,
                expected: format!("[N, {CROP_CHANNELS}, {0}, {0}]", self.crop_side),
            });
        }
        let pooled = crops
            .apply(&self.trunk)
            .adaptive_avg_pool2d([1, 1])
            .flatten(1, -1);
        let features = Tensor::cat(&[pooled, crop_statistics(crops)], 1);
        let e = features.apply(&self.projection);
        let norm = e.norm_scalaropt_dim(2, [1], true).clamp_min(1e-8);
        Ok(e / norm)
    }

    /// Trains on labelled crops with the triplet loss; returns the final mean loss.
    pub fn train(
        &mut self,
        crops: &Tensor,
        labels: &[usize],
        rng: &mut impl Rng,
    ) -> Result<f64, ModelError> {
        let by_class = group_by_class(labels);
        require(
            by_class.len() >= 2 && by_class.iter().all(|members| members.len() >= 2),
            "labels",
            format!(
                "needs at least two classes with two crops each, got {} classes of {:?} crops",
                by_class.len(),
                by_class.iter().map(Vec::len).collect::<Vec<_>>()
            ),
        )
        .map_err(ModelError::Argument)?;
        let mut optimiser = nn::Adam::default().build(&self.vs, self.config.learning_rate)?;
        let mut last = f64::NAN;
        for _ in 0..self.config.steps {
            let mut anchors = Vec::with_capacity(self.config.batch);
            let mut positives = Vec::with_capacity(self.config.batch);
            let mut negatives = Vec::with_capacity(self.config.batch);
            for _ in 0..self.config.batch {
                let class = rng.random_range(0..by_class.len());
                let other = (class + rng.random_range(1..by_class.len())) % by_class.len();
                let pair: Vec<&i64> = by_class[class].choose_multiple(rng, 2).collect();
                anchors.push(*pair[0]);
                positives.push(*pair[1]);
                negatives.push(*by_class[other].choose(rng).unwrap_or(&0));
            }
            let pick = |idx: &[i64]| {
                crops.index_select(0, &Tensor::from_slice(idx).to_device(crops.device()))
            };
            let p_recolour = self.config.recolour_probability;
            let mut augment = |idx: &[i64]| recolour(&turn(&pick(idx), rng), p_recolour, rng);
            let a = self.embed(&augment(&anchors))?;
            let p = self.embed(&augment(&positives))?;
            let n = self.embed(&augment(&negatives))?;
            let distance = |x: &Tensor, y: &Tensor| -> Tensor {
                1.0 - (x * y).sum_dim_intlist(&[1i64][..], false, Kind::Float)
            };
            let loss = (distance(&a, &p) - distance(&a, &n) + self.config.margin)
                .relu()
                .mean(Kind::Float);
            optimiser.backward_step(&loss);
            last = loss.double_value(&[]);
        }
        Ok(last)
    }
}

/// The [`CROP_STATISTICS`] of crops `[N, 4, c, c]` as `[N, 6]`. The trunk's group
/// normalisation removes the absolute level of its inputs (a flat disk and a tall box of the
/// same outline look alike to it); these restore how high, how bright and how large the
/// object is.
fn crop_statistics(crops: &Tensor) -> Tensor {
    let size = crops.size();
    let cells = (size[2] * size[3]).max(1) as f64;
    let mask = crops
        .sum_dim_intlist(&[1i64][..], true, Kind::Float)
        .gt(0.0)
        .to_kind(Kind::Float);
    let area = mask.sum_dim_intlist(&[2i64, 3][..], false, Kind::Float);
    let means =
        (crops * &mask).sum_dim_intlist(&[2i64, 3][..], false, Kind::Float) / area.clamp_min(1.0);
    let peak_height = crops.narrow(1, 3, 1).amax(&[2i64, 3][..], false);
    Tensor::cat(&[means, peak_height, area / cells], 1)
}

/// Turns each crop of `crops` `[N, 4, c, c]` by a uniformly random element of the square's
/// symmetry group (a multiple of 90° about the crop centre, then optionally a mirror), so
/// that the embedding does not depend on how an object happens to lie on the table.
fn turn(crops: &Tensor, rng: &mut impl Rng) -> Tensor {
    let turned: Vec<Tensor> = (0..crops.size()[0])
        .map(|i| {
            let crop = crops.get(i).rot90(rng.random_range(0..4), [1, 2]);
            if rng.random_bool(0.5) {
                crop.flip([2])
            } else {
                crop
            }
        })
        .collect();
    Tensor::stack(&turned, 0)
}

/// Repaints each crop of `crops` `[N, 4, c, c]` with probability `p` in a uniformly random
/// flat colour, keeping its coverage (the brightness pattern relative to its brightest pixel)
/// and its height channel.
fn recolour(crops: &Tensor, p: f64, rng: &mut impl Rng) -> Tensor {
    let n = crops.size()[0];
    let mut colours = Vec::with_capacity(3 * n as usize);
    let mut chosen = Vec::with_capacity(n as usize);
    for _ in 0..n {
        chosen.push(f32::from(u8::from(rng.random_bool(p))));
        for _ in 0..3 {
            colours.push(rng.random::<f32>());
        }
    }
    let device = crops.device();
    let colours = Tensor::from_slice(&colours)
        .reshape([n, 3, 1, 1])
        .to_device(device);
    let chosen = Tensor::from_slice(&chosen)
        .reshape([n, 1, 1, 1])
        .to_device(device);
    let rgb = crops.narrow(1, 0, 3);
    let luminance = rgb.mean_dim(&[1i64][..], true, Kind::Float);
    let peak = luminance.amax(&[2i64, 3][..], true).clamp_min(1e-6);
    let repainted = colours * (luminance / peak);
    let rgb = &chosen * repainted + (1.0 - &chosen) * rgb;
    Tensor::cat(&[rgb, crops.narrow(1, 3, 1)], 1)
}

fn group_by_class(labels: &[usize]) -> Vec<Vec<i64>> {
    let classes = labels.iter().max().map_or(0, |m| m + 1);
    let mut groups = vec![Vec::new(); classes];
    for (i, &label) in labels.iter().enumerate() {
        groups[label].push(i as i64);
    }
    groups.retain(|g| !g.is_empty());
    groups
}

/// Similarities `max(a·b, 0)` of every row of `a` `[N, D]` against every row of `b` `[M, D]`
/// (unit rows: eq. 6), capped at 1, which the dot product of two unit vectors can pass by
/// rounding (a crop identical to the reference once gave 1.0000001, which the S channel
/// refuses).
pub fn similarity_matrix(a: &Tensor, b: &Tensor) -> Tensor {
    a.matmul(&b.transpose(0, 1)).clamp(0.0, 1.0)
}

/// The trained net together with the reference crop of the target: computes S.
#[derive(Debug)]
pub struct TargetSimilarity {
    net: SiameseNet,
    reference: Tensor,
    reference_embedding: Tensor,
}

impl TargetSimilarity {
    /// Wraps `net` with a reference crop (flat CHW).
    pub fn new(net: SiameseNet, reference: &[f32]) -> Result<Self, ModelError> {
        let reference = net.crops_tensor(&[reference.to_vec()])?;
        let reference_embedding = tch::no_grad(|| net.embed(&reference))?;
        Ok(Self {
            net,
            reference,
            reference_embedding,
        })
    }

    /// The net.
    pub fn net(&self) -> &SiameseNet {
        &self.net
    }

    /// Replaces the reference crop (zero-shot swap to a novel target).
    pub fn set_reference(&mut self, reference: &[f32]) -> Result<(), ModelError> {
        self.reference = self.net.crops_tensor(&[reference.to_vec()])?;
        self.reference_embedding = tch::no_grad(|| self.net.embed(&self.reference))?;
        Ok(())
    }

    /// The reference crop, flat CHW.
    pub fn reference(&self) -> Result<Vec<f32>, ModelError> {
        Ok(Vec::<f32>::try_from(
            self.reference.flatten(0, -1).to_device(Device::Cpu),
        )?)
    }

    /// Eq. 6 for each crop against the reference, in `[0, 1]`.
    pub fn similarities(&self, crops: &[Vec<f32>]) -> Result<Vec<f32>, ModelError> {
        if crops.is_empty() {
            return Ok(Vec::new());
        }
        let batch = self.net.crops_tensor(crops)?;
        let embeddings = tch::no_grad(|| self.net.embed(&batch))?;
        let s = similarity_matrix(&embeddings, &self.reference_embedding).flatten(0, -1);
        Ok(Vec::<f32>::try_from(s.to_device(Device::Cpu))?)
    }

    /// Saves the net and the reference crop to one safetensors file.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let metadata = [(ARCHITECTURE_KEY.to_string(), self.net.architecture())].into();
        let extra = [(REFERENCE_KEY.to_string(), self.reference.shallow_clone())];
        weights::save(path, &self.net.vs, &extra, &metadata)
    }

    /// Loads a file written by [`save`](Self::save) into a net built from `config`.
    pub fn load(
        path: &Path,
        config: &SiameseConfig,
        crop_side: usize,
        device: Device,
    ) -> Result<Self, ModelError> {
        let file = WeightsFile::read(path)?;
        let mut net = SiameseNet::new(config, crop_side, device)?;
        file.check_architecture(&net.architecture(), path)?;
        file.load_into(&mut net.vs, path)?;
        let reference = file.tensor(REFERENCE_KEY, path)?;
        let want = vec![1, CROP_CHANNELS, crop_side as i64, crop_side as i64];
        if reference.size() != want {
            return Err(ModelError::weights(
                path,
                format!(
                    "`{REFERENCE_KEY}` has shape {:?}, expected {want:?}",
                    reference.size()
                ),
            ));
        }
        let flat = Vec::<f32>::try_from(reference.flatten(0, -1))?;
        Self::new(net, &flat)
    }
}

#[cfg(test)]
mod similarity_bounds {
    use super::*;

    #[test]
    fn similarities_are_capped_to_the_unit_interval() {
        // Rows a rounding error longer than one unit, and opposite ones.
        let a = Tensor::from_slice(&[1.0001f32, 0.0, -1.0, 0.0]).reshape([2, 2]);
        let b = Tensor::from_slice(&[1.0001f32, 0.0]).reshape([1, 2]);
        let s = Vec::<f32>::try_from(similarity_matrix(&a, &b).flatten(0, -1)).unwrap();
        assert_eq!(s, vec![1.0, 0.0]);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rand::SeedableRng;

    fn blob(side: usize, value: f32, channel: usize) -> Vec<f32> {
        let mut crop = vec![0.0; 4 * side * side];
        for i in 0..side * side {
            crop[channel * side * side + i] = value;
            crop[3 * side * side + i] = 0.5;
        }
        crop
    }

    #[test]
    fn embeddings_are_unit_length_and_similarity_is_clipped() {
        tch::manual_seed(3);
        let net = SiameseNet::new(&SiameseConfig::default(), 16, Device::Cpu).unwrap();
        let crops = net
            .crops_tensor(&[blob(16, 1.0, 0), blob(16, 1.0, 1)])
            .unwrap();
        let e = net.embed(&crops).unwrap();
        let norms = e.norm_scalaropt_dim(2, [1], false);
        assert!(norms.allclose(
            &Tensor::ones([2], (Kind::Float, Device::Cpu)),
            1e-5,
            1e-5,
            false
        ));
        let s = similarity_matrix(&e, &(-&e));
        assert!(s.max().double_value(&[]) == 0.0);
    }

    #[test]
    fn triplet_training_separates_two_colour_classes() {
        tch::manual_seed(4);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        // The two classes differ only in colour: no repainting here.
        let config = SiameseConfig {
            steps: 60,
            batch: 8,
            recolour_probability: 0.0,
            ..SiameseConfig::default()
        };
        let mut net = SiameseNet::new(&config, 16, Device::Cpu).unwrap();
        let mut crops = Vec::new();
        let mut labels = Vec::new();
        for i in 0..8 {
            let v = 0.6 + 0.05 * i as f32;
            crops.push(blob(16, v, 0));
            labels.push(0);
            crops.push(blob(16, v, 2));
            labels.push(1);
        }
        let data = net.crops_tensor(&crops).unwrap();
        net.train(&data, &labels, &mut rng).unwrap();
        let model = TargetSimilarity::new(net, &blob(16, 0.7, 0)).unwrap();
        let s = model
            .similarities(&[blob(16, 0.8, 0), blob(16, 0.8, 2)])
            .unwrap();
        assert!(s[0] > 0.8 && s[1] < 0.2, "{s:?}");
    }

    #[test]
    fn out_of_range_settings_name_the_key_and_the_value() {
        SiameseConfig::default().validate().unwrap();
        let bad = SiameseConfig {
            margin: 2.5,
            ..SiameseConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "invalid network config: `siamese.net.margin`: must be at most 2, got 2.5 (cosine \
             distances lie in [0, 2])"
        );
        for bad in [
            SiameseConfig {
                margin: 0.0,
                ..SiameseConfig::default()
            },
            SiameseConfig {
                learning_rate: f64::NAN,
                ..SiameseConfig::default()
            },
            SiameseConfig {
                embedding_dim: 1,
                ..SiameseConfig::default()
            },
            SiameseConfig {
                recolour_probability: 1.5,
                ..SiameseConfig::default()
            },
            SiameseConfig {
                batch: 0,
                ..SiameseConfig::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn wrong_crop_shapes_and_corrupt_files_are_clear_errors() {
        let net = SiameseNet::new(&SiameseConfig::default(), 16, Device::Cpu).unwrap();
        let err = TargetSimilarity::new(net, &[0.0; 10])
            .unwrap_err()
            .to_string();
        assert!(err.contains("crop has shape [10]"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("siamese.safetensors");
        std::fs::write(&path, [1u8; 40]).unwrap();
        let err = TargetSimilarity::load(&path, &SiameseConfig::default(), 16, Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(err.contains("siamese.safetensors"), "{err}");
    }

    #[test]
    fn save_and_load_keep_the_reference_and_the_similarities() {
        tch::manual_seed(5);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("siamese.safetensors");
        let net = SiameseNet::new(&SiameseConfig::default(), 16, Device::Cpu).unwrap();
        let model = TargetSimilarity::new(net, &blob(16, 0.7, 1)).unwrap();
        model.save(&path).unwrap();
        let loaded =
            TargetSimilarity::load(&path, &SiameseConfig::default(), 16, Device::Cpu).unwrap();
        let probe = [blob(16, 0.3, 0), blob(16, 0.9, 1)];
        assert_eq!(
            model.similarities(&probe).unwrap(),
            loaded.similarities(&probe).unwrap()
        );
        assert_eq!(loaded.reference().unwrap(), blob(16, 0.7, 1));
        let err = TargetSimilarity::load(&path, &SiameseConfig::default(), 24, Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(err.contains("architecture"), "{err}");
    }
}
