//! `fa-ddqn select`: (re)chooses a run's policy as `[train.selection]` says.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use fa_ddqn::selection::{PolicyOut, Selection, select_policy};
use fa_ddqn_training::config::{RunConfig, SelectionKind, Setting};

/// Flags of `fa-ddqn select`.
#[derive(Debug, clap::Args)]
pub struct SelectArgs {
    /// The run directory (its `config.toml` is the config unless `--config` says otherwise).
    #[arg(long)]
    run_dir: PathBuf,
    /// A config file instead of the run's own `config.toml`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Sets one key of the config, after the file and before the flags below (repeatable;
    /// later wins), as every command's `--set`: `--set train.selection.min_gain_se=0`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Setting>,
    /// Select on validation scenes (overrides `train.selection.kind`).
    #[arg(long, conflicts_with = "average")]
    validation: bool,
    /// Average the candidates' networks (overrides `train.selection.kind`).
    #[arg(long)]
    average: bool,
    /// Candidates from this directory's `iter-N` checkpoints instead of the run's own
    /// `checkpoints/` (e.g. networks copied out of an older run that pruned them).
    #[arg(long)]
    candidates: Option<PathBuf>,
    /// Candidates validated at a time, each on one libtorch thread (default: the cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Write the policy (network and `selected.json`) and the scores (`selection.csv`)
    /// into this directory instead of the run's `policy/` and `selection.csv`, which stay
    /// as they are (e.g. `--average --out RUN/policy-average` beside the selected policy;
    /// `eval` finds the Siamese weights in an ancestor of the checkpoint).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Prints a selection: one line per candidate, the chosen one marked, and where the
/// policy and the scores went (`out` for the run in `run_dir`).
pub fn report(selection: &Selection, run_dir: &Path, out: &PolicyOut) {
    for (i, c) in selection.candidates.iter().enumerate() {
        let mark = if i == selection.chosen { "*" } else { " " };
        if selection.kind == SelectionKind::Average {
            println!("+ iter {:>6}: averaged", c.iteration);
        } else if selection.kind == SelectionKind::Validation {
            println!(
                "{mark} iter {:>6}: {}/{} validation episodes ({:.1} %)",
                c.iteration,
                c.successes,
                c.episodes,
                c.success_percent()
            );
        } else {
            println!("{mark} iter {:>6}: the final checkpoint", c.iteration);
        }
    }
    let (policy, scores) = out.paths(run_dir);
    if selection.kind == SelectionKind::Average {
        println!(
            "policy: the mean of {} networks → {} (candidates in {})",
            selection.candidates.len(),
            policy.display(),
            scores.display()
        );
    } else {
        println!(
            "policy: iteration {} → {} (scores in {})",
            selection.best().iteration,
            policy.display(),
            scores.display()
        );
    }
}

/// Runs the command.
pub fn run(args: &SelectArgs) -> Result<()> {
    let file = args
        .config
        .clone()
        .unwrap_or_else(|| args.run_dir.join("config.toml"));
    let config = RunConfig::load_layered(Some(&file), &args.set, |config| {
        if args.validation {
            config.train.selection.kind = SelectionKind::Validation;
        }
        if args.average {
            config.train.selection.kind = SelectionKind::Average;
        }
    })?;
    let candidates = match &args.candidates {
        Some(dir) => Some(fa_ddqn_training::run_dir::checkpoints_in(
            dir,
            config.train.selection.from_iteration,
        )),
        None => None,
    };
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let out = args.out.clone().map_or(PolicyOut::Run, PolicyOut::Dir);
    let selection = select_policy(
        &config,
        &args.run_dir,
        candidates,
        args.jobs.unwrap_or(cores).max(1),
        &out,
    )
    .with_context(|| format!("cannot select the policy of `{}`", args.run_dir.display()))?;
    report(&selection, &args.run_dir, &out);
    Ok(())
}
