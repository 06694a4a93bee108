//! `fa-ddqn qmap`: input channels and Q-maps of one scene: `qmap-sheet.png` (every rotation
//! over the scene, a colour scale, the greedy push as an arrow) and the channels as PNGs.

use std::path::PathBuf;

use anyhow::Result;
use fa_ddqn::qmap::write_qmaps;
use fa_ddqn::scenes::env_for;
use fa_ddqn_training::config::RunConfig;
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
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// Runs the command.
pub fn run(args: &QmapArgs) -> Result<()> {
    // The checkpoint's own run config (`<run>/checkpoints/iter-N/` → `<run>/config.toml`)
    // unless --config names one: the network must be built as it was trained.
    let resolved = args
        .checkpoint
        .ancestors()
        .map(|dir| dir.join("config.toml"))
        .find(|path| path.is_file());
    let config = match (&args.config.config, resolved) {
        (Some(path), _) => RunConfig::load(Some(path))?,
        (None, Some(path)) => RunConfig::load(Some(&path))?,
        (None, None) => RunConfig::load(None)?,
    };
    let env = env_for(&config.sim, &args.scene, args.seed)?;
    let summary = write_qmaps(&config, args.system, &args.checkpoint, &env, &args.out)?;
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
