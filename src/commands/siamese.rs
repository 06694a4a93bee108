//! `fa-ddqn train-siamese`: trains Ψ_T and writes its Fig. 3 similarity matrix.

use std::path::PathBuf;

use anyhow::Result;
use fa_ddqn_training::siamese::{WEIGHTS_FILE, train_siamese};

use crate::ConfigArgs;

/// Flags of `fa-ddqn train-siamese`.
#[derive(Debug, clap::Args)]
pub struct TrainSiameseArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Output directory: siamese.safetensors, similarity.png, similarity.md, config.toml.
    #[arg(long)]
    out: PathBuf,
}

/// Runs the command.
pub fn run(args: &TrainSiameseArgs) -> Result<()> {
    let config = args.config.load()?;
    let (_, report) = train_siamese(&config, &args.out)?;
    config.write_resolved(&args.out.join("config.toml"))?;
    print!("{}", report.markdown());
    println!(
        "same-class mean {:.3}, cross-class mean {:.3} on {} held-out crops ({} trained, final loss {:.4}); weights in {}",
        report.same_class_mean(),
        report.cross_class_mean(),
        report.heldout_crops,
        report.train_crops,
        report.final_loss,
        args.out.join(WEIGHTS_FILE).display()
    );
    Ok(())
}
