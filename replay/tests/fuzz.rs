//! The replay service under arbitrary input, through a real server on 127.0.0.1: arbitrary
//! bytes as the message of every RPC (sent with a raw codec, as a broken or hostile client
//! would), and arbitrary well-formed messages (any sizes, counts, keys, floats, strings).
//! After every case the server still serves, each reply is a precise status, and no item
//! it acknowledged is gone.
//!
//! Cases per run, from a fixed seed: `BYTE_CASES` (256) byte strings of up to 511 bytes for
//! each of ten RPCs (all but `Reset`) and 6 × `MESSAGE_CASES` (1200) messages of six
//! request kinds (proptest, stable toolchain). `Reset` is left out of the byte cases: an empty or lucky byte string is a
//! valid `ResetRequest`, and a reset is a deletion the caller asked for.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;
#[path = "common/fuzzing.rs"]
mod fuzzing;

use std::sync::Arc;

use bytes::Bytes;
use common::{table_config, wire_transition};
use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_replay::{ReplayConfig, ReplayServer, ReplayStore, Tokens};
use fuzzing::{Answers, RawCodec, precise, runner, tally_bytes_answer};
use pb::replay_client::ReplayClient;
use proptest::prelude::*;
use tokio::net::TcpListener;
use tokio_stream::StreamExt;
use tonic::Code;
use tonic::transport::Channel;

/// Byte strings per RPC.
const BYTE_CASES: u32 = 256;
/// Well-formed messages per request kind.
const MESSAGE_CASES: u32 = 200;
/// Items stored before the fuzzing starts.
const PRELOADED: u64 = 6;

/// Every RPC that takes one message but `Reset`; `Insert` (a stream of them) beside.
const UNARY: [&str; 7] = [
    "Sample",
    "UpdatePriorities",
    "Info",
    "ListItems",
    "PriorityHistogram",
    "GetItem",
    "Checkpoint",
];

struct Fixture {
    runtime: tokio::runtime::Runtime,
    channel: Channel,
}

fn fixture() -> Fixture {
    let runtime = fuzzing::runtime();
    let config = ReplayConfig {
        tables: vec![table_config(10_000)],
        checkpoint_interval_s: 0,
        ..ReplayConfig::default()
    };
    let store = Arc::new(ReplayStore::new(&config).unwrap());
    let server = ReplayServer {
        store,
        config,
        checkpointer: None,
        tokens: Tokens::default(),
        tls: None,
    };
    let channel = runtime.block_on(async {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(server.serve(listener, std::future::pending()));
        let channel = Channel::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut client = ReplayClient::new(channel.clone());
        let inserts = (0..PRELOADED as u32).map(|i| pb::InsertRequest {
            table: String::new(),
            transition: Some(wire_transition(i)),
            priority: 1.0,
        });
        let mut acks = client
            .insert(tokio_stream::iter(inserts.collect::<Vec<_>>()))
            .await
            .unwrap()
            .into_inner();
        while let Some(ack) = acks.next().await {
            ack.unwrap();
        }
        channel
    });
    Fixture { runtime, channel }
}

impl Fixture {
    /// The table's size over gRPC: the server still answers.
    fn size(&self) -> u64 {
        self.runtime.block_on(async {
            let mut client = ReplayClient::new(self.channel.clone());
            client
                .info(pb::InfoRequest::default())
                .await
                .expect("the server stopped answering Info")
                .into_inner()
                .tables[0]
                .size
        })
    }
}

fn path(rpc: &str) -> tonic::codegen::http::uri::PathAndQuery {
    format!("/fa_ddqn.replay.v1.Replay/{rpc}").parse().unwrap()
}

#[test]
fn arbitrary_bytes_at_every_rpc_are_refused_precisely_and_lose_nothing() {
    let f = fixture();
    let tried = std::cell::Cell::new(0u32);
    let answers = Answers::default();
    for rpc in UNARY.iter().copied().chain([
        "Insert",
        "UpdatePrioritiesStream",
        "SampleOnDemand",
        "SampleStream",
    ]) {
        runner(BYTE_CASES)
            .run(&proptest::collection::vec(any::<u8>(), 0..512), |bytes| {
                tried.set(tried.get() + 1);
                let bytes = Bytes::from(bytes);
                let result: Result<(), tonic::Status> = f.runtime.block_on(async {
                    let mut grpc = tonic::client::Grpc::new(f.channel.clone());
                    grpc.ready().await.unwrap();
                    // A lucky byte string that is a valid first SampleOnDemand request grants at
                    // most `max_sample_in_flight` credits; the client's side then closes, and
                    // the stream ends once they are answered.
                    if matches!(rpc, "Insert" | "UpdatePrioritiesStream" | "SampleOnDemand") {
                        let request = tonic::Request::new(tokio_stream::iter(vec![bytes]));
                        let mut replies = grpc
                            .streaming(request, path(rpc), RawCodec)
                            .await?
                            .into_inner();
                        while let Some(reply) = replies.next().await {
                            reply?;
                        }
                        Ok(())
                    } else if rpc == "SampleStream" {
                        // A lucky byte string asks for batches until cancelled: read a few,
                        // then cancel by dropping the stream.
                        let request = tonic::Request::new(bytes);
                        let mut replies = grpc
                            .server_streaming(request, path(rpc), RawCodec)
                            .await?
                            .into_inner();
                        for _ in 0..4 {
                            match replies.next().await {
                                Some(reply) => reply.map(|_| ())?,
                                None => break,
                            }
                        }
                        Ok(())
                    } else {
                        grpc.unary(tonic::Request::new(bytes), path(rpc), RawCodec)
                            .await
                            .map(|_| ())
                    }
                });
                tally_bytes_answer(&answers, rpc, &result)?;
                // Random bytes never make a valid transition: nothing is added or lost.
                prop_assert_eq!(f.size(), PRELOADED, "{}", rpc);
                Ok(())
            })
            .unwrap();
    }
    assert_eq!(tried.get(), 11 * BYTE_CASES);
    eprintln!("{} byte strings: {:?}", tried.get(), answers.borrow());
}

