//! Segmentation quality against the simulator's ground truth.

use std::fmt;

use fa_ddqn_sim::{Env, SceneGenerator, SimConfig};

use crate::assignment::best_assignment;
use crate::config::PerceptionConfig;
use crate::error::PerceptionError;
use crate::mask::ObjectMask;
use crate::segment::{OracleSegmenter, Segmenter, segmenter};

/// Integer units of IoU in the assignment gains.
const GAIN_PER_IOU: f32 = 1e6;

/// How well the configured segmenter recovers the ground-truth objects of generated scenes.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentationReport {
    /// The scene family.
    pub generator: SceneGenerator,
    /// Scenes evaluated.
    pub scenes: usize,
    /// Mean over every ground-truth object of every scene of its IoU with the predicted mask
    /// matched to it (0 when none is).
    pub mean_iou: f64,
    /// Ground-truth objects.
    pub objects: usize,
    /// Ground-truth objects no predicted mask was matched to.
    pub missed: usize,
    /// Predicted masks matched to no ground-truth object.
    pub spurious: usize,
}

impl fmt::Display for SegmentationReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} scenes, {} objects, mean IoU {:.4}, missed {}, spurious {}",
            self.generator, self.scenes, self.objects, self.mean_iou, self.missed, self.spurious
        )
    }
}

/// How one set of predicted masks compares with the ground truth of one observation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MaskScore {
    /// Sum over the ground-truth objects of their matched IoU (0 when unmatched).
    pub iou_sum: f64,
    /// Ground-truth objects.
    pub objects: usize,
    /// Ground-truth objects left unmatched.
    pub missed: usize,
    /// Predicted masks left unmatched.
    pub spurious: usize,
}

impl MaskScore {
    /// Adds another observation's tallies.
    pub fn add(&mut self, other: MaskScore) {
        self.iou_sum += other.iou_sum;
        self.objects += other.objects;
        self.missed += other.missed;
        self.spurious += other.spurious;
    }

    /// Mean IoU per ground-truth object (0 when there are none).
    pub fn mean_iou(&self) -> f64 {
        if self.objects == 0 {
            0.0
        } else {
            self.iou_sum / self.objects as f64
        }
    }
}

/// Scores `predicted` against `truth` (e.g. [`OracleSegmenter`]'s masks): a one-to-one
/// matching maximising the total IoU (Hungarian, `pathfinding::kuhn_munkres`), each
/// ground-truth object scoring its matched IoU, or 0 when no mask overlapping it is left.
pub fn score_masks(predicted: &[ObjectMask], truth: &[ObjectMask]) -> MaskScore {
    let ious: Vec<Vec<f32>> = truth
        .iter()
        .map(|t| predicted.iter().map(|p| t.iou(p)).collect())
        .collect();
    let pairs = best_assignment(truth.len(), predicted.len(), |t, p| {
        Some((ious[t][p] * GAIN_PER_IOU).round() as i64)
    });
    MaskScore {
        iou_sum: pairs.iter().map(|&(t, p)| f64::from(ious[t][p])).sum(),
        objects: truth.len(),
        missed: truth.len() - pairs.len(),
        spurious: predicted.len() - pairs.len(),
    }
}

/// Generates `scenes` scenes of `generator` (`Env::generate(sim, generator, seed + i)`),
/// segments each first observation with the segmenter `perception` configures and scores it
/// against the instance image.
pub fn segmentation_report(
    sim: &SimConfig,
    perception: &PerceptionConfig,
    generator: SceneGenerator,
    scenes: usize,
    seed: u64,
) -> Result<SegmentationReport, PerceptionError> {
    perception.validate()?;
    let segmenter = segmenter(perception, &sim.workspace);
    let mut total = MaskScore::default();
    for i in 0..scenes {
        let env = Env::generate(sim, generator, seed.wrapping_add(i as u64))?;
        let obs = env.observe();
        total.add(score_masks(
            &segmenter.segment(&obs)?,
            &OracleSegmenter.segment(&obs)?,
        ));
    }
    Ok(SegmentationReport {
        generator,
        scenes,
        mean_iou: total.mean_iou(),
        objects: total.objects,
        missed: total.missed,
        spurious: total.spurious,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn mask(pixels: Vec<u32>) -> ObjectMask {
        ObjectMask::from_pixels(pixels, 10).unwrap()
    }

    #[test]
    fn score_matches_one_to_one_and_counts_misses_and_spurious_masks() {
        let truth = [mask(vec![0, 1, 2, 3]), mask(vec![50, 51]), mask(vec![90])];
        // One exact, one half (a merged mask covering the second object and more), one extra.
        let predicted = [
            mask(vec![50, 51, 52, 53]),
            mask(vec![0, 1, 2, 3]),
            mask(vec![70, 71]),
        ];
        let s = score_masks(&predicted, &truth);
        assert_eq!(s.objects, 3);
        assert!((s.iou_sum - 1.5).abs() < 1e-9, "{s:?}");
        assert_eq!(s.missed, 1);
        assert_eq!(s.spurious, 1);
        assert_eq!(score_masks(&[], &truth).missed, 3);
        assert_eq!(score_masks(&predicted, &[]).spurious, 3);
        assert!((s.mean_iou() - 0.5).abs() < 1e-9);
    }
}
