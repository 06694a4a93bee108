//! `fa-ddqn train`: the main job, embedded single-process training or a local cluster.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use fa_ddqn::selection::{PolicyOut, select_policy};
use fa_ddqn_runtime::{ClusterSettings, run_cluster};
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::config::Transport;
use fa_ddqn_training::systems::System;
use fa_ddqn_training::train::{MetricsRow, Progress, stop_on_signal, train};
use indicatif::{ProgressBar, ProgressStyle};

use super::tls::TlsArgs;
use crate::ConfigArgs;

/// The run flags shared by `train`, `learner` and `actor`: the config and its overrides.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// System of Table I to train (overrides `train.system`).
    #[arg(long)]
    system: Option<System>,
    /// Run directory (overrides `train.run_dir`).
    #[arg(long, env = "FA_DDQN_RUN_DIR")]
    run_dir: Option<PathBuf>,
    /// Iterations (overrides `train.iterations`).
    #[arg(long)]
    iterations: Option<u64>,
    /// Seed (overrides `train.seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// libtorch threads (overrides `train.threads`; results depend on the count).
    #[arg(long)]
    threads: Option<usize>,
    /// File holding the services' read-write token (overrides `auth.token_file`;
    /// `FA_DDQN_TOKEN` wins over both).
    #[arg(long, env = "FA_DDQN_TOKEN_FILE")]
    token_file: Option<PathBuf>,
    #[command(flatten)]
    tls: TlsArgs,
}

impl RunArgs {
    /// The config file with the system's preset, these flags and a command's own (`more`)
    /// applied, validated once after all of them.
    pub fn load_with(&self, more: impl FnOnce(&mut RunConfig)) -> Result<RunConfig> {
        self.config.load_with(|config| {
            if let Some(system) = self.system {
                config.train.system = system;
            }
            config.apply_system(config.train.system);
            if let Some(dir) = &self.run_dir {
                config.train.run_dir = dir.clone();
            }
            if let Some(n) = self.iterations {
                config.train.iterations = n;
            }
            if let Some(seed) = self.seed {
                config.train.seed = seed;
            }
            if let Some(threads) = self.threads {
                config.train.threads = threads;
            }
            if let Some(file) = &self.token_file {
                config.auth.token_file = Some(file.clone());
            }
            self.tls.apply(&mut config.tls);
            more(config);
        })
    }
}

/// Flags of `fa-ddqn train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Continue from the run directory's newest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Actor processes: 0 (the default) trains in one process; N ≥ 1 starts the replay
    /// server, the learner and N actors as processes on loopback.
    #[arg(long, default_value_t = 0)]
    actors: u32,
    /// How the actors push transitions (overrides `distributed.transport`).
    #[arg(long)]
    transport: Option<Transport>,
}

/// A progress bar on a terminal, periodic log lines otherwise.
struct Reporter {
    bar: Option<ProgressBar>,
    total: u64,
}

impl Progress for Reporter {
    fn iteration(&mut self, row: &MetricsRow) {
        let loss = row.loss.map_or("-".to_string(), |l| format!("{l:.4}"));
        let message = format!(
            "ε {:.3} | success(20) {:.0}% | loss {loss} | {}",
            row.epsilon,
            100.0 * row.recent_success,
            row.scenes
        );
        match &self.bar {
            Some(bar) => {
                bar.set_position(row.iteration + 1);
                bar.set_message(message);
            }
            None => {
                if (row.iteration + 1).is_multiple_of(50) || row.iteration + 1 == self.total {
                    tracing::info!(
                        iteration = row.iteration + 1,
                        total = self.total,
                        "{message}"
                    );
                }
            }
        }
    }

    fn finish(&mut self) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}

/// The finished run's policy (`[train.selection]`), on the run's own thread count.
fn choose_policy(config: &RunConfig, run_dir: &Path) -> Result<()> {
    let selection = select_policy(config, run_dir, None, 1, &PolicyOut::Run)
        .with_context(|| format!("cannot select the policy of `{}`", run_dir.display()))?;
    super::select::report(&selection, run_dir, &PolicyOut::Run);
    Ok(())
}

/// Runs the command.
pub fn run(args: &TrainArgs) -> Result<()> {
    let config = args.run.load_with(|config| {
        if let Some(transport) = args.transport {
            config.distributed.transport = transport;
        }
    })?;
    let stop = stop_on_signal()?;
    if args.actors > 0 {
        let settings = ClusterSettings {
            actors: args.actors,
            executable: std::env::current_exe().context("cannot find the fa-ddqn executable")?,
            resume: args.resume,
        };
        let summary = run_cluster(&config, &settings, &stop)?;
        if !summary.interrupted {
            choose_policy(&config, &summary.run_dir)?;
        }
        println!(
            "{} with {} actor(s); run directory {}, logs in {}",
            if summary.interrupted {
                "stopped"
            } else {
                "finished"
            },
            args.actors,
            summary.run_dir.display(),
            summary.run_dir.join("logs").display()
        );
        return Ok(());
    }
    let bar = std::io::stderr().is_terminal().then(|| {
        let bar = ProgressBar::new(config.train.iterations);
        if let Ok(style) = ProgressStyle::with_template(
            "{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {msg}",
        ) {
            bar.set_style(style);
        }
        bar
    });
    let mut reporter = Reporter {
        bar,
        total: config.train.iterations,
    };
    let summary = train(&config, args.resume, &stop, &mut reporter)?;
    if !summary.interrupted {
        choose_policy(&config, &summary.run_dir)?;
    }
    println!(
        "{} after {} iterations: {} episodes this run, {} grasps; run directory {}, checkpoint {}",
        if summary.interrupted {
            "stopped"
        } else {
            "finished"
        },
        summary.iterations,
        summary.episodes,
        summary.successes,
        summary.run_dir.display(),
        summary.checkpoint.display()
    );
    Ok(())
}
