//! Throughput figures of the replay paths, measured side by side in one run: sum-tree
//! sample+update, gRPC insert, sample (unary and streamed) and priority updates (unary and
//! streamed) on loopback, iceoryx2 insert,
//! and memcpy of the same bytes as the limit (`fa-ddqn replay bench`); and `Sample` latency
//! against table size up to a byte budget ([`sample_latency`], `replay bench --latency`). Inserts are timed
//! into a full table (each one evicts the oldest item), the state a replay server spends
//! its life in; the limit they are compared with copies into a full FIFO ring of the same
//! size.
//!
//! The gRPC figures come from one client routine, [`grpc_figures`], run against a server in
//! this process and, when one is given, against a server in another process
//! ([`serve_bench_table`] runs it there): the roles of a training are separate processes,
//! so that is the figure that counts; the in-process one is kept beside it for comparison.

use std::fmt;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_proto::shared::{
    SAMPLE_ON_DEMAND_PATH, SAMPLE_STREAM_PATH, SharedStreaming, shared_streaming,
};
use pb::replay_client::ReplayClient;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio_stream::StreamExt;

use crate::auth::Tokens;
use crate::shm::{ShmIngest, ShmPublisher, service_name};
use crate::store::{ReplayConfig, ReplayStore};
use crate::sum_tree::SumTree;
use crate::table::{Table, TableConfig};
use fa_ddqn_experience::{GridAction, Observation, Transition, TransitionShape};

use crate::transition::TransitionWire;
use crate::{ReplayServer, ServeError};

/// What to measure with.
#[derive(Debug, Clone)]
pub struct BenchSettings {
    /// Transitions per insert measurement.
    pub transitions: usize,
    /// Sum-tree operations.
    pub tree_ops: usize,
    /// Heightmap side.
    pub side: u32,
    /// Items per sample batch.
    pub batch: u32,
    /// Priority updates per measurement (each batch size of [`UPDATE_BATCHES`]).
    pub priority_updates: usize,
    /// The Sample-latency figures' byte budget ([`sample_latency`]): their table grows to
    /// as many transitions as it holds. `None`: the throughput figures' table of
    /// 256 items.
    pub latency_budget: Option<u64>,
}

impl Default for BenchSettings {
    fn default() -> Self {
        Self {
            transitions: 1000,
            tree_ops: 2_000_000,
            side: 224,
            batch: 8,
            priority_updates: 500_000,
            latency_budget: None,
        }
    }
}

/// Keys per `UpdatePriorities` call in the priority-update figures (a learner sends one
/// call per batch it learned from).
pub const UPDATE_BATCHES: [usize; 2] = [64, 256];

/// Batches the SampleStream figure lets the server sample ahead of the client.
pub const SAMPLE_IN_FLIGHT: u32 = 2;

/// The benchmark server's and its clients' message limit.
const BENCH_MAX_MESSAGE: usize = 256 << 20;

/// Where a gRPC client ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// A client task in the server's process.
    InProcess,
    /// A client in another process (as actors and learner are).
    SeparateProcess,
    /// A client in another process, through the server's Unix socket.
    SeparateProcessUnix,
}

impl fmt::Display for Placement {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::InProcess => "in-process",
            Self::SeparateProcess => "separate process",
            Self::SeparateProcessUnix => "separate process, Unix socket",
        })
    }
}

/// One measured figure.
#[derive(Debug, Clone)]
pub struct Figure {
    /// What was measured.
    pub name: String,
    /// Operations per second.
    pub ops_per_s: f64,
    /// Megabytes (10^6 bytes) per second, where bytes move.
    pub mb_per_s: Option<f64>,
}

