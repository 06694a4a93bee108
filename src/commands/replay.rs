//! `fa-ddqn replay serve` and `fa-ddqn replay inspect`.

use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_replay::bench::{BenchSettings, Placement};
use fa_ddqn_replay::{
    CheckpointError, Checkpointer, ReplayServer, ReplayStore, UnixSocket, client_token, dial,
};
use fa_ddqn_runtime::Credentials;
use pb::replay_client::ReplayClient;
use tracing::{info, warn};

use super::tls::{TlsArgs, TokenArgs};
use crate::ConfigArgs;

/// `fa-ddqn replay …`.
#[derive(Debug, clap::Subcommand)]
pub enum ReplayCommand {
    /// Run the prioritized replay server.
    Serve(ServeArgs),
    /// Print a running server's tables, top items, priority histogram or one item.
    Inspect(InspectArgs),
    /// Measure sum-tree, gRPC (client in this process and in another), iceoryx2 and memcpy
    /// throughput side by side (use --release).
    Bench(BenchArgs),
}

/// Flags of `fa-ddqn replay bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Transitions per insert measurement.
    #[arg(long, default_value_t = BenchSettings::default().transitions)]
    transitions: usize,
    /// Heightmap side of the transitions.
    #[arg(long, default_value_t = BenchSettings::default().side)]
    side: u32,
    /// Sum-tree sample+update operations.
    #[arg(long, default_value_t = BenchSettings::default().tree_ops)]
    tree_ops: usize,
    /// Priority updates per gRPC measurement (one for each keys-per-call size).
    #[arg(long, default_value_t = BenchSettings::default().priority_updates)]
    priority_updates: usize,
    /// Measure gRPC with the client in the server's process only (by default also against
    /// a server in a child process, as the training roles are placed).
    #[arg(long)]
    in_process_only: bool,
    /// Items per sampled batch.
    #[arg(long, default_value_t = BenchSettings::default().batch)]
    batch: u32,
    /// Instead of the throughput figures: unary `Sample` latency (p50, p90, p99, max, mean)
    /// against table size, from 100 items to `--latency-budget`'s worth by powers of ten.
    #[arg(long)]
    latency: bool,
    /// The latency figures' byte budget: their table grows to as many transitions as it
    /// holds (default: a table's default `max_bytes`, 4 GiB).
    #[arg(
        long,
        default_value_t = fa_ddqn_replay::TableConfig::default().max_bytes,
        value_parser = clap::value_parser!(u64).range(1..)
    )]
    latency_budget: u64,
    /// Timed `Sample` calls per table size of the latency figures.
    #[arg(long, default_value_t = 200)]
    latency_calls: usize,
    /// Internal: serve the benchmark's table, print its address, and stop when stdin
    /// closes (the child process of the separate-process figures).
    #[arg(long, hide = true)]
    serve_table: bool,
    /// Internal: the benchmark table's server also listens on this Unix socket.
    #[arg(long, hide = true, requires = "serve_table")]
    serve_unix_socket: Option<PathBuf>,
}

impl ReplayCommand {
    /// Whether this command runs the learner's tensor code: `replay bench`'s client, whose
    /// learner rows are the learner's sampling path; not a server (`serve`, and the
    /// benchmark's separate-process table), which hands back what evictions free.
    pub fn runs_tensors(&self) -> bool {
        matches!(self, Self::Bench(args) if !args.serve_table)
    }
}

impl BenchArgs {
    fn settings(&self) -> BenchSettings {
        BenchSettings {
            transitions: self.transitions,
            tree_ops: self.tree_ops,
            side: self.side,
            batch: self.batch,
            priority_updates: self.priority_updates,
            latency_budget: self.latency.then_some(self.latency_budget),
        }
    }
}

