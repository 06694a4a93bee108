//! `fa-ddqn learner` and `fa-ddqn actor`: the distributed roles, one process each.

use std::net::SocketAddr;

use anyhow::Result;
use fa_ddqn_runtime::{ActorSettings, run_actor};
use fa_ddqn_runtime::{LearnerSettings, Resume, run_learner};
use fa_ddqn_training::config::Transport;
use fa_ddqn_training::train::stop_on_signal;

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
    /// Continue from the run directory's newest learner checkpoint (fail if it has none).
    #[arg(long, conflicts_with = "resume_if_present")]
    resume: bool,
    /// Continue from the newest learner checkpoint if the run directory has one, else start
    /// fresh (for a container that restarts in place).
    #[arg(long, env = "FA_DDQN_RESUME_IF_PRESENT")]
    resume_if_present: bool,
    /// Serve Prometheus metrics at `http://ADDR/metrics`.
    #[arg(long, env = "FA_DDQN_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
}

/// Flags of `fa-ddqn actor`.
#[derive(Debug, clap::Args)]
pub struct ActorArgs {
    #[command(flatten)]
    run: RunArgs,
    /// The actor's index (names it and offsets its seed), or `auto`: a number derived from
    /// the host name, distinct for each container of a scaled compose service or replica.
    #[arg(long, default_value = "0", value_parser = parse_actor_id, env = "FA_DDQN_ACTOR_ID")]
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
    #[arg(long, env = "FA_DDQN_TRANSPORT")]
    transport: Option<Transport>,
    /// Serve Prometheus metrics at `http://ADDR/metrics`.
    #[arg(long, env = "FA_DDQN_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
}

/// An actor id: a number, or `auto` for one derived from the host name.
fn parse_actor_id(text: &str) -> Result<u32, String> {
    if text == "auto" {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .or_else(|| std::env::var("HOSTNAME").ok())
            .map(|h| h.trim().to_string())
            .filter(|h| !h.is_empty())
            .ok_or("--id auto: cannot read the host name; give a number")?;
        return Ok(actor_id_of_host(&host));
    }
    text.parse()
        .map_err(|_| format!("`{text}` is neither a non-negative number nor `auto`"))
}

/// A stable id in 0..1 000 000 from a host name (FNV-1a): short enough for names and labels,
/// wide enough that a few hundred actors rarely collide.
fn actor_id_of_host(host: &str) -> u32 {
    let hash = host.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    (hash % 1_000_000) as u32
}

/// Runs `fa-ddqn learner`.
pub fn learner(args: &LearnerArgs) -> Result<()> {
    let config = args.run.load_with(|config| {
        if let Some(replay) = &args.replay {
            config.distributed.replay = replay.clone();
        }
        if let Some(listen) = args.listen {
            config.distributed.learner_listen = listen;
        }
    })?;
    let stop = stop_on_signal()?;
    let settings = LearnerSettings {
        resume: match (args.resume, args.resume_if_present) {
            (true, _) => Resume::Required,
            (false, true) => Resume::IfPresent,
            (false, false) => Resume::Fresh,
        },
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
    let config = args.run.load_with(|config| {
        if let Some(replay) = &args.replay {
            config.distributed.replay = replay.clone();
        }
        if let Some(learner) = &args.learner {
            config.distributed.learner = learner.clone();
        }
        if let Some(transport) = args.transport {
            config.distributed.transport = transport;
        }
    })?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actor_ids_are_numbers_or_derived_from_the_host_name() {
        assert_eq!(parse_actor_id("7"), Ok(7));
        assert!(parse_actor_id("-1").unwrap_err().contains("`-1`"));
        let auto = parse_actor_id("auto").unwrap();
        assert!(auto < 1_000_000);
        assert_eq!(parse_actor_id("auto").unwrap(), auto, "stable on one host");
        assert_ne!(
            actor_id_of_host("3f2a9c1b7d0e"),
            actor_id_of_host("8c41d2e9a6b5")
        );
    }
}
