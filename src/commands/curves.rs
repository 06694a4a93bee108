//! `fa-ddqn curves`: (re)draws a run's `learning-curves.png` from its `metrics.csv` and adds
//! the TensorBoard scalars of windows not written yet to its `tensorboard/`.

use std::path::PathBuf;

use anyhow::Result;
use fa_ddqn_training::curves::write_curves_and_tensorboard;

use crate::ConfigArgs;

/// Flags of `fa-ddqn curves`.
#[derive(Debug, clap::Args)]
pub struct CurvesArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// The run directory (its `metrics.csv`; the PNG goes beside it).
    #[arg(long)]
    run_dir: PathBuf,
    /// Iterations per window (default: the run's `train.curve_window`).
    #[arg(long)]
    window: Option<u64>,
}

/// Runs the command.
pub fn run(args: &CurvesArgs) -> Result<()> {
    // γ of the run's own resolved config when it has one (every run writes it).
    let resolved = args.run_dir.join("config.toml");
    let config = args
        .config
        .load_or(Some(resolved.as_path()).filter(|p| p.exists()))?;
    let window = args.window.unwrap_or(config.train.curve_window);
    let png = args.run_dir.join("learning-curves.png");
    let tb = args.run_dir.join("tensorboard");
    let (drawn, scalars) = write_curves_and_tensorboard(
        &args.run_dir.join("metrics.csv"),
        &png,
        &tb,
        config.learner.gamma,
        window,
        true,
    )?;
    drawn?;
    println!("wrote {}", png.display());
    if let Some(file) = scalars? {
        println!("wrote {}", file.display());
    }
    Ok(())
}
