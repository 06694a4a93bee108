//! The perception step of one actor: segmentation, Λ_F tracking and the Siamese S channel,
//! packed into the stored observation that the policy and the replay see.

use fa_ddqn_experience::Observation;
use fa_ddqn_models::TargetSimilarity;
use fa_ddqn_perception::{
    FixtureSource, FixtureTracker, FixtureUpdate, ObjectMask, PerceptionConfig, Segmenter,
    object_crop, paint_channels, segmenter,
};
use fa_ddqn_sim::{Action, Env, Heightmap, SimConfig};

use crate::error::ActorError;

/// What perception made of one observation.
#[derive(Debug, Clone)]
pub struct Perceived {
    /// The network's view: RGB, height, S, F and 𝒢 in stored (quantised) form.
    pub stored: Observation,
    /// The segmented objects.
    pub objects: Vec<ObjectMask>,
    /// Each object's target similarity (eq. 6).
    pub similarities: Vec<f32>,
    /// Each object's fixture likelihood (Algorithm 1; the F channel shows these unless
    /// `perception.fixture_likelihood = "oracle"`).
    pub likelihoods: Vec<f32>,
}

impl Perceived {
    /// Index of the object most similar to the target reference (argmax S), if any.
    pub fn target_object(&self) -> Option<usize> {
        self.similarities
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
    }
}

/// Segmenter, fixture tracker and target similarity for one episode at a time.
pub struct Perceiver {
    config: PerceptionConfig,
    resolution: usize,
    segmenter: Box<dyn Segmenter>,
    tracker: FixtureTracker,
    similarity: TargetSimilarity,
    /// Per simulator object (instance id − 1): fixed to the table. Only for
    /// `perception.fixture_likelihood = "oracle"` ([`Self::set_ground_truth`]).
    anchored: Option<Vec<bool>>,
}

impl std::fmt::Debug for Perceiver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Perceiver")
            .field("config", &self.config)
            .field("resolution", &self.resolution)
            .finish_non_exhaustive()
    }
}

impl Perceiver {
    /// A perceiver for observations of `sim` using the trained `similarity` net.
    pub fn new(
        config: &PerceptionConfig,
        sim: &SimConfig,
        similarity: TargetSimilarity,
    ) -> Result<Self, ActorError> {
        config.validate()?;
        Ok(Self {
            config: config.clone(),
            resolution: sim.workspace.resolution_px,
            segmenter: segmenter(config, &sim.workspace),
            tracker: FixtureTracker::from_sim(config, sim),
            similarity,
            anchored: None,
        })
    }

    /// Whether the F channel reads the simulator's ground truth
    /// (`perception.fixture_likelihood = "oracle"`): then [`Self::set_ground_truth`] must be
    /// called for every episode before [`Self::reset`] ([`Self::start`] does).
    pub fn needs_ground_truth(&self) -> bool {
        self.config.fixture_likelihood == FixtureSource::Oracle
    }

    /// Gives the oracle F channel the episode's ground truth: which of `env`'s objects are
    /// fixed to the table.
    pub fn set_ground_truth(&mut self, env: &Env) {
        self.anchored = Some(env.objects().iter().map(|o| o.anchored).collect());
    }

    /// What the agent observes of `env` (`perception.observation`: the orthographic
    /// heightmap, or the camera frame reprojected onto its grid).
    pub fn observe(&self, env: &Env) -> Result<Heightmap, ActorError> {
        Ok(fa_ddqn_perception::observe(env, &self.config)?)
    }

    /// The similarity model (to swap the reference image).
    pub fn similarity_mut(&mut self) -> &mut TargetSimilarity {
        &mut self.similarity
    }

    /// Starts an episode of `env`: observes it (giving the oracle F channel the episode's
    /// ground truth first, when the config asks for it) and [`Self::reset`]s on that first
    /// observation, which it returns beside its perception.
    pub fn start(&mut self, env: &Env) -> Result<(Heightmap, Perceived), ActorError> {
        if self.needs_ground_truth() {
            self.set_ground_truth(env);
        }
        let obs = self.observe(env)?;
        let perceived = self.reset(&obs)?;
        Ok((obs, perceived))
    }

