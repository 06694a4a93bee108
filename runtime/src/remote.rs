//! [`RemoteReplay`]: the replay server used over gRPC through the same
//! [`TransitionSink`] and [`ExperienceSource`] interfaces as the in-process table.
//!
//! Calls are blocking (the actor and learner loops are synchronous torch code) and run on a
//! Tokio runtime the caller owns. A server that goes away is reconnected with exponential
//! backoff. Delivery of an insert is at least once: a transition whose acknowledgement was
//! lost is sent again after reconnecting (counted in [`RemoteStats::resent`]), so a server
//! that had stored it before it died may hold it twice; a transition is only reported
//! dropped (an error) when the server stays away past `reconnect_give_up_s` or refuses it
//! as invalid.

use std::time::{Duration, Instant};

use fa_ddqn_experience::{
    ExperienceError, ExperienceSource, SampledItem, Transition, TransitionShape, TransitionSink,
};
use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_proto::shared::{SAMPLE_ON_DEMAND_PATH, SharedStreaming, shared_streaming};
use fa_ddqn_replay::{BearerToken, SampledItemWire, Tls, TransitionWire, dial};
use pb::replay_client::ReplayClient;
use tokio::runtime::Handle;
use tokio::sync::mpsc;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Code, Status, Streaming};

use fa_ddqn_training::config::Backoff;
use fa_ddqn_training::config::RunConfig;

use crate::credentials::Credentials;

/// Messages the insert stream holds before `insert` waits (backpressure).
const INSERT_QUEUE: usize = 4;
/// Inserts between refreshes of the cached maximum priority.
const MAX_PRIORITY_REFRESH: u32 = 16;

/// Counters of the client's recoveries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RemoteStats {
    /// Connections re-established after a failure.
    pub reconnects: u64,
    /// Inserts sent again because their acknowledgement never came.
    pub resent: u64,
}

/// Requests the sample stream holds before granting a credit waits.
const CREDIT_QUEUE: usize = 4;

/// An open `Insert` stream.
struct InsertStream {
    requests: mpsc::Sender<pb::InsertRequest>,
    acks: Streaming<pb::InsertResponse>,
}

/// An open `SampleOnDemand` stream: batches of `size`, `ahead` of them granted and not yet
/// read.
struct OnDemand {
    size: usize,
    credits: mpsc::Sender<pb::SampleCreditRequest>,
    /// Read from the HTTP/2 frames the batches arrive in (their planes not copied).
    batches: SharedStreaming<pb::SampleResponse>,
    ahead: u32,
}

impl OnDemand {
    /// Whether a batch of `size` is already granted and on its way.
    fn has_ahead(&self, size: usize) -> bool {
        self.size == size && self.ahead > 0
    }
}

/// A replay server reached over gRPC.
///
/// Batches come from one `SampleOnDemand` stream, a credit per batch: a
/// [`sample`](ExperienceSource::sample) with no batch granted ahead grants one and waits for
/// it, and [`prefetch`](ExperienceSource::prefetch) tops the credits up to the batches it
/// keeps ahead ([`with_prefetch`](Self::with_prefetch), one by default) at once, so that the
/// server draws them while the learner learns on the current one (drawn before the current
/// batch's priority updates, as a prefetched call would be) and no call is set up per batch.
pub struct RemoteReplay {
    runtime: Handle,
    endpoint: String,
    table: String,
    shape: TransitionShape,
    backoff: Backoff,
    sample_timeout: Duration,
    max_message_bytes: usize,
    connection: Option<Connection>,
    token: BearerToken,
    tls: Option<Tls>,
    inserts: Option<InsertStream>,
    on_demand: Option<OnDemand>,
    max_priority: f64,
    inserts_since_refresh: u32,
    /// Read the table's maximum priority again after this many inserts.
    max_priority_refresh: u32,
    /// Batches [`prefetch`](ExperienceSource::prefetch) keeps granted ahead (0: none).
    prefetch_batches: u32,
    stats: RemoteStats,
}

/// A connection that sends the run's token with every call.
type Authorised = InterceptedService<Channel, BearerToken>;

/// A replay client that sends the run's token with every call.
type Client = ReplayClient<Authorised>;

/// One connection to the server: tonic's generated client for most calls, and the same
/// connection for the sample stream, which this project reads itself ([`SharedStreaming`]).
struct Connection {
    client: Client,
    service: Authorised,
}

