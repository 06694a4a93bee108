//! `fa-ddqn qmap`: input channels and Q-maps of one scene: `qmap-sheet.png` (every rotation
//! over the scene, a colour scale, the greedy push as an arrow) and the channels as PNGs.

use std::path::PathBuf;

use anyhow::Result;
use fa_ddqn::evaluation::{TargetReference, config_file_of_checkpoint};
use fa_ddqn::qmap::write_qmaps;
use fa_ddqn::scenes::env_for;
use fa_ddqn_training::systems::System;

use crate::ConfigArgs;

/// Flags of `fa-ddqn qmap`.
#[derive(Debug, clap::Args)]
pub struct QmapArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// The system the checkpoint belongs to.
    #[arg(long, default_value = "fa-ddqn")]
    system: System,
    /// Policy checkpoint (a checkpoint directory or policy.safetensors).
    #[arg(long)]
    checkpoint: PathBuf,
    /// A scene generator or a scene file (TOML).
    #[arg(long, default_value = "phase3")]
    scene: String,
    /// Seed of the scene.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The object to grasp: the target of this scene file becomes the Siamese reference
    /// (default: the trained reference).
    #[arg(long)]
    target_scene: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// Runs the command.
pub fn run(args: &QmapArgs) -> Result<()> {
    let config = args
        .config
        .load_or(config_file_of_checkpoint(&args.checkpoint).as_deref())?;
    let env = env_for(&config.sim, &args.scene, args.seed)?;
    let target = match &args.target_scene {
        Some(path) => TargetReference::from_scene_file(path)?,
        None => TargetReference::Trained,
    };
    let summary = write_qmaps(
        &config,
        args.system,
        &args.checkpoint,
        &target,
        &env,
        &args.out,
    )?;
    println!(
        "greedy action: row {}, col {}, rotation {} ({}°), Q = {:.4}; wrote {} into {}",
        summary.action.0,
        summary.action.1,
        summary.action.2,
        summary.angle_deg,
        summary.q,
        summary.files.join(", "),
        args.out.display()
    );
    Ok(())
}
