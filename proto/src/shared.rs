//! gRPC messages whose long `bytes` fields are not copied in user space: written as chunks
//! that share those fields' buffers ([`shared_frame`], for a server that hands them to HTTP/2
//! as they are), and read from the HTTP/2 frames they arrive in ([`SharedStreaming`], for a
//! client), so that a field which arrives as one frame is a slice of it.
//!
//! tonic's encoder copies every message into its buffer, and its `Streaming` copies every
//! frame into its buffer before decoding; for a sampled batch (8 × 0.7 MB at 224²) those
//! were the last copies between a table's items and the learner's tensors (README, The
//! replay server). The bytes on the wire are the same either way: a peer using tonic's
//! generated code reads and writes them unchanged.

use std::collections::VecDeque;
use std::marker::PhantomData;
use std::pin::Pin;
use std::task::{Context, Poll, ready};

use http_body::Body as HttpBody;
use prost::Message;
use prost::bytes::{Buf, BufMut, Bytes, BytesMut, buf::UninitSlice};
use tonic::body::Body;
use tonic::client::GrpcService;
use tonic::codec::{Codec as _, EncodeBody};
use tonic::codegen::http::{self, HeaderValue, Method, header, uri::PathAndQuery};
use tonic::codegen::tokio_stream::{Stream, StreamExt};
use tonic::{Code, Status};

use crate::codec::{Codec, DecodeFailure, short_name};

/// The path of the replay's `Insert` (`replay.proto`).
pub const INSERT_PATH: &str = "/fa_ddqn.replay.v1.Replay/Insert";
/// The path of the replay's unary `Sample` (`replay.proto`).
pub const SAMPLE_PATH: &str = "/fa_ddqn.replay.v1.Replay/Sample";
/// The path of the replay's `SampleStream`, for [`shared_streaming`].
pub const SAMPLE_STREAM_PATH: &str = "/fa_ddqn.replay.v1.Replay/SampleStream";
/// The path of the replay's `SampleOnDemand`, for [`shared_streaming`].
pub const SAMPLE_ON_DEMAND_PATH: &str = "/fa_ddqn.replay.v1.Replay/SampleOnDemand";

/// A `bytes` field of at least this many bytes is its own chunk in [`shared_frame`], sharing
/// the message's buffer; shorter ones are copied between them. The replay server frames
/// `EncodedSampleResponse`, whose one long field per item is its whole transition (0.7 MB at
/// 224²); in a `SampleResponse` at 224² the RGB, depth, similarity and fixture planes would
/// be shared and the occupancy bits (6 KiB) copied.
pub const SHARE_AT: usize = 16 << 10;

/// `message` as one gRPC message on the wire (the 5-byte prefix: not compressed, then its
/// length; then its encoding), in chunks whose concatenation is exactly what tonic's encoder
/// writes, but with every `Bytes` field of at least [`SHARE_AT`] bytes a chunk of its own
/// that shares the field's buffer instead of copying it (for the replay server's sampled
/// batch: each item's encoding as the table keeps it). A server that hands these chunks to
/// HTTP/2 as they are sends a batch without copying its planes in user space. OUT_OF_RANGE when the encoding is longer than
/// `max_bytes` (tonic's own encoder answers the same).
pub fn shared_frame(message: &impl Message, max_bytes: usize) -> Result<Vec<Bytes>, Status> {
    let len = message.encoded_len();
    let limit = max_bytes.min(u32::MAX as usize);
    if len > limit {
        return Err(Status::out_of_range(format!(
            "Error, encoded message length too large: found {len} bytes, the limit is: {limit} bytes"
        )));
    }
    let mut out = SharedChunks {
        chunks: Vec::new(),
        copied: BytesMut::with_capacity(HEADER_BYTES + len.min(SHARE_AT)),
    };
    out.copied.put_u8(0);
    out.copied.put_u32(len as u32);
    message.encode_raw(&mut out);
    out.flush();
    Ok(out.chunks)
}

