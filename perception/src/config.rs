//! Perception settings: the `[perception]` table of a run config.

use serde::{Deserialize, Serialize};

use fa_ddqn_check::{at_least, positive, require};

use crate::error::PerceptionError;

/// Which segmenter Ψ_M produces the object masks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SegmenterKind {
    /// [`ClassicalSegmenter`](crate::ClassicalSegmenter): height threshold and region growing
    /// on the RGB-D image. The default, and the only one that uses no ground truth.
    #[default]
    Classical,
    /// [`OracleSegmenter`](crate::OracleSegmenter): the simulator's instance image. Ground
    /// truth, for ablations and tests only.
    Oracle,
}

/// Where the F channel's fixture likelihoods come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FixtureSource {
    /// Algorithm 1 ([`FixtureTracker`](crate::FixtureTracker)): every object starts at 0.5
    /// and moves by what pushes show. The paper's, and the default.
    #[default]
    Algorithm1,
    /// The simulator's ground truth: 1 for an object fixed to the table, 0 for one that is
    /// not, from the first step on. A diagnostic bound on what the F channel can give (no
    /// robot has it); the rewards still follow Algorithm 1's likelihoods.
    Oracle,
}

/// What the agent observes each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObservationSource {
    /// The simulator's orthographic heightmap (`Env::observe`): exact heights, the paper's
    /// and VPG's input. The default.
    #[default]
    Heightmap,
    /// The perspective RGB-D camera of `[sim.camera]` (`Env::observe_camera`: depth noise,
    /// missing pixels, occlusion) reprojected onto the heightmap grid ([`crate::reproject`]),
    /// what a robot's camera gives.
    Camera,
}

/// Perception settings. Every field has a default (the values below); unknown keys are errors.
///
/// The defaults follow from the simulator's 224 × 224 heightmap at 2 mm per pixel and its
/// objects (see `fa_ddqn_sim::generators`):
///
/// - `min_object_height_m = 0.004`: the flattest objects are the targets (parcels 12–18 mm
///   tall, plates 12 mm), so 4 mm is a third of the thinnest and still 4σ above a depth noise
///   of 1 mm (`sim.render.depth_noise_m`; off by default).
/// - `min_object_area_px = 40` (1.6 cm²): the smallest object, a clutter cylinder of 15 mm
///   radius, covers about 177 px; stray noise pixels and shading slivers cover far fewer.
/// - `split_height_step_m = 0.008`: the smallest height difference between two different
///   objects that can touch is a target (≤ 18 mm) against clutter (≥ 30 mm), 12 mm; an
///   upright object's top face varies by well under a millimetre between neighbours.
/// - `split_color_distance = 40` (Euclidean RGB, 0–255 units): distinct object colours
///   differ by more than 80; colour jitter of σ per channel makes neighbouring pixels of one
///   object differ by about 2.5σ.
/// - `motion_threshold_m = 0.01` (δ of Algorithm 1, 5 px): a static object's mask centre is
///   stable to well under a pixel (exact rendering; noise moves only boundary pixels), while a
///   free object the finger pushes moves by the remaining push, a few centimetres. δ must
///   stay above the segmentation jitter and below the typical push, and 5 px does both.
///   Objects pinned after a short slide (the generators' fixture gap starts at 6 mm) count
///   as staying, as the paper intends.
/// - `match_gate_m = 0.08`: above the push distance (7 cm) plus a little, so a pushed object
///   is still matched to itself; two different objects' centres are rarely closer.
/// - `crop_px = 96`, `crop_stride = 2`: a 19.2 cm window (the largest object, a 28 cm wall,
///   is cut; every target and box fits) pooled to 48 × 48 for the Siamese network Ψ_T.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerceptionConfig {
    /// What the agent observes: `"heightmap"` (the simulator's orthographic one) or
    /// `"camera"` (the RGB-D camera's frame reprojected).
    pub observation: ObservationSource,
    /// The segmenter Ψ_M: `"classical"` or `"oracle"`.
    pub segmenter: SegmenterKind,
    /// The F channel: `"algorithm1"` (the paper's fixture likelihoods) or `"oracle"` (the
    /// simulator's anchored flags, a diagnostic).
    pub fixture_likelihood: FixtureSource,
    /// A pixel belongs to an object when its height above the table exceeds this (metres).
    pub min_object_height_m: f32,
    /// Segments smaller than this (pixels) are merged into the neighbour they share the most
    /// border with, or dropped when they touch none.
    pub min_object_area_px: usize,
    /// Neighbouring pixels whose heights differ by this much or more (metres) belong to
    /// different objects.
    pub split_height_step_m: f32,
    /// Neighbouring pixels whose colours differ by this much or more (Euclidean distance in
    /// 0–255 RGB) belong to different objects.
    pub split_color_distance: f32,
    /// δ of Algorithm 1: an object whose mask centre moved by at least this (metres) moved.
    pub motion_threshold_m: f32,
    /// Masks whose centres lie farther apart than this (metres) are never the same object.
    pub match_gate_m: f32,
    /// Side of the square window (pixels) around an object's centre that is cropped for Ψ_T.
    pub crop_px: usize,
    /// Average-pooling factor applied to the crop window; must divide `crop_px`.
    pub crop_stride: usize,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            observation: ObservationSource::Heightmap,
            segmenter: SegmenterKind::Classical,
            fixture_likelihood: FixtureSource::Algorithm1,
            min_object_height_m: 0.004,
            min_object_area_px: 40,
            split_height_step_m: 0.008,
            split_color_distance: 40.0,
            motion_threshold_m: 0.01,
            match_gate_m: 0.08,
            crop_px: 96,
            crop_stride: 2,
        }
    }
}

