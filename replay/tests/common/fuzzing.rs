//! What the fuzz tests of the replay service (`replay/tests/fuzz.rs`) and of the learner's
//! weight service (`runtime/tests/weights_fuzz.rs`, by `#[path]`) share: a gRPC codec that
//! sends and receives message bodies as raw bytes (what a broken or hostile client puts on
//! the wire), a runner from a fixed seed, their runtime, and what counts as a precise answer.

use bytes::{Buf, BufMut, Bytes};
use proptest::prop_assert;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

/// A runner of `cases` cases from a fixed seed: CI tries the same cases every time, and a
/// failure names the case.
pub fn runner(cases: u32) -> TestRunner {
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha))
}

/// The runtime a fuzz test drives its server and client on (two workers).
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("cannot start the async runtime")
}

/// A status the server chose for the request, not a transport failure or a crash.
pub fn precise(code: Code) -> bool {
    !matches!(
        code,
        Code::Unknown | Code::Unavailable | Code::Cancelled | Code::DataLoss
    )
}

/// The answers to arbitrary bytes, by status code name (`OK` for a success).
pub type Answers = std::cell::RefCell<std::collections::BTreeMap<String, u32>>;

/// Counts the answer to a call of `rpc` with arbitrary bytes in `answers` and checks it: a
/// precise status, and never INTERNAL (undecodable bytes are the caller's error,
/// `fa_ddqn_proto::codec`).
pub fn tally_bytes_answer(
    answers: &Answers,
    rpc: &str,
    result: &Result<(), tonic::Status>,
) -> Result<(), TestCaseError> {
    let answer = match result {
        Ok(()) => "OK".to_string(),
        Err(status) => format!("{:?}", status.code()),
    };
    *answers.borrow_mut().entry(answer).or_insert(0) += 1;
    if let Err(status) = result {
        prop_assert!(precise(status.code()), "{rpc}: {status:?}");
        prop_assert!(status.code() != Code::Internal, "{rpc}: {status:?}");
    }
    Ok(())
}

/// Sends and receives message bodies as raw bytes.
#[derive(Debug, Clone, Default)]
pub struct RawCodec;

/// The encoder and decoder of [`RawCodec`].
#[derive(Debug, Clone, Default)]
pub struct RawBytes;

impl Encoder for RawBytes {
    type Item = Bytes;
    type Error = tonic::Status;
    fn encode(&mut self, item: Bytes, buf: &mut EncodeBuf<'_>) -> Result<(), Self::Error> {
        buf.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawBytes {
    type Item = Bytes;
    type Error = tonic::Status;
    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<Bytes>, Self::Error> {
        Ok(Some(buf.copy_to_bytes(buf.remaining())))
    }
}

impl Codec for RawCodec {
    type Encode = Bytes;
    type Decode = Bytes;
    type Encoder = RawBytes;
    type Decoder = RawBytes;
    fn encoder(&mut self) -> RawBytes {
        RawBytes
    }
    fn decoder(&mut self) -> RawBytes {
        RawBytes
    }
}