    /// Starts an episode from its first observation: every object at likelihood 0.5.
    pub fn reset(&mut self, obs: &Heightmap) -> Result<Perceived, ActorError> {
        let objects = self.segmenter.segment(obs)?;
        self.tracker.reset(objects);
        self.perceive(obs)
    }

    /// After `action`: matches objects, applies Algorithm 1 and repaints the channels.
    pub fn after_action(
        &mut self,
        action: &Action,
        obs: &Heightmap,
    ) -> Result<(Perceived, FixtureUpdate), ActorError> {
        let objects = self.segmenter.segment(obs)?;
        let update = self.tracker.update(action, objects);
        Ok((self.perceive(obs)?, update))
    }

    /// Re-reads an observation without new evidence (after a refused action): the tracked
    /// objects and likelihoods stay as they were.
    pub fn refresh(&self, obs: &Heightmap) -> Result<Perceived, ActorError> {
        self.perceive(obs)
    }

    fn perceive(&self, obs: &Heightmap) -> Result<Perceived, ActorError> {
        let objects = self.tracker.objects().to_vec();
        let crops: Vec<Vec<f32>> = objects
            .iter()
            .map(|m| object_crop(obs, m, &self.config))
            .collect();
        let similarities = self.similarity.similarities(&crops)?;
        let likelihoods = self.tracker.likelihoods().to_vec();
        let shown = match self.config.fixture_likelihood {
            FixtureSource::Algorithm1 => None,
            FixtureSource::Oracle => Some(self.oracle_likelihoods(obs, &objects)?),
        };
        let channels = paint_channels(
            self.resolution,
            &objects,
            &similarities,
            shown.as_deref().unwrap_or(&likelihoods),
        )?;
        let side = self.resolution as u32;
        let stored = Observation::encode(
            side,
            side,
            &obs.rgb,
            &obs.height,
            &channels.similarity,
            &channels.fixture,
            &channels.occupancy,
        )
        .map_err(|e| ActorError::Encode(e.to_string()))?;
        Ok(Perceived {
            stored,
            objects,
            similarities,
            likelihoods,
        })
    }

    /// The oracle F: 1 for each mask whose pixels mostly show an anchored object, 0 for
    /// the rest (the table, free objects).
    fn oracle_likelihoods(
        &self,
        obs: &Heightmap,
        objects: &[ObjectMask],
    ) -> Result<Vec<f32>, ActorError> {
        const WHAT: &str = "oracle fixture likelihood";
        let Some(anchored) = &self.anchored else {
            return Err(ActorError::unable(
                WHAT,
                "no ground truth for this episode: perception.fixture_likelihood = \"oracle\" \
                 works in simulated rollouts only",
            ));
        };
        if obs.instance.len() != obs.height.len() {
            return Err(ActorError::unable(
                WHAT,
                "the observation carries no instance ids (only the simulator's heightmap does)",
            ));
        }
        Ok(objects
            .iter()
            .map(|mask| match majority_object(obs, mask, anchored.len()) {
                Some(i) if anchored[i] => 1.0,
                _ => 0.0,
            })
            .collect())
    }
}

/// The simulator object (its index among the scene's `objects`) that most of `mask`'s
/// pixels show, from the observation's instance ids (the table, id 0, left out; ties to the
/// lower index); `None` where the mask shows only the table or the observation carries no
/// instance ids. Ground truth, for the oracle F and for diagnostics.
pub fn majority_object(obs: &Heightmap, mask: &ObjectMask, objects: usize) -> Option<usize> {
    let mut counts = vec![0usize; objects + 1];
    for &p in &mask.pixels {
        if let Some(c) = obs
            .instance
            .get(p as usize)
            .and_then(|&id| counts.get_mut(usize::from(id)))
        {
            *c += 1;
        }
    }
    (1..counts.len())
        .max_by_key(|&i| (counts[i], std::cmp::Reverse(i)))
        .filter(|&i| counts[i] > 0)
        .map(|i| i - 1)
}