/// All figures of one run.
#[derive(Debug, Clone)]
pub struct BenchReport {
    /// Bytes of one transition's payloads.
    pub transition_bytes: usize,
    /// The figures, the memcpy baseline last.
    pub figures: Vec<Figure>,
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let memcpy = self
            .figures
            .iter()
            .find(|x| x.name == MEMCPY_RING)
            .and_then(|x| x.mb_per_s);
        // The names' column as wide as the longest name.
        let width = self
            .figures
            .iter()
            .map(|x| x.name.chars().count())
            .max()
            .unwrap_or(0)
            .max(4);
        writeln!(f, "transition payload: {} bytes", self.transition_bytes)?;
        writeln!(
            f,
            "{:<width$} {:>14} {:>12} {:>10}",
            "path", "ops/s", "MB/s", "vs memcpy"
        )?;
        for x in &self.figures {
            let mb = x
                .mb_per_s
                .map_or_else(|| "-".to_owned(), |m| format!("{m:.0}"));
            let ratio = match (x.mb_per_s, memcpy) {
                (Some(m), Some(c)) if x.name != MEMCPY_RING => format!("{:.1} %", 100.0 * m / c),
                _ => "-".to_owned(),
            };
            writeln!(
                f,
                "{:<width$} {:>14.0} {:>12} {:>10}",
                x.name, x.ops_per_s, mb, ratio
            )?;
        }
        Ok(())
    }
}

/// The baseline the other byte rates are compared with.
const MEMCPY_RING: &str = "memcpy into a full FIFO ring";
const MEMCPY_REUSED: &str = "memcpy into one reused buffer";

fn transition(side: u32, seed: u32) -> Transition {
    let n = (side * side) as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(u64::from(seed));
    let rgb: Vec<u8> = (0..3 * n).map(|_| rng.random()).collect();
    let depth: Vec<f32> = (0..n).map(|_| rng.random::<f32>() * 0.1).collect();
    let s: Vec<f32> = (0..n).map(|_| rng.random()).collect();
    let g: Vec<bool> = (0..n).map(|_| rng.random()).collect();
    let observation = Observation::encode(side, side, &rgb, &depth, &s, &s, &g)
        .unwrap_or_else(|_| unreachable!());
    Transition {
        state: observation.clone(),
        action: GridAction {
            row: 1,
            col: 2,
            rotation: 3,
        },
        reward: 0.25,
        next_state: observation,
        terminal: false,
        actor: "bench".into(),
        episode: 0,
        step: u32::from(seed as u8),
    }
}

fn payload_bytes(t: &Transition) -> usize {
    t.state.payload_bytes() + t.next_state.payload_bytes()
}

/// Items the benchmark tables hold.
pub const TABLE_CAPACITY: usize = 256;
/// Inserts before the timed ones: the table fills, then every item is replaced once, so the
/// timed inserts each evict one and the allocator hands back memory that evictions freed —
/// the state a long-running replay server is in.
const WARM_UP_INSERTS: usize = 2 * TABLE_CAPACITY;

/// The shape of the benchmark table's transitions (a client must expect it to decode them).
pub fn bench_shape(settings: &BenchSettings) -> TransitionShape {
    TransitionShape {
        height: settings.side,
        width: settings.side,
        rotations: 19,
    }
}

/// Bytes of payload of one benchmark transition at `settings`' side.
pub fn bench_payload_bytes(settings: &BenchSettings) -> usize {
    payload_bytes(&transition(settings.side, 0))
}

fn table_config(name: &str, settings: &BenchSettings) -> TableConfig {
    let defaults = TableConfig::default();
    TableConfig {
        name: name.to_owned(),
        capacity: latency_capacity(settings),
        max_bytes: settings.latency_budget.unwrap_or(defaults.max_bytes),
        shape: bench_shape(settings),
        ..defaults
    }
}

/// Transitions the benchmark's table holds: as many as `settings.latency_budget` takes, as
/// the table counts a transition's bytes (at least one); without a budget, the throughput
/// figures' [`TABLE_CAPACITY`].
pub fn latency_capacity(settings: &BenchSettings) -> usize {
    match settings.latency_budget {
        Some(budget) => (budget / transition(settings.side, 0).memory_bytes()).max(1) as usize,
        None => TABLE_CAPACITY,
    }
}

/// The table sizes of the Sample-latency figures: 10², 10³, … below `capacity`, then
/// `capacity` itself.
pub fn latency_sizes(capacity: usize) -> Vec<usize> {
    let mut sizes: Vec<usize> = std::iter::successors(Some(100usize), |n| n.checked_mul(10))
        .take_while(|&n| n < capacity)
        .collect();
    sizes.push(capacity);
    sizes
}

