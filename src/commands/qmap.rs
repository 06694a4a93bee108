//! `fa-ddqn qmap`: input channels and Q-maps of one scene as PNGs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use fa_ddqn::config::RunConfig;
use fa_ddqn::qmap::write_qmaps;
use fa_ddqn::systems::System;
use fa_ddqn_sim::{Env, SceneGenerator, SceneSpec};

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
    /// Rotations to draw besides the chosen one.
    #[arg(long, default_value_t = 4)]
    rotations: usize,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// Runs the command.
pub fn run(args: &QmapArgs) -> Result<()> {
    let config = RunConfig::load(args.config.config.as_deref())?;
    let env = match args.scene.parse::<SceneGenerator>() {
        Ok(g) => Env::generate(&config.sim, g, args.seed)?,
        Err(not_a_generator) => {
            let path = Path::new(&args.scene);
            if !path.exists() {
                bail!(
                    "{not_a_generator}, and no scene file `{}` exists",
                    path.display()
                );
            }
            Env::new(&config.sim, &SceneSpec::from_file(path)?, args.seed)
                .with_context(|| format!("cannot set up scene file `{}`", path.display()))?
        }
    };
    let summary = write_qmaps(
        &config,
        args.system,
        &args.checkpoint,
        &env,
        args.rotations,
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
