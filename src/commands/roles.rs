//! `fa-ddqn learner` and `fa-ddqn actor`: the distributed roles, one process each.

use std::net::SocketAddr;

use anyhow::Result;
use fa_ddqn::config::RunConfig;
use fa_ddqn::distributed::actor::{ActorSettings, run_actor};
use fa_ddqn::distributed::config::Transport;
use fa_ddqn::distributed::learner::{LearnerSettings, run_learner};
use fa_ddqn::train::stop_on_signal;

use super::train::RunArgs;

/// Flags of `fa-ddqn learner`.
#[derive(Debug, clap::Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    run: RunArgs,
    /// The replay server's URL (overrides `distributed.replay`).
    #[arg(long, env = "FA_DDQN_REPLAY")]
    replay: Option<String>,
    /// Where to serve the weight service (overrides `distributed.learner_listen`).
    #[arg(long, env = "FA_DDQN_LEARNER_LISTEN")]
    listen: Option<SocketAddr>,
    /// Continue from the run directory's newest learner checkpoint.
    #[arg(long)]
    resume: bool,
    /// Serve Prometheus metrics at `http://ADDR/metrics`.
    #[arg(long, env = "FA_DDQN_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
}

/// Flags of `fa-ddqn actor`.
#[derive(Debug, clap::Args)]
pub struct ActorArgs {
    #[command(flatten)]
    run: RunArgs,
    /// The actor's index (names it and offsets its seed).
    #[arg(long, default_value_t = 0, env = "FA_DDQN_ACTOR_ID")]
    id: u32,
    /// Stop after this many steps (default: when the cluster has done `train.iterations`).
    #[arg(long)]
    steps: Option<u64>,
    /// The replay server's URL (overrides `distributed.replay`).
    #[arg(long, env = "FA_DDQN_REPLAY")]
    replay: Option<String>,
    /// The learner's weight service URL (overrides `distributed.learner`).
    #[arg(long, env = "FA_DDQN_LEARNER")]
    learner: Option<String>,
    /// How to push transitions (overrides `distributed.transport`).
    #[arg(long)]
    transport: Option<Transport>,
    /// Serve Prometheus metrics at `http://ADDR/metrics`.
    #[arg(long, env = "FA_DDQN_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
}

/// Re-checks `config` after flags changed it.
fn checked(config: RunConfig) -> Result<RunConfig> {
    config.distributed.validate()?;
    Ok(config)
}

/// Runs `fa-ddqn learner`.
pub fn learner(args: &LearnerArgs) -> Result<()> {
    let mut config = args.run.load()?;
    if let Some(replay) = &args.replay {
        config.distributed.replay = replay.clone();
    }
    if let Some(listen) = args.listen {
        config.distributed.learner_listen = listen;
    }
    let config = checked(config)?;
    let stop = stop_on_signal()?;
    let settings = LearnerSettings {
        resume: args.resume,
        metrics_listen: args.metrics_listen,
    };
    let summary = run_learner(&config, &settings, &stop)?;
    println!(
        "learner {} after {} updates, weight version {}; checkpoint {}",
        if summary.interrupted {
            "stopped"
        } else {
            "finished"
        },
        summary.updates,
        summary.weight_version,
        summary.checkpoint.display()
    );
    Ok(())
}

/// Runs `fa-ddqn actor`.
pub fn actor(args: &ActorArgs) -> Result<()> {
    let mut config = args.run.load()?;
    if let Some(replay) = &args.replay {
        config.distributed.replay = replay.clone();
    }
    if let Some(learner) = &args.learner {
        config.distributed.learner = learner.clone();
    }
    if let Some(transport) = args.transport {
        config.distributed.transport = transport;
    }
    let config = checked(config)?;
    let stop = stop_on_signal()?;
    let settings = ActorSettings {
        id: args.id,
        max_steps: args.steps,
        metrics_listen: args.metrics_listen,
    };
    let s = run_actor(&config, &settings, &stop)?;
    println!(
        "actor-{} {} after {} steps: {} episodes, {} grasps, weight versions {}..{}",
        args.id,
        if s.interrupted { "stopped" } else { "finished" },
        s.steps,
        s.episodes,
        s.successes,
        s.versions.0,
        s.versions.1
    );
    Ok(())
}