/// `Sample` latency at one table size.
#[derive(Debug, Clone)]
pub struct LatencyRow {
    /// Items the table held (the server's count).
    pub items: u64,
    /// Bytes the table held (the server's count).
    pub bytes: u64,
    /// Calls timed.
    pub calls: usize,
    /// Median (percentiles by nearest rank).
    pub p50: Duration,
    /// 90th percentile.
    pub p90: Duration,
    /// 99th percentile.
    pub p99: Duration,
    /// The slowest call.
    pub max: Duration,
    /// Mean over the calls.
    pub mean: Duration,
}

impl LatencyRow {
    fn of(items: u64, bytes: u64, mut times: Vec<Duration>) -> Self {
        times.sort_unstable();
        let n = times.len().max(1);
        let rank = |q: f64| times.get(((q * n as f64).ceil() as usize).clamp(1, n) - 1);
        let at = |q: f64| rank(q).copied().unwrap_or_default();
        Self {
            items,
            bytes,
            calls: times.len(),
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            max: times.last().copied().unwrap_or_default(),
            mean: times.iter().sum::<Duration>() / n as u32,
        }
    }
}

/// The Sample-latency figures of one run ([`sample_latency`]).
#[derive(Debug, Clone)]
pub struct LatencyReport {
    /// Bytes of one transition's payloads.
    pub transition_bytes: usize,
    /// Items per `Sample` call.
    pub batch: u32,
    /// Where the client ran.
    pub placement: Placement,
    /// One row per table size, smallest first.
    pub rows: Vec<LatencyRow>,
}

impl fmt::Display for LatencyReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "unary Sample latency, batches of {}, transitions of {} payload bytes, client in a {} \
             (one call at a time)",
            self.batch,
            self.transition_bytes,
            match self.placement {
                Placement::InProcess => "task of the server's process",
                Placement::SeparateProcess => "separate process",
                Placement::SeparateProcessUnix => "separate process, through its Unix socket",
            }
        )?;
        writeln!(
            f,
            "{:>9} {:>10} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "items", "MB held", "calls", "p50 µs", "p90 µs", "p99 µs", "max µs", "mean µs"
        )?;
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        for r in &self.rows {
            writeln!(
                f,
                "{:>9} {:>10.0} {:>6} {:>9.0} {:>9.0} {:>9.0} {:>9.0} {:>9.0}",
                r.items,
                r.bytes as f64 / 1e6,
                r.calls,
                us(r.p50),
                us(r.p90),
                us(r.p99),
                us(r.max),
                us(r.mean)
            )?;
        }
        Ok(())
    }
}

/// `Sample` latency against table size: fills the benchmark server's table at `addr`
/// (served with `settings.latency_budget`, [`serve_bench_table`]) to each of
/// [`latency_sizes`] in turn with streamed inserts and times `calls` unary `Sample` calls
/// of `settings.batch` items at each size, one at a time as a learner without prefetch
/// makes them (after 10 untimed ones).
pub async fn sample_latency(
    settings: &BenchSettings,
    addr: std::net::SocketAddr,
    placement: Placement,
    calls: usize,
) -> Result<LatencyReport, ServeError> {
    const WARM_UP_CALLS: usize = 10;
    let t = transition(settings.side, 0);
    let mut client = bench_client(&format!("http://{addr}")).await?;
    let wire = t.to_proto();
    let mut rows = Vec::new();
    let mut inserted = 0;
    for size in latency_sizes(latency_capacity(settings)) {
        inserted += insert_stream(&mut client, insert_requests(&wire, size - inserted)).await?;
        let info = client
            .info(pb::InfoRequest::default())
            .await
            .map_err(status)?
            .into_inner();
        let table = info
            .tables
            .first()
            .ok_or_else(|| ServeError::Bench("the server reports no table".into()))?;
        let mut times = Vec::with_capacity(calls);
        for call in 0..WARM_UP_CALLS + calls {
            let request = sample_request(settings);
            let started = Instant::now();
            let items = client
                .sample(request)
                .await
                .map_err(status)?
                .into_inner()
                .items;
            let took = started.elapsed();
            if items.len() != settings.batch as usize {
                return Err(ServeError::Bench(format!(
                    "a Sample call returned {} items, not {}",
                    items.len(),
                    settings.batch
                )));
            }
            if call >= WARM_UP_CALLS {
                times.push(took);
            }
        }
        rows.push(LatencyRow::of(table.size, table.bytes, times));
    }
    Ok(LatencyReport {
        transition_bytes: payload_bytes(&t),
        batch: settings.batch,
        placement,
        rows,
    })
}

