//! The learner's `Weights` service under arbitrary input, through a real server on
//! 127.0.0.1: arbitrary bytes as the message of both RPCs (a raw codec, as a broken or
//! hostile client would send), and arbitrary well-formed `FetchRequest`s. After every case
//! the server still serves, each refusal is a precise status, and every stream it sends
//! reassembles to exactly the published file.
//!
//! Cases per run, from a fixed seed: 256 byte strings of up to 511 bytes for each RPC and
//! 512 `FetchRequest`s (proptest, stable toolchain).

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

#[path = "../../replay/tests/common/fuzzing.rs"]
mod fuzzing;

use std::sync::Arc;

use bytes::Bytes;
use fa_ddqn_proto::learner::v1 as pb;
use fa_ddqn_replay::Tokens;
use fa_ddqn_runtime::{PublishedWeights, WeightBoard, WeightsService};
use fuzzing::{Answers, RawCodec, runner, tally_bytes_answer};
use pb::weights_client::WeightsClient;
use pb::weights_server::WeightsServer;
use proptest::prelude::*;
use tokio_stream::StreamExt;
use tonic::Code;
use tonic::transport::Channel;

/// Byte strings per RPC.
const BYTE_CASES: u32 = 256;
/// Well-formed requests.
const MESSAGE_CASES: u32 = 512;
/// The published file: large enough for several chunks of the smallest size (1 KiB).
const FILE_BYTES: usize = 40_000;

struct Fixture {
    runtime: tokio::runtime::Runtime,
    channel: Channel,
    file: Bytes,
    incarnation: u64,
}

fn fixture() -> Fixture {
    let runtime = fuzzing::runtime();
    let file = Bytes::from(
        (0..FILE_BYTES)
            .map(|i| (i * 31 % 251) as u8)
            .collect::<Vec<_>>(),
    );
    let board = Arc::new(WeightBoard::new());
    board.publish(PublishedWeights {
        version: 3,
        updates: 30,
        bytes: file.clone(),
    });
    let incarnation = board.incarnation();
    let channel = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let service = WeightsServer::new(WeightsService::new(board, Tokens::default()));
        tokio::spawn(
            tonic::transport::Server::builder()
                .add_service(service)
                .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
        );
        Channel::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .unwrap()
    });
    Fixture {
        runtime,
        channel,
        file,
        incarnation,
    }
}

impl Fixture {
    /// The newest version over gRPC: the server still answers.
    fn version(&self) -> u64 {
        self.runtime.block_on(async {
            WeightsClient::new(self.channel.clone())
                .latest(pb::LatestRequest {})
                .await
                .expect("the server stopped answering Latest")
                .into_inner()
                .version
        })
    }
}

#[test]
fn arbitrary_bytes_at_both_rpcs_are_refused_precisely() {
    let f = fixture();
    let answers = Answers::default();
    for rpc in ["Latest", "Fetch"] {
        runner(BYTE_CASES)
            .run(&proptest::collection::vec(any::<u8>(), 0..512), |bytes| {
                let path = format!("/fa_ddqn.learner.v1.Weights/{rpc}")
                    .parse()
                    .unwrap();
                let result: Result<(), tonic::Status> = f.runtime.block_on(async {
                    let mut grpc = tonic::client::Grpc::new(f.channel.clone());
                    grpc.ready().await.unwrap();
                    let request = tonic::Request::new(Bytes::from(bytes));
                    let mut replies = grpc
                        .server_streaming(request, path, RawCodec)
                        .await?
                        .into_inner();
                    while let Some(reply) = replies.next().await {
                        reply?;
                    }
                    Ok(())
                });
                tally_bytes_answer(&answers, rpc, &result)?;
                prop_assert_eq!(f.version(), 3);
                Ok(())
            })
            .unwrap();
    }
    eprintln!("{} byte strings: {:?}", 2 * BYTE_CASES, answers.borrow());
}

#[test]
fn arbitrary_fetch_requests_get_the_whole_file_or_a_precise_refusal() {
    let f = fixture();
    let incarnation = prop_oneof![Just(f.incarnation), Just(0u64), any::<u64>()];
    let version = prop_oneof![0..5u64, any::<u64>()];
    let chunk = prop_oneof![Just(0u32), 1000..5000u32, any::<u32>()];
    let (whole, empty, refused) = (
        std::cell::Cell::new(0u32),
        std::cell::Cell::new(0u32),
        std::cell::Cell::new(0u32),
    );
    runner(MESSAGE_CASES)
        .run(
            &(version, chunk, incarnation),
            |(have_version, chunk_bytes, have_incarnation)| {
                let request = pb::FetchRequest {
                    have_version,
                    chunk_bytes,
                    have_incarnation,
                };
                let result: Result<Vec<pb::WeightsChunk>, tonic::Status> =
                    f.runtime.block_on(async {
                        let mut chunks = WeightsClient::new(f.channel.clone())
                            .max_decoding_message_size(64 << 20)
                            .fetch(request)
                            .await?
                            .into_inner();
                        let mut all = Vec::new();
                        while let Some(chunk) = chunks.next().await {
                            all.push(chunk?);
                        }
                        Ok(all)
                    });
                match result {
                    Err(status) => {
                        refused.set(refused.get() + 1);
                        prop_assert_eq!(status.code(), Code::InvalidArgument, "{:?}", status);
                        prop_assert!(status.message().contains("chunk_bytes"));
                    }
                    Ok(chunks) if chunks.is_empty() => {
                        empty.set(empty.get() + 1);
                        prop_assert!(have_incarnation == f.incarnation && have_version >= 3);
                    }
                    Ok(chunks) => {
                        whole.set(whole.get() + 1);
                        let mut file = Vec::new();
                        for c in &chunks {
                            prop_assert_eq!(c.offset as usize, file.len());
                            prop_assert_eq!((c.version, c.total_bytes), (3, FILE_BYTES as u64));
                            file.extend_from_slice(&c.data);
                        }
                        prop_assert_eq!(Bytes::from(file), f.file.clone());
                    }
                }
                prop_assert_eq!(f.version(), 3);
                Ok(())
            },
        )
        .unwrap();
    eprintln!(
        "{MESSAGE_CASES} requests: {} whole files, {} up to date, {} refused",
        whole.get(),
        empty.get(),
        refused.get()
    );
    assert!(whole.get() > 0 && empty.get() > 0 && refused.get() > 0);
}
