//! The gRPC `Replay` service: converts requests at the edge (validation included), runs the
//! table operations on blocking threads (they may wait for the rate limiter; a
//! `SampleOnDemand` batch the limiter allows at once is drawn on its response's task,
//! `on_demand.rs`), and maps errors to status codes.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use fa_ddqn_proto::replay::v1 as pb;
use pb::replay_server::Replay;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};
use tracing::{debug, warn};

use crate::auth::{Access, Tokens};
use crate::checkpoint::Checkpointer;
use crate::error::ReplayError;
use crate::on_demand::OnDemand;
use crate::store::{ReplayStore, RequestLimits};
use crate::table::{ItemOrder, Table};
use crate::transition::TransitionWire;
use crate::wire::item_info_to_proto;
use fa_ddqn_check::InvalidField;
use fa_ddqn_experience::{SampledItem, Transition, TransitionShape};
use prost::Message;

/// Acks buffered per insert stream before the server stops reading from it (backpressure).
const INSERT_ACK_BUFFER: usize = 64;
/// Responses buffered per priority-update stream before the server stops reading from it.
const UPDATE_REPLY_BUFFER: usize = 64;
/// Batches a `SampleStream` holds ahead of its client when the request does not say.
const DEFAULT_SAMPLE_IN_FLIGHT: u32 = 2;

/// The service over a store of tables.
#[derive(Clone)]
pub struct ReplayService {
    store: Arc<ReplayStore>,
    checkpointer: Option<Checkpointer>,
    insert_timeout: Duration,
    limits: RequestLimits,
    max_message_bytes: usize,
    tokens: Tokens,
    /// One permit per `SampleStream` or `SampleOnDemand` stream that may be open
    /// (`limits.max_sample_streams`).
    sample_streams: Arc<tokio::sync::Semaphore>,
}

impl ReplayService {
    /// Serves `store`; `Checkpoint` requests write under `checkpointer` (FAILED_PRECONDITION
    /// without one). Requests are held to `limits`, a sampled batch must fit
    /// `max_message_bytes`, and every call needs a token of `tokens` when they are set.
    pub fn new(
        store: Arc<ReplayStore>,
        checkpointer: Option<Checkpointer>,
        insert_timeout: Duration,
        limits: RequestLimits,
        max_message_bytes: usize,
        tokens: Tokens,
    ) -> Self {
        Self {
            store,
            checkpointer,
            insert_timeout,
            sample_streams: Arc::new(tokio::sync::Semaphore::new(
                limits.max_sample_streams as usize,
            )),
            limits,
            max_message_bytes,
            tokens,
        }
    }
}

/// A `Sample` request checked against this server's bounds, ready to draw batches.
#[derive(Clone)]
pub(crate) struct Sampler {
    table: Arc<Table>,
    batch_size: usize,
    timeout: Duration,
}

impl Sampler {
    /// One batch (waiting for the rate limiter up to the request's timeout), on the wire.
    pub(crate) fn batch<B: BatchWire>(&self) -> Result<B, ReplayError> {
        Ok(B::of(
            self.table.sample_encoded(self.batch_size, self.timeout)?,
        ))
    }

    /// One batch if the rate limiter lets it be drawn now (`None`: it would wait).
    pub(crate) fn try_batch<B: BatchWire>(&self) -> Result<Option<B>, ReplayError> {
        Ok(self.table.try_sample_encoded(self.batch_size)?.map(B::of))
    }
}

/// The acknowledgements of an insert stream.
pub(crate) type Acks = Pin<Box<dyn Stream<Item = Result<pb::InsertResponse, Status>> + Send>>;

/// An insert request in one of its wire forms: `pb::InsertRequest` for tonic's generated
/// server, `pb::EncodedInsertRequest` (the transition as the bytes it arrived in) for the
/// server's own path (`crate::shared_buffers`), which keeps those bytes as the item's encoding
/// instead of encoding the transition again.
pub(crate) trait InsertWire: Send + 'static {
    /// The table named.
    fn table(&self) -> &str;

    /// The transition validated against `shape`, with its encoding when the request holds it
    /// (the transition's planes then slices of it), and the initial priority.
    fn into_transition(
        self,
        shape: &TransitionShape,
    ) -> Result<(Transition, Option<Bytes>, f64), InvalidField>;
}

impl InsertWire for pb::InsertRequest {
    fn table(&self) -> &str {
        &self.table
    }

    fn into_transition(
        self,
        shape: &TransitionShape,
    ) -> Result<(Transition, Option<Bytes>, f64), InvalidField> {
        let transition = Transition::from_proto("transition", self.transition, shape)?;
        Ok((transition, None, self.priority))
    }
}

