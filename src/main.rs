//! `fa-ddqn`: the command-line entry point. Parses flags, loads the config, and hands over to
//! the command modules, which call the libraries.

mod allocator;
mod commands;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Parser, Subcommand};
use fa_ddqn_training::config::{RunConfig, Setting};
use tracing_subscriber::EnvFilter;

/// FA-DDQN: Fixture-Aware Double Deep Q-Network for Slide-to-Wall grasping.
#[derive(Debug, Parser)]
#[command(name = "fa-ddqn", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train a system (the main job): actor, replay and learner in one process, or as a
    /// local cluster of processes with --actors N.
    Train(commands::train::TrainArgs),
    /// The distributed learner: samples the replay server, learns, publishes weights.
    Learner(commands::roles::LearnerArgs),
    /// A distributed actor: runs episodes, pushes transitions, fetches newer weights.
    Actor(commands::roles::ActorArgs),
    /// Evaluate systems with the protocol of Table I (or on scene files).
    Eval(commands::eval::EvalArgs),
    /// Choose a run's policy among its checkpoints as `[train.selection]` says (training
    /// does it at its end): `run_dir/policy/`, `run_dir/selection.csv`.
    Select(commands::select::SelectArgs),
    /// Serve a trained policy over gRPC (`Policy`: a camera frame or heightmap in, a push
    /// in the table frame out; one session per episode).
    ServePolicy(commands::serve_policy::ServePolicyArgs),
    /// Train the Siamese target-similarity net and write its similarity matrix.
    TrainSiamese(commands::siamese::TrainSiameseArgs),
    /// Segmentation quality (mean IoU) against the simulator's ground truth.
    PerceptionReport(commands::perception::PerceptionReportArgs),
    /// Write the input channels and Q-maps of one scene as PNGs (like the paper's Fig. 6).
    Qmap(commands::qmap::QmapArgs),
    /// The supervised ceiling check: label actions by simulating them, fit the Q-network to
    /// the labels, report held-out greedy success per phase and trunk.
    Ceiling(commands::ceiling::CeilingArgs),
    /// Draw a run's learning curves (learning-curves.png) from its metrics.csv.
    Curves(commands::curves::CurvesArgs),
    /// Time a training iteration's network work for the Q-network trunks.
    Bench(commands::bench::BenchArgs),
    /// Env steps/s and learner updates/s: embedded mode vs. local clusters of 1, 2… actors.
    BenchCluster(commands::bench::BenchClusterArgs),
    /// Render a scene (before and after optional actions) as PNG images.
    Render(commands::render::RenderArgs),
    /// The prioritized replay server: serve it, or inspect a running one.
    #[command(subcommand)]
    Replay(commands::replay::ReplayCommand),
    /// Check a config file and print it with every default filled in.
    Config(ConfigArgs),
    /// Ask a server's gRPC health service whether it serves (exit 0 only if it does).
    Health(commands::health::HealthArgs),
    /// TLS certificates for the gRPC services: `tls generate --out DIR`.
    #[command(subcommand)]
    Tls(commands::tls::TlsCommand),
    /// Print the build, libtorch and accelerator information.
    Info,
}

/// Flags shared by commands that read a run config.
#[derive(Debug, Clone, clap::Args)]
struct ConfigArgs {
    /// Run config (TOML); missing sections and keys take their defaults.
    #[arg(long, short = 'c', env = "FA_DDQN_CONFIG")]
    config: Option<PathBuf>,
    /// Sets one key of the resolved config, after the file and before the command's own
    /// flags (repeatable; later wins): `--set learner.optimiser.learning_rate=5e-4`,
    /// `--set train.system=fa-dqn`. VALUE is TOML, or else a string; a table VALUE replaces
    /// the key's whole table.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<Setting>,
}

impl ConfigArgs {
    /// The config file (or the defaults) with the settings and then `overrides` (the
    /// command's own flags) applied, validated once.
    fn load_with(&self, overrides: impl FnOnce(&mut RunConfig)) -> Result<RunConfig> {
        Ok(RunConfig::load_layered(
            self.config.as_deref(),
            &self.set,
            overrides,
        )?)
    }

    /// [`load_with`](Self::load_with) without flags of the command's own.
    fn load(&self) -> Result<RunConfig> {
        self.load_with(|_| {})
    }

    /// `--config` if given, else `fallback` (the run's own resolved `config.toml`) when
    /// there is one, else the defaults; with the settings either way.
    fn load_or(&self, fallback: Option<&Path>) -> Result<RunConfig> {
        Ok(RunConfig::load_layered(
            self.config.as_deref().or(fallback),
            &self.set,
            |_| {},
        )?)
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    ignore_file_size_signal();
    let cli = Cli::parse();
    // The replay server holds its memory in item buffers and should hand back what
    // evictions free; every other command runs tensors, `replay bench`'s client too (its
    // learner rows are the learner's path, so they run with the learner's allocator).
    let runs_tensors = match &cli.command {
        Command::Replay(command) => command.runs_tensors(),
        _ => true,
    };
    if runs_tensors {
        allocator::keep_tensor_memory();
    }
    match cli.command {
        Command::Train(args) => commands::train::run(&args),
        Command::Learner(args) => commands::roles::learner(&args),
        Command::Actor(args) => commands::roles::actor(&args),
        Command::Eval(args) => commands::eval::run(&args),
        Command::Select(args) => commands::select::run(&args),
        Command::ServePolicy(args) => commands::serve_policy::run(&args),
        Command::TrainSiamese(args) => commands::siamese::run(&args),
        Command::PerceptionReport(args) => commands::perception::run(&args),
        Command::Qmap(args) => commands::qmap::run(&args),
        Command::Ceiling(args) => commands::ceiling::run(&args),
        Command::Curves(args) => commands::curves::run(&args),
        Command::Bench(args) => commands::bench::run(&args),
        Command::BenchCluster(args) => commands::bench::run_cluster(&args),
        Command::Render(args) => commands::render::run(&args),
        Command::Replay(command) => commands::replay::run(command),
        Command::Config(args) => commands::config::run(&args),
        Command::Health(args) => commands::health::run(&args),
        Command::Tls(command) => commands::tls::run(&command),
        Command::Info => commands::info::run(),
    }
}

/// A write past the process's file-size limit (`ulimit -f`) raises SIGXFSZ, whose default
/// action kills the process: a replay server would lose everything since its last
/// checkpoint. Ignored, the write fails with EFBIG instead, which the checkpoint writers
/// report and survive like a full disk.
#[allow(unsafe_code)] // nix's `signal` is unsafe for handlers; SIG_IGN runs no code
fn ignore_file_size_signal() {
    use nix::sys::signal::{SigHandler, Signal, signal};
    // SAFETY: installs the SIG_IGN disposition (no handler code runs), before any thread
    // that could race on signal dispositions is started.
    if let Err(e) = unsafe { signal(Signal::SIGXFSZ, SigHandler::SigIgn) } {
        tracing::warn!(error = %e, "cannot ignore SIGXFSZ");
    }
}