/// A gRPC message's prefix: the compression flag and the length.
const HEADER_BYTES: usize = 5;

/// What [`shared_frame`] writes into: the chunks so far, and the copied bytes since the last.
struct SharedChunks {
    chunks: Vec<Bytes>,
    copied: BytesMut,
}

impl SharedChunks {
    fn flush(&mut self) {
        if !self.copied.is_empty() {
            self.chunks.push(self.copied.split().freeze());
        }
    }
}

// SAFETY: every method that writes through a raw slice is `BytesMut`'s own, on `copied`,
// unchanged; `put` only chooses between `copied.put` and keeping `src`'s bytes as a chunk.
#[allow(unsafe_code)]
unsafe impl BufMut for SharedChunks {
    fn remaining_mut(&self) -> usize {
        self.copied.remaining_mut()
    }

    unsafe fn advance_mut(&mut self, cnt: usize) {
        // SAFETY: the caller's promise (the `cnt` bytes of `chunk_mut` are initialised) is
        // about `copied`'s chunk, which `chunk_mut` returned.
        unsafe { self.copied.advance_mut(cnt) }
    }

    fn chunk_mut(&mut self) -> &mut UninitSlice {
        self.copied.chunk_mut()
    }

    fn put_slice(&mut self, src: &[u8]) {
        self.copied.put_slice(src);
    }

    /// prost writes a `Bytes` field with `put(field.clone())`: a long one becomes a chunk
    /// (`Bytes::copy_to_bytes` shares, it does not copy).
    fn put<T: Buf>(&mut self, mut src: T)
    where
        Self: Sized,
    {
        if src.remaining() >= SHARE_AT {
            self.flush();
            let shared = src.copy_to_bytes(src.remaining());
            self.chunks.push(shared);
        } else {
            self.copied.put(src);
        }
    }
}

/// Calls the streaming method at `path` (`/package.Service/Method`) of `service` with
/// `requests`, as tonic's generated client does, and reads its responses as
/// [`SharedStreaming`], each at most `max_message_bytes` long. An error the server answers
/// before any response (a trailers-only response) is this call's error.
pub async fn shared_streaming<S, Q, M>(
    service: &mut S,
    path: &'static str,
    requests: impl Stream<Item = Q> + Send + 'static,
    max_message_bytes: usize,
) -> Result<SharedStreaming<M>, Status>
where
    S: GrpcService<Body>,
    S::Error: Into<tonic::codegen::StdError>,
    S::ResponseBody: HttpBody<Data = Bytes> + Send + 'static,
    <S::ResponseBody as HttpBody>::Error: Into<tonic::codegen::StdError>,
    Q: Message + Send + 'static,
    M: Message + Default + DecodeFailure + 'static,
{
    std::future::poll_fn(|cx| service.poll_ready(cx))
        .await
        .map_err(|error| Status::from_error(error.into()))?;
    let encoder = Codec::<Q, M>::default().encoder();
    let body = EncodeBody::new_client(encoder, requests.map(Ok), None, None);
    let mut request = http::Request::new(Body::new(body));
    *request.method_mut() = Method::POST;
    *request.version_mut() = http::Version::HTTP_2;
    *request.uri_mut() = http::Uri::from(PathAndQuery::from_static(path));
    let headers = request.headers_mut();
    headers.insert(header::TE, HeaderValue::from_static("trailers"));
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/grpc"),
    );
    let response = service
        .call(request)
        .await
        .map_err(|error| Status::from_error(error.into()))?;
    if let Some(status) = Status::from_header_map(response.headers()) {
        if status.code() != Code::Ok {
            return Err(status);
        }
        // Trailers-only and OK: a stream of no messages.
        return Ok(SharedStreaming::new(Body::empty(), max_message_bytes, true));
    }
    if response.status() != http::StatusCode::OK {
        return Err(Status::unknown(format!(
            "HTTP status {} without a gRPC status",
            response.status()
        )));
    }
    Ok(SharedStreaming::new(
        Body::new(response.into_body()),
        max_message_bytes,
        false,
    ))
}