/// A well-formed request of one of six kinds, with arbitrary values.
#[derive(Debug, Clone)]
enum Call {
    Sample(pb::SampleRequest),
    Update(pb::UpdatePrioritiesRequest),
    List(pb::ListItemsRequest),
    Histogram(pb::PriorityHistogramRequest),
    Get(pb::GetItemRequest),
    Insert(Box<pb::InsertRequest>),
}

fn table_name() -> impl Strategy<Value = String> {
    prop_oneof![3 => Just(String::new()), 1 => ".{0,12}"]
}

/// A count: half small (the valid path), half anything.
fn count() -> impl Strategy<Value = u32> {
    prop_oneof![0..40u32, any::<u32>()]
}

fn float() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-1.0),
        0.0..10.0f64
    ]
}

fn call() -> impl Strategy<Value = Call> {
    let sample = (table_name(), count(), 0..200u32).prop_map(|(table, batch_size, t)| {
        Call::Sample(pb::SampleRequest {
            table,
            batch_size,
            timeout_ms: t,
        })
    });
    let update = (
        table_name(),
        proptest::collection::vec((0..20u64, float()), 0..40),
    )
        .prop_map(|(table, updates)| {
            Call::Update(pb::UpdatePrioritiesRequest {
                table,
                updates: updates
                    .into_iter()
                    .map(|(key, priority)| pb::PriorityUpdate { key, priority })
                    .collect(),
            })
        });
    let list = (table_name(), count(), -2..4i32).prop_map(|(table, limit, order)| {
        Call::List(pb::ListItemsRequest {
            table,
            limit,
            order,
        })
    });
    let histogram = (table_name(), count())
        .prop_map(|(table, bins)| Call::Histogram(pb::PriorityHistogramRequest { table, bins }));
    let get = (table_name(), prop_oneof![0..20u64, any::<u64>()])
        .prop_map(|(table, key)| Call::Get(pb::GetItemRequest { table, key }));
    // A valid transition with one field broken, or none.
    let insert = (
        table_name(),
        prop_oneof![3 => 0.01..10.0f64, 1 => float()],
        0..8u32,
        any::<u32>(),
        any::<f32>(),
    )
        .prop_map(|(table, priority, broken, value, reward)| {
            let mut t = wire_transition(value % 97);
            let state = t.state.as_mut().unwrap();
            match broken {
                0 => state.height = value,
                1 => state.rgb = Bytes::from(vec![0u8; (value % 300) as usize]),
                2 => t.action.as_mut().unwrap().rotation = value,
                3 => t.reward = reward,
                4 => t.next_state = None,
                5 => state.occupancy = Bytes::new(),
                _ => {}
            }
            Call::Insert(Box::new(pb::InsertRequest {
                table,
                transition: Some(t),
                priority,
            }))
        });
    prop_oneof![sample, update, list, histogram, get, insert]
}

#[test]
fn arbitrary_well_formed_messages_get_precise_answers_and_lose_nothing() {
    let f = fixture();
    let mut runner = runner(6 * MESSAGE_CASES);
    let stored = std::cell::Cell::new(PRELOADED);
    let refused = std::cell::Cell::new(0u32);
    let tried = std::cell::Cell::new(0u32);
    runner
        .run(&call(), |call| {
            tried.set(tried.get() + 1);
            let result: Result<bool, tonic::Status> = f.runtime.block_on(async {
                let mut client =
                    ReplayClient::new(f.channel.clone()).max_decoding_message_size(64 << 20);
                match call.clone() {
                    Call::Sample(r) => client.sample(r).await.map(|_| false),
                    Call::Update(r) => client.update_priorities(r).await.map(|_| false),
                    Call::List(r) => client.list_items(r).await.map(|_| false),
                    Call::Histogram(r) => client.priority_histogram(r).await.map(|_| false),
                    Call::Get(r) => client.get_item(r).await.map(|_| false),
                    Call::Insert(r) => {
                        let mut acks = client
                            .insert(tokio_stream::iter(vec![*r]))
                            .await?
                            .into_inner();
                        let mut accepted = false;
                        while let Some(ack) = acks.next().await {
                            ack?;
                            accepted = true;
                        }
                        Ok(accepted)
                    }
                }
            });
            match &result {
                Ok(true) => stored.set(stored.get() + 1),
                Ok(false) => {}
                Err(status) => {
                    refused.set(refused.get() + 1);
                    prop_assert!(precise(status.code()), "{call:?}: {status:?}");
                    prop_assert!(status.code() != Code::Internal, "{call:?}: {status:?}");
                }
            }
            prop_assert_eq!(f.size(), stored.get(), "{:?}", call);
            Ok(())
        })
        .unwrap();
    assert_eq!(tried.get(), 6 * MESSAGE_CASES);
    eprintln!(
        "{} messages: {} refused, {} inserts stored",
        tried.get(),
        refused.get(),
        stored.get() - PRELOADED
    );
    assert!(
        refused.get() > 0,
        "no case was refused: the cases miss the checks"
    );
    assert!(
        stored.get() > PRELOADED,
        "no well-formed insert was accepted: the cases miss the valid path"
    );
}
