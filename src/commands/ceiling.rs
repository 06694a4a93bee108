//! `fa-ddqn ceiling`: the supervised ceiling check (see `fa_ddqn::ceiling`).

use std::path::PathBuf;

use anyhow::{Result, ensure};
use fa_ddqn::ceiling::{CeilingSettings, run_ceiling};
use fa_ddqn_models::TrunkKind;
use fa_ddqn_training::siamese::load_or_train;

use crate::ConfigArgs;

/// Flags of `fa-ddqn ceiling`.
#[derive(Debug, clap::Args)]
pub struct CeilingArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Labelled scenes per curriculum phase.
    #[arg(long, default_value_t = 40)]
    states: usize,
    /// Held-out scenes per phase.
    #[arg(long, default_value_t = 50)]
    heldout: usize,
    /// Valid actions simulated per labelled scene.
    #[arg(long, default_value_t = 96)]
    actions: usize,
    /// Follow-up pushes tried for an action that pushed the target (the two-step label).
    #[arg(long, default_value_t = 16)]
    followups: usize,
    /// Passes over the labels.
    #[arg(long, default_value_t = 8)]
    epochs: usize,
    /// Labels per gradient step (half of them positive when there are any).
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = 1e-3)]
    learning_rate: f64,
    /// Seed of scenes, sampling and weights.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Trunks to train, in turn (comma-separated; `none` with `--epochs 0`: label only).
    #[arg(long, value_delimiter = ',', default_value = "small,small-wide")]
    trunks: Vec<String>,
    /// Output directory: ceiling.md, ceiling.json, the Siamese weights, config.toml.
    #[arg(long)]
    out: PathBuf,
}

/// Runs the command.
pub fn run(args: &CeilingArgs) -> Result<()> {
    let config = args.config.load()?;
    let mut trunks = Vec::new();
    for name in args.trunks.iter().filter(|n| n.as_str() != "none") {
        let trunk: TrunkKind = serde_plain_trunk(name)?;
        trunks.push(trunk);
    }
    ensure!(
        !trunks.is_empty() || args.epochs == 0,
        "--trunks names no trunk (give --trunks none --epochs 0 to label only)"
    );
    let settings = CeilingSettings {
        states_per_phase: args.states,
        heldout_per_phase: args.heldout,
        actions_per_state: args.actions,
        followups: args.followups,
        epochs: args.epochs,
        batch: args.batch,
        learning_rate: args.learning_rate,
        seed: args.seed,
        trunks,
    };
    std::fs::create_dir_all(&args.out)?;
    config.write_resolved(&args.out.join("config.toml"))?;
    let similarity = load_or_train(&config, &args.out)?;
    let report = run_ceiling(&config, &settings, similarity, &args.out)?;
    print!("{}", report.markdown());
    Ok(())
}

/// A trunk from its config name.
fn serde_plain_trunk(name: &str) -> Result<TrunkKind> {
    let value = toml::Value::String(name.to_string());
    value.try_into().map_err(|_| {
        anyhow::anyhow!(
            "unknown trunk `{name}`; expected one of small, small-wide, resnet18, resnet34"
        )
    })
}