/// The responses of a streaming call, decoded from the frames of its body without gathering
/// them into one buffer first: a `bytes` field that lies within one frame is a slice of it
/// (a server that sends [`shared_frame`]'s chunks as frames sends each long field so); one
/// that spans frames is copied. Ends with the status in the trailers, as tonic's `Streaming`:
/// `Ok(None)` after OK, the error otherwise, and nothing after either.
pub struct SharedStreaming<M> {
    body: Body,
    frames: Frames,
    /// The length of the message being read, once its prefix is in.
    message_len: Option<usize>,
    max_message_bytes: usize,
    ended: bool,
    _message: PhantomData<fn() -> M>,
}

impl<M: Message + Default + DecodeFailure> SharedStreaming<M> {
    fn new(body: Body, max_message_bytes: usize, ended: bool) -> Self {
        Self {
            body,
            frames: Frames::default(),
            message_len: None,
            max_message_bytes,
            ended,
            _message: PhantomData,
        }
    }

    /// The next message; `None` once the stream ended with OK.
    pub async fn message(&mut self) -> Result<Option<M>, Status> {
        std::future::poll_fn(|cx| self.poll_message(cx)).await
    }

    fn poll_message(&mut self, cx: &mut Context<'_>) -> Poll<Result<Option<M>, Status>> {
        loop {
            if self.ended {
                return Poll::Ready(Ok(None));
            }
            match self.decode_one() {
                Ok(Some(message)) => return Poll::Ready(Ok(Some(message))),
                Ok(None) => {}
                Err(status) => return Poll::Ready(self.end(Err(status))),
            }
            match ready!(Pin::new(&mut self.body).poll_frame(cx)) {
                Some(Ok(frame)) => match frame.into_data() {
                    Ok(data) => self.frames.push(data),
                    Err(frame) => {
                        let status = frame
                            .trailers_ref()
                            .and_then(Status::from_header_map)
                            .unwrap_or_else(|| Status::internal("trailers without a grpc-status"));
                        return Poll::Ready(self.end_with(status));
                    }
                },
                Some(Err(status)) => return Poll::Ready(self.end(Err(status))),
                None => {
                    let status = Status::internal("the stream ended without a grpc-status");
                    return Poll::Ready(self.end(Err(status)));
                }
            }
        }
    }

    /// The end of the stream with `status` from its trailers.
    fn end_with(&mut self, status: Status) -> Result<Option<M>, Status> {
        if status.code() != Code::Ok {
            return self.end(Err(status));
        }
        if self.frames.remaining() > 0 || self.message_len.is_some() {
            return self.end(Err(Status::internal("Unexpected EOF decoding stream.")));
        }
        self.end(Ok(None))
    }

    fn end(&mut self, result: Result<Option<M>, Status>) -> Result<Option<M>, Status> {
        self.ended = true;
        self.frames = Frames::default();
        result
    }

    /// The next message when all of it is in.
    fn decode_one(&mut self) -> Result<Option<M>, Status> {
        let len = match self.message_len {
            Some(len) => len,
            None => {
                if self.frames.remaining() < HEADER_BYTES {
                    return Ok(None);
                }
                let flag = self.frames.get_u8();
                let len = self.frames.get_u32() as usize;
                if flag != 0 {
                    return Err(Status::internal(format!(
                        "protocol error: received message with compression flag {flag} on a stream without compression"
                    )));
                }
                if len > self.max_message_bytes {
                    return Err(Status::out_of_range(format!(
                        "Error, decoded message length too large: found {len} bytes, the limit is: {} bytes",
                        self.max_message_bytes
                    )));
                }
                self.message_len = Some(len);
                len
            }
        };
        if self.frames.remaining() < len {
            return Ok(None);
        }
        self.message_len = None;
        M::decode((&mut self.frames).take(len))
            .map(Some)
            .map_err(|error| {
                Status::new(
                    M::CODE,
                    format!("undecodable {}: {error}", short_name::<M>()),
                )
            })
    }
}

