//! `fa-ddqn health`: asks a server's gRPC health service (`grpc.health.v1`) whether it
//! serves. It is the probe of the container healthchecks and Kubernetes manifests in
//! `deploy/`: the images hold no shell and no `grpc_health_probe`, only `fa-ddqn`.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use fa_ddqn_replay::{UNIX_SCHEME, dial};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// Flags of `fa-ddqn health`.
#[derive(Debug, clap::Args)]
pub struct HealthArgs {
    /// The server, e.g. `127.0.0.1:50051`, `http://replay:50051` or `unix:/run/replay.sock`.
    address: String,
    /// The service to ask about, e.g. `fa_ddqn.replay.v1.Replay` (default: the server).
    #[arg(long, default_value = "")]
    service: String,
    /// Give up after this many milliseconds.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    #[command(flatten)]
    tls: super::tls::TlsArgs,
}

/// Adds `http://` to a bare `host:port` (a URL or a `unix:` address stays as it is).
pub fn url_of(address: &str) -> String {
    if address.contains("://") || address.starts_with(UNIX_SCHEME) {
        address.to_string()
    } else {
        format!("http://{address}")
    }
}

/// Runs the command: succeeds (exit 0) only when the server answers `SERVING`.
pub fn run(args: &HealthArgs) -> Result<()> {
    let url = url_of(&args.address);
    let timeout = Duration::from_millis(args.timeout_ms);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let tls = args.tls.client()?;
    let server = dial(&url, tls.as_ref())
        .with_context(|| format!("bad server address `{}`", args.address))?;
    // The address as dialled: `https://` with TLS.
    let url = server.address();
    let status = runtime.block_on(async {
        let channel = server
            .connect_timeout(timeout)
            .timeout(timeout)
            .connect()
            .await
            .with_context(|| format!("cannot connect to {url}"))?;
        let answer = HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: args.service.clone(),
            })
            .await
            .with_context(|| format!("{url} did not answer the health check"))?;
        anyhow::Ok(answer.into_inner().status())
    })?;
    let what = if args.service.is_empty() {
        url.clone()
    } else {
        format!("{url} ({})", args.service)
    };
    match status {
        ServingStatus::Serving => {
            println!("{what}: SERVING");
            Ok(())
        }
        other => bail!("{what} is {}", other.as_str_name()),
    }
}
