//! Weight broadcast: the learner's [`WeightBoard`] and its gRPC `Weights` service, and the
//! actors' [`WeightsFetcher`], which checks a chunked stream before it hands the weights on.

use std::pin::Pin;
use std::sync::{Arc, RwLock};

use bytes::Bytes;
use fa_ddqn_proto::learner::v1 as pb;
use fa_ddqn_replay::{Access, BearerToken, Tokens};
use fa_ddqn_training::config::WEIGHT_CHUNK_BYTES;
use pb::weights_client::WeightsClient;
use pb::weights_server::Weights;
use tokio_stream::{Stream, StreamExt};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Request, Response, Status};

/// Chunk size when a caller asks for none.
pub const DEFAULT_CHUNK_BYTES: usize = 1 << 20;
/// Largest weights file a fetcher accepts (the paper's ResNet-34 pair is about 170 MB).
pub const MAX_WEIGHTS_BYTES: u64 = 2 << 30;

/// One published version of the policy weights.
#[derive(Debug, Clone, PartialEq)]
pub struct PublishedWeights {
    /// Version, from 1, one more per publication.
    pub version: u64,
    /// Learner updates done at publication.
    pub updates: u64,
    /// The safetensors file.
    pub bytes: Bytes,
}

/// The newest published weights, shared between the learner loop and the service.
#[derive(Debug)]
pub struct WeightBoard {
    incarnation: u64,
    latest: RwLock<Option<PublishedWeights>>,
}

impl Default for WeightBoard {
    fn default() -> Self {
        Self::new()
    }
}

impl WeightBoard {
    /// An empty board with a fresh incarnation id (nonzero, distinct per process start).
    pub fn new() -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let incarnation = (nanos ^ (u64::from(std::process::id()) << 40)).max(1);
        Self {
            incarnation,
            latest: RwLock::new(None),
        }
    }

    /// This learner process's id.
    pub fn incarnation(&self) -> u64 {
        self.incarnation
    }

    /// Makes `weights` the newest version. Versions must increase: an older or equal one is
    /// ignored and `false` returned.
    pub fn publish(&self, weights: PublishedWeights) -> bool {
        let mut latest = self.latest.write().unwrap_or_else(|e| e.into_inner());
        if latest
            .as_ref()
            .is_some_and(|l| l.version >= weights.version)
        {
            return false;
        }
        *latest = Some(weights);
        true
    }

    /// The newest version, if any.
    pub fn latest(&self) -> Option<PublishedWeights> {
        self.latest
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

/// The `Weights` gRPC service over a board.
#[derive(Debug, Clone)]
pub struct WeightsService {
    board: Arc<WeightBoard>,
    tokens: Tokens,
}

impl WeightsService {
    /// Serves `board`; with `tokens` set, `Latest` needs the read-only or the read-write
    /// token and `Fetch` the read-write one.
    pub fn new(board: Arc<WeightBoard>, tokens: Tokens) -> Self {
        Self { board, tokens }
    }
}

#[tonic::async_trait]
impl Weights for WeightsService {
    async fn latest(
        &self,
        request: Request<pb::LatestRequest>,
    ) -> Result<Response<pb::LatestResponse>, Status> {
        self.tokens.admit(&request, Access::Read)?;
        let latest = self.board.latest();
        Ok(Response::new(match latest {
            Some(w) => pb::LatestResponse {
                version: w.version,
                updates: w.updates,
                total_bytes: w.bytes.len() as u64,
                incarnation: self.board.incarnation(),
            },
            None => pb::LatestResponse::default(),
        }))
    }

    type FetchStream = Pin<Box<dyn Stream<Item = Result<pb::WeightsChunk, Status>> + Send>>;

    async fn fetch(
        &self,
        request: Request<pb::FetchRequest>,
    ) -> Result<Response<Self::FetchStream>, Status> {
        self.tokens.admit(&request, Access::Write)?;
        let request = request.into_inner();
        let chunk = match request.chunk_bytes {
            0 => DEFAULT_CHUNK_BYTES,
            n if !WEIGHT_CHUNK_BYTES.contains(&n) => {
                return Err(Status::invalid_argument(format!(
                    "field `chunk_bytes`: must be 0 (the default, {DEFAULT_CHUNK_BYTES}) or between {} and {}, got {n}",
                    WEIGHT_CHUNK_BYTES.start(),
                    WEIGHT_CHUNK_BYTES.end()
                )));
            }
            n => n as usize,
        };
        let incarnation = self.board.incarnation();
        let chunks: Vec<Result<pb::WeightsChunk, Status>> = match self.board.latest() {
            Some(w)
                if request.have_incarnation != incarnation || w.version > request.have_version =>
            {
                let total = w.bytes.len() as u64;
                (0..w.bytes.len())
                    .step_by(chunk)
                    .map(|offset| {
                        let end = (offset + chunk).min(w.bytes.len());
                        Ok(pb::WeightsChunk {
                            version: w.version,
                            total_bytes: total,
                            offset: offset as u64,
                            data: w.bytes.slice(offset..end),
                            incarnation,
                            updates: w.updates,
                        })
                    })
                    .collect()
            }
            _ => Vec::new(),
        };
        Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
    }
}

/// Which weights: the learner process that published them and their version there.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WeightsId {
    /// The publishing learner process (see `weights.proto`).
    pub incarnation: u64,
    /// The version.
    pub version: u64,
}