impl<M: Message + Default + DecodeFailure> Stream for SharedStreaming<M> {
    type Item = Result<M, Status>;

    fn poll_next(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.get_mut().poll_message(cx).map(Result::transpose)
    }
}

/// The frames received and not yet decoded, read as one buffer: `copy_to_bytes` of a range
/// within the first frame is a slice of it (prost reads a `Bytes` field so), otherwise a copy.
#[derive(Default)]
struct Frames {
    frames: VecDeque<Bytes>,
    remaining: usize,
}

impl Frames {
    fn push(&mut self, frame: Bytes) {
        if !frame.is_empty() {
            self.remaining += frame.len();
            self.frames.push_back(frame);
        }
    }
}

impl Buf for Frames {
    fn remaining(&self) -> usize {
        self.remaining
    }

    fn chunk(&self) -> &[u8] {
        self.frames.front().map_or(&[], |f| f.as_ref())
    }

    fn advance(&mut self, mut cnt: usize) {
        assert!(cnt <= self.remaining, "advanced past the frames received");
        self.remaining -= cnt;
        while cnt > 0 {
            let Some(front) = self.frames.front_mut() else {
                break;
            };
            if cnt < front.len() {
                front.advance(cnt);
                break;
            }
            cnt -= front.len();
            self.frames.pop_front();
        }
    }