impl InsertWire for pb::EncodedInsertRequest {
    fn table(&self) -> &str {
        &self.table
    }

    /// The bytes are kept only when they are as long as the transition's canonical encoding:
    /// any other encoding of it (a default written out, a field twice, an unknown field) is
    /// longer, so these are the canonical fields, perhaps in another order, and every reader
    /// decodes them to the same transition. Otherwise the table encodes it again.
    fn into_transition(
        self,
        shape: &TransitionShape,
    ) -> Result<(Transition, Option<Bytes>, f64), InvalidField> {
        let raw = self.transition;
        let decoded = (!raw.is_empty())
            .then(|| pb::Transition::decode(raw.clone()))
            .transpose()
            .map_err(|e| InvalidField::new("transition", format!("does not decode: {e}")))?;
        // prost's encoding of what was decoded is the canonical one.
        let canonical = decoded
            .as_ref()
            .is_some_and(|wire| wire.encoded_len() == raw.len());
        let transition = Transition::from_proto("transition", decoded, shape)?;
        Ok((transition, canonical.then_some(raw), self.priority))
    }
}

/// A stream of sampled batches in the wire form `B`.
pub(crate) type Batches<B> = Pin<Box<dyn Stream<Item = Result<B, Status>> + Send>>;

/// A sampled batch in one of its wire forms, which write the same bytes: `pb::SampleResponse`
/// for tonic's generated server, `pb::EncodedSampleResponse` (each transition the table's
/// encoding of it, one buffer to share) for the server's own sampling paths
/// (`crate::shared_buffers`).
pub(crate) trait BatchWire: Send + 'static {
    /// The batch the table drew, each item with its transition's encoding.
    fn of(batch: Vec<(SampledItem, Bytes)>) -> Self;
}

impl BatchWire for pb::SampleResponse {
    fn of(batch: Vec<(SampledItem, Bytes)>) -> Self {
        let items = batch
            .into_iter()
            .map(|(item, _)| pb::SampledItem {
                info: Some(item_info_to_proto(&item.info)),
                transition: Some(item.transition.to_proto()),
                probability: item.probability,
                weight: item.weight,
            })
            .collect();
        Self { items }
    }
}

impl BatchWire for pb::EncodedSampleResponse {
    fn of(batch: Vec<(SampledItem, Bytes)>) -> Self {
        let items = batch
            .into_iter()
            .map(|(item, encoded)| pb::EncodedSampledItem {
                info: Some(item_info_to_proto(&item.info)),
                transition: encoded,
                probability: item.probability,
                weight: item.weight,
            })
            .collect();
        Self { items }
    }
}