/// Flags of `fa-ddqn replay serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Address to listen on (port 0 picks a free port; the bound address is printed).
    #[arg(long, default_value = "127.0.0.1:50051", env = "FA_DDQN_REPLAY_LISTEN")]
    listen: SocketAddr,
    /// Where checkpoints are written (periodically, on request and at shutdown).
    #[arg(long, env = "FA_DDQN_REPLAY_CHECKPOINT_DIR")]
    checkpoint_dir: Option<PathBuf>,
    /// Restore from this checkpoint, or from the newest good one under this directory.
    #[arg(long, conflicts_with = "resume_if_present")]
    restore: Option<PathBuf>,
    /// Restore from the newest good checkpoint under --checkpoint-dir if there is one, else
    /// start empty (for a container that restarts in place).
    #[arg(long, requires = "checkpoint_dir", env = "FA_DDQN_RESUME_IF_PRESENT")]
    resume_if_present: bool,
    /// Seconds between periodic checkpoints (overrides the config; 0: off).
    #[arg(long)]
    checkpoint_interval_s: Option<u64>,
    /// Largest gRPC message in bytes (overrides the config).
    #[arg(long)]
    max_message_bytes: Option<usize>,
    /// Also receive transitions from same-host actors over iceoryx2 shared memory.
    #[arg(long, env = "FA_DDQN_REPLAY_SHM")]
    shm: bool,
    /// Serve Prometheus metrics at `http://ADDR/metrics`.
    #[arg(long, env = "FA_DDQN_REPLAY_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
    /// Also listen on this Unix socket, for a learner and actors on this host
    /// (`distributed.replay = "unix:PATH"`): the same service and tokens, plaintext, much
    /// less per byte than loopback TCP. The file is removed when the server stops.
    #[arg(long, env = "FA_DDQN_REPLAY_UNIX_SOCKET")]
    unix_socket: Option<PathBuf>,
    #[command(flatten)]
    tokens: TokenArgs,
    #[command(flatten)]
    tls: TlsArgs,
}

/// Flags of `fa-ddqn replay inspect`.
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// The server, e.g. `127.0.0.1:50051`, `http://replay:50051` or `unix:/run/replay.sock`.
    addr: String,
    /// The table (default: the server's first table).
    #[arg(long, default_value = "")]
    table: String,
    /// File with the server's token, when it requires one (`FA_DDQN_READ_TOKEN`, then
    /// `FA_DDQN_TOKEN` in the environment take precedence).
    #[arg(long)]
    token_file: Option<PathBuf>,
    #[command(flatten)]
    tls: TlsArgs,
    #[command(subcommand)]
    what: Option<InspectWhat>,
}

/// What to inspect.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum InspectWhat {
    /// Sizes, counters and rate-limiter state of every table (the default).
    Info,
    /// The K items of highest priority.
    Top {
        /// How many.
        #[arg(default_value_t = 10)]
        k: u32,
    },
    /// The oldest items, in insertion order.
    Oldest {
        /// How many.
        #[arg(default_value_t = 10)]
        k: u32,
    },
    /// A histogram of priorities.
    Histogram {
        /// Number of bins.
        #[arg(default_value_t = 10)]
        bins: u32,
    },
    /// One item: bookkeeping and transition summary.
    Item {
        /// The item's key.
        key: u64,
    },
}

/// Runs `fa-ddqn replay …`.
pub fn run(command: ReplayCommand) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    match command {
        ReplayCommand::Serve(args) => runtime.block_on(serve(args)),
        ReplayCommand::Inspect(args) => runtime.block_on(inspect(args)),
        ReplayCommand::Bench(args) if args.serve_table => runtime.block_on(serve_bench_table(
            &args.settings(),
            args.serve_unix_socket.as_deref(),
        )),
        ReplayCommand::Bench(args) if args.latency => {
            let settings = args.settings();
            let report = if args.in_process_only {
                runtime.block_on(fa_ddqn_replay::bench::with_server_in_process(
                    &settings,
                    |addr| {
                        fa_ddqn_replay::bench::sample_latency(
                            &settings,
                            addr,
                            Placement::InProcess,
                            args.latency_calls,
                        )
                    },
                ))?
            } else {
                let child = BenchServerProcess::start(&args)?;
                let report = runtime.block_on(fa_ddqn_replay::bench::sample_latency(
                    &settings,
                    child.addr,
                    Placement::SeparateProcess,
                    args.latency_calls,
                ));
                child.stop()?;
                report?
            };
            print!("{report}");
            Ok(())
        }
        ReplayCommand::Bench(args) => {
            let settings = args.settings();
            let child = if args.in_process_only {
                None
            } else {
                Some(BenchServerProcess::start(&args)?)
            };
            // The separate-process server over TCP, then over its Unix socket.
            let separate: Vec<(String, Placement)> = child
                .as_ref()
                .map(|c| {
                    vec![
                        (format!("http://{}", c.addr), Placement::SeparateProcess),
                        (c.unix_url(), Placement::SeparateProcessUnix),
                    ]
                })
                .unwrap_or_default();
            let mut report = runtime.block_on(fa_ddqn_replay::bench::run(&settings, &separate))?;
            if let Some(child) = child {
                // The learner's own path against the same separate-process server, after
                // the gRPC figures; printed beside them, before the shared-memory rows.
                let mut learner = Vec::new();
                for (url, placement) in &separate {
                    learner.extend(
                        fa_ddqn_runtime::bench::learner_sampling(
                            runtime.handle().clone(),
                            url,
                            *placement,
                            &settings,
                        )
                        .with_context(|| {
                            format!("measuring the learner's sampling path ({placement})")
                        })?,
                    );
                }
                let at = report
                    .figures
                    .iter()
                    .position(|f| f.name.starts_with("iceoryx2"))
                    .unwrap_or(report.figures.len());
                report.figures.splice(at..at, learner);
                child.stop()?;
            }
            print!("{report}");
            Ok(())
        }
    }
}

