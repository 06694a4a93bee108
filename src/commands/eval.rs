//! `fa-ddqn eval`: Table I for a list of systems.

use std::path::PathBuf;

use anyhow::{Context, Result, ensure};
use fa_ddqn::config::RunConfig;
use fa_ddqn::evaluation::{EvalSet, csv, evaluate, markdown};
use fa_ddqn::systems::System;

use crate::ConfigArgs;

/// Flags of `fa-ddqn eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Systems to evaluate, in order (repeat the flag).
    #[arg(long = "system", required = true)]
    systems: Vec<System>,
    /// Policy checkpoints (a checkpoint directory or policy.safetensors), one per learning
    /// system, in the order of the `--system` flags (Random takes none).
    #[arg(long = "checkpoint")]
    checkpoints: Vec<PathBuf>,
    /// Evaluate on these scene files instead of Table I's sets.
    #[arg(long = "scene")]
    scenes: Vec<PathBuf>,
    /// Trials per scene file.
    #[arg(long, default_value_t = 1)]
    trials: usize,
    /// Episodes per trial on scene files.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Overrides `eval.seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Directory for `table.md` and `trials.csv` (and the resolved config).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs the command.
pub fn run(args: &EvalArgs) -> Result<()> {
    let mut config = RunConfig::load(args.config.config.as_deref())?;
    if let Some(seed) = args.seed {
        config.eval.seed = seed;
    }
    let learning = args.systems.iter().filter(|s| s.learns()).count();
    ensure!(
        args.checkpoints.len() == learning,
        "{learning} learning system(s) need {learning} --checkpoint flag(s) in the same order, got {}",
        args.checkpoints.len()
    );
    let sets = if args.scenes.is_empty() {
        config.eval.table_sets()
    } else {
        args.scenes
            .iter()
            .map(|p| EvalSet::from_scene_file(p, args.trials, args.episodes))
            .collect::<Result<_>>()?
    };
    let mut checkpoints = args.checkpoints.iter();
    let mut results = Vec::new();
    for &system in &args.systems {
        let checkpoint = if system.learns() {
            checkpoints.next()
        } else {
            None
        };
        let near = args.checkpoints.first().map(PathBuf::as_path);
        results.push(evaluate(
            &config,
            system,
            checkpoint.map(PathBuf::as_path),
            near,
            &sets,
        )?);
    }
    let table = markdown(&results);
    print!("{table}");
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out)
            .with_context(|| format!("cannot create `{}`", out.display()))?;
        config.write_resolved(&out.join("config.toml"))?;
        std::fs::write(out.join("table.md"), &table)?;
        std::fs::write(out.join("trials.csv"), csv(&results))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