impl ReplayService {
    /// `Insert`, its requests in the wire form `R`.
    pub(crate) async fn insert_as<R: InsertWire>(
        &self,
        request: Request<Streaming<R>>,
    ) -> Result<Response<Acks>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let mut inbound = request.into_inner();
        let (acks, rx) = mpsc::channel(INSERT_ACK_BUFFER);
        let store = Arc::clone(&self.store);
        let timeout = self.insert_timeout;
        tokio::spawn(async move {
            let mut sequence = 0u64;
            while let Some(message) = inbound.next().await {
                let request = match message {
                    Ok(request) => request,
                    Err(status) => {
                        // A message that cannot be decoded (malformed, over the size limit)
                        // or a peer that went away: what was acked stays stored, and the
                        // client, if still there, learns why the stream ended.
                        debug!(%status, inserted = sequence, "insert stream ended");
                        let _ = acks
                            .send(Err(oversize_as_resource_exhausted("insert", status)))
                            .await;
                        break;
                    }
                };
                let store = Arc::clone(&store);
                let result = blocking(move || {
                    let table = store.table(request.table())?;
                    let (transition, encoded, priority) =
                        request.into_transition(&table.config().shape)?;
                    table.insert_encoded(transition, encoded, priority, timeout)
                })
                .await;
                let failed = result.is_err();
                let ack = result.map(|key| pb::InsertResponse { key, sequence });
                if let Err(status) = &ack {
                    warn!(sequence, %status, "insert refused");
                }
                if acks.send(ack).await.is_err() || failed {
                    break;
                }
                sequence += 1;
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    /// `Sample`, its batch as `B`.
    pub(crate) async fn sample_as<B: BatchWire>(
        &self,
        request: Request<pb::SampleRequest>,
    ) -> Result<Response<B>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let sampler = self.sampler("", &request.into_inner())?;
        Ok(Response::new(blocking(move || sampler.batch::<B>()).await?))
    }

    /// `SampleStream`, its batches as `B`.
    pub(crate) async fn sample_stream_as<B: BatchWire>(
        &self,
        request: Request<pb::SampleStreamRequest>,
    ) -> Result<Response<Batches<B>>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let request = request.into_inner();
        let sampler = self.sampler("batch.", &request.batch.unwrap_or_default())?;
        let in_flight = match request.max_in_flight {
            0 => DEFAULT_SAMPLE_IN_FLIGHT,
            n => n,
        };
        within(
            "max_in_flight",
            u64::from(in_flight),
            u64::from(self.limits.max_sample_in_flight),
            "limits.max_sample_in_flight",
        )?;
        let permit = self.sample_stream_permit()?;
        // The channel holds what is ready ahead of the client; the thread samples the next
        // batch meanwhile, and stops when the client has gone (the receiver is dropped).
        let (batches, rx) = mpsc::channel(in_flight as usize);
        send_batches(sampler, batches, permit, request.batches);
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    /// `SampleOnDemand`, its batches as `B`.
    pub(crate) async fn sample_on_demand_as<B: BatchWire>(
        &self,
        request: Request<Streaming<pb::SampleCreditRequest>>,
    ) -> Result<Response<Batches<B>>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        // The permit first: a call that never sends its first request holds one too, so
        // `max_sample_streams` bounds those as well.
        let permit = self.sample_stream_permit()?;
        let mut inbound = request.into_inner();
        let first = inbound
            .message()
            .await
            .map_err(|status| oversize_as_resource_exhausted("SampleOnDemand", status))?
            .ok_or_else(|| {
                Status::invalid_argument(
                    "the stream ended before its first request (which names the batches)",
                )
            })?;
        let first_credits = credits_of(&first, true)?;
        let batch = first.batch.as_ref().ok_or_else(|| {
            Status::invalid_argument("field `batch`: missing in the stream's first request")
        })?;
        let sampler = self.sampler("batch.", batch)?;
        let batches = OnDemand::<B>::new(
            inbound,
            sampler,
            first_credits,
            self.limits.max_sample_in_flight,
            permit,
        )?;
        Ok(Response::new(Box::pin(batches)))
    }

    /// One of the `limits.max_sample_streams` permits for a sample stream of either kind.
    fn sample_stream_permit(&self) -> Result<tokio::sync::OwnedSemaphorePermit, Status> {
        Arc::clone(&self.sample_streams)
            .try_acquire_owned()
            .map_err(|_| {
                Status::resource_exhausted(format!(
                    "{} sample streams are open, this server's limit \
                     (replay.limits.max_sample_streams)",
                    self.limits.max_sample_streams
                ))
            })
    }

    /// Checks a `Sample` request (its fields named after `prefix`) against the bounds.
    fn sampler(&self, prefix: &str, request: &pb::SampleRequest) -> Result<Sampler, Status> {
        let table = Arc::clone(self.store.table(&request.table)?);
        let limits = &self.limits;
        let batch = u64::from(request.batch_size);
        let batch_size = format!("{prefix}batch_size");
        if batch == 0 {
            return Err(Status::invalid_argument(format!(
                "field `{batch_size}`: must be at least 1"
            )));
        }
        within(
            &batch_size,
            batch,
            u64::from(limits.max_sample_batch),
            "limits.max_sample_batch",
        )?;
        // Both observations of every item, plus room for the bookkeeping fields.
        let item_bytes = 2 * table.config().shape.observation_bytes() + 256;
        within(
            &batch_size,
            batch,
            self.max_message_bytes as u64 / item_bytes,
            "max_message_bytes / the table's item size",
        )?;
        within(
            &format!("{prefix}timeout_ms"),
            u64::from(request.timeout_ms),
            u64::from(limits.max_sample_timeout_ms),
            "limits.max_sample_timeout_ms",
        )?;
        Ok(Sampler {
            table,
            batch_size: request.batch_size as usize,
            timeout: Duration::from_millis(u64::from(request.timeout_ms)),
        })
    }

    /// One `UpdatePriorities` request, unary or streamed: validated, then applied.
    fn apply_updates(
        &self,
        request: &pb::UpdatePrioritiesRequest,
    ) -> Result<pb::UpdatePrioritiesResponse, Status> {
        let table = self.store.table(&request.table)?;
        within(
            "updates",
            request.updates.len() as u64,
            self.limits.max_priority_updates as u64,
            "limits.max_priority_updates",
        )?;
        let updates: Vec<(u64, f64)> = request
            .updates
            .iter()
            .map(|u| (u.key, u.priority))
            .collect();
        let report = table.update_priorities(&updates)?;
        Ok(pb::UpdatePrioritiesResponse {
            updated: report.updated as u32,
            unknown_keys: report.unknown_keys,
        })
    }
}

/// A `SampleStream`'s sampling thread: draws and sends `wanted` batches (0: until the client
/// goes), holding `permit` (one of `limits.max_sample_streams`); it stops early when the
/// client has gone (the receiver is dropped) or after sending a batch that failed.
fn send_batches<B: BatchWire>(
    sampler: Sampler,
    batches: mpsc::Sender<Result<B, Status>>,
    permit: tokio::sync::OwnedSemaphorePermit,
    wanted: u64,
) {
    tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let mut sent = 0u64;
        while wanted == 0 || sent < wanted {
            let batch = sampler.batch::<B>().map_err(Status::from);
            let failed = batch.is_err();
            if let Err(status) = &batch {
                debug!(sent, %status, "sample stream ended");
            }
            if batches.blocking_send(batch).is_err() || failed {
                break;
            }
            sent += 1;
        }
    });
}

