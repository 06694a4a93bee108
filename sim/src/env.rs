//! Episodes: reset a scene, observe it, step it with Shovel-and-Grasp actions.

use std::fmt;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tracing::debug;

use crate::camera::RgbdFrame;
use crate::config::SimConfig;
use crate::error::{ActionError, SimError};
use crate::generators::SceneGenerator;
use crate::grasp::{Action, SagResult, shovel_and_grasp};
use crate::render::{Heightmap, render, render_camera};
use crate::scene::{Role, SceneSpec};
use crate::world::World;

/// Height below the table top under which an object counts as fallen off.
const FALLEN_Z_M: f32 = -0.02;

/// Identifies an object of the current episode: `index + 1`, as in the instance image
/// (0 is the table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ObjectId(pub u16);

impl ObjectId {
    fn from_index(index: usize) -> Self {
        Self((index + 1) as u16)
    }

    /// Index of the object in the scene's object list.
    pub fn index(self) -> usize {
        usize::from(self.0) - 1
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EpisodeEnd {
    /// The target was lifted.
    GraspSuccess,
    /// The target's centre left the workspace (or it fell off the table).
    TargetOutOfWorkspace,
    /// The step limit K was reached.
    StepLimit,
}

impl EpisodeEnd {
    /// The end as one word, as every CSV file of a run or an evaluation spells it (its
    /// serde name, as in JSON and TOML).
    pub fn name(self) -> &'static str {
        match self {
            Self::GraspSuccess => "grasp-success",
            Self::TargetOutOfWorkspace => "target-out-of-workspace",
            Self::StepLimit => "step-limit",
        }
    }
}

impl fmt::Display for EpisodeEnd {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::GraspSuccess => "grasp success",
            Self::TargetOutOfWorkspace => "target out of the workspace",
            Self::StepLimit => "step limit reached",
        })
    }
}

/// Ground truth about one object. For tests and `oracle` modes only: learning code must not
/// need it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// The object's id.
    pub id: ObjectId,
    /// Its name in the scene.
    pub name: String,
    /// Its role.
    pub role: Role,
    /// Whether it is fixed to the table.
    pub anchored: bool,
    /// Whether it is still on the table (not lifted, not fallen off).
    pub present: bool,
    /// Centre position in metres (the last one known, once removed).
    pub position: [f32; 3],
    /// Orientation quaternion `[x, y, z, w]`.
    pub rotation: [f32; 4],
}

/// Why the robot refused an action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Refusal {
    /// The objects the finger would have descended into.
    pub blocking: Vec<ObjectId>,
}

/// What one step did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// 1-based step number within the episode.
    pub step: u32,
    /// The action executed (or refused).
    pub action: Action,
    /// Set when the action was refused: nothing moved.
    pub refused: Option<Refusal>,
    /// The object the finger acted on (the first it touched).
    pub acted_on: Option<ObjectId>,
    /// The object lifted out of the scene, if any.
    pub lifted: Option<ObjectId>,
    /// Whether the lifted object is the target.
    pub grasp_success: bool,
    /// The body the lifted object was pinned against.
    pub pinned_by: Option<ObjectId>,
    /// Finger travel when it first touched an object.
    pub contact_at_m: Option<f32>,
    /// Finger travel when the push ended.
    pub stopped_at_m: f32,
    /// Push distance left when the finger was stopped by a pinned object (the scoop depth),
    /// 0 when it was not stopped.
    pub scoop_depth_m: f32,
    /// Set when this step ended the episode.
    pub end: Option<EpisodeEnd>,
    /// Ground truth after the step (tests and oracle modes only).
    pub objects: Vec<ObjectState>,
}

/// One episode of the Slide-to-Wall task.
pub struct Env {
    config: SimConfig,
    scene: SceneSpec,
    seed: u64,
    world: World,
    steps: u32,
    end: Option<EpisodeEnd>,
    last_positions: Vec<[f32; 3]>,
}

impl Env {
    /// Starts an episode of `scene`: random placements are drawn from `seed`, then the
    /// objects settle.
    pub fn new(config: &SimConfig, scene: &SceneSpec, seed: u64) -> Result<Self, SimError> {
        config.validate()?;
        scene.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let placed = scene.place(&config.workspace, &mut rng)?;
        let mut world = World::new(config, &placed);
        for _ in 0..config.physics.settle_steps {
            world.step();
        }
        let resolved = SceneSpec {
            objects: placed.into_iter().map(|p| p.resolved_spec()).collect(),
        };
        let mut env = Self {
            config: config.clone(),
            last_positions: vec![[0.0; 3]; resolved.objects.len()],
            scene: resolved,
            seed,
            world,
            steps: 0,
            end: None,
        };
        env.remember_positions();
        Ok(env)
    }