/// A figure from `ops` operations of `bytes_per_op` payload bytes each in `elapsed` (also for
/// measurements made outside this crate beside these: the learner's own sampling path).
pub fn figure(
    name: impl Into<String>,
    ops: usize,
    bytes_per_op: Option<usize>,
    elapsed: Duration,
) -> Figure {
    let secs = elapsed.as_secs_f64().max(1e-9);
    Figure {
        name: name.into(),
        ops_per_s: ops as f64 / secs,
        mb_per_s: bytes_per_op.map(|b| (b * ops) as f64 / secs / 1e6),
    }
}

fn bench_sum_tree(ops: usize) -> Figure {
    let capacity = 100_000;
    let mut tree = SumTree::new(capacity);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for i in 0..capacity {
        tree.set(i, rng.random::<f64>() + 0.01);
    }
    let started = Instant::now();
    for _ in 0..ops {
        let mass = rng.random::<f64>() * tree.total();
        let i = tree.find(mass).unwrap_or_default();
        tree.set(i, rng.random::<f64>() + 0.01);
    }
    figure("sum tree sample + update", ops, None, started.elapsed())
}

/// Copies one transition's payloads into one new buffer, as a copying receive path must.
fn copy_transition(t: &Transition) -> Vec<u8> {
    let mut copy = Vec::with_capacity(payload_bytes(t));
    for section in t
        .state
        .sections()
        .into_iter()
        .chain(t.next_state.sections())
    {
        copy.extend_from_slice(section);
    }
    copy
}

/// Copies the payloads into a buffer that is dropped at once, so the allocator hands the
/// same, cache-warm memory back every time: the bound of copying alone.
fn bench_memcpy_reused(t: &Transition, count: usize) -> Figure {
    let started = Instant::now();
    for _ in 0..count {
        std::hint::black_box(copy_transition(t));
    }
    figure(
        MEMCPY_REUSED,
        count,
        Some(payload_bytes(t)),
        started.elapsed(),
    )
}

/// Copies the payloads into new buffers kept in a full FIFO ring of [`TABLE_CAPACITY`]
/// transitions, each copy evicting the oldest, after the same warm-up as the tables: the
/// memory pattern of a full table, and so the bound for any transport that stores its own
/// copy.
fn bench_memcpy_ring(t: &Transition, count: usize) -> Figure {
    let mut ring = std::collections::VecDeque::with_capacity(TABLE_CAPACITY);
    for _ in 0..WARM_UP_INSERTS {
        if ring.len() == TABLE_CAPACITY {
            ring.pop_front();
        }
        ring.push_back(copy_transition(t));
    }
    let started = Instant::now();
    for _ in 0..count {
        ring.pop_front();
        ring.push_back(copy_transition(t));
    }
    let elapsed = started.elapsed();
    std::hint::black_box(&ring);
    figure(MEMCPY_RING, count, Some(payload_bytes(t)), elapsed)
}

/// The replay config of the benchmark's gRPC server: one table of [`TABLE_CAPACITY`]
/// transitions of the settings' side, no checkpoints, messages up to 256 MiB.
fn bench_config(settings: &BenchSettings) -> ReplayConfig {
    ReplayConfig {
        tables: vec![table_config("bench-grpc", settings)],
        checkpoint_interval_s: 0,
        max_message_bytes: BENCH_MAX_MESSAGE,
        ..ReplayConfig::default()
    }
}

/// Serves the benchmark's table on `listener` (and on `unix` when given) until `shutdown`
/// resolves: the server that [`grpc_figures`] measures, here or in another process
/// (`fa-ddqn replay bench` starts itself as that process).
pub async fn serve_bench_table(
    settings: &BenchSettings,
    listener: tokio::net::TcpListener,
    unix: Option<crate::dial::UnixSocket>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let config = bench_config(settings);
    let store = Arc::new(ReplayStore::new(&config).map_err(|e| ServeError::Bench(e.to_string()))?);
    ReplayServer {
        store,
        config,
        checkpointer: None,
        tokens: Tokens::default(),
        tls: None,
    }
    .serve_also_on(listener, unix, shutdown)
    .await
}

