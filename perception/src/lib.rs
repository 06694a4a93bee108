//! Perception of FA-DDQN: what the agent knows about the scene besides the raw RGB-D image.
//!
//! This crate owns
//! - **segmentation Ψ_M** (Section IV-A): object masks from the orthographic RGB-D heightmap,
//!   behind the [`Segmenter`] trait;
//! - **mask matching** (Section IV-D): correspondence between the masks of consecutive steps
//!   by a linear sum assignment on mask-centre distances ([`match_objects`]);
//! - **the fixture likelihood module Λ_F** (Algorithm 1): per-object fixture likelihoods
//!   tracked over an episode ([`FixtureTracker`]), and the eq. 8 reward condition
//!   ([`FixtureUpdate::likelihood_changed_by_more_than`]);
//! - **the S, F and 𝒢 channel maps** painted from masks ([`paint_channels`]);
//! - **object crops** for the Siamese target-similarity network Ψ_T ([`object_crop`]);
//! - **reprojection** of a perspective RGB-D frame ([`RgbdFrame`](fa_ddqn_sim::RgbdFrame))
//!   into the orthographic heightmap ([`reproject`]), and its agreement with the
//!   orthographic render ([`compare_heightmaps`]);
//! - a **segmentation quality report** against the simulator's ground truth
//!   ([`segmentation_report`]).
//!
//! It uses the simulator's types and `fa-ddqn-check` (the checks of its config). It must
//! not depend on torch, gRPC or an async runtime, and it must not read the
//! simulator's ground truth (instance ids, roles, poses) — except in the explicit
//! [`OracleSegmenter`] (`segmenter = "oracle"`, for ablations and tests) and in
//! [`segmentation_report`], whose purpose is to compare with it. It sees the simulator only
//! through [`Heightmap`](fa_ddqn_sim::Heightmap)'s colour and height images, actions
//! and configuration.
//!
//! # The segmenter
//! The paper segments with the Unseen Object Clustering network (UCN, Xiang et al.) using
//! its pretrained weights. Those weights cannot be fetched here, so a classical segmenter
//! ([`ClassicalSegmenter`]: height threshold, region growing that splits at height and
//! colour discontinuities, fragment merging) stands in behind the [`Segmenter`] trait, which
//! a learned segmenter can implement later without changing anything downstream.
//!
//! Its known limit: two objects of the same colour and height pressed flush together (the
//! phase 3 fixture and its identical decoy, after a push drives one against the other) are
//! one segment, since nothing in a top-down RGB-D image separates them.
//!
//! # Figures
//! Measured on the project's 2-core machine, one thread, default configs.
//!
//! | what | command | figure |
//! |---|---|---|
//! | mean IoU of the first observation, 500 scenes per generator | `cargo run --release -p fa-ddqn-perception --example segmentation_quality -- 500 --pushes 4` | 1.0000 for each of phase1, phase2, phase3, known, novel-fixture, novel-target (no object missed, none spurious) |
//! | the same after up to 4 random pushes through objects (touching, tilted objects) | same | 0.9910 (novel-target) – 0.9998 (phase1) |
//! | the same with depth noise 2 mm and colour jitter 10 | same, `--depth-noise 0.002 --color-jitter 10` | 0.9971–0.9974 first observation, ≥ 0.9882 after pushes |
//! | one perception step on a phase 3 scene at 224² (segment, match, Algorithm 1, paint S/F/𝒢, four 48² crops) | `cargo bench -p fa-ddqn-perception --bench perception` | 1.0 ms (segmentation alone 0.36 ms) |
//!
//! # Conventions
//! Masks are flat row-major pixel indices of the `resolution × resolution` heightmap. Pixel
//! `(row, col)` ↔ world `(x, y)` follows [`WorkspaceConfig`](fa_ddqn_sim::WorkspaceConfig)
//! (+x right, +y up, row 0 at +y). An action `a = (x, y, φ)` pushes the finger from
//! `p − d·u(φ)` to `p = (x, y)` along `u(φ) = (−sin φ, cos φ)`; see the [`fixture`] module
//! for `o^π` and `was_in_way`.
//!
//! # Example
//! ```
//! use fa_ddqn_perception::{FixtureTracker, PerceptionConfig, paint_channels, segmenter};
//! use fa_ddqn_sim::{Action, Env, SceneGenerator, SimConfig};
//!
//! let sim = SimConfig::default();
//! let perception = PerceptionConfig::default();
//! let mut env = Env::generate(&sim, SceneGenerator::Phase3, 7)?;
//! let segment = segmenter(&perception, &sim.workspace);
//! let mut tracker = FixtureTracker::from_sim(&perception, &sim);
//! tracker.reset(segment.segment(&env.observe())?);
//! assert_eq!(tracker.objects().len(), 4); // target, fixture, decoy, clutter
//!
//! let action = Action::from_pixel(&sim.workspace, 112, 112, 45.0)?;
//! env.step(action)?;
//! let update = tracker.update(&action, segment.segment(&env.observe())?);
//! let similarities = vec![0.0; tracker.objects().len()];
//! let channels = paint_channels(224, tracker.objects(), &similarities, tracker.likelihoods())?;
//! assert_eq!(channels.fixture.len(), 224 * 224);
//! # let _ = update;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod assignment;
mod channels;
mod config;
mod error;
pub mod fixture;
mod mask;
mod matching;
mod push;
mod report;
mod reproject;
mod segment;

pub use channels::{
    CROP_CHANNELS, CROP_HEIGHT_SCALE_M, Channels, crop_side, object_crop, paint_channels,
};
pub use config::{FixtureSource, ObservationSource, PerceptionConfig, SegmenterKind};
pub use error::PerceptionError;
pub use fixture::{
    FixtureTracker, FixtureUpdate, LIKELIHOOD_STEP, PRIOR_LIKELIHOOD, updated_likelihood,
};
pub use mask::ObjectMask;
pub use matching::{Matching, match_objects};
pub use report::{MaskScore, SegmentationReport, score_masks, segmentation_report};
pub use reproject::{
    CellPoint, HeightmapAgreement, ReprojectOptions, Reprojection, compare_heightmaps, observe,
    reproject,
};
pub use segment::{ClassicalSegmenter, OracleSegmenter, Segmenter, segmenter};