/// The child of `replay bench`'s separate-process figures: serves the benchmark's table on
/// a free loopback port, prints `bench replay server listening on ADDR`, and stops when its
/// stdin closes (so it goes with its parent, however that ends).
async fn serve_bench_table(settings: &BenchSettings, unix_socket: Option<&Path>) -> Result<()> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .context("cannot listen on 127.0.0.1")?;
    let addr = listener.local_addr().context("no local address")?;
    // Bound before the line below, which tells the parent that both are.
    let unix = unix_socket.map(UnixSocket::bind).transpose()?;
    println!("{BENCH_SERVER_LINE}{addr}");
    let stdin_closed = async {
        let _ = tokio::task::spawn_blocking(|| {
            std::io::copy(&mut std::io::stdin(), &mut std::io::sink())
        })
        .await;
    };
    fa_ddqn_replay::bench::serve_bench_table(settings, listener, unix, stdin_closed)
        .await
        .context("the benchmark's replay server failed")
}

const BENCH_SERVER_LINE: &str = "bench replay server listening on ";

/// The benchmark server's Unix socket, in [`BenchServerProcess`]'s directory.
const BENCH_SOCKET: &str = "replay.sock";

/// `fa-ddqn replay bench --serve-table` as a child process, listening on a loopback port
/// and on a Unix socket in a directory of its own.
struct BenchServerProcess {
    child: std::process::Child,
    addr: SocketAddr,
    /// Holds the socket's directory (removed with it).
    socket_dir: tempfile::TempDir,
}

impl BenchServerProcess {
    fn start(args: &BenchArgs) -> Result<Self> {
        use std::io::BufRead as _;
        use std::process::{Command, Stdio};
        let exe = std::env::current_exe().context("cannot find this executable")?;
        let socket_dir = tempfile::Builder::new()
            .prefix("fa-ddqn-bench-")
            .tempdir()
            .context("cannot make a directory for the benchmark's Unix socket")?;
        let mut child = Command::new(&exe)
            .args(["replay", "bench", "--serve-table", "--side"])
            .arg(args.side.to_string())
            .arg("--serve-unix-socket")
            .arg(socket_dir.path().join(BENCH_SOCKET))
            .args(if args.latency {
                vec![
                    "--latency".to_owned(),
                    "--latency-budget".to_owned(),
                    args.latency_budget.to_string(),
                ]
            } else {
                Vec::new()
            })
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| {
                format!(
                    "cannot start `{} replay bench --serve-table`",
                    exe.display()
                )
            })?;
        let stdout = child.stdout.take().context("the child's stdout")?;
        let mut line = String::new();
        let read = std::io::BufReader::new(stdout).read_line(&mut line);
        let addr = read.ok().and_then(|_| {
            line.trim()
                .strip_prefix(BENCH_SERVER_LINE)
                .and_then(|a| a.parse::<SocketAddr>().ok())
        });
        match addr {
            Some(addr) => Ok(Self {
                child,
                addr,
                socket_dir,
            }),
            None => {
                let _ = child.kill();
                let status = child.wait();
                bail!(
                    "the benchmark's server process did not announce its address (it printed \
                     {:?}; exit: {status:?})",
                    line.trim()
                )
            }
        }
    }

    /// The child's Unix socket as a client dials it.
    fn unix_url(&self) -> String {
        fa_ddqn_replay::unix_address(&self.socket_dir.path().join(BENCH_SOCKET))
    }

    /// Closes the child's stdin and waits for it to exit.
    fn stop(mut self) -> Result<()> {
        drop(self.child.stdin.take());
        let status = self
            .child
            .wait()
            .context("waiting for the benchmark's server")?;
        if !status.success() {
            bail!("the benchmark's server process exited with {status}");
        }
        Ok(())
    }
}

