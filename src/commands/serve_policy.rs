//! `fa-ddqn serve-policy`: a checkpoint's policy as the gRPC `Policy` service (README, "On a
//! robot").

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use fa_ddqn::evaluation::config_file_of_checkpoint;
use fa_ddqn::policy_service::{PolicyEngine, PolicyService, ServeSettings, serve};
use fa_ddqn_runtime::Credentials;
use fa_ddqn_training::systems::System;

use super::replay::shutdown_signal;
use super::tls::{TlsArgs, TokenArgs};
use crate::ConfigArgs;

/// Flags of `fa-ddqn serve-policy`.
#[derive(Debug, clap::Args)]
pub struct ServePolicyArgs {
    /// The run config the policy was trained with (default: the checkpoint's run's
    /// `config.toml`).
    #[command(flatten)]
    config: ConfigArgs,
    /// The policy: a checkpoint directory, a run's `policy/` or a `policy.safetensors`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The system the checkpoint belongs to (default: the run config's `train.system`).
    #[arg(long)]
    system: Option<System>,
    /// Where to listen (port 0: any free port; the address is printed).
    #[arg(long, default_value = "127.0.0.1:50053", env = "FA_DDQN_POLICY_LISTEN")]
    listen: SocketAddr,
    /// Sessions open at once.
    #[arg(long, default_value_t = ServeSettings::default().max_sessions)]
    max_sessions: usize,
    /// Seconds after which a session that was not stepped is closed.
    #[arg(long, default_value_t = ServeSettings::default().idle_timeout.as_secs())]
    idle_timeout_s: u64,
    /// Alternatives one step may ask for.
    #[arg(long, default_value_t = ServeSettings::default().max_alternatives)]
    max_alternatives: u32,
    /// Largest request or reply in bytes.
    #[arg(long, default_value_t = ServeSettings::default().max_message_bytes)]
    max_message_bytes: usize,
    #[command(flatten)]
    tokens: TokenArgs,
    #[command(flatten)]
    tls: TlsArgs,
}

/// Runs the command.
pub fn run(args: &ServePolicyArgs) -> Result<()> {
    let mut config = args
        .config
        .load_or(config_file_of_checkpoint(&args.checkpoint).as_deref())?;
    args.tokens.apply(&mut config.auth);
    args.tls.apply(&mut config.tls);
    anyhow::ensure!(args.max_sessions > 0, "--max-sessions must be at least 1");
    anyhow::ensure!(
        args.idle_timeout_s > 0,
        "--idle-timeout-s must be at least 1"
    );
    let system = args.system.unwrap_or(config.train.system);
    let Credentials { tokens, tls } = Credentials::of(&config)?;
    let engine = PolicyEngine::load(config, system, &args.checkpoint)
        .with_context(|| format!("cannot serve `{}`", args.checkpoint.display()))?;
    let settings = ServeSettings {
        max_sessions: args.max_sessions,
        idle_timeout: Duration::from_secs(args.idle_timeout_s),
        max_alternatives: args.max_alternatives,
        max_message_bytes: args.max_message_bytes,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        let addr = listener.local_addr().context("no local address")?;
        let shutdown = shutdown_signal()?;
        // One machine-readable line, printed last, for scripts and tests on port 0.
        println!("policy service listening on {addr}");
        serve(
            PolicyService::new(engine, settings, tokens),
            listener,
            tls.as_ref(),
            shutdown,
        )
        .await
        .context("the policy service failed")
    })
}
