//! The `Replay` service on the wire: tonic's generated server for every method but `Insert`
//! and the three that sample (`Sample`, `SampleStream`, `SampleOnDemand`), which keep a
//! transition in one buffer from its arrival to the responses that carry it.
//!
//! tonic's encoder copies each message into its buffer before HTTP/2 sends it: for a sampled
//! batch (8 × 0.7 MB at 224²) that copy was about a quarter of the server process's time in
//! round 38's profile (README, The replay server). Here those methods go to the same handlers
//! ([`ReplayService`]'s: validation, tokens, permits and credits unchanged) with messages of
//! `encoded.proto`, which are the same bytes with a `Transition` as its encoding:
//! - `Insert` decodes `pb::EncodedInsertRequest` (tonic's server machinery, limits and
//!   errors as the generated server's): the table keeps the transition's bytes as they
//!   arrived, as its encoding, and the planes as slices of them.
//! - each sampled batch leaves as [`shared_frame`]'s chunks of a `pb::EncodedSampleResponse`:
//!   each item's transition is one chunk sharing the table's buffer, which h2 writes without
//!   copying, and the items' bookkeeping is copied between them (a batch of 8 is 17 DATA
//!   frames; one per plane was about 130, and slower, round 41).
//!
//! Clients see the same bytes as before.

use std::collections::VecDeque;
use std::convert::Infallible;
use std::pin::Pin;
use std::task::{Context, Poll, ready};

use bytes::Bytes;
use fa_ddqn_proto::codec::{Codec, DecodeFailure};
use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_proto::shared::{
    INSERT_PATH, SAMPLE_ON_DEMAND_PATH, SAMPLE_PATH, SAMPLE_STREAM_PATH, shared_frame,
};
use http_body::Frame;
use pb::replay_server::{ReplayServer, SERVICE_NAME};
use prost::Message;
use tokio_stream::Stream;
use tonic::body::Body;
use tonic::codec::{Codec as _, Streaming};
use tonic::codegen::http::{self, HeaderMap, HeaderValue, header};
use tonic::codegen::{BoxFuture, Service};
use tonic::server::NamedService;
use tonic::{Request, Response, Status};

use crate::service::{Acks, ReplayService};

/// The generated server with `Insert` answered by [`EncodedInsert`] and the three sampling
/// methods by [`SharedBatches`].
#[derive(Clone)]
pub(crate) struct SharedBuffers {
    service: ReplayService,
    generated: ReplayServer<ReplayService>,
    max_message_bytes: usize,
}

impl SharedBuffers {
    /// `service`, with messages of at most `max_message_bytes` either way (for the generated
    /// server's methods too).
    pub(crate) fn new(service: ReplayService, max_message_bytes: usize) -> Self {
        let generated = ReplayServer::new(service.clone())
            .max_decoding_message_size(max_message_bytes)
            .max_encoding_message_size(max_message_bytes);
        Self {
            service,
            generated,
            max_message_bytes,
        }
    }

    /// The request's body as a stream of `M`, held to the server's message limit. Compressed
    /// requests are refused as tonic refuses them on a server that accepts no compression.
    fn decoded<M>(&self, request: http::Request<Body>) -> Result<Request<Streaming<M>>, Status>
    where
        M: Message + Default + DecodeFailure + Send + 'static,
    {
        if let Some(encoding) = request.headers().get("grpc-encoding")
            && encoding != "identity"
        {
            return Err(Status::unimplemented(format!(
                "Content is compressed with `{}` which isn't supported",
                encoding.to_str().unwrap_or("(not text)")
            )));
        }
        let decoder = Codec::<pb::SampleResponse, M>::default().decoder();
        let limit = Some(self.max_message_bytes);
        Ok(Request::from_http(request.map(|body| {
            Streaming::new_request(decoder, body, None, limit)
        })))
    }

    /// The one message of a request whose method takes one (the rest as tonic's server
    /// reads it: a missing message is INTERNAL).
    async fn unary<M>(&self, request: http::Request<Body>) -> Result<Request<M>, Status>
    where
        M: Message + Default + DecodeFailure + Send + 'static,
    {
        let (metadata, extensions, mut messages) = self.decoded::<M>(request)?.into_parts();
        let message = messages
            .message()
            .await?
            .ok_or_else(|| Status::internal("Missing request message."))?;
        Ok(Request::from_parts(metadata, extensions, message))
    }