async fn serve(args: ServeArgs) -> Result<()> {
    let config = args.config.load_with(|config| {
        if let Some(s) = args.checkpoint_interval_s {
            config.replay.checkpoint_interval_s = s;
        }
        if let Some(b) = args.max_message_bytes {
            config.replay.max_message_bytes = b;
        }
        config.replay.shm_ingest |= args.shm;
        args.tokens.apply(&mut config.auth);
        args.tls.apply(&mut config.tls);
    })?;
    let Credentials { tokens, tls } = Credentials::of(&config)?;
    let store = Arc::new(ReplayStore::new(&config.replay_config())?);
    restore_on_start(&store, &args)?;
    let checkpointer = args
        .checkpoint_dir
        .as_ref()
        .map(|dir| Checkpointer::new(dir, config.replay.keep_checkpoints));
    if let Some(dir) = &args.checkpoint_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create `{}`", dir.display()))?;
        config.write_resolved(&dir.join("replay-config.toml"))?;
    }
    let (stop_metrics, metrics_stopped) = tokio::sync::oneshot::channel::<()>();
    let metrics = match args.metrics_listen {
        Some(addr) => {
            let listener = tokio::net::TcpListener::bind(addr)
                .await
                .with_context(|| format!("cannot listen for metrics on {addr}"))?;
            let addr = listener.local_addr().context("no local address")?;
            println!("replay metrics on http://{addr}/metrics");
            let mut registry = fa_ddqn_replay::metrics::registry(Arc::clone(&store));
            if let Some(c) = &checkpointer {
                c.stats().register(&mut registry);
            }
            Some(tokio::spawn(fa_ddqn_replay::metrics::serve(
                listener,
                Arc::new(registry),
                async {
                    let _ = metrics_stopped.await;
                },
            )))
        }
        None => None,
    };
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    let addr = listener.local_addr().context("no local address")?;
    let unix = args
        .unix_socket
        .as_deref()
        .map(UnixSocket::bind)
        .transpose()?;
    if let Some(socket) = &unix {
        println!(
            "replay server also listening on {}",
            fa_ddqn_replay::unix_address(socket.path())
        );
    }
    let shutdown = shutdown_signal()?;
    // One machine-readable line, printed last, for scripts and tests that start the server
    // on port 0: once it appears, every listener is bound and signals are handled.
    println!("replay server listening on {addr}");
    let handle = ReplayServer {
        store,
        config: config.replay_config(),
        checkpointer,
        tokens,
        tls,
    };
    let served = handle.serve_also_on(listener, unix, shutdown).await;
    let _ = stop_metrics.send(());
    if let Some(task) = metrics {
        let _ = task.await;
    }
    served?;
    Ok(())
}

/// Restores `store` as `--restore` or `--resume-if-present` ask (nothing without them).
fn restore_on_start(store: &ReplayStore, args: &ServeArgs) -> Result<()> {
    let restore_from = match (&args.restore, args.resume_if_present) {
        (Some(path), _) => Some((path, false)),
        (None, true) => args.checkpoint_dir.as_ref().map(|dir| (dir, true)),
        (None, false) => None,
    };
    if let Some((path, if_present)) = restore_from {
        match Checkpointer::restore(store, path) {
            Ok(report) => {
                for refused in &report.refused {
                    warn!(error = %refused, "refused a checkpoint");
                }
                info!(path = %report.path.display(), items = report.items, "restored");
            }
            Err(CheckpointError::NotFound(_)) if if_present => {
                info!(dir = %path.display(), "no checkpoint yet: starting empty");
            }
            Err(e) => {
                return Err(e).with_context(|| format!("cannot restore from `{}`", path.display()));
            }
        }
    }
    Ok(())
}

/// Registers for SIGINT and SIGTERM now (so that a signal arriving while the server starts
/// is not lost) and returns a future that completes on either.
pub(crate) fn shutdown_signal() -> Result<impl Future<Output = ()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut interrupt = signal(SignalKind::interrupt()).context("cannot listen for SIGINT")?;
    let mut terminate = signal(SignalKind::terminate()).context("cannot listen for SIGTERM")?;
    Ok(async move {
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = terminate.recv() => {}
        }
    })
}

/// A server's refusal as a readable error: the status code and the server's message.
fn refused(status: tonic::Status) -> anyhow::Error {
    anyhow::anyhow!(
        "the replay server answered {:?}: {}",
        status.code(),
        status.message()
    )
}

