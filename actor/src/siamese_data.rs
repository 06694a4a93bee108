//! The Siamese training data of Section V-A.2, generated from the simulator: single objects
//! (targets, fixtures, clutter) at random poses, one per image, cropped as the perceiver
//! crops them; and the similarity matrix of Fig. 3 on held-out crops.

use fa_ddqn_perception::{ObjectMask, PerceptionConfig, object_crop};
use fa_ddqn_sim::{Env, Role, SceneGenerator, SceneSpec, SimConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::ActorError;

/// The three broad classes the Siamese net separates.
pub const CLASSES: [&str; 3] = ["target", "fixture", "clutter"];

/// The class of a role (a decoy looks like a fixture, so it is one to the eye).
fn class_of(role: Role) -> usize {
    match role {
        Role::Target => 0,
        Role::Fixture | Role::Decoy => 1,
        Role::Clutter => 2,
    }
}

/// Labelled crops.
#[derive(Debug, Clone, Default)]
pub struct CropSet {
    /// Flat CHW crops.
    pub crops: Vec<Vec<f32>>,
    /// Class index per crop (see [`CLASSES`]).
    pub labels: Vec<usize>,
}

/// The masked crop of every object of a scene (ground-truth masks), with its role. Pixels
/// of other objects are outside the mask and so zero: each crop shows one object alone.
pub fn scene_crops(
    sim: &SimConfig,
    perception: &PerceptionConfig,
    scene: &SceneSpec,
    seed: u64,
) -> Result<Vec<(Role, Vec<f32>)>, ActorError> {
    let env = Env::new(sim, scene, seed)?;
    let obs = env.observe();
    let mut crops = Vec::new();
    for object in env.objects() {
        let id = object.id.0;
        let pixels: Vec<u32> = (0..obs.instance.len() as u32)
            .filter(|&i| obs.instance[i as usize] == id)
            .collect();
        if let Some(mask) = ObjectMask::from_pixels(pixels, obs.resolution) {
            crops.push((object.role, object_crop(&obs, &mask, perception)));
        }
    }
    Ok(crops)
}

/// `per_class` crops of each class, drawn from scenes of `generators` (random poses).
pub fn generate(
    sim: &SimConfig,
    perception: &PerceptionConfig,
    generators: &[SceneGenerator],
    per_class: usize,
    seed: u64,
) -> Result<CropSet, ActorError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut set = CropSet::default();
    let mut counts = [0usize; CLASSES.len()];
    let mut attempts = 0;
    while counts.iter().any(|&c| c < per_class) {
        attempts += 1;
        if attempts > 100 * per_class.max(1) {
            return Err(ActorError::unable(
                "siamese dataset",
                format!("could not draw {per_class} objects of every class from {generators:?}"),
            ));
        }
        let generator = generators[rng.random_range(0..generators.len())];
        let scene = generator
            .generate(sim, &mut rng)
            .map_err(fa_ddqn_sim::SimError::from)?;
        for (role, crop) in scene_crops(sim, perception, &scene, rng.random())? {
            let class = class_of(role);
            if counts[class] < per_class {
                set.crops.push(crop);
                set.labels.push(class);
                counts[class] += 1;
            }
        }
    }
    Ok(set)
}

/// A reference crop of the target of `generator`'s scenes (for `novel-target`, the plate:
/// the zero-shot swap of Section IV-C).
pub fn target_reference(
    sim: &SimConfig,
    perception: &PerceptionConfig,
    generator: SceneGenerator,
    seed: u64,
) -> Result<Vec<f32>, ActorError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scene = generator
        .generate(sim, &mut rng)
        .map_err(fa_ddqn_sim::SimError::from)?;
    scene_target_reference(sim, perception, &scene, rng.random()).map_err(|_| {
        ActorError::unable(
            "siamese reference",
            format!("`{generator}` scenes show no target"),
        )
    })
}

/// A reference crop of the target of `scene` (placed with `seed`): a user's own target,
/// from a scene file, to swap in (`eval`, `qmap`).
pub fn scene_target_reference(
    sim: &SimConfig,
    perception: &PerceptionConfig,
    scene: &SceneSpec,
    seed: u64,
) -> Result<Vec<f32>, ActorError> {
    scene_crops(sim, perception, scene, seed)?
        .into_iter()
        .find(|(role, _)| *role == Role::Target)
        .map(|(_, crop)| crop)
        .ok_or_else(|| ActorError::unable("siamese reference", "the scene shows no target"))
}

/// Mean similarity between the crops of class `i` and class `j` from a full similarity
/// matrix `s` (row-major, `n × n`), leaving out each crop's similarity to itself.
pub fn class_means(s: &[f32], labels: &[usize]) -> Vec<Vec<f64>> {
    let k = CLASSES.len();
    let n = labels.len();
    let mut sum = vec![vec![0.0f64; k]; k];
    let mut count = vec![vec![0usize; k]; k];
    for a in 0..n {
        for b in 0..n {
            if a != b {
                sum[labels[a]][labels[b]] += f64::from(s[a * n + b]);
                count[labels[a]][labels[b]] += 1;
            }
        }
    }
    sum.iter()
        .zip(&count)
        .map(|(row, c)| {
            row.iter()
                .zip(c)
                .map(|(s, &c)| s / c.max(1) as f64)
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn dataset_has_every_class_and_crops_of_the_configured_size() {
        let sim = SimConfig::default();
        let perception = PerceptionConfig::default();
        let set = generate(&sim, &perception, &[SceneGenerator::Phase3], 3, 1).unwrap();
        assert_eq!(set.crops.len(), 9);
        for class in 0..3 {
            assert_eq!(set.labels.iter().filter(|&&l| l == class).count(), 3);
        }
        let side = fa_ddqn_perception::crop_side(&perception);
        assert!(set.crops.iter().all(|c| c.len() == 4 * side * side));
        assert!(set.crops.iter().all(|c| c.iter().any(|&v| v > 0.0)));
    }

    #[test]
    fn class_means_skip_self_similarity() {
        let s = [1.0, 0.5, 0.0, 0.5, 1.0, 0.2, 0.0, 0.2, 1.0];
        let means = class_means(&s, &[0, 0, 1]);
        assert!((means[0][0] - 0.5).abs() < 1e-9);
        assert!((means[0][1] - 0.1).abs() < 1e-6);
    }
}
