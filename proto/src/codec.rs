//! The codec of every generated client and server: prost's, except that a request the
//! server cannot decode is the caller's error. tonic-prost answers any undecodable message
//! with INTERNAL; a server that receives bytes which are not a valid request answers
//! INVALID_ARGUMENT instead (the client sent them), while a client that cannot decode a
//! response still reports INTERNAL (the server broke the contract). Which side decodes is
//! known from the message type: [`DecodeFailure`] is implemented for each RPC's request and
//! response, so an RPC added to a `.proto` file does not compile until it is listed here.

use std::marker::PhantomData;

use prost::Message;
use tonic::codec::{BufferSettings, Codec as TonicCodec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::{Code, Status};
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

use crate::learner::v1 as weights;
use crate::policy::v1 as policy;
use crate::replay::v1 as replay;

/// The status code of a message that does not decode.
pub trait DecodeFailure {
    /// INVALID_ARGUMENT for requests (decoded by the server), INTERNAL for responses.
    const CODE: Code;
}

macro_rules! decode_failure {
    ($code:expr => $($message:ty),+ $(,)?) => {
        $(impl DecodeFailure for $message {
            const CODE: Code = $code;
        })+
    };
}

decode_failure!(Code::InvalidArgument =>
    replay::InsertRequest,
    replay::EncodedInsertRequest,
    replay::SampleRequest,
    replay::SampleStreamRequest,
    replay::SampleCreditRequest,
    replay::UpdatePrioritiesRequest,
    replay::InfoRequest,
    replay::ListItemsRequest,
    replay::PriorityHistogramRequest,
    replay::GetItemRequest,
    replay::CheckpointRequest,
    replay::ResetRequest,
    weights::LatestRequest,
    weights::FetchRequest,
    policy::StartSessionRequest,
    policy::StepRequest,
    policy::EndSessionRequest,
    policy::InfoRequest,
);
decode_failure!(Code::Internal =>
    replay::InsertResponse,
    replay::SampleResponse,
    replay::EncodedSampleResponse,
    replay::UpdatePrioritiesResponse,
    replay::InfoResponse,
    replay::ListItemsResponse,
    replay::PriorityHistogramResponse,
    replay::GetItemResponse,
    replay::CheckpointResponse,
    replay::ResetResponse,
    weights::LatestResponse,
    weights::WeightsChunk,
    policy::StartSessionResponse,
    policy::StepResponse,
    policy::EndSessionResponse,
    policy::InfoResponse,
);

/// prost's codec with [`DecodeFailure`]'s status codes (`codec_path` of `build.rs`).
#[derive(Debug)]
pub struct Codec<T, U>(ProstCodec<T, U>);

impl<T, U> Default for Codec<T, U> {
    fn default() -> Self {
        Self(ProstCodec::default())
    }
}

impl<T, U> TonicCodec for Codec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + DecodeFailure + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = SizedEncoder<T>;
    type Decoder = FailureDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        SizedEncoder(self.0.encoder())
    }

    fn decoder(&mut self) -> Self::Decoder {
        FailureDecoder(self.0.decoder(), PhantomData)
    }
}

/// prost's encoder, reserving the message's encoded length first: a message of megabytes (a
/// sampled batch, a weights chunk) is written with one copy into one allocation instead of
/// growing tonic's buffer by doubling (a copy of everything written so far at each step).
#[derive(Debug)]
pub struct SizedEncoder<T>(ProstEncoder<T>);

impl<T: Message> Encoder for SizedEncoder<T> {
    type Item = T;
    type Error = Status;

    fn encode(&mut self, item: T, buf: &mut EncodeBuf<'_>) -> Result<(), Status> {
        buf.reserve(item.encoded_len());
        self.0.encode(item, buf)
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.0.buffer_settings()
    }
}

/// prost's decoder, answering an undecodable message with `U`'s [`DecodeFailure::CODE`].
#[derive(Debug)]
pub struct FailureDecoder<U>(ProstDecoder<U>, PhantomData<U>);

impl<U: Message + Default + DecodeFailure> Decoder for FailureDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        self.0.decode(buf).map_err(|status| {
            if status.code() == Code::Internal {
                Status::new(
                    U::CODE,
                    format!("undecodable {}: {}", short_name::<U>(), status.message()),
                )
            } else {
                status
            }
        })
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.0.buffer_settings()
    }
}

/// `SampleRequest` for `fa_ddqn_proto::replay::v1::SampleRequest`.
pub(crate) fn short_name<U>() -> &'static str {
    let full = std::any::type_name::<U>();
    full.rsplit("::").next().unwrap_or(full)
}