async fn inspect(args: InspectArgs) -> Result<()> {
    let url = super::health::url_of(&args.addr);
    let token = client_token(true, args.token_file.as_deref()).context("invalid token")?;
    let tls = args.tls.client()?;
    let channel = dial(&url, tls.as_ref())
        .with_context(|| format!("bad replay server address `{url}`"))?
        .connect()
        .await
        .with_context(|| format!("cannot connect to the replay server at {url}"))?;
    let mut client =
        ReplayClient::with_interceptor(channel, token).max_decoding_message_size(256 << 20);
    let table = args.table.clone();
    match args.what.unwrap_or(InspectWhat::Info) {
        InspectWhat::Info => {
            let info = client
                .info(pb::InfoRequest { table })
                .await
                .map_err(refused)?
                .into_inner();
            print_info(&info);
        }
        what @ (InspectWhat::Top { k } | InspectWhat::Oldest { k }) => {
            let order = match what {
                InspectWhat::Top { .. } => pb::list_items_request::Order::Priority,
                _ => pb::list_items_request::Order::Insertion,
            };
            let request = pb::ListItemsRequest {
                table,
                order: order as i32,
                limit: k,
            };
            let items = client
                .list_items(request)
                .await
                .map_err(refused)?
                .into_inner();
            print_items(&items.items);
        }
        InspectWhat::Histogram { bins } => {
            let h = client
                .priority_histogram(pb::PriorityHistogramRequest { table, bins })
                .await
                .map_err(refused)?
                .into_inner();
            let widest = h.bins.iter().map(|b| b.count).max().unwrap_or(0).max(1);
            println!("{:>12} {:>12} {:>8}", "from", "to", "items");
            for b in &h.bins {
                let bar = "#".repeat((b.count * 40).div_ceil(widest) as usize);
                println!("{:>12.4} {:>12.4} {:>8}  {bar}", b.lower, b.upper, b.count);
            }
        }
        InspectWhat::Item { key } => {
            let item = client
                .get_item(pb::GetItemRequest { table, key })
                .await
                .map_err(refused)?
                .into_inner();
            if let Some(info) = &item.info {
                print_items(std::slice::from_ref(info));
            }
            let Some(t) = item.transition else {
                bail!("the server sent no transition")
            };
            let a = t.action.unwrap_or_default();
            let shape = t.state.as_ref().map_or((0, 0), |s| (s.height, s.width));
            println!(
                "actor {:?} episode {} step {}: action (row {}, col {}, rotation {}), reward {}, terminal {}, {}x{} observations",
                t.actor,
                t.episode,
                t.step,
                a.row,
                a.col,
                a.rotation,
                t.reward,
                t.terminal,
                shape.0,
                shape.1
            );
        }
    }
    Ok(())
}

fn print_info(info: &pb::InfoResponse) {
    for t in &info.tables {
        println!("table {}", t.name);
        println!(
            "  size            {} / {} items, {} / {} bytes",
            t.size, t.capacity, t.bytes, t.max_bytes
        );
        println!("  inserts         {}", t.inserts);
        println!("  samples         {}", t.samples);
        println!("  evictions       {}", t.evictions);
        println!(
            "  priorities      total^alpha {:.6}, max {:.6}, alpha {}, beta {}",
            t.priority_total, t.max_priority, t.alpha, t.beta
        );
        if let Some(r) = &t.rate_limiter {
            println!(
                "  rate limiter    samples/insert {}, min size {}, diff {:.1} in [{}, {}]",
                r.samples_per_insert, r.min_size_to_sample, r.diff, r.min_diff, r.max_diff
            );
            println!(
                "  blocked now     {} inserts, {} samples; waited {:.3} s inserting, {:.3} s sampling; timeouts {} / {}",
                r.blocked_inserts,
                r.blocked_samples,
                r.insert_wait_seconds,
                r.sample_wait_seconds,
                r.insert_timeouts,
                r.sample_timeouts
            );
        }
    }
}

fn print_items(items: &[pb::ItemInfo]) {
    println!(
        "{:>10} {:>14} {:>8} {:>16} {:>10}",
        "key", "priority", "sampled", "inserted (ms)", "bytes"
    );
    for i in items {
        println!(
            "{:>10} {:>14.6} {:>8} {:>16} {:>10}",
            i.key, i.priority, i.times_sampled, i.inserted_at_ms, i.bytes
        );
    }
}