/// Weights received by a fetcher.
#[derive(Debug, Clone, PartialEq)]
pub struct FetchedWeights {
    /// Which they are.
    pub id: WeightsId,
    /// The learner's updates when they were published.
    pub updates: u64,
    /// The safetensors file.
    pub bytes: Vec<u8>,
}

/// Why fetched weights were refused.
#[derive(Debug, thiserror::Error)]
pub enum FetchError {
    /// The call failed (the learner is away, or refused the request).
    #[error("weight service: {0}")]
    Status(#[from] Status),
    /// The stream broke the contract of `weights.proto`.
    #[error("weight stream: {0}")]
    Malformed(String),
}

/// An actor's client of the weight service.
#[derive(Debug, Clone)]
pub struct WeightsFetcher {
    client: WeightsClient<InterceptedService<Channel, BearerToken>>,
    chunk_bytes: u32,
}

impl WeightsFetcher {
    /// A client over `channel` asking for chunks of `chunk_bytes`, sending `token` with
    /// every call.
    pub fn new(channel: Channel, chunk_bytes: u32, token: BearerToken) -> Self {
        Self {
            client: WeightsClient::with_interceptor(channel, token)
                .max_decoding_message_size(chunk_bytes as usize + 4096),
            chunk_bytes,
        }
    }