/// The credits of one `SampleOnDemand` request (`first`: the stream's first), checked: at
/// least one, and the batches named in the first request only.
pub(crate) fn credits_of(request: &pb::SampleCreditRequest, first: bool) -> Result<u32, Status> {
    if request.credits == 0 {
        return Err(Status::invalid_argument(
            "field `credits`: must be at least 1",
        ));
    }
    if !first && request.batch.is_some() {
        return Err(Status::invalid_argument(
            "field `batch`: set in the stream's first request only",
        ));
    }
    Ok(request.credits)
}

/// Checks `value` of request field `field` against this server's `bound` (config key
/// `replay.<key>`): INVALID_ARGUMENT naming both when it is over.
pub(crate) fn within(field: &str, value: u64, bound: u64, key: &str) -> Result<(), Status> {
    if value > bound {
        Err(Status::invalid_argument(format!(
            "field `{field}`: {value} is over this server's limit of {bound} (replay.{key})"
        )))
    } else {
        Ok(())
    }
}

/// tonic reports an inbound message over the decoding limit as OUT_OF_RANGE; gRPC's
/// convention for a message too large is RESOURCE_EXHAUSTED.
pub(crate) fn oversize_as_resource_exhausted(what: &str, status: Status) -> Status {
    if status.code() == tonic::Code::OutOfRange {
        Status::resource_exhausted(format!("{what} request too large: {}", status.message()))
    } else {
        status
    }
}

/// `f` on a blocking thread (it may wait for the rate limiter), its error, or the thread's
/// failure, as a status.
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ReplayError> + Send + 'static,
) -> Result<T, Status> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Status::internal(format!("replay worker failed: {e}")))?
        .map_err(Status::from)
}

#[tonic::async_trait]
impl Replay for ReplayService {
    type InsertStream = Acks;

    async fn insert(
        &self,
        request: Request<Streaming<pb::InsertRequest>>,
    ) -> Result<Response<Self::InsertStream>, Status> {
        self.insert_as(request).await
    }

    async fn sample(
        &self,
        request: Request<pb::SampleRequest>,
    ) -> Result<Response<pb::SampleResponse>, Status> {
        self.sample_as(request).await
    }

    type SampleStreamStream = Batches<pb::SampleResponse>;

    async fn sample_stream(
        &self,
        request: Request<pb::SampleStreamRequest>,
    ) -> Result<Response<Self::SampleStreamStream>, Status> {
        self.sample_stream_as(request).await
    }

    type SampleOnDemandStream = Batches<pb::SampleResponse>;

    async fn sample_on_demand(
        &self,
        request: Request<Streaming<pb::SampleCreditRequest>>,
    ) -> Result<Response<Self::SampleOnDemandStream>, Status> {
        self.sample_on_demand_as(request).await
    }

