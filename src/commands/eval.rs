//! `fa-ddqn eval`: Table I for a list of systems.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use fa_ddqn::evaluation::{
    EvalSet, TargetReference, csv, episodes_csv, evaluate_many, layout_markdown, markdown,
    protocol_config, steps_csv,
};
use fa_ddqn_training::systems::System;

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
    /// The object to grasp: the target of this scene file becomes the Siamese reference of
    /// every set (default: the trained reference for Table I's sets, each scene file's own
    /// target for `--scene` sets).
    #[arg(long)]
    target_scene: Option<PathBuf>,
    /// Trials per scene file.
    #[arg(long, default_value_t = 1)]
    trials: usize,
    /// Episodes per trial on scene files.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Overrides `eval.seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// Directory for `table.md` (Table I, then success by fixture layout), `trials.csv`,
    /// `episodes.csv` (one row per episode: layout, outcome, what its pushes acted on),
    /// `steps.csv` (one row per step: what it acted on, Algorithm 1's likelihood of each
    /// object by its true role afterwards) and the resolved config.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Systems evaluated at a time, each on one libtorch thread (default: the cores, at most
    /// one per system). Every system sees the same scenes whatever the count; `1` evaluates
    /// them one after the other with libtorch's default thread count.
    #[arg(long)]
    jobs: Option<usize>,
}

/// Runs the command.
pub fn run(args: &EvalArgs) -> Result<()> {
    let config = protocol_config(&args.config.load_with(|config| {
        if let Some(seed) = args.seed {
            config.eval.seed = seed;
        }
    })?);
    let learning = args.systems.iter().filter(|s| s.learns()).count();
    ensure!(
        args.checkpoints.len() == learning,
        "{learning} learning system(s) need {learning} --checkpoint flag(s) in the same order, got {}",
        args.checkpoints.len()
    );
    let mut sets = if args.scenes.is_empty() {
        EvalSet::table(&config.eval)
    } else {
        args.scenes
            .iter()
            .map(|p| EvalSet::from_scene_file(p, args.trials, args.episodes))
            .collect::<Result<_>>()?
    };
    ensure!(
        !sets.is_empty(),
        "nothing to evaluate: eval.known_trials × eval.known_episodes and eval.novel_trials × \
         eval.novel_episodes are both 0 (`--trials` and `--episodes` apply to --scene files)"
    );
    if let Some(path) = &args.target_scene {
        let target = TargetReference::from_scene_file(path)?;
        for set in &mut sets {
            set.target = target.clone();
        }
    }
    let mut checkpoints = args.checkpoints.iter();
    let entries: Vec<(System, Option<&Path>)> = args
        .systems
        .iter()
        .map(|&system| {
            let checkpoint = if system.learns() {
                checkpoints.next().map(PathBuf::as_path)
            } else {
                None
            };
            (system, checkpoint)
        })
        .collect();
    let near = args.checkpoints.first().map(PathBuf::as_path);
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let jobs = args.jobs.unwrap_or(cores).clamp(1, entries.len().max(1));
    let results = evaluate_many(&config, &entries, near, &sets, jobs)?;
    let mut table = markdown(&results);
    let layouts = layout_markdown(&results);
    if !layouts.is_empty() {
        table.push('\n');
        table.push_str(&layouts);
    }
    print!("{table}");
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out)
            .with_context(|| format!("cannot create `{}`", out.display()))?;
        config.write_resolved(&out.join("config.toml"))?;
        std::fs::write(out.join("table.md"), &table)?;
        std::fs::write(out.join("trials.csv"), csv(&results))?;
        std::fs::write(out.join("episodes.csv"), episodes_csv(&results))?;
        std::fs::write(out.join("steps.csv"), steps_csv(&results))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