    /// The newest weights unless `have` (the incarnation and version held, if any) is
    /// still the newest, checked to be one complete, contiguous file of one version.
    pub async fn fetch_newer(
        &mut self,
        have: Option<WeightsId>,
    ) -> Result<Option<FetchedWeights>, FetchError> {
        let have = have.unwrap_or_default();
        let mut stream = self
            .client
            .fetch(pb::FetchRequest {
                have_version: have.version,
                chunk_bytes: self.chunk_bytes,
                have_incarnation: have.incarnation,
            })
            .await?
            .into_inner();
        let mut assembled: Option<(WeightsId, u64, Vec<u8>)> = None;
        let mut updates = 0;
        while let Some(chunk) = stream.next().await {
            let chunk = chunk?;
            let (id, total, bytes) = assembled.get_or_insert_with(|| {
                updates = chunk.updates;
                let id = WeightsId {
                    incarnation: chunk.incarnation,
                    version: chunk.version,
                };
                (id, chunk.total_bytes, Vec::new())
            });
            if chunk.version != id.version
                || chunk.incarnation != id.incarnation
                || chunk.total_bytes != *total
            {
                return Err(FetchError::Malformed(format!(
                    "chunk of version {} / {} bytes inside a stream of version {} / {total} bytes",
                    chunk.version, chunk.total_bytes, id.version
                )));
            }
            if *total > MAX_WEIGHTS_BYTES {
                return Err(FetchError::Malformed(format!(
                    "{total} bytes announced, more than the {MAX_WEIGHTS_BYTES} accepted"
                )));
            }
            if chunk.offset != bytes.len() as u64 {
                return Err(FetchError::Malformed(format!(
                    "chunk at offset {} after {} bytes (chunks must be contiguous and in order)",
                    chunk.offset,
                    bytes.len()
                )));
            }
            if bytes.len() as u64 + chunk.data.len() as u64 > *total {
                return Err(FetchError::Malformed(format!(
                    "chunks exceed the announced {total} bytes"
                )));
            }
            bytes.extend_from_slice(&chunk.data);
        }
        match assembled {
            None => Ok(None),
            Some((id, total, bytes)) => {
                if bytes.len() as u64 != total {
                    return Err(FetchError::Malformed(format!(
                        "stream ended after {} of {total} bytes",
                        bytes.len()
                    )));
                }
                if id.incarnation == have.incarnation && id.version <= have.version {
                    return Err(FetchError::Malformed(format!(
                        "version {} is not newer than the {} asked past",
                        id.version, have.version
                    )));
                }
                Ok(Some(FetchedWeights { id, updates, bytes }))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_board_keeps_only_newer_versions() {
        let board = WeightBoard::default();
        assert!(board.latest().is_none());
        let w = |version| PublishedWeights {
            version,
            updates: version * 10,
            bytes: Bytes::from(vec![version as u8; 3]),
        };
        assert!(board.publish(w(2)));
        assert!(!board.publish(w(2)));
        assert!(!board.publish(w(1)));
        assert_eq!(board.latest().unwrap().version, 2);
        assert!(board.publish(w(3)));
        assert_eq!(board.latest().unwrap().updates, 30);
    }

    #[tokio::test]
    async fn fetches_need_the_read_write_token_and_latest_either() {
        let board = Arc::new(WeightBoard::default());
        let tokens = Tokens::new(Some("w-token".into()), Some("r-token".into())).unwrap();
        let service = WeightsService::new(Arc::clone(&board), tokens.clone());
        fn with<T>(mut token: BearerToken, request: T) -> Request<T> {
            let metadata = tonic::service::Interceptor::call(&mut token, Request::new(()))
                .unwrap()
                .into_parts()
                .0;
            let mut request = Request::new(request);
            *request.metadata_mut() = metadata;
            request
        }
        let fetch = pb::FetchRequest::default();
        let code = |r: Result<_, Status>| r.err().map(|s: Status| s.code());
        let none = service.fetch(with(BearerToken::default(), fetch)).await;
        assert_eq!(code(none), Some(tonic::Code::Unauthenticated));
        let read = service.fetch(with(tokens.client(true), fetch)).await;
        assert_eq!(code(read), Some(tonic::Code::PermissionDenied));
        assert!(
            service
                .fetch(with(tokens.client(false), fetch))
                .await
                .is_ok()
        );
        let latest = service
            .latest(with(tokens.client(true), pb::LatestRequest::default()))
            .await;
        assert!(latest.is_ok());
    }

    #[tokio::test]
    async fn fetch_holds_chunk_sizes_to_the_bounds() {
        let board = Arc::new(WeightBoard::default());
        board.publish(PublishedWeights {
            version: 1,
            updates: 0,
            bytes: Bytes::from(vec![7u8; 3000]),
        });
        let service = WeightsService::new(Arc::clone(&board), Tokens::default());
        let fetch = |chunk_bytes| {
            service.fetch(Request::new(pb::FetchRequest {
                have_version: 0,
                chunk_bytes,
                have_incarnation: 0,
            }))
        };
        for bad in [1, 1023, WEIGHT_CHUNK_BYTES.end() + 1, u32::MAX] {
            let Err(status) = fetch(bad).await else {
                panic!("chunk_bytes {bad} was accepted");
            };
            assert_eq!(status.code(), tonic::Code::InvalidArgument);
            assert!(
                status.message().contains("`chunk_bytes`"),
                "{}",
                status.message()
            );
        }
        let Ok(stream) = fetch(1024).await else {
            panic!("1024 was refused");
        };
        let chunks: Vec<_> = stream.into_inner().collect().await;
        assert_eq!(chunks.len(), 3, "3000 bytes in chunks of 1024");
    }
}