    async fn update_priorities(
        &self,
        request: Request<pb::UpdatePrioritiesRequest>,
    ) -> Result<Response<pb::UpdatePrioritiesResponse>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        Ok(Response::new(self.apply_updates(&request.into_inner())?))
    }

    type UpdatePrioritiesStreamStream =
        Pin<Box<dyn Stream<Item = Result<pb::UpdatePrioritiesResponse, Status>> + Send>>;

    async fn update_priorities_stream(
        &self,
        request: Request<Streaming<pb::UpdatePrioritiesRequest>>,
    ) -> Result<Response<Self::UpdatePrioritiesStreamStream>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let mut inbound = request.into_inner();
        let (replies, rx) = mpsc::channel(UPDATE_REPLY_BUFFER);
        let service = self.clone();
        tokio::spawn(async move {
            let mut answered = 0u64;
            while let Some(message) = inbound.next().await {
                let reply = match message {
                    // A sum-tree update per key under the table's lock: microseconds, so
                    // on this task rather than a blocking thread.
                    Ok(request) => service.apply_updates(&request),
                    Err(status) => {
                        debug!(%status, answered, "priority-update stream ended");
                        Err(oversize_as_resource_exhausted("priority-update", status))
                    }
                };
                let failed = reply.is_err();
                if let Err(status) = &reply {
                    warn!(answered, %status, "priority updates refused");
                }
                if replies.send(reply).await.is_err() || failed {
                    break;
                }
                answered += 1;
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn info(
        &self,
        request: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoResponse>, Status> {
        self.tokens.admit(&request, Access::Read)?;
        let request = request.into_inner();
        let tables = if request.table.is_empty() {
            self.store
                .tables()
                .map(|t| pb::TableInfo::from(&t.info()))
                .collect()
        } else {
            vec![pb::TableInfo::from(
                &self.store.table(&request.table)?.info(),
            )]
        };
        Ok(Response::new(pb::InfoResponse { tables }))
    }

    async fn list_items(
        &self,
        request: Request<pb::ListItemsRequest>,
    ) -> Result<Response<pb::ListItemsResponse>, Status> {
        self.tokens.admit(&request, Access::Read)?;
        let request = request.into_inner();
        let table = self.store.table(&request.table)?;
        let order = match pb::list_items_request::Order::try_from(request.order) {
            Ok(pb::list_items_request::Order::Insertion) => ItemOrder::Insertion,
            Ok(pb::list_items_request::Order::Priority) => ItemOrder::Priority,
            Err(_) => {
                return Err(Status::invalid_argument(format!(
                    "field `order`: unknown value {}",
                    request.order
                )));
            }
        };
        within(
            "limit",
            u64::from(request.limit),
            u64::from(self.limits.max_list_items),
            "limits.max_list_items",
        )?;
        let limit = if request.limit == 0 {
            100.min(self.limits.max_list_items as usize)
        } else {
            request.limit as usize
        };
        let items = table
            .list(order, limit)
            .iter()
            .map(item_info_to_proto)
            .collect();
        Ok(Response::new(pb::ListItemsResponse { items }))
    }

    async fn priority_histogram(
        &self,
        request: Request<pb::PriorityHistogramRequest>,
    ) -> Result<Response<pb::PriorityHistogramResponse>, Status> {
        self.tokens.admit(&request, Access::Read)?;
        let request = request.into_inner();
        within(
            "bins",
            u64::from(request.bins),
            u64::from(self.limits.max_histogram_bins),
            "limits.max_histogram_bins",
        )?;
        let bins = match request.bins {
            0 => 10.min(self.limits.max_histogram_bins as usize),
            b => b as usize,
        };
        let bins = self
            .store
            .table(&request.table)?
            .histogram(bins)
            .into_iter()
            .map(|(lower, upper, count)| pb::HistogramBin {
                lower,
                upper,
                count,
            })
            .collect();
        Ok(Response::new(pb::PriorityHistogramResponse { bins }))
    }

    async fn get_item(
        &self,
        request: Request<pb::GetItemRequest>,
    ) -> Result<Response<pb::GetItemResponse>, Status> {
        self.tokens.admit(&request, Access::Read)?;
        let request = request.into_inner();
        let (info, transition) = self.store.table(&request.table)?.get(request.key)?;
        Ok(Response::new(pb::GetItemResponse {
            info: Some(item_info_to_proto(&info)),
            transition: Some(transition.to_proto()),
        }))
    }

    async fn checkpoint(
        &self,
        request: Request<pb::CheckpointRequest>,
    ) -> Result<Response<pb::CheckpointResponse>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let Some(checkpointer) = self.checkpointer.clone() else {
            return Err(Status::failed_precondition(
                "the server runs without a checkpoint directory",
            ));
        };
        let store = Arc::clone(&self.store);
        let summary = blocking(move || Ok(checkpointer.write(&store)?)).await?;
        Ok(Response::new(pb::CheckpointResponse {
            path: summary.path.display().to_string(),
            items: summary.items,
        }))
    }

    async fn reset(
        &self,
        request: Request<pb::ResetRequest>,
    ) -> Result<Response<pb::ResetResponse>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        self.store.table(&request.into_inner().table)?.reset();
        Ok(Response::new(pb::ResetResponse {}))
    }
}