    async fn insert(self, request: http::Request<Body>) -> http::Response<Body> {
        let codec = Codec::<pb::InsertResponse, pb::EncodedInsertRequest>::default();
        let limit = Some(self.max_message_bytes);
        let mut grpc = tonic::server::Grpc::new(codec).apply_max_message_size_config(limit, limit);
        grpc.streaming(EncodedInsert(self.service), request).await
    }

    async fn sample(self, request: http::Request<Body>) -> http::Response<Body> {
        let response = match self.unary(request).await {
            Ok(request) => self.service.sample_as(request).await.map(|response| {
                let (metadata, batch, extensions) = response.into_parts();
                let once = tokio_stream::once(Ok(batch));
                Response::from_parts(metadata, once, extensions)
            }),
            Err(status) => Err(status),
        };
        self.respond(response)
    }

    async fn sample_stream(self, request: http::Request<Body>) -> http::Response<Body> {
        let response = match self.unary(request).await {
            Ok(request) => self.service.sample_stream_as(request).await,
            Err(status) => Err(status),
        };
        self.respond(response)
    }

    async fn sample_on_demand(self, request: http::Request<Body>) -> http::Response<Body> {
        let response = match self.decoded::<pb::SampleCreditRequest>(request) {
            Ok(request) => self.service.sample_on_demand_as(request).await,
            Err(status) => Err(status),
        };
        self.respond(response)
    }

    /// A handler's answer as tonic's server sends it (an error before any batch: a
    /// trailers-only response), its batches (one for `Sample`) as [`SharedBatches`].
    fn respond<S>(&self, response: Result<Response<S>, Status>) -> http::Response<Body>
    where
        S: Stream<Item = Result<pb::EncodedSampleResponse, Status>> + Send + 'static,
    {
        let response = match response {
            Ok(response) => response,
            Err(status) => return status.into_http(),
        };
        let (metadata, batches, extensions) = response.into_parts();
        let body = SharedBatches {
            batches: Box::pin(batches),
            chunks: VecDeque::new(),
            max_message_bytes: self.max_message_bytes,
            ended: false,
        };
        let mut http = http::Response::new(Body::new(body));
        *http.headers_mut() = metadata.into_headers();
        http.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/grpc"),
        );
        *http.extensions_mut() = extensions;
        http
    }
}

impl NamedService for SharedBuffers {
    const NAME: &'static str = SERVICE_NAME;
}

impl Service<http::Request<Body>> for SharedBuffers {
    type Response = http::Response<Body>;
    type Error = Infallible;
    type Future = BoxFuture<Self::Response, Infallible>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        Service::<http::Request<Body>>::poll_ready(&mut self.generated, cx)
    }

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        match request.uri().path() {
            INSERT_PATH => {
                let this = self.clone();
                Box::pin(async move { Ok(this.insert(request).await) })
            }
            SAMPLE_PATH => {
                let this = self.clone();
                Box::pin(async move { Ok(this.sample(request).await) })
            }
            SAMPLE_STREAM_PATH => {
                let this = self.clone();
                Box::pin(async move { Ok(this.sample_stream(request).await) })
            }
            SAMPLE_ON_DEMAND_PATH => {
                let this = self.clone();
                Box::pin(async move { Ok(this.sample_on_demand(request).await) })
            }
            _ => self.generated.call(request),
        }
    }
}

/// `Insert` for tonic's server machinery, its requests decoded as `pb::EncodedInsertRequest`.
struct EncodedInsert(ReplayService);

impl tonic::server::StreamingService<pb::EncodedInsertRequest> for EncodedInsert {
    type Response = pb::InsertResponse;
    type ResponseStream = Acks;
    type Future = BoxFuture<Response<Acks>, Status>;

    fn call(&mut self, request: Request<Streaming<pb::EncodedInsertRequest>>) -> Self::Future {
        let service = self.0.clone();
        Box::pin(async move { service.insert_as(request).await })
    }
}