    /// Starts an episode of a generated scene; the scene and its settling follow from `seed`.
    pub fn generate(
        config: &SimConfig,
        generator: SceneGenerator,
        seed: u64,
    ) -> Result<Self, SimError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scene = generator.generate(config, &mut rng)?;
        Self::new(config, &scene, seed)
    }

    /// The configuration of this episode.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The scene with every placement resolved to the pose it started at.
    pub fn scene(&self) -> &SceneSpec {
        &self.scene
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// Why the episode ended, once it has.
    pub fn end(&self) -> Option<EpisodeEnd> {
        self.end
    }

    /// Renders the current state. Noise, when configured, is drawn from the episode seed and
    /// the step count, so the same run renders the same images.
    pub fn observe(&self) -> Heightmap {
        render(&self.world, &self.config, self.noise_seed())
    }

    /// The current state through the perspective RGB-D camera of `sim.camera`, with its
    /// depth noise and missing pixels (seeded like [`observe`](Self::observe)'s noise).
    pub fn observe_camera(&self) -> RgbdFrame {
        render_camera(&self.world, &self.config, self.noise_seed() ^ 0x00CA_FE00)
    }

    fn noise_seed(&self) -> u64 {
        self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ u64::from(self.steps)
    }

    /// Ground truth about every object (tests and oracle modes only).
    pub fn objects(&self) -> Vec<ObjectState> {
        (0..self.world.object_count())
            .map(|index| {
                let spec = self.world.spec(index);
                let pose = self.world.pose(index);
                ObjectState {
                    id: ObjectId::from_index(index),
                    name: spec.name.clone(),
                    role: spec.role,
                    anchored: spec.anchored,
                    present: pose.is_some(),
                    position: pose.map_or(self.last_positions[index], |p| p.translation.to_array()),
                    rotation: pose.map_or([0.0, 0.0, 0.0, 1.0], |p| p.rotation.to_array()),
                }
            })
            .collect()
    }

    /// Id of the target object.
    pub fn target(&self) -> ObjectId {
        let index = (0..self.world.object_count())
            .find(|&i| self.world.spec(i).role == Role::Target)
            .unwrap_or_default();
        ObjectId::from_index(index)
    }

    /// Deepest overlap between two objects, metres (for scene validity checks).
    pub fn max_penetration(&self) -> f32 {
        self.world.max_penetration()
    }

    /// Executes one Shovel-and-Grasp action. A refused action (the finger would descend into
    /// an object) moves nothing but still counts as a step.
    pub fn step(&mut self, action: Action) -> Result<StepOutcome, SimError> {
        if let Some(end) = self.end {
            return Err(ActionError::EpisodeOver(end).into());
        }
        action.validate(&self.config.workspace)?;
        self.steps += 1;
        let result = shovel_and_grasp(&mut self.world, &self.config, action);
        let mut outcome = StepOutcome {
            step: self.steps,
            action,
            refused: None,
            acted_on: None,
            lifted: None,
            grasp_success: false,
            pinned_by: None,
            contact_at_m: None,
            stopped_at_m: 0.0,
            scoop_depth_m: 0.0,
            end: None,
            objects: Vec::new(),
        };
        match result {
            SagResult::Refused { blocking } => {
                outcome.refused = Some(Refusal {
                    blocking: blocking.into_iter().map(ObjectId::from_index).collect(),
                });
            }
            SagResult::Executed(trace) => {
                outcome.acted_on = trace.acted_on.map(ObjectId::from_index);
                outcome.lifted = trace.lifted.map(ObjectId::from_index);
                outcome.pinned_by = trace.pinned_by.map(ObjectId::from_index);
                outcome.grasp_success = trace
                    .lifted
                    .is_some_and(|i| self.world.spec(i).role == Role::Target);
                outcome.contact_at_m = trace.contact_at_m;
                outcome.stopped_at_m = trace.stopped_at_m;
                outcome.scoop_depth_m = trace
                    .blocked_at_m
                    .map_or(0.0, |at| self.config.grasp.push_distance_m - at);
                for _ in 0..self.config.physics.post_action_settle_steps {
                    self.world.step();
                }
                self.remember_positions();
                self.remove_fallen();
            }
        }
        let target = self.target().index();
        outcome.end = if outcome.grasp_success {
            Some(EpisodeEnd::GraspSuccess)
        } else if !self.in_workspace(target) {
            Some(EpisodeEnd::TargetOutOfWorkspace)
        } else if self.steps >= self.config.episode.max_steps {
            Some(EpisodeEnd::StepLimit)
        } else {
            None
        };
        self.end = outcome.end;
        outcome.objects = self.objects();
        debug!(
            step = outcome.step,
            refused = outcome.refused.is_some(),
            acted_on = ?outcome.acted_on,
            lifted = ?outcome.lifted,
            end = ?outcome.end,
            "shovel-and-grasp step"
        );
        Ok(outcome)
    }

    fn in_workspace(&self, index: usize) -> bool {
        self.world.pose(index).is_some_and(|p| {
            let t = p.translation;
            t.z > FALLEN_Z_M && self.config.workspace.contains(t.x, t.y)
        })
    }

    /// Takes objects that fell off the table out of the simulation (the target included: its
    /// absence ends the episode).
    fn remove_fallen(&mut self) {
        for index in 0..self.world.object_count() {
            if self
                .world
                .pose(index)
                .is_some_and(|p| p.translation.z < FALLEN_Z_M)
            {
                self.world.remove(index);
            }
        }
    }

    fn remember_positions(&mut self) {
        for (index, slot) in self.last_positions.iter_mut().enumerate() {
            if let Some(p) = self.world.pose(index) {
                *slot = p.translation.to_array();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episode_ends_name_is_its_serde_name() {
        #[derive(Serialize)]
        struct Row {
            end: EpisodeEnd,
        }
        for end in [
            EpisodeEnd::GraspSuccess,
            EpisodeEnd::TargetOutOfWorkspace,
            EpisodeEnd::StepLimit,
        ] {
            let toml = toml::to_string(&Row { end }).expect("a row serialises");
            assert_eq!(toml.trim(), format!("end = \"{}\"", end.name()));
        }
    }
}
