//! The Slide-to-Wall simulator of FA-DDQN: scenes as data, rapier3d rigid-body physics on a
//! table, the Shovel-and-Grasp primitive with a documented lift rule, orthographic
//! top-down rendering (colour, height, instance ids) and a perspective RGB-D camera.
//!
//! This crate owns the task's physics and its ground truth. It must not depend on torch,
//! gRPC or an async runtime, nor on any fa-ddqn crate but `fa-ddqn-check` (whose checks
//! [`SimConfig::validate`] uses): learning, perception and transport live in other crates
//! and see the simulator only through [`Env`], [`Heightmap`] and [`StepOutcome`].
//!
//! # Layout
//! - [`camera`]: the perspective RGB-D camera ([`CameraConfig`], [`RgbdFrame`]): intrinsics,
//!   pose in the table frame, depth noise and missing pixels.
//! - [`config`]: every parameter and threshold ([`SimConfig`]), with defaults.
//! - [`scene`]: scene specs ([`SceneSpec`]) read from TOML files, placement, footprints.
//! - [`generators`]: the curriculum and evaluation scene families ([`SceneGenerator`]).
//! - [`env`](mod@env): episodes ([`Env`]): reset, observe, step.
//! - [`export`]: PNG images of observations.
//!
//! # Example
//! ```
//! use fa_ddqn_sim::{Action, Env, SceneGenerator, SimConfig};
//!
//! let config = SimConfig::default();
//! let mut env = Env::generate(&config, SceneGenerator::Phase1, 7)?;
//! let obs = env.observe();
//! assert_eq!(obs.height.len(), 224 * 224);
//! let outcome = env.step(Action::from_pixel(&config.workspace, 112, 112, 45.0)?)?;
//! assert_eq!(outcome.step, 1);
//! # Ok::<(), fa_ddqn_sim::SimError>(())
//! ```

pub mod camera;
pub mod config;
pub mod env;
mod error;
pub mod export;
pub mod generators;
mod grasp;
mod render;
pub mod scene;
mod world;

pub use camera::{CameraConfig, CameraIntrinsics, CameraPose, RgbdFrame};
pub use config::{
    GeneratorConfig, GeneratorVariety, NovelFixturePlacement, RotationSet, SimConfig,
    WorkspaceConfig, push_direction,
};
pub use env::{Env, EpisodeEnd, ObjectId, ObjectState, Refusal, StepOutcome};
pub use error::{ActionError, SceneError, SimError};
pub use generators::SceneGenerator;
pub use grasp::Action;
pub use render::Heightmap;
pub use scene::{ObjectSpec, Placement, Role, SceneSpec, Shape};