/// Measures the gRPC paths against the benchmark server at `url` (an address as
/// [`dial`](crate::dial) reads it, placed as `placement` says, for the figures' names):
/// streamed inserts into the full table, sampled batches, and priority updates in calls of
/// each of [`UPDATE_BATCHES`] keys, one call in flight at a time as a learner makes them.
pub async fn grpc_figures(
    settings: &BenchSettings,
    url: &str,
    placement: Placement,
) -> Result<Vec<Figure>, ServeError> {
    let t = transition(settings.side, 0);
    let mut channel = bench_channel(url).await?;
    let mut client = client_of(channel.clone());
    let wire = t.to_proto();
    let requests = |count: usize| insert_requests(&wire, count);
    insert_stream(&mut client, requests(WARM_UP_INSERTS)).await?;
    let started = Instant::now();
    let acked = insert_stream(&mut client, requests(settings.transitions)).await?;
    let mut figures = vec![figure(
        format!("gRPC insert (stream, {placement})"),
        acked,
        Some(payload_bytes(&t)),
        started.elapsed(),
    )];
    let batches = (settings.transitions / settings.batch as usize).max(1);
    let started = Instant::now();
    let mut sampled = 0;
    for _ in 0..batches {
        let request = sample_request(settings);
        sampled += client
            .sample(request)
            .await
            .map_err(status)?
            .into_inner()
            .items
            .len();
    }
    figures.push(figure(
        format!("gRPC sample (batches of {}, {placement})", settings.batch),
        sampled,
        Some(payload_bytes(&t)),
        started.elapsed(),
    ));
    // The same batches from one SampleStream, the server sampling ahead of the client, read
    // as this project's clients read a stream (`SharedStreaming`), then by tonic's own.
    let stream_request = pb::SampleStreamRequest {
        batch: Some(sample_request(settings)),
        batches: batches as u64,
        max_in_flight: SAMPLE_IN_FLIGHT,
    };
    let started = Instant::now();
    let mut stream: SharedStreaming<pb::SampleResponse> = shared_streaming(
        &mut channel,
        SAMPLE_STREAM_PATH,
        tokio_stream::once(stream_request.clone()),
        BENCH_MAX_MESSAGE,
    )
    .await
    .map_err(status)?;
    let mut sampled = 0;
    while let Some(batch) = stream.message().await.map_err(status)? {
        sampled += batch.items.len();
    }
    figures.push(figure(
        format!(
            "gRPC sample (stream, batches of {}, {SAMPLE_IN_FLIGHT} ahead, {placement})",
            settings.batch
        ),
        sampled,
        Some(payload_bytes(&t)),
        started.elapsed(),
    ));
    let started = Instant::now();
    let mut stream = client
        .sample_stream(stream_request)
        .await
        .map_err(status)?
        .into_inner();
    let mut sampled = 0;
    while let Some(batch) = stream.next().await {
        sampled += batch.map_err(status)?.items.len();
    }
    figures.push(figure(
        format!(
            "gRPC sample (stream, batches of {}, {SAMPLE_IN_FLIGHT} ahead, tonic's Streaming, {placement})",
            settings.batch
        ),
        sampled,
        Some(payload_bytes(&t)),
        started.elapsed(),
    ));
    // The same batches from one SampleOnDemand stream with one credit ahead of the client,
    // then two: a credit for the batch `ahead` past the one arriving goes out as each batch
    // arrives (the learner's pattern with `distributed.prefetch_batches = ahead`, without its
    // checks and tensors: the learner's rows are measured against these).
    for ahead in [1, 2] {
        figures
            .push(on_demand_figure(&mut channel, settings, batches, ahead, placement, &t).await?);
    }
    let keys: Vec<u64> = client
        .list_items(pb::ListItemsRequest {
            table: String::new(),
            order: 0,
            limit: TABLE_CAPACITY as u32,
        })
        .await
        .map_err(status)?
        .into_inner()
        .items
        .iter()
        .map(|item| item.key)
        .collect();
    if keys.is_empty() {
        return Err(ServeError::Bench(
            "the table holds no items to update".into(),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for per_call in UPDATE_BATCHES {
        let calls = (settings.priority_updates / per_call).max(1);
        // The requests are built before the clock starts: a learner has its priorities
        // from the loss it just computed.
        let requests: Vec<pb::UpdatePrioritiesRequest> = (0..calls)
            .map(|c| pb::UpdatePrioritiesRequest {
                table: String::new(),
                updates: (0..per_call)
                    .map(|i| pb::PriorityUpdate {
                        key: keys[(c * per_call + i) % keys.len()],
                        priority: rng.random::<f64>() + 0.01,
                    })
                    .collect(),
            })
            .collect();
        let started = Instant::now();
        let mut updated = 0;
        for request in requests.clone() {
            let reply = client
                .update_priorities(request)
                .await
                .map_err(status)?
                .into_inner();
            updated += applied(&reply)?;
        }
        figures.push(figure(
            format!("gRPC priority updates ({per_call} per call, {placement})"),
            updated,
            None,
            started.elapsed(),
        ));
        // The same requests on one UpdatePrioritiesStream: the client sends without waiting
        // for each answer (HTTP/2 flow control and the server's reply buffer bound what is
        // in flight), as a learner that does not block its next step on the last update.
        let started = Instant::now();
        let mut replies = client
            .update_priorities_stream(tokio_stream::iter(requests))
            .await
            .map_err(status)?
            .into_inner();
        let mut updated = 0;
        while let Some(reply) = replies.next().await {
            updated += applied(&reply.map_err(status)?)?;
        }
        figures.push(figure(
            format!("gRPC priority updates (stream, {per_call} per message, {placement})"),
            updated,
            None,
            started.elapsed(),
        ));
    }
    Ok(figures)
}

/// The keys a priority-update reply applied; an error when the server knew some not (the
/// benchmark only updates keys it listed).
fn applied(reply: &pb::UpdatePrioritiesResponse) -> Result<usize, ServeError> {
    if reply.unknown_keys.is_empty() {
        Ok(reply.updated as usize)
    } else {
        Err(ServeError::Bench(format!(
            "{} keys were unknown to the server",
            reply.unknown_keys.len()
        )))
    }
}

/// [`grpc_figures`] against a server started in this process.
async fn bench_grpc_in_process(settings: &BenchSettings) -> Result<Vec<Figure>, ServeError> {
    with_server_in_process(settings, |addr| async move {
        grpc_figures(settings, &format!("http://{addr}"), Placement::InProcess).await
    })
    .await
}

/// Runs `measure` against the benchmark server ([`serve_bench_table`] of `settings`) started
/// in this process on a free loopback port, and stops the server after it.
pub async fn with_server_in_process<T, Fut>(
    settings: &BenchSettings,
    measure: impl FnOnce(std::net::SocketAddr) -> Fut,
) -> Result<T, ServeError>
where
    Fut: Future<Output = Result<T, ServeError>>,
{
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn({
        let settings = settings.clone();
        async move {
            serve_bench_table(&settings, listener, None, async {
                let _ = stopped.await;
            })
            .await
        }
    });
    let result = measure(addr).await;
    let _ = stop.send(());
    server
        .await
        .map_err(|e| ServeError::Bench(e.to_string()))??;
    result
}

/// A client of the benchmark server at `url`, through the endpoint every client of this
/// project uses (its HTTP/2 windows and frame size).
async fn bench_client(url: &str) -> Result<ReplayClient<tonic::transport::Channel>, ServeError> {
    Ok(client_of(bench_channel(url).await?))
}

/// A connection to the benchmark server at `url`, through the endpoint every client of
/// this project uses (its HTTP/2 windows and frame size).
async fn bench_channel(url: &str) -> Result<tonic::transport::Channel, ServeError> {
    Ok(crate::dial::dial(url, None)?.connect().await?)
}

/// tonic's generated client on `channel`, held to the benchmark server's message limit.
fn client_of(channel: tonic::transport::Channel) -> ReplayClient<tonic::transport::Channel> {
    ReplayClient::new(channel)
        .max_decoding_message_size(BENCH_MAX_MESSAGE)
        .max_encoding_message_size(BENCH_MAX_MESSAGE)
}

/// One batch of `settings.batch` from the server's (only) table.
fn sample_request(settings: &BenchSettings) -> pb::SampleRequest {
    pb::SampleRequest {
        table: String::new(),
        batch_size: settings.batch,
        timeout_ms: 1000,
    }
}

/// `count` inserts of `wire` at priority 1 (its payloads shared, not copied).
fn insert_requests(wire: &pb::Transition, count: usize) -> Vec<pb::InsertRequest> {
    (0..count)
        .map(|_| pb::InsertRequest {
            table: String::new(),
            transition: Some(wire.clone()),
            priority: 1.0,
        })
        .collect()
}

/// Sends `requests` over one Insert stream; the number of acks.
async fn insert_stream(
    client: &mut ReplayClient<tonic::transport::Channel>,
    requests: Vec<pb::InsertRequest>,
) -> Result<usize, ServeError> {
    let mut acks = client
        .insert(tokio_stream::iter(requests))
        .await
        .map_err(status)?
        .into_inner();
    let mut acked = 0;
    while let Some(ack) = acks.next().await {
        ack.map_err(status)?;
        acked += 1;
    }
    Ok(acked)
}

fn status(s: tonic::Status) -> ServeError {
    ServeError::Bench(s.to_string())
}

fn bench_shm(settings: &BenchSettings, t: &Transition) -> Result<Figure, ServeError> {
    let name = format!("bench-shm-{}", std::process::id());
    let table = Arc::new(
        Table::new(table_config(&name, settings)).map_err(|e| ServeError::Bench(e.to_string()))?,
    );
    let service = service_name(0, &name);
    let ingest = ShmIngest::start(Arc::clone(&table), &service, Duration::from_secs(10))?;
    let count = settings.transitions;
    let bytes = payload_bytes(t);
    let (side, t) = (settings.side, t.clone());
    let (done, wait_done) = std::sync::mpsc::channel::<()>();
    let publisher = std::thread::spawn(move || -> Result<(), crate::shm::ShmError> {
        let publisher = ShmPublisher::new(&service, side, side, Duration::from_secs(10))?;
        for _ in 0..WARM_UP_INSERTS + count {
            publisher.publish(&t, 1.0, "bench")?;
        }
        let _ = wait_done.recv();
        Ok(())
    });
    // The publisher only finishes early on an error; otherwise it waits for `done`.
    let deadline = Instant::now() + Duration::from_secs(120);
    // The ingest thread's own counter: reading the table's would take its lock.
    let inserted = || {
        ingest
            .stats()
            .inserted
            .load(std::sync::atomic::Ordering::Relaxed)
    };
    let wait_for = |inserts: usize| {
        while inserted() < inserts as u64 && Instant::now() < deadline && !publisher.is_finished() {
            std::thread::sleep(Duration::from_micros(200));
        }
    };
    wait_for(WARM_UP_INSERTS);
    let (started, warmed_up) = (Instant::now(), inserted() as usize);
    wait_for(WARM_UP_INSERTS + count);
    let elapsed = started.elapsed();
    let _ = done.send(());
    match publisher.join() {
        Ok(result) => result?,
        Err(_) => return Err(ServeError::Bench("the publisher thread panicked".into())),
    }
    ingest.stop()?;
    let inserted = table.info().inserts as usize - warmed_up;
    Ok(figure(
        "iceoryx2 insert (same host)",
        inserted,
        Some(bytes),
        elapsed,
    ))
}

/// `batches` batches of `settings.batch` from one `SampleOnDemand` stream over `channel`,
/// the client keeping `ahead` credits granted beyond the batch it is reading.
async fn on_demand_figure(
    channel: &mut tonic::transport::Channel,
    settings: &BenchSettings,
    batches: usize,
    ahead: u32,
    placement: Placement,
    t: &Transition,
) -> Result<Figure, ServeError> {
    let started = Instant::now();
    let (credits, rx) = tokio::sync::mpsc::channel(4);
    let credit = |first: bool, n: u32| pb::SampleCreditRequest {
        batch: first.then(|| sample_request(settings)),
        credits: n,
    };
    let closed = |_| ServeError::Bench("the credit queue closed".into());
    let first = ahead.min(batches as u32);
    credits.send(credit(true, first)).await.map_err(closed)?;
    let mut stream: SharedStreaming<pb::SampleResponse> = shared_streaming(
        channel,
        SAMPLE_ON_DEMAND_PATH,
        tokio_stream::wrappers::ReceiverStream::new(rx),
        BENCH_MAX_MESSAGE,
    )
    .await
    .map_err(status)?;
    let (mut sampled, mut granted) = (0, first as usize);
    for _ in 0..batches {
        let batch =
            stream.message().await.map_err(status)?.ok_or_else(|| {
                ServeError::Bench("the sample-on-demand stream ended early".into())
            })?;
        sampled += batch.items.len();
        if granted < batches {
            credits.send(credit(false, 1)).await.map_err(closed)?;
            granted += 1;
        }
    }
    drop(credits);
    let ahead = match ahead {
        1 => "1 credit".to_owned(),
        n => format!("{n} credits"),
    };
    Ok(figure(
        format!(
            "gRPC sample (on demand, batches of {}, {ahead} ahead, {placement})",
            settings.batch
        ),
        sampled,
        Some(payload_bytes(t)),
        started.elapsed(),
    ))
}

/// Runs every measurement once, in this order: sum tree, gRPC insert, sample and priority
/// updates against a server in this process, then against each of `separate` (a server
/// started with [`serve_bench_table`] in another process, at an address and as placed),
/// iceoryx2 insert, memcpy into a reused buffer, memcpy into a full ring.
pub async fn run(
    settings: &BenchSettings,
    separate: &[(String, Placement)],
) -> Result<BenchReport, ServeError> {
    let t = transition(settings.side, 0);
    let mut figures = vec![bench_sum_tree(settings.tree_ops)];
    figures.extend(bench_grpc_in_process(settings).await?);
    for (url, placement) in separate {
        figures.extend(grpc_figures(settings, url, *placement).await?);
    }
    let shm = {
        let (settings, t) = (settings.clone(), t.clone());
        tokio::task::spawn_blocking(move || bench_shm(&settings, &t))
            .await
            .map_err(|e| ServeError::Bench(e.to_string()))??
    };
    figures.push(shm);
    figures.push(bench_memcpy_reused(&t, settings.transitions));
    figures.push(bench_memcpy_ring(&t, settings.transitions));
    Ok(BenchReport {
        transition_bytes: payload_bytes(&t),
        figures,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_sizes_are_powers_of_ten_up_to_the_capacity() {
        assert_eq!(latency_sizes(5_000), vec![100, 1_000, 5_000]);
        assert_eq!(latency_sizes(1_000), vec![100, 1_000]);
        assert_eq!(latency_sizes(50), vec![50]);
    }

    #[test]
    fn latency_percentiles_are_nearest_rank() {
        let times: Vec<Duration> = (1..=100).rev().map(Duration::from_micros).collect();
        let row = LatencyRow::of(7, 9, times);
        assert_eq!((row.items, row.bytes, row.calls), (7, 9, 100));
        assert_eq!(row.p50, Duration::from_micros(50));
        assert_eq!(row.p90, Duration::from_micros(90));
        assert_eq!(row.p99, Duration::from_micros(99));
        assert_eq!(row.max, Duration::from_micros(100));
        assert_eq!(row.mean, Duration::from_nanos(50_500));
    }

    #[test]
    fn the_latency_table_holds_its_byte_budget() {
        let mut settings = BenchSettings {
            side: 16,
            ..BenchSettings::default()
        };
        let counted = transition(16, 0).memory_bytes();
        settings.latency_budget = Some(250 * counted + counted / 2);
        assert_eq!(latency_capacity(&settings), 250);
        let table = table_config("t", &settings);
        assert_eq!(
            (table.capacity, table.max_bytes),
            (250, 250 * counted + counted / 2)
        );
        settings.latency_budget = None;
        assert_eq!(table_config("t", &settings).capacity, TABLE_CAPACITY);
    }

    /// A real server on an ephemeral port: the table grows to each size and every timed
    /// call returns a full batch.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn sample_latency_fills_the_table_to_each_size() {
        let mut settings = BenchSettings {
            side: 16,
            batch: 4,
            ..BenchSettings::default()
        };
        let counted = transition(16, 0).memory_bytes();
        settings.latency_budget = Some(150 * counted);
        let report = with_server_in_process(&settings, |addr| {
            sample_latency(&settings, addr, Placement::InProcess, 20)
        })
        .await
        .unwrap();
        let sizes: Vec<u64> = report.rows.iter().map(|r| r.items).collect();
        assert_eq!(sizes, vec![100, 150]);
        for row in &report.rows {
            assert_eq!(row.calls, 20);
            assert_eq!(row.bytes, row.items * counted);
            assert!(row.p50 <= row.p99 && row.p99 <= row.max);
        }
        assert!(report.to_string().contains("batches of 4"));
    }
}