/// Whether a failed call may succeed when retried on a new connection.
///
/// Besides the codes that say so, a server closing gracefully counts: its HTTP/2 GOAWAY or
/// stream reset carries NO_ERROR, which tonic reports as INTERNAL ("h2 protocol error"),
/// and it reaches every call sent on that connection after the server began to stop
/// (`docker compose restart replay` once killed a learner this way, CI 2026-12-21). An
/// h2 error with any other reason stays fatal, as INTERNAL from the server itself does.
fn is_transient(status: &Status) -> bool {
    matches!(
        status.code(),
        Code::Unavailable | Code::Unknown | Code::Cancelled | Code::Aborted
    ) || (status.code() == Code::Internal && closed_gracefully(status))
}

/// Whether `status` came from an HTTP/2 error whose reason is NO_ERROR (the peer went
/// away in order, without a gRPC status for the call).
fn closed_gracefully(status: &Status) -> bool {
    let mut cause: Option<&(dyn std::error::Error + 'static)> = std::error::Error::source(status);
    while let Some(error) = cause {
        if let Some(h2) = error.downcast_ref::<h2::Error>() {
            return h2.reason() == Some(h2::Reason::NO_ERROR);
        }
        cause = error.source();
    }
    false
}

impl RemoteReplay {
    /// Connects to `endpoint` (waiting for it with `backoff`), for table `table` (empty: the
    /// server's default) of transitions of `shape`, sending `token` with every call, over
    /// TLS with `tls`.
    #[allow(clippy::too_many_arguments)] // the connection's settings, each used once
    pub fn connect(
        runtime: Handle,
        endpoint: &str,
        tls: Option<Tls>,
        table: &str,
        shape: TransitionShape,
        backoff: Backoff,
        sample_timeout: Duration,
        max_message_bytes: usize,
        token: BearerToken,
    ) -> Result<Self, ExperienceError> {
        let mut replay = Self {
            runtime,
            endpoint: endpoint.to_owned(),
            table: table.to_owned(),
            shape,
            backoff,
            sample_timeout,
            max_message_bytes,
            connection: None,
            token,
            tls,
            inserts: None,
            on_demand: None,
            max_priority: 0.0,
            inserts_since_refresh: MAX_PRIORITY_REFRESH,
            max_priority_refresh: MAX_PRIORITY_REFRESH,
            prefetch_batches: 1,
            stats: RemoteStats::default(),
        };
        replay.with_retries("connect", |_| async { Ok(()) })?;
        Ok(replay)
    }

    /// In lockstep (`distributed.lockstep`): every batch is sampled after the previous one's
    /// priorities are in (no prefetch), and every insert's initial priority is the table's
    /// maximum at that moment (no cache), as the embedded loop's in-process replay gives.
    pub fn in_lockstep(mut self) -> Self {
        self.prefetch_batches = 0;
        self.max_priority_refresh = 1;
        self
    }

    /// Keeps `batches` granted ahead of the one the learner works on
    /// (`distributed.prefetch_batches`; at least 1, at most what the server lets a stream
    /// have in flight): batch `t + batches` is drawn before the priority updates of `t …
    /// t + batches − 1` are in.
    pub fn with_prefetch(mut self, batches: u32) -> Self {
        self.prefetch_batches = batches.max(1);
        self
    }

    /// The server of `config`'s `[distributed]` section, for its first table's shape, with
    /// the read-write token and the TLS settings of `credentials`, in lockstep when the
    /// section asks.
    pub fn for_run(
        runtime: Handle,
        config: &RunConfig,
        credentials: &Credentials,
    ) -> Result<Self, ExperienceError> {
        let d = &config.distributed;
        let replay = Self::connect(
            runtime,
            &d.replay,
            credentials.tls.clone(),
            "",
            config.transition_shape(),
            d.backoff(),
            Duration::from_millis(d.sample_timeout_ms),
            config.replay.max_message_bytes,
            credentials.tokens.client(false),
        )?;
        Ok(if d.lockstep {
            replay.in_lockstep()
        } else {
            replay.with_prefetch(d.prefetch_batches)
        })
    }

    /// Opens a `SampleOnDemand` stream of batches of `size` with one credit granted.
    fn open_on_demand(&mut self, size: usize) -> Result<(), Status> {
        self.on_demand = None;
        let mut service = self.connection()?.service.clone();
        let (credits, rx) = mpsc::channel(CREDIT_QUEUE);
        // The server answers the call once it has read the first request, so that request
        // is queued before the call is made.
        credits
            .try_send(pb::SampleCreditRequest {
                batch: Some(self.sample_request(size)),
                credits: 1,
            })
            .map_err(|_| Status::internal("a new credit queue refused its first request"))?;
        let batches = self.runtime.block_on(shared_streaming(
            &mut service,
            SAMPLE_ON_DEMAND_PATH,
            tokio_stream::wrappers::ReceiverStream::new(rx),
            self.max_message_bytes,
        ))?;
        self.on_demand = Some(OnDemand {
            size,
            credits,
            batches,
            ahead: 1,
        });
        Ok(())
    }

    /// Grants the open stream `credits` more batches (it must be open).
    fn grant(&mut self, credits: u32) -> Result<(), Status> {
        let Some(stream) = self.on_demand.as_mut() else {
            return Err(Status::internal("no sample stream open"));
        };
        let credit = pb::SampleCreditRequest {
            batch: None,
            credits,
        };
        if self.runtime.block_on(stream.credits.send(credit)).is_err() {
            self.on_demand = None;
            return Err(Status::unavailable("sample stream closed"));
        }
        stream.ahead += credits;
        Ok(())
    }

    /// Grants the open stream of batches of `size` (opened first when there is none of that
    /// size) what it lacks of `prefetch_batches` granted ahead.
    fn top_up(&mut self, size: usize) -> Result<(), Status> {
        if self.on_demand.as_ref().is_none_or(|s| s.size != size) {
            self.open_on_demand(size)?;
        }
        let ahead = self.on_demand.as_ref().map_or(0, |s| s.ahead);
        match self.prefetch_batches.saturating_sub(ahead) {
            0 => Ok(()),
            lacking => self.grant(lacking),
        }
    }

    /// One batch of `size` from the sample stream (opened, or granted a credit, first when
    /// none is on its way). A failed stream is dropped: the next call opens a new one.
    fn sample_once(&mut self, size: usize) -> Result<pb::SampleResponse, Status> {
        match &self.on_demand {
            Some(stream) if stream.has_ahead(size) => {}
            Some(stream) if stream.size == size => self.grant(1)?,
            _ => self.open_on_demand(size)?,
        }
        let Some(stream) = self.on_demand.as_mut() else {
            return Err(Status::internal("no sample stream open"));
        };
        let read = self.runtime.block_on(stream.batches.message());
        stream.ahead = stream.ahead.saturating_sub(1);
        match read {
            Ok(Some(response)) => Ok(response),
            Ok(None) => {
                self.on_demand = None;
                Err(Status::unavailable("the sample stream ended"))
            }
            Err(status) => {
                self.on_demand = None;
                Err(status)
            }
        }
    }

    fn sample_request(&self, size: usize) -> pb::SampleRequest {
        pb::SampleRequest {
            table: self.table.clone(),
            batch_size: size as u32,
            timeout_ms: self.sample_timeout.as_millis().min(u128::from(u32::MAX)) as u32,
        }
    }

    /// Validates a `Sample` answer.
    fn items(&self, response: pb::SampleResponse) -> Result<Vec<SampledItem>, ExperienceError> {
        response
            .items
            .into_iter()
            .enumerate()
            .map(|(i, item)| {
                SampledItem::from_proto(&format!("items[{i}]"), item, &self.shape).map_err(|e| {
                    ExperienceError::Protocol {
                        store: self.store_name(),
                        message: e.to_string(),
                    }
                })
            })
            .collect()
    }

    /// How errors name this store.
    fn store_name(&self) -> String {
        format!("replay server {}", self.endpoint)
    }

    /// Recovery counters so far.
    pub fn stats(&self) -> RemoteStats {
        self.stats
    }

    /// The table's bookkeeping as the server reports it.
    pub fn info(&mut self) -> Result<pb::TableInfo, ExperienceError> {
        let table = self.table.clone();
        let response = self.with_retries("info", move |mut client| {
            let table = table.clone();
            async move { Ok(client.info(pb::InfoRequest { table }).await?.into_inner()) }
        })?;
        response
            .tables
            .into_iter()
            .next()
            .ok_or_else(|| ExperienceError::Protocol {
                store: self.store_name(),
                message: "Info returned no table".into(),
            })
    }

    fn client(&mut self) -> Result<Client, Status> {
        Ok(self.connection()?.client.clone())
    }

    /// The open connection, or a new one.
    fn connection(&mut self) -> Result<&Connection, Status> {
        if self.connection.is_none() {
            let server = dial(&self.endpoint, self.tls.as_ref())
                .map_err(|e| Status::invalid_argument(e.to_string()))?
                .connect_timeout(Duration::from_secs(2));
            let channel = self
                .runtime
                .block_on(server.connect())
                .map_err(|e| Status::unavailable(format!("cannot connect: {e}")))?;
            let service = InterceptedService::new(channel, self.token.clone());
            let client = ReplayClient::new(service.clone())
                .max_decoding_message_size(self.max_message_bytes)
                .max_encoding_message_size(self.max_message_bytes);
            self.connection = Some(Connection { client, service });
        }
        self.connection
            .as_ref()
            .ok_or_else(|| Status::internal("no connection"))
    }

    /// Runs `call` on a client, reconnecting with backoff after transient failures until the
    /// give-up time has passed.
    fn with_retries<T, F, Fut>(&mut self, what: &str, mut call: F) -> Result<T, ExperienceError>
    where
        F: FnMut(Client) -> Fut,
        Fut: Future<Output = Result<T, Status>>,
    {
        self.retry(what, |replay| {
            let client = replay.client()?;
            replay.runtime.block_on(call(client))
        })
        .map(|(value, _)| value)
    }

    /// Runs `attempt` until it succeeds, fails for good, or the server has been away past
    /// the give-up time; a transient failure drops the connection, waits and tries again.
    /// Returns the value and how many attempts failed before it.
    fn retry<T>(
        &mut self,
        what: &str,
        mut attempt: impl FnMut(&mut Self) -> Result<T, Status>,
    ) -> Result<(T, u32), ExperienceError> {
        let began = Instant::now();
        let mut failures = 0u32;
        loop {
            match attempt(self) {
                Ok(value) => {
                    if failures > 0 {
                        self.stats.reconnects += 1;
                        tracing::info!(endpoint = %self.endpoint, what, attempts = failures + 1, "replay server reachable again");
                    }
                    return Ok((value, failures));
                }
                Err(status) if is_transient(&status) => {
                    self.connection = None;
                    self.inserts = None;
                    self.on_demand = None;
                    if self.backoff.give_up.is_some_and(|g| began.elapsed() >= g) {
                        return Err(ExperienceError::Unreachable {
                            store: self.store_name(),
                            waited: began.elapsed(),
                            last: status.to_string(),
                        });
                    }
                    let delay = self.backoff.delay(failures);
                    tracing::warn!(endpoint = %self.endpoint, what, status = %status.message(), retry_in_ms = delay.as_millis() as u64, "replay server call failed; reconnecting");
                    std::thread::sleep(delay);
                    failures += 1;
                }
                Err(status) => {
                    self.inserts = None;
                    let store = self.store_name();
                    // The server's rate limiter answers DEADLINE_EXCEEDED (try again later).
                    let rate_limited = status.code() == Code::DeadlineExceeded;
                    let reason = Box::new(status);
                    return Err(if rate_limited {
                        ExperienceError::RateLimited { store, reason }
                    } else {
                        ExperienceError::Refused { store, reason }
                    });
                }
            }
        }
    }

    /// Sends one insert on the open stream (opening it first) and waits for its ack.
    fn insert_once(&mut self, request: pb::InsertRequest) -> Result<u64, Status> {
        if self.inserts.is_none() {
            let mut client = self.client()?;
            let (requests, rx) = mpsc::channel(INSERT_QUEUE);
            let acks = self
                .runtime
                .block_on(client.insert(tokio_stream::wrappers::ReceiverStream::new(rx)))?
                .into_inner();
            self.inserts = Some(InsertStream { requests, acks });
        }
        let Some(stream) = self.inserts.as_mut() else {
            return Err(Status::internal("insert stream missing"));
        };
        self.runtime
            .block_on(stream.requests.send(request))
            .map_err(|_| Status::unavailable("insert stream closed"))?;
        match self.runtime.block_on(stream.acks.message())? {
            Some(ack) => Ok(ack.key),
            None => Err(Status::unavailable("insert stream ended without an ack")),
        }
    }
}

impl TransitionSink for RemoteReplay {
    fn insert(
        &mut self,
        transition: Transition,
        priority: f64,
    ) -> Result<Option<u64>, ExperienceError> {
        let request = pb::InsertRequest {
            table: self.table.clone(),
            transition: Some(transition.to_proto()),
            priority,
        };
        let (key, failures) = self.retry("insert", |replay| replay.insert_once(request.clone()))?;
        // A transition whose ack never came went out again on the new connection.
        self.stats.resent += u64::from(failures > 0);
        self.max_priority = self.max_priority.max(priority);
        Ok(Some(key))
    }

    fn initial_priority(&mut self) -> Result<f64, ExperienceError> {
        if self.inserts_since_refresh >= self.max_priority_refresh {
            self.max_priority = self.info()?.max_priority;
            self.inserts_since_refresh = 0;
        }
        self.inserts_since_refresh += 1;
        Ok(fa_ddqn_experience::max_or_one(self.max_priority))
    }
}

impl ExperienceSource for RemoteReplay {
    fn stored(&mut self) -> Result<usize, ExperienceError> {
        Ok(self.info()?.size as usize)
    }

    fn sample(&mut self, size: usize) -> Result<Vec<SampledItem>, ExperienceError> {
        if self
            .on_demand
            .as_ref()
            .is_some_and(|stream| stream.has_ahead(size))
        {
            match self.sample_once(size) {
                Ok(response) => return self.items(response),
                // A batch granted ahead that failed (the rate limiter held it past its
                // timeout, or the connection broke): sample again below, on a new stream,
                // with the retries a direct call gets.
                Err(status) => tracing::debug!(%status, "prefetched sample failed"),
            }
        }
        let (response, _) = self.retry("sample", |replay| replay.sample_once(size))?;
        self.items(response)
    }

    fn update_priorities(&mut self, updates: &[(u64, f64)]) -> Result<Vec<u64>, ExperienceError> {
        let request = pb::UpdatePrioritiesRequest {
            table: self.table.clone(),
            updates: updates
                .iter()
                .map(|&(key, priority)| pb::PriorityUpdate { key, priority })
                .collect(),
        };
        let response = self.with_retries("update priorities", move |mut client| {
            let request = request.clone();
            async move { Ok(client.update_priorities(request).await?.into_inner()) }
        })?;
        if let Some(max) = updates.iter().map(|u| u.1).reduce(f64::max) {
            self.max_priority = self.max_priority.max(max);
        }
        Ok(response.unknown_keys)
    }

    fn prefetch(&mut self, size: usize) {
        if self.prefetch_batches == 0 {
            return;
        }
        let granted = match &self.on_demand {
            // Without a connection this does nothing; the next sample connects.
            None if self.connection.is_none() => Ok(()),
            _ => self.top_up(size),
        };
        if let Err(status) = granted {
            tracing::debug!(%status, "granting the next batch failed");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn from_h2(reason: h2::Reason) -> Status {
        Status::from_error(Box::new(h2::Error::from(reason)))
    }

    #[test]
    fn a_server_closing_in_order_is_retried_and_a_broken_one_is_not() {
        let goaway = from_h2(h2::Reason::NO_ERROR);
        assert_eq!(
            goaway.code(),
            Code::Internal,
            "tonic's mapping, the case handled"
        );
        assert!(is_transient(&goaway), "{goaway:?}");
        assert!(is_transient(&from_h2(h2::Reason::REFUSED_STREAM)));
        assert!(is_transient(&from_h2(h2::Reason::CANCEL)));
        for fatal in [h2::Reason::PROTOCOL_ERROR, h2::Reason::INTERNAL_ERROR] {
            assert!(!is_transient(&from_h2(fatal)), "{fatal:?}");
        }
        // INTERNAL from the server's own code (no h2 cause) is a bug to report, not retry.
        assert!(!is_transient(&Status::internal("replay worker failed")));
        assert!(!is_transient(&Status::invalid_argument("bad transition")));
        assert!(is_transient(&Status::unavailable("cannot connect")));
    }
}