impl PerceptionConfig {
    /// Checks every field; returns the first problem found, naming the field by its key in
    /// a run config (`perception.motion_threshold_m`).
    pub fn validate(&self) -> Result<(), PerceptionError> {
        require(
            !(self.observation == ObservationSource::Camera
                && self.segmenter == SegmenterKind::Oracle),
            "perception.observation",
            "\"camera\" cannot go with perception.segmenter = \"oracle\": a reprojected camera \
             frame carries no instance ids"
                .to_string(),
        )?;
        require(
            !(self.observation == ObservationSource::Camera
                && self.fixture_likelihood == FixtureSource::Oracle),
            "perception.fixture_likelihood",
            "\"oracle\" cannot go with perception.observation = \"camera\": a reprojected \
             camera frame carries no instance ids to read the ground truth through"
                .to_string(),
        )?;
        positive("perception.min_object_height_m", self.min_object_height_m)?;
        at_least("perception.min_object_area_px", self.min_object_area_px, 1)?;
        positive("perception.split_height_step_m", self.split_height_step_m)?;
        positive("perception.split_color_distance", self.split_color_distance)?;
        positive("perception.motion_threshold_m", self.motion_threshold_m)?;
        positive("perception.match_gate_m", self.match_gate_m)?;
        require(
            self.match_gate_m > self.motion_threshold_m,
            "perception.match_gate_m",
            format!(
                "must exceed perception.motion_threshold_m ({}), got {}: otherwise no \
                 matched object could ever count as moved",
                self.motion_threshold_m, self.match_gate_m
            ),
        )?;
        at_least("perception.crop_px", self.crop_px, 1)?;
        at_least("perception.crop_stride", self.crop_stride, 1)?;
        require(
            self.crop_px.is_multiple_of(self.crop_stride),
            "perception.crop_stride",
            format!(
                "must divide perception.crop_px ({}), got {}",
                self.crop_px, self.crop_stride
            ),
        )?;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        PerceptionConfig::default().validate().unwrap();
    }

    #[test]
    fn the_camera_path_refuses_the_oracle_segmenter() {
        let config = PerceptionConfig {
            observation: ObservationSource::Camera,
            segmenter: SegmenterKind::Oracle,
            ..PerceptionConfig::default()
        };
        let message = config.validate().unwrap_err().to_string();
        assert!(
            message.contains("`perception.observation`") && message.contains("instance ids"),
            "{message}"
        );
        PerceptionConfig {
            observation: ObservationSource::Camera,
            ..PerceptionConfig::default()
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn validation_names_the_field_and_the_value() {
        let config = PerceptionConfig {
            motion_threshold_m: -1.0,
            ..PerceptionConfig::default()
        };
        let message = config.validate().unwrap_err().to_string();
        assert_eq!(
            message,
            "invalid perception config: `perception.motion_threshold_m`: must be a positive \
             number, got -1"
        );

        let config = PerceptionConfig {
            crop_stride: 5,
            ..PerceptionConfig::default()
        };
        let message = config.validate().unwrap_err().to_string();
        assert!(
            message.starts_with(
                "invalid perception config: `perception.crop_stride`: must divide \
                 perception.crop_px (96), got 5"
            ),
            "{message}"
        );

        let config = PerceptionConfig {
            match_gate_m: 0.005,
            ..PerceptionConfig::default()
        };
        let message = config.validate().unwrap_err().to_string();
        assert!(
            message.starts_with(
                "invalid perception config: `perception.match_gate_m`: must exceed \
                 perception.motion_threshold_m (0.01), got 0.005"
            ),
            "{message}"
        );

        let config = PerceptionConfig {
            min_object_area_px: 0,
            ..PerceptionConfig::default()
        };
        let message = config.validate().unwrap_err().to_string();
        assert!(
            message.ends_with("`perception.min_object_area_px`: must be at least 1, got 0"),
            "{message}"
        );
        let config = PerceptionConfig {
            match_gate_m: f32::INFINITY,
            ..PerceptionConfig::default()
        };
        assert!(config.validate().is_err(), "an infinite gate is refused");
    }
}