    fn copy_to_bytes(&mut self, len: usize) -> Bytes {
        assert!(len <= self.remaining, "read past the frames received");
        match self.frames.front_mut() {
            Some(front) if front.len() >= len => {
                self.remaining -= len;
                let shared = front.split_to(len);
                if front.is_empty() {
                    self.frames.pop_front();
                }
                shared
            }
            _ => {
                let mut copied = BytesMut::with_capacity(len);
                copied.put((&mut *self).take(len));
                copied.freeze()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::v1 as replay;
    use http_body::Frame;
    use proptest::prelude::*;
    use tonic::codegen::http::HeaderMap;

    fn observation(side: u32, seed: u8) -> replay::Observation {
        let n = (side * side) as usize;
        let plane =
            |len: usize, k: u8| Bytes::from((0..len).map(|i| (i as u8) ^ k).collect::<Vec<_>>());
        replay::Observation {
            height: side,
            width: side,
            rgb: plane(3 * n, seed),
            depth_f16: plane(2 * n, seed.wrapping_add(1)),
            similarity: plane(n, seed.wrapping_add(2)),
            fixture: plane(n, seed.wrapping_add(3)),
            occupancy: plane(n.div_ceil(8), seed.wrapping_add(4)),
        }
    }

    fn batch(side: u32, items: u8) -> replay::SampleResponse {
        replay::SampleResponse {
            items: (0..items)
                .map(|i| replay::SampledItem {
                    transition: Some(replay::Transition {
                        state: Some(observation(side, i)),
                        next_state: Some(observation(side, i.wrapping_add(100))),
                        reward: f32::from(i) * 0.5,
                        ..Default::default()
                    }),
                    probability: 0.25,
                    weight: f64::from(i) + 1.0,
                    ..Default::default()
                })
                .collect(),
        }
    }

    /// The state of item `i` of `batch`.
    fn state_of(batch: &replay::SampleResponse, i: usize) -> &replay::Observation {
        batch.items[i]
            .transition
            .as_ref()
            .unwrap()
            .state
            .as_ref()
            .unwrap()
    }

    /// What tonic's encoder writes: the prefix, then prost's encoding.
    fn framed(message: &impl Message) -> Vec<u8> {
        let body = message.encode_to_vec();
        let mut out = vec![0];
        out.extend_from_slice(&(body.len() as u32).to_be_bytes());
        out.extend_from_slice(&body);
        out
    }

    #[test]
    fn the_intercepted_paths_are_the_generated_services() {
        let service = crate::replay::v1::replay_server::SERVICE_NAME;
        for (path, method) in [
            (INSERT_PATH, "Insert"),
            (SAMPLE_PATH, "Sample"),
            (SAMPLE_STREAM_PATH, "SampleStream"),
            (SAMPLE_ON_DEMAND_PATH, "SampleOnDemand"),
        ] {
            assert_eq!(path, format!("/{service}/{method}"));
        }
    }

    #[test]
    fn a_shared_frame_is_tonics_encoding_with_the_long_planes_shared() {
        let message = batch(224, 3);
        let chunks = shared_frame(&message, usize::MAX).unwrap();
        assert_eq!(chunks.concat(), framed(&message));
        let state = state_of(&message, 1);
        for (plane, shared) in [
            (&state.rgb, true),
            (&state.depth_f16, true),
            (&state.similarity, true),
            (&state.fixture, true),
            (&state.occupancy, false),
        ] {
            let found = chunks
                .iter()
                .any(|c| c.as_ptr() == plane.as_ptr() && c.len() == plane.len());
            assert_eq!(found, shared, "plane of {} bytes", plane.len());
        }
        // Per item four shared planes in each of two observations, and the copied bytes
        // around them: nothing of the batch is copied twice or left out.
        let shared: usize = chunks
            .iter()
            .filter(|c| c.len() >= SHARE_AT)
            .map(Bytes::len)
            .sum();
        assert_eq!(shared, 3 * 2 * 7 * 224 * 224);
    }

    /// `batch` with its items' transitions encoded, as a table keeps them.
    fn encoded(batch: &replay::SampleResponse) -> replay::EncodedSampleResponse {
        replay::EncodedSampleResponse {
            items: batch
                .items
                .iter()
                .map(|item| replay::EncodedSampledItem {
                    info: item.info,
                    transition: item
                        .transition
                        .as_ref()
                        .map(|t| Bytes::from(t.encode_to_vec()))
                        .unwrap_or_default(),
                    probability: item.probability,
                    weight: item.weight,
                })
                .collect(),
        }
    }

    #[test]
    fn an_encoded_batch_is_the_batchs_bytes_with_one_shared_chunk_per_transition() {
        let message = batch(224, 3);
        let wire = encoded(&message);
        assert_eq!(wire.encode_to_vec(), message.encode_to_vec());
        let chunks = shared_frame(&wire, usize::MAX).unwrap();
        assert_eq!(chunks.concat(), framed(&message));
        for item in &wire.items {
            let t = &item.transition;
            assert!(
                chunks
                    .iter()
                    .any(|c| c.as_ptr() == t.as_ptr() && c.len() == t.len()),
                "the transition's {} bytes are a chunk of their own",
                t.len()
            );
        }
        // Three transitions shared; the items' bookkeeping between them copied: 2 chunks per
        // item and the one before the first.
        assert_eq!(chunks.len(), 2 * 3 + 1);
    }

    #[test]
    fn a_small_message_is_one_copied_chunk_and_an_empty_one_its_prefix() {
        let message = batch(8, 2);
        let chunks = shared_frame(&message, usize::MAX).unwrap();
        assert_eq!(chunks.len(), 1);
        assert_eq!(chunks[0], framed(&message));
        let empty = shared_frame(&replay::SampleResponse::default(), usize::MAX).unwrap();
        assert_eq!(empty.concat(), [0, 0, 0, 0, 0]);
    }

    #[test]
    fn a_frame_over_the_limit_is_out_of_range_naming_both_lengths() {
        let message = batch(64, 2);
        let len = message.encoded_len();
        assert!(shared_frame(&message, len).is_ok());
        let status = shared_frame(&message, len - 1).unwrap_err();
        assert_eq!(status.code(), Code::OutOfRange);
        assert!(
            status.message().contains(&format!("found {len} bytes")),
            "{}",
            status.message()
        );
        assert!(status.message().contains(&format!("limit is: {}", len - 1)));
    }

    /// A response body of these frames, then these trailers (none: the body just ends).
    struct TestBody(VecDeque<Frame<Bytes>>);

    impl HttpBody for TestBody {
        type Data = Bytes;
        type Error = Status;

        fn poll_frame(
            self: Pin<&mut Self>,
            _: &mut Context<'_>,
        ) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
            Poll::Ready(self.get_mut().0.pop_front().map(Ok))
        }
    }

    fn trailers(code: Code, message: &str) -> Frame<Bytes> {
        let mut map = HeaderMap::new();
        Status::new(code, message).add_header(&mut map).unwrap();
        Frame::trailers(map)
    }

    /// Everything `frames` (then `end`) decodes to, up to and with the first error.
    fn read_all(
        frames: Vec<Bytes>,
        end: Option<Frame<Bytes>>,
        max: usize,
    ) -> (Vec<replay::SampleResponse>, Option<Status>) {
        let mut body: VecDeque<Frame<Bytes>> = frames.into_iter().map(Frame::data).collect();
        body.extend(end);
        let mut stream =
            SharedStreaming::<replay::SampleResponse>::new(Body::new(TestBody(body)), max, false);
        let mut cx = Context::from_waker(std::task::Waker::noop());
        let mut messages = Vec::new();
        loop {
            match stream.poll_message(&mut cx) {
                Poll::Ready(Ok(Some(m))) => messages.push(m),
                Poll::Ready(Ok(None)) => return (messages, None),
                Poll::Ready(Err(status)) => {
                    // Nothing after an error.
                    assert!(matches!(
                        stream.poll_message(&mut cx),
                        Poll::Ready(Ok(None))
                    ));
                    return (messages, Some(status));
                }
                Poll::Pending => panic!("a body that is always ready"),
            }
        }
    }

    #[test]
    fn shared_frames_read_back_with_their_long_planes_as_slices_of_the_frames() {
        let (a, b) = (batch(224, 2), batch(224, 3));
        let mut frames = shared_frame(&a, usize::MAX).unwrap();
        frames.extend(shared_frame(&b, usize::MAX).unwrap());
        let (read, error) = read_all(frames, Some(trailers(Code::Ok, "")), usize::MAX);
        assert!(error.is_none(), "{error:?}");
        assert_eq!(read, [a.clone(), b]);
        let sent = state_of(&a, 1);
        let got = state_of(&read[0], 1);
        assert_eq!(
            got.rgb.as_ptr(),
            sent.rgb.as_ptr(),
            "the frame's bytes, not a copy"
        );
        assert_eq!(got.fixture.as_ptr(), sent.fixture.as_ptr());
        assert_ne!(
            got.occupancy.as_ptr(),
            sent.occupancy.as_ptr(),
            "copied when sent"
        );
    }

    #[test]
    fn the_stream_ends_with_its_status_and_refuses_what_it_cannot_read() {
        let one = shared_frame(&batch(16, 1), usize::MAX).unwrap().concat();
        let frames = |bytes: &[u8]| vec![Bytes::copy_from_slice(bytes)];
        // An error status after a message: the message, then the error.
        let (read, error) = read_all(frames(&one), Some(trailers(Code::Aborted, "gone")), 1 << 20);
        assert_eq!(read.len(), 1);
        let error = error.unwrap();
        assert_eq!((error.code(), error.message()), (Code::Aborted, "gone"));
        // OK with half a message left: the message is lost, and said so.
        let (read, error) = read_all(frames(&one[..40]), Some(trailers(Code::Ok, "")), 1 << 20);
        assert!(read.is_empty());
        assert!(error.unwrap().message().contains("Unexpected EOF"));
        // No trailers at all.
        let (_, error) = read_all(frames(&one), None, 1 << 20);
        assert_eq!(error.unwrap().code(), Code::Internal);
        // Longer than the limit: refused from its prefix, before it is read.
        let (_, error) = read_all(frames(&one[..5]), None, one.len() - 6);
        let error = error.unwrap();
        assert_eq!(error.code(), Code::OutOfRange);
        assert!(
            error
                .message()
                .contains(&format!("found {} bytes", one.len() - 5))
        );
        // A compressed message on a stream without compression.
        let mut compressed = one.clone();
        compressed[0] = 1;
        let (_, error) = read_all(frames(&compressed), None, 1 << 20);
        assert!(error.unwrap().message().contains("compression flag 1"));
        // Bytes that are not the message: the response's code for an undecodable one.
        let mut garbage = one[..5].to_vec();
        garbage.extend(std::iter::repeat_n(0xff, one.len() - 5));
        let (_, error) = read_all(frames(&garbage), None, 1 << 20);
        let error = error.unwrap();
        assert_eq!(error.code(), Code::Internal);
        assert!(
            error.message().starts_with("undecodable SampleResponse"),
            "{}",
            error.message()
        );
    }

    proptest! {
        /// Whatever a transition holds (scalars at proto3's defaults too), its encoded item
        /// writes what the item does, once its observations have a size.
        #[test]
        fn an_encoded_item_is_the_items_bytes(
            side in 1u32..12,
            reward in prop_oneof![Just(0.0f32), -1.0f32..1.0],
            terminal: bool,
            actor in "[a-z]{0,4}",
            episode in prop_oneof![Just(0u64), any::<u64>()],
            step in prop_oneof![Just(0u32), any::<u32>()],
            probability in 0.0f64..=1.0,
            weight in 0.0f64..=1.0,
            info in proptest::option::of((any::<u64>(), 0.0f64..10.0, any::<u32>())),
        ) {
            let item = replay::SampledItem {
                info: info.map(|(key, priority, times_sampled)| replay::ItemInfo {
                    key,
                    priority,
                    times_sampled,
                    ..Default::default()
                }),
                transition: Some(replay::Transition {
                    state: Some(observation(side, 1)),
                    action: Some(replay::Action { row: side / 2, col: 0, rotation: step % 3 }),
                    reward,
                    next_state: Some(observation(side, 2)),
                    terminal,
                    actor,
                    episode,
                    step,
                }),
                probability,
                weight,
            };
            let message = replay::SampleResponse { items: vec![item] };
            prop_assert_eq!(encoded(&message).encode_to_vec(), message.encode_to_vec());
        }
    }

    proptest! {
        /// However the bytes are cut into frames, the messages read back are the ones sent.
        #[test]
        fn any_framing_reads_back_the_messages_sent(
            cuts in proptest::collection::vec(1usize..40_000, 0..40),
            items in 0u8..3,
        ) {
            let messages = [batch(64, items), batch(8, 1), batch(96, 2)];
            let wire: Vec<u8> = messages
                .iter()
                .flat_map(|m| shared_frame(m, usize::MAX).unwrap().concat())
                .collect();
            let mut frames = Vec::new();
            let mut at = 0;
            for cut in cuts {
                let end = (at + cut).min(wire.len());
                frames.push(Bytes::copy_from_slice(&wire[at..end]));
                at = end;
            }
            frames.push(Bytes::copy_from_slice(&wire[at..]));
            let (read, error) = read_all(frames, Some(trailers(Code::Ok, "")), usize::MAX);
            prop_assert!(error.is_none(), "{:?}", error);
            prop_assert_eq!(read, messages.to_vec());
        }
    }
}