/// A response body of sampled batches: each batch's chunks ([`shared_frame`]) in turn as DATA
/// frames, then the status in the trailers (OK when the batches end, the first error
/// otherwise), as tonic's encoder ends a stream.
struct SharedBatches {
    batches: Pin<Box<dyn Stream<Item = Result<pb::EncodedSampleResponse, Status>> + Send>>,
    /// What is left of the batch being sent.
    chunks: VecDeque<Bytes>,
    max_message_bytes: usize,
    /// The trailers are sent.
    ended: bool,
}

impl SharedBatches {
    fn trailers(&mut self, status: &Status) -> Frame<Bytes> {
        self.ended = true;
        let mut trailers = HeaderMap::new();
        // tonic percent-encodes the message; only undecodable details can fail here.
        if let Err(unsendable) = status.add_header(&mut trailers) {
            tracing::warn!(%unsendable, %status, "a sample stream's status left out of its trailers");
        }
        Frame::trailers(trailers)
    }
}

impl http_body::Body for SharedBatches {
    type Data = Bytes;
    type Error = Status;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        let this = self.get_mut();
        if let Some(chunk) = this.chunks.pop_front() {
            return Poll::Ready(Some(Ok(Frame::data(chunk))));
        }
        if this.ended {
            return Poll::Ready(None);
        }
        let frame = match ready!(this.batches.as_mut().poll_next(cx)) {
            Some(Ok(batch)) => match shared_frame(&batch, this.max_message_bytes) {
                Ok(chunks) => {
                    this.chunks = chunks.into();
                    match this.chunks.pop_front() {
                        Some(chunk) => Frame::data(chunk),
                        None => this.trailers(&Status::internal("an empty frame")),
                    }
                }
                Err(status) => this.trailers(&status),
            },
            Some(Err(status)) => this.trailers(&status),
            None => this.trailers(&Status::ok("")),
        };
        Poll::Ready(Some(Ok(frame)))
    }

    fn is_end_stream(&self) -> bool {
        self.ended && self.chunks.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::auth::Tokens;
    use crate::store::{ReplayConfig, ReplayStore};
    use std::sync::Arc;
    use std::time::Duration;
    use tonic::Code;

    fn sampling() -> SharedBuffers {
        let config = ReplayConfig::default();
        let store = Arc::new(ReplayStore::new(&config).expect("the default config is valid"));
        let service = ReplayService::new(
            store,
            None,
            Duration::from_millis(100),
            config.limits.clone(),
            config.max_message_bytes,
            Tokens::default(),
        );
        SharedBuffers::new(service, config.max_message_bytes)
    }

    async fn status_of(method: &str, compressed: bool) -> Status {
        let mut request = http::Request::builder().uri(format!("/{SERVICE_NAME}/{method}"));
        if compressed {
            request = request.header("grpc-encoding", "gzip");
        }
        let request = request.body(Body::default()).expect("a valid request");
        let response = sampling().call(request).await.expect("infallible");
        // Refused before any batch: a trailers-only response, the status in its headers.
        Status::from_header_map(response.headers()).expect("a status in the headers")
    }

    #[tokio::test]
    async fn a_compressed_request_is_unimplemented_and_one_without_a_message_internal() {
        for method in ["Sample", "SampleStream", "SampleOnDemand"] {
            let status = status_of(method, true).await;
            assert_eq!(status.code(), Code::Unimplemented, "{method}: {status:?}");
            assert!(status.message().contains("`gzip`"), "{}", status.message());
        }
        for method in ["Sample", "SampleStream"] {
            let status = status_of(method, false).await;
            assert_eq!(status.code(), Code::Internal, "{method}: {status:?}");
            assert_eq!(status.message(), "Missing request message.");
        }
        // The stream of credits ends before its first request, which names the batches.
        let status = status_of("SampleOnDemand", false).await;
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    }

    #[tokio::test]
    async fn other_methods_reach_the_generated_server() {
        // `Info` with no body: tonic's own server answers it (here: its missing message).
        let status = status_of("Info", false).await;
        assert_eq!(status.code(), Code::Internal, "{status:?}");
        assert_eq!(status.message(), "Missing request message.");
        let status = status_of("NoSuchMethod", false).await;
        assert_eq!(status.code(), Code::Unimplemented, "{status:?}");
    }
}
