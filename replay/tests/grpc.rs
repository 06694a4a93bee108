//! The gRPC service against a real server on 127.0.0.1 with real clients.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::sync::Arc;
use std::time::Duration;

use common::{LARGE, table_config, transition_of, wire_transition};
use fa_ddqn_proto::replay::v1 as pb;
use fa_ddqn_replay::{
    Checkpointer, RateLimiterConfig, ReplayConfig, ReplayServer, ReplayStore, TableConfig, Tokens,
    TransitionWire,
};
use pb::replay_client::ReplayClient;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tokio_stream::StreamExt;
use tonic::Code;
use tonic::transport::Channel;

struct TestServer {
    addr: std::net::SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<()>,
}

impl TestServer {
    async fn start(
        config: ReplayConfig,
        checkpoints: Option<&std::path::Path>,
        restore: bool,
    ) -> Self {
        Self::start_with(config, checkpoints, restore, Tokens::default()).await
    }

    async fn start_with(
        config: ReplayConfig,
        checkpoints: Option<&std::path::Path>,
        restore: bool,
        tokens: Tokens,
    ) -> Self {
        let store = Arc::new(ReplayStore::new(&config).unwrap());
        let checkpointer = checkpoints.map(|dir| Checkpointer::new(dir, config.keep_checkpoints));
        if restore {
            Checkpointer::restore(&store, checkpoints.unwrap()).unwrap();
        }
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = oneshot::channel::<()>();
        let handle = ReplayServer {
            store: Arc::clone(&store),
            config,
            checkpointer,
            tokens,
            tls: None,
        };
        let task = tokio::spawn(async move {
            handle
                .serve(listener, async {
                    let _ = stopped.await;
                })
                .await
                .unwrap();
        });
        Self {
            addr,
            stop: Some(stop),
            task,
        }
    }

    async fn client(&self) -> ReplayClient<Channel> {
        ReplayClient::connect(format!("http://{}", self.addr))
            .await
            .unwrap()
            .max_decoding_message_size(64 << 20)
    }

    async fn stop(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        self.task.await.unwrap();
    }
}

fn config(tables: Vec<TableConfig>) -> ReplayConfig {
    ReplayConfig {
        tables,
        checkpoint_interval_s: 0,
        insert_timeout_ms: 200,
        ..ReplayConfig::default()
    }
}

fn insert_request(id: u32, priority: f64) -> pb::InsertRequest {
    pb::InsertRequest {
        table: String::new(),
        transition: Some(wire_transition(id)),
        priority,
    }
}

async fn insert_all(
    client: &mut ReplayClient<Channel>,
    requests: Vec<pb::InsertRequest>,
) -> Vec<Result<pb::InsertResponse, tonic::Status>> {
    let mut acks = client
        .insert(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let mut out = Vec::new();
    while let Some(ack) = acks.next().await {
        out.push(ack);
    }
    out
}

/// The first table's bookkeeping, as `Info` reports it.
async fn table_info(client: &mut ReplayClient<Channel>) -> pb::TableInfo {
    client
        .info(pb::InfoRequest::default())
        .await
        .unwrap()
        .into_inner()
        .tables
        .swap_remove(0)
}

#[tokio::test]
async fn insert_sample_update_round_trip() {
    let server = TestServer::start(config(vec![table_config(100)]), None, false).await;
    let mut client = server.client().await;
    let acks = insert_all(
        &mut client,
        (0..10)
            .map(|i| insert_request(i, 1.0 + f64::from(i)))
            .collect(),
    )
    .await;
    let keys: Vec<u64> = acks.iter().map(|a| a.as_ref().unwrap().key).collect();
    assert_eq!(
        acks.iter()
            .map(|a| a.as_ref().unwrap().sequence)
            .collect::<Vec<_>>(),
        (0..10).collect::<Vec<u64>>()
    );
    assert_eq!(keys, (1..=10).collect::<Vec<u64>>());

    let batch = client
        .sample(pb::SampleRequest {
            table: String::new(),
            batch_size: 4,
            timeout_ms: 1000,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(batch.items.len(), 4);
    for item in &batch.items {
        let key = item.info.as_ref().unwrap().key;
        let id = (key - 1) as u32;
        assert_eq!(
            item.transition.as_ref().unwrap(),
            &wire_transition(id),
            "the data comes back intact"
        );
        assert!(item.probability > 0.0 && item.weight > 0.0 && item.weight <= 1.0);
    }

    let updates = vec![
        pb::PriorityUpdate {
            key: keys[0],
            priority: 50.0,
        },
        pb::PriorityUpdate {
            key: 12345,
            priority: 1.0,
        },
    ];
    let report = client
        .update_priorities(pb::UpdatePrioritiesRequest {
            table: String::new(),
            updates,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((report.updated, report.unknown_keys), (1, vec![12345]));

    let top = client
        .list_items(pb::ListItemsRequest {
            table: String::new(),
            order: pb::list_items_request::Order::Priority as i32,
            limit: 1,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(top.items[0].key, keys[0]);
    let info = client
        .info(pb::InfoRequest::default())
        .await
        .unwrap()
        .into_inner();
    let table = &info.tables[0];
    assert_eq!((table.size, table.inserts, table.samples), (10, 10, 4));
    let item = client
        .get_item(pb::GetItemRequest {
            table: String::new(),
            key: keys[3],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(item.transition.unwrap(), wire_transition(3));
    let missing = client
        .get_item(pb::GetItemRequest {
            table: String::new(),
            key: 999,
        })
        .await
        .unwrap_err();
    assert_eq!(missing.code(), Code::NotFound);

    client
        .reset(pb::ResetRequest {
            table: String::new(),
        })
        .await
        .unwrap();
    let info = client
        .info(pb::InfoRequest::default())
        .await
        .unwrap()
        .into_inner();
    let table = &info.tables[0];
    assert_eq!((table.size, table.inserts, table.bytes), (0, 0, 0));
    server.stop().await;
}

#[tokio::test]
async fn a_sample_stream_sends_its_batches_stops_with_its_client_and_is_bounded() {
    let server = TestServer::start(config(vec![table_config(100)]), None, false).await;
    let mut client = server.client().await;
    let stream_request =
        |batch_size: u32, batches: u64, max_in_flight: u32| pb::SampleStreamRequest {
            batch: Some(pb::SampleRequest {
                table: String::new(),
                batch_size,
                timeout_ms: 50,
            }),
            batches,
            max_in_flight,
        };
    // An empty table: the first batch waits out its timeout and ends the stream.
    let mut stream = client
        .sample_stream(stream_request(2, 3, 0))
        .await
        .unwrap()
        .into_inner();
    let status = stream.next().await.unwrap().unwrap_err();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(stream.next().await.is_none());

    insert_all(
        &mut client,
        (0..10).map(|i| insert_request(i, 1.0)).collect(),
    )
    .await;
    let mut stream = client
        .sample_stream(stream_request(2, 3, 0))
        .await
        .unwrap()
        .into_inner();
    let mut sizes = Vec::new();
    while let Some(batch) = stream.next().await {
        let batch = batch.unwrap();
        for item in &batch.items {
            let id = (item.info.as_ref().unwrap().key - 1) as u32;
            assert_eq!(item.transition.as_ref().unwrap(), &wire_transition(id));
        }
        sizes.push(batch.items.len());
    }
    assert_eq!(sizes, vec![2, 2, 2]);

    // Until cancelled: the server samples ahead (`max_in_flight` batches, plus what the
    // client's HTTP/2 window takes) and stops once the client has gone.
    let before = table_info(&mut client).await.samples;
    let mut stream = client
        .sample_stream(stream_request(1, 0, 2))
        .await
        .unwrap()
        .into_inner();
    for _ in 0..5 {
        stream.next().await.unwrap().unwrap();
    }
    drop(stream);
    // Stopped: two readings 300 ms apart agree (within 10 s of the client's leaving, however
    // slow the machine).
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let after = loop {
        let after = table_info(&mut client).await.samples;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let later = table_info(&mut client).await.samples;
        if after == later {
            break after;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the server went on sampling for a client that left: {after} then {later}"
        );
    };
    assert!(after >= before + 5, "{before} then {after} items sampled");

    // Bounds, checked before anything is sampled.
    for (request, field) in [
        (stream_request(2, 1, 99), "max_in_flight"),
        (stream_request(0, 1, 1), "batch.batch_size"),
        (stream_request(5000, 1, 1), "batch.batch_size"),
    ] {
        let status = client.sample_stream(request).await.err().unwrap();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().contains(field), "{}", status.message());
    }
    server.stop().await;
}

#[tokio::test]
async fn a_sample_on_demand_stream_draws_one_batch_per_credit_after_the_updates_before_it() {
    let server = TestServer::start(config(vec![table_config(100)]), None, false).await;
    let mut client = server.client().await;
    let credit = |batch_size: Option<u32>, credits: u32| pb::SampleCreditRequest {
        batch: batch_size.map(|batch_size| pb::SampleRequest {
            table: String::new(),
            batch_size,
            timeout_ms: 50,
        }),
        credits,
    };
    let open = |first: pb::SampleCreditRequest| {
        let (credits, rx) = tokio::sync::mpsc::channel(4);
        credits.try_send(first).unwrap();
        (credits, tokio_stream::wrappers::ReceiverStream::new(rx))
    };
    // An empty table: the first batch waits out its timeout and ends the stream.
    let (_credits, requests) = open(credit(Some(1), 1));
    let mut stream = client
        .sample_on_demand(requests)
        .await
        .unwrap()
        .into_inner();
    let status = stream.message().await.unwrap_err();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");

    let acks = insert_all(
        &mut client,
        (0..10).map(|i| insert_request(i, 1.0)).collect(),
    )
    .await;
    let keys: Vec<u64> = acks.iter().map(|a| a.as_ref().unwrap().key).collect();
    let before = table_info(&mut client).await.samples;
    let (credits, requests) = open(credit(Some(1), 2));
    let mut stream = client
        .sample_on_demand(requests)
        .await
        .unwrap()
        .into_inner();
    for _ in 0..2 {
        let batch = stream.message().await.unwrap().unwrap();
        let item = &batch.items[0];
        let id = (item.info.as_ref().unwrap().key - 1) as u32;
        assert_eq!(item.transition.as_ref().unwrap(), &wire_transition(id));
    }
    // Nothing beyond the credits: no batch arrives and none is drawn.
    let waited = tokio::time::timeout(Duration::from_millis(300), stream.message()).await;
    assert!(waited.is_err(), "a batch came without a credit: {waited:?}");
    let after = table_info(&mut client).await.samples;
    assert_eq!(after, before + 2, "the server sampled ahead of its credits");

    // A credit granted after an update has been answered draws with the new priorities.
    client
        .update_priorities(pb::UpdatePrioritiesRequest {
            table: String::new(),
            updates: vec![pb::PriorityUpdate {
                key: keys[7],
                priority: 1e12,
            }],
        })
        .await
        .unwrap();
    for _ in 0..3 {
        credits.send(credit(None, 1)).await.unwrap();
        let batch = stream.message().await.unwrap().unwrap();
        assert_eq!(batch.items[0].info.as_ref().unwrap().key, keys[7]);
    }
    // The client closes its side: the outstanding credits are answered, then the stream ends.
    credits.send(credit(None, 2)).await.unwrap();
    drop(credits);
    let mut rest = 0;
    while let Some(batch) = stream.message().await.unwrap() {
        rest += batch.items.len();
    }
    assert_eq!(rest, 2);

    // Bounds of the first request, checked before anything is sampled.
    for (first, field) in [
        (credit(Some(1), 0), "credits"),
        (credit(None, 1), "batch"),
        (credit(Some(1), 99), "credits"),
        (credit(Some(0), 1), "batch.batch_size"),
        (credit(Some(5000), 1), "batch.batch_size"),
    ] {
        let (_credits, requests) = open(first);
        let status = client.sample_on_demand(requests).await.err().unwrap();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().contains(field), "{}", status.message());
    }
    // ... and of later ones: they end the stream with the status.
    for (later, field) in [
        (credit(Some(1), 1), "batch"),
        (credit(None, 0), "credits"),
        (credit(None, 99), "credits"),
    ] {
        let (credits, requests) = open(credit(Some(1), 1));
        let mut stream = client
            .sample_on_demand(requests)
            .await
            .unwrap()
            .into_inner();
        stream.message().await.unwrap().unwrap();
        credits.send(later).await.unwrap();
        let status = stream.message().await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().contains(field), "{}", status.message());
    }
    server.stop().await;
}

/// The fields of an encoded message in reverse order: as long as the message's encoding, and
/// a different one (`prost` writes them in field order).
fn fields_reversed(encoded: &[u8]) -> Vec<u8> {
    use prost::encoding::{WireType, decode_key, decode_varint};
    let mut rest = encoded;
    let mut fields = Vec::new();
    while !rest.is_empty() {
        let before = rest;
        let (_, wire_type) = decode_key(&mut rest).unwrap();
        let payload = match wire_type {
            WireType::Varint => {
                decode_varint(&mut rest).unwrap();
                0
            }
            WireType::ThirtyTwoBit => 4,
            WireType::SixtyFourBit => 8,
            WireType::LengthDelimited => decode_varint(&mut rest).unwrap() as usize,
            other => panic!("no {other:?} field in a transition"),
        };
        rest = &rest[payload..];
        fields.push(&before[..before.len() - rest.len()]);
    }
    fields.reverse();
    fields.concat()
}

#[tokio::test]
async fn an_inserted_transitions_bytes_are_kept_when_canonical_and_encoded_again_when_not() {
    use fa_ddqn_proto::codec::Codec;
    use fa_ddqn_proto::shared::{INSERT_PATH, SAMPLE_PATH};
    use prost::Message;
    use tonic::codegen::http::uri::PathAndQuery;

    let server = TestServer::start(config(vec![table_config(8)]), None, false).await;
    let channel = Channel::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    let canonical = wire_transition(1).encode_to_vec();
    let reordered = fields_reversed(&canonical);
    assert_ne!(reordered, canonical);
    assert_eq!(
        pb::Transition::decode(&reordered[..]).unwrap(),
        wire_transition(1)
    );
    // An unknown field (111, varint 1) after the transition's own: longer than canonical.
    let mut unknown = canonical.clone();
    unknown.extend_from_slice(&[0xf8, 0x06, 0x01]);
    let requests = [reordered.clone(), unknown, vec![0xff, 0xff]]
        .into_iter()
        .map(|bytes| pb::EncodedInsertRequest {
            table: String::new(),
            transition: bytes.into(),
            priority: 1.0,
        });
    grpc.ready().await.unwrap();
    let codec = Codec::<pb::EncodedInsertRequest, pb::InsertResponse>::default();
    let path = PathAndQuery::from_static(INSERT_PATH);
    let mut acks = grpc
        .streaming(
            tonic::Request::new(tokio_stream::iter(requests)),
            path,
            codec,
        )
        .await
        .unwrap()
        .into_inner();
    assert_eq!(acks.message().await.unwrap().unwrap().key, 1);
    assert_eq!(acks.message().await.unwrap().unwrap().key, 2);
    let refused = acks.message().await.unwrap_err();
    assert_eq!(refused.code(), Code::InvalidArgument, "{refused:?}");
    assert!(
        refused.message().contains("`transition`") && refused.message().contains("decode"),
        "{}",
        refused.message()
    );
    assert_eq!(table_info(&mut server.client().await).await.size, 2);
    // Each item's transition as the server sends it: the bytes that arrived, where they were
    // as long as canonical; the canonical encoding where they were not.
    let mut seen = std::collections::BTreeMap::new();
    for _ in 0..50 {
        grpc.ready().await.unwrap();
        let request = pb::SampleRequest {
            table: String::new(),
            batch_size: 2,
            timeout_ms: 1000,
        };
        let codec = Codec::<pb::SampleRequest, pb::EncodedSampleResponse>::default();
        let path = PathAndQuery::from_static(SAMPLE_PATH);
        let batch = grpc
            .unary(tonic::Request::new(request), path, codec)
            .await
            .unwrap()
            .into_inner();
        for item in batch.items {
            seen.insert(item.info.unwrap().key, item.transition.to_vec());
        }
        if seen.len() == 2 {
            break;
        }
    }
    assert_eq!(seen.get(&1), Some(&reordered));
    assert_eq!(seen.get(&2), Some(&canonical));
    server.stop().await;
}

#[tokio::test]
async fn large_batches_come_back_intact_from_every_sampling_method() {
    // Planes of 20-60 KiB: the server sends them from the items' buffers, not copied into
    // its encoder (`shared_buffers.rs`); what arrives must be what was inserted.
    let table = TableConfig {
        capacity: 8,
        shape: LARGE,
        ..TableConfig::default()
    };
    let server = TestServer::start(config(vec![table]), None, false).await;
    let mut client = server.client().await;
    let wire = |id: u32| transition_of(LARGE, id).to_proto();
    insert_all(
        &mut client,
        (0..4)
            .map(|id| pb::InsertRequest {
                table: String::new(),
                transition: Some(wire(id)),
                priority: 1.0,
            })
            .collect(),
    )
    .await;
    let request = pb::SampleRequest {
        table: String::new(),
        batch_size: 3,
        timeout_ms: 1000,
    };
    let intact = |batch: &pb::SampleResponse| {
        assert_eq!(batch.items.len(), 3);
        for item in &batch.items {
            let id = (item.info.as_ref().unwrap().key - 1) as u32;
            assert_eq!(item.transition.as_ref().unwrap(), &wire(id), "item {id}");
            assert!(item.probability > 0.0 && item.weight > 0.0);
        }
    };
    intact(&client.sample(request.clone()).await.unwrap().into_inner());
    let mut stream = client
        .sample_stream(pb::SampleStreamRequest {
            batch: Some(request.clone()),
            batches: 2,
            max_in_flight: 2,
        })
        .await
        .unwrap()
        .into_inner();
    let mut batches = 0;
    while let Some(batch) = stream.next().await {
        intact(&batch.unwrap());
        batches += 1;
    }
    assert_eq!(batches, 2);
    let credits = tokio_stream::iter([pb::SampleCreditRequest {
        batch: Some(request),
        credits: 2,
    }]);
    let mut stream = client.sample_on_demand(credits).await.unwrap().into_inner();
    for _ in 0..2 {
        intact(&stream.message().await.unwrap().unwrap());
    }
    server.stop().await;
}

#[tokio::test]
async fn streamed_priority_updates_are_answered_in_order_and_a_refused_one_ends_the_stream() {
    let server = TestServer::start(config(vec![table_config(100)]), None, false).await;
    let mut client = server.client().await;
    let acks = insert_all(
        &mut client,
        (0..4).map(|i| insert_request(i, 1.0)).collect(),
    )
    .await;
    let keys: Vec<u64> = acks.iter().map(|a| a.as_ref().unwrap().key).collect();
    let request = |updates: &[(u64, f64)]| pb::UpdatePrioritiesRequest {
        table: String::new(),
        updates: updates
            .iter()
            .map(|&(key, priority)| pb::PriorityUpdate { key, priority })
            .collect(),
    };
    let requests = vec![
        request(&[(keys[0], 50.0), (12345, 1.0)]),
        request(&[(keys[1], 7.0), (keys[2], 3.0)]),
        request(&[(keys[3], f64::NAN)]),
        request(&[(keys[3], 90.0)]),
    ];
    let mut replies = client
        .update_priorities_stream(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let mut answers = Vec::new();
    while let Some(reply) = replies.next().await {
        answers.push(reply);
    }
    assert_eq!(answers.len(), 3, "{answers:?}");
    let first = answers[0].as_ref().unwrap();
    assert_eq!(
        (first.updated, first.unknown_keys.clone()),
        (1, vec![12345])
    );
    assert_eq!(answers[1].as_ref().unwrap().updated, 2);
    let refused = answers[2].as_ref().unwrap_err();
    assert_eq!(refused.code(), Code::InvalidArgument);
    assert!(
        refused.message().contains("updates[0].priority"),
        "{}",
        refused.message()
    );

    // What was answered stays applied; nothing after the refused request was.
    let listed = client
        .list_items(pb::ListItemsRequest {
            table: String::new(),
            order: pb::list_items_request::Order::Priority as i32,
            limit: 4,
        })
        .await
        .unwrap()
        .into_inner()
        .items;
    let priorities: Vec<(u64, f64)> = listed.iter().map(|i| (i.key, i.priority)).collect();
    assert_eq!(
        priorities,
        vec![
            (keys[0], 50.0),
            (keys[1], 7.0),
            (keys[2], 3.0),
            (keys[3], 1.0)
        ]
    );

    // A stream naming a table that does not exist is refused the same way.
    let mut unknown = request(&[(keys[0], 2.0)]);
    unknown.table = "nope".into();
    let mut replies = client
        .update_priorities_stream(tokio_stream::iter(vec![unknown]))
        .await
        .unwrap()
        .into_inner();
    let status = replies.next().await.unwrap().unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(replies.next().await.is_none());
    server.stop().await;
}

#[tokio::test]
async fn bad_input_gets_precise_codes_and_loses_nothing() {
    let mut cfg = config(vec![table_config(100)]);
    cfg.max_message_bytes = 64 << 10;
    let server = TestServer::start(cfg, None, false).await;
    let mut client = server.client().await;
    assert!(
        insert_all(
            &mut client,
            vec![insert_request(0, 1.0), insert_request(1, 1.0)]
        )
        .await
        .iter()
        .all(Result::is_ok)
    );

    let check = |acks: Vec<Result<pb::InsertResponse, tonic::Status>>, code: Code, needle: &str| {
        let status = acks.into_iter().find_map(Result::err).expect("an error");
        assert_eq!(status.code(), code, "{status:?}");
        assert!(status.message().contains(needle), "{}", status.message());
    };
    let mut nan = insert_request(2, 1.0);
    nan.transition.as_mut().unwrap().reward = f32::NAN;
    check(
        insert_all(&mut client, vec![insert_request(3, 1.0), nan]).await,
        Code::InvalidArgument,
        "transition.reward",
    );
    check(
        insert_all(&mut client, vec![insert_request(4, f64::NAN)]).await,
        Code::InvalidArgument,
        "priority",
    );
    let mut shape = insert_request(5, 1.0);
    shape
        .transition
        .as_mut()
        .unwrap()
        .state
        .as_mut()
        .unwrap()
        .rgb = bytes::Bytes::from_static(b"xyz");
    check(
        insert_all(&mut client, vec![shape]).await,
        Code::InvalidArgument,
        "transition.state.rgb",
    );
    let mut empty = insert_request(6, 1.0);
    empty.transition = None;
    check(
        insert_all(&mut client, vec![empty]).await,
        Code::InvalidArgument,
        "transition",
    );
    let mut unknown = insert_request(7, 1.0);
    unknown.table = "nope".into();
    check(
        insert_all(&mut client, vec![unknown]).await,
        Code::InvalidArgument,
        "table",
    );

    // Over the 64 KiB message limit.
    let mut big = insert_request(8, 1.0);
    big.transition.as_mut().unwrap().actor = "x".repeat(100 << 10);
    let oversize = client.insert(tokio_stream::iter(vec![big])).await;
    let status = match oversize {
        Err(status) => status,
        Ok(response) => response.into_inner().next().await.unwrap().unwrap_err(),
    };
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    // A unary request over the limit is refused by tonic before the handler, as
    // OUT_OF_RANGE; the servers' layer answers RESOURCE_EXHAUSTED, tonic's message kept.
    let updates = (0..10_000)
        .map(|key| pb::PriorityUpdate { key, priority: 1.0 })
        .collect();
    let status = client
        .update_priorities(pb::UpdatePrioritiesRequest {
            table: String::new(),
            updates,
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(
        status.message().contains("request too large")
            && status.message().contains("message length too large"),
        "{}",
        status.message()
    );

    let err = client
        .update_priorities(pb::UpdatePrioritiesRequest {
            table: String::new(),
            updates: vec![pb::PriorityUpdate {
                key: 1,
                priority: f64::INFINITY,
            }],
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().contains("updates[0].priority"),
        "{}",
        err.message()
    );
    let err = client
        .sample(pb::SampleRequest {
            table: String::new(),
            batch_size: 0,
            timeout_ms: 0,
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);

    // Two good items, plus item 3 acknowledged before the NaN in its stream: nothing lost,
    // and the server keeps serving.
    let mut client = server.client().await;
    assert_eq!(table_info(&mut client).await.size, 3);
    server.stop().await;
}

#[tokio::test]
async fn a_client_that_disappears_mid_stream_keeps_what_was_acknowledged() {
    let server = TestServer::start(config(vec![table_config(100)]), None, false).await;
    let mut client = server.client().await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut acks = client
        .insert(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    for i in 0..3 {
        tx.send(insert_request(i, 1.0)).await.unwrap();
        acks.next().await.unwrap().unwrap();
    }
    drop(tx);
    drop(acks);
    drop(client);
    let mut client = server.client().await;
    assert_eq!(table_info(&mut client).await.size, 3);
    server.stop().await;
}

/// A server whose table samples from 3 items on, holding 2.
async fn two_short_of_sampling() -> (TestServer, ReplayClient<Channel>) {
    let table = TableConfig {
        rate_limiter: RateLimiterConfig {
            min_size_to_sample: 3,
            samples_per_insert: None,
            error_buffer: 0.0,
        },
        ..table_config(100)
    };
    let server = TestServer::start(config(vec![table]), None, false).await;
    let mut client = server.client().await;
    insert_all(
        &mut client,
        vec![insert_request(0, 1.0), insert_request(1, 1.0)],
    )
    .await;
    (server, client)
}

#[tokio::test]
async fn the_rate_limiter_blocks_a_sample_then_releases_it() {
    let (server, mut client) = two_short_of_sampling().await;
    let timed_out = client
        .sample(pb::SampleRequest {
            table: String::new(),
            batch_size: 1,
            timeout_ms: 50,
        })
        .await
        .unwrap_err();
    assert_eq!(timed_out.code(), Code::DeadlineExceeded);
    let mut sampler = server.client().await;
    let pending = tokio::spawn(async move {
        sampler
            .sample(pb::SampleRequest {
                table: String::new(),
                batch_size: 2,
                timeout_ms: 30_000,
            })
            .await
    });
    loop {
        let info = client
            .info(pb::InfoRequest::default())
            .await
            .unwrap()
            .into_inner();
        if info.tables[0]
            .rate_limiter
            .as_ref()
            .unwrap()
            .blocked_samples
            == 1
        {
            break;
        }
        tokio::task::yield_now().await;
    }
    insert_all(&mut client, vec![insert_request(2, 1.0)]).await;
    let batch = pending.await.unwrap().unwrap().into_inner();
    assert_eq!(batch.items.len(), 2);
    let info = client
        .info(pb::InfoRequest::default())
        .await
        .unwrap()
        .into_inner();
    let limiter = info.tables[0].rate_limiter.unwrap();
    assert_eq!(limiter.sample_timeouts, 1);
    assert!(limiter.sample_wait_seconds > 0.0);
    server.stop().await;
}

#[tokio::test]
async fn a_sample_on_demand_credit_the_rate_limiter_holds_waits_for_an_insert() {
    let (server, mut client) = two_short_of_sampling().await;
    let limiter = |info: pb::InfoResponse| info.tables[0].rate_limiter.unwrap();
    let (credits, rx) = tokio::sync::mpsc::channel(4);
    credits
        .send(pb::SampleCreditRequest {
            batch: Some(pb::SampleRequest {
                table: String::new(),
                batch_size: 2,
                timeout_ms: 30_000,
            }),
            credits: 1,
        })
        .await
        .unwrap();
    let mut stream = client
        .sample_on_demand(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    // The first credit's draw waits for the limiter (on a thread of its own) ...
    loop {
        let info = client.info(pb::InfoRequest::default()).await.unwrap();
        if limiter(info.into_inner()).blocked_samples == 1 {
            break;
        }
        tokio::task::yield_now().await;
    }
    // ... while the stream goes on taking credits.
    let more = pb::SampleCreditRequest {
        batch: None,
        credits: 1,
    };
    credits.send(more).await.unwrap();
    let waited = tokio::time::timeout(Duration::from_millis(100), stream.message()).await;
    assert!(waited.is_err(), "a batch came past the limiter: {waited:?}");
    insert_all(&mut client, vec![insert_request(2, 1.0)]).await;
    for _ in 0..2 {
        let batch = stream.message().await.unwrap().unwrap();
        assert_eq!(batch.items.len(), 2);
    }
    // One wait counted (the second credit's draw went through at once), no timeout.
    let info = client.info(pb::InfoRequest::default()).await.unwrap();
    let counted = limiter(info.into_inner());
    assert_eq!(
        (counted.blocked_samples, counted.sample_timeouts),
        (0, 0),
        "{counted:?}"
    );
    assert!(counted.sample_wait_seconds > 0.0, "{counted:?}");
    drop(credits);
    assert!(stream.message().await.unwrap().is_none());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_checkpoints_are_written_one_at_a_time() {
    // The periodic writer and any number of `Checkpoint` calls may overlap; each must get a
    // checkpoint of its own (no two with one sequence number, no shared temporary
    // directory), and none may leave partial files behind.
    let dir = tempfile::tempdir().unwrap();
    let calls = 8;
    let server = TestServer::start(
        ReplayConfig {
            keep_checkpoints: calls,
            ..config(vec![table_config(100)])
        },
        Some(dir.path()),
        false,
    )
    .await;
    let mut client = server.client().await;
    insert_all(
        &mut client,
        (0..20).map(|i| insert_request(i, 1.0)).collect(),
    )
    .await;
    let mut writers = tokio::task::JoinSet::new();
    for _ in 0..calls {
        let mut client = server.client().await;
        writers.spawn(async move { client.checkpoint(pb::CheckpointRequest {}).await });
    }
    let mut paths = std::collections::BTreeSet::new();
    while let Some(written) = writers.join_next().await {
        let written = written.unwrap().unwrap().into_inner();
        assert_eq!(written.items, 20);
        paths.insert(written.path);
    }
    assert_eq!(paths.len(), calls, "one checkpoint per call: {paths:?}");
    server.stop().await; // and a final one
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| n.starts_with("ckpt-")),
        "partial files left: {names:?}"
    );
    assert_eq!(names.len(), calls, "{names:?}");
    for path in &paths {
        let store = ReplayStore::new(&config(vec![table_config(100)])).unwrap();
        if std::path::Path::new(path).exists() {
            let report = Checkpointer::restore(&store, std::path::Path::new(path)).unwrap();
            assert!(report.refused.is_empty(), "{:?}", report.refused);
            assert_eq!(report.items, 20);
        }
    }
}

#[tokio::test]
async fn checkpoints_round_trip_and_a_corrupt_one_is_refused_for_the_last_good_one() {
    let dir = tempfile::tempdir().unwrap();
    let table = TableConfig {
        rate_limiter: RateLimiterConfig {
            min_size_to_sample: 1,
            samples_per_insert: Some(1.0),
            error_buffer: 100.0,
        },
        ..table_config(100)
    };
    let server = TestServer::start(config(vec![table.clone()]), Some(dir.path()), false).await;
    let mut client = server.client().await;
    insert_all(
        &mut client,
        (0..6)
            .map(|i| insert_request(i, f64::from(i) + 0.5))
            .collect(),
    )
    .await;
    client
        .sample(pb::SampleRequest {
            table: String::new(),
            batch_size: 3,
            timeout_ms: 0,
        })
        .await
        .unwrap();
    let first = client
        .checkpoint(pb::CheckpointRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(first.items, 6);
    let before = client
        .info(pb::InfoRequest::default())
        .await
        .unwrap()
        .into_inner();
    let listed = client
        .list_items(pb::ListItemsRequest {
            table: String::new(),
            order: 0,
            limit: 100,
        })
        .await
        .unwrap()
        .into_inner();
    insert_all(&mut client, vec![insert_request(6, 1.0)]).await;
    let second = client
        .checkpoint(pb::CheckpointRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(second.items, 7);
    server.stop().await; // writes a third, final checkpoint

    // Damage the newest checkpoint: the restore names the file and uses the previous one.
    let mut dirs: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    dirs.sort();
    let newest = dirs.last().unwrap().join("transitions.items");
    let len = std::fs::metadata(&newest).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&newest)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    let store = ReplayStore::new(&config(vec![table.clone()])).unwrap();
    let report = Checkpointer::restore(&store, dir.path()).unwrap();
    assert_eq!(report.refused.len(), 1);
    assert!(
        report.refused[0]
            .to_string()
            .contains(&newest.display().to_string()),
        "{}",
        report.refused[0]
    );
    assert_eq!(report.path.display().to_string(), second.path);
    assert_eq!(report.items, 7);

    // The first checkpoint restores items, priorities and counters exactly.
    let server = TestServer::start(
        config(vec![table]),
        Some(std::path::Path::new(&first.path)),
        true,
    )
    .await;
    let mut client = server.client().await;
    let after = client
        .info(pb::InfoRequest::default())
        .await
        .unwrap()
        .into_inner();
    let (a, b) = (&before.tables[0], &after.tables[0]);
    assert_eq!(
        (a.size, a.inserts, a.samples, a.evictions),
        (b.size, b.inserts, b.samples, b.evictions)
    );
    assert_eq!(
        a.rate_limiter.as_ref().unwrap().diff,
        b.rate_limiter.as_ref().unwrap().diff
    );
    let relisted = client
        .list_items(pb::ListItemsRequest {
            table: String::new(),
            order: 0,
            limit: 100,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed, relisted);
    server.stop().await;
}

#[tokio::test]
async fn health_and_reflection_v1_and_v1alpha_answer() {
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_client::HealthClient;
    let server = TestServer::start(config(vec![table_config(10)]), None, false).await;
    let channel = Channel::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = HealthClient::new(channel.clone());
    let status = health
        .check(HealthCheckRequest {
            service: "fa_ddqn.replay.v1.Replay".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(
        status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    use tonic_reflection::pb::v1 as r1;
    use tonic_reflection::pb::v1alpha as r1a;
    let mut v1 = r1::server_reflection_client::ServerReflectionClient::new(channel.clone());
    let request = r1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(r1::server_reflection_request::MessageRequest::ListServices(
            String::new(),
        )),
    };
    let mut responses = v1
        .server_reflection_info(tokio_stream::iter(vec![request]))
        .await
        .unwrap()
        .into_inner();
    let Some(r1::server_reflection_response::MessageResponse::ListServicesResponse(list)) =
        responses.next().await.unwrap().unwrap().message_response
    else {
        panic!("no service list");
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(
        names.contains(&"fa_ddqn.replay.v1.Replay".to_owned()),
        "{names:?}"
    );

    let mut v1alpha = r1a::server_reflection_client::ServerReflectionClient::new(channel);
    let request = r1a::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            r1a::server_reflection_request::MessageRequest::FileContainingSymbol(
                "fa_ddqn.replay.v1.Replay".into(),
            ),
        ),
    };
    let mut responses = v1alpha
        .server_reflection_info(tokio_stream::iter(vec![request]))
        .await
        .unwrap()
        .into_inner();
    let response = responses.next().await.unwrap().unwrap().message_response;
    assert!(
        matches!(
            response,
            Some(r1a::server_reflection_response::MessageResponse::FileDescriptorResponse(_))
        ),
        "{response:?}"
    );
    server.stop().await;
}

#[tokio::test]
async fn a_server_with_shm_ingest_receives_same_host_transitions() {
    let table = TableConfig {
        name: format!("shm-server-{}", std::process::id()),
        ..table_config(100)
    };
    let name = table.name.clone();
    let mut cfg = config(vec![table]);
    cfg.shm_ingest = true;
    let server = TestServer::start(cfg, None, false).await;
    let mut client = server.client().await;
    let port = server.addr.port();
    let (done, wait_done) = std::sync::mpsc::channel::<()>();
    let publisher = std::thread::spawn(move || {
        let publisher = fa_ddqn_replay::shm::ShmPublisher::new(
            &fa_ddqn_replay::shm::service_name(port, &name),
            8,
            6,
            Duration::from_secs(10),
        )
        .unwrap();
        for i in 0..5 {
            publisher
                .publish(&common::transition(i), 2.0, "shm")
                .unwrap();
        }
        // The samples live in the publisher's memory until received.
        wait_done.recv().unwrap();
    });
    while table_info(&mut client).await.size < 5 {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let item = client
        .get_item(pb::GetItemRequest {
            table: String::new(),
            key: 3,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(item.transition.unwrap().step, common::transition(2).step);
    done.send(()).unwrap();
    publisher.join().unwrap();
    server.stop().await;
}

/// Every count a client sends is held to the server's `[replay.limits]` before anything is
/// allocated: the request of the hardening issue (`Sample` with `batch_size = 4000000000`,
/// which once made the server try to allocate 256 GB and abort) and its kin get
/// INVALID_ARGUMENT naming the field and the bound, and the server keeps what it holds.
#[tokio::test]
async fn requests_over_the_configured_bounds_are_refused_before_allocating() {
    let mut replay = config(vec![table_config(100)]);
    replay.limits = fa_ddqn_replay::RequestLimits {
        max_sample_batch: 64,
        max_sample_timeout_ms: 1_000,
        max_sample_in_flight: 3,
        max_sample_streams: 1,
        max_priority_updates: 8,
        max_list_items: 50,
        max_histogram_bins: 20,
    };
    // A message budget of 10 items of this table's size: 64 items would not fit.
    let item = 2 * common::SHAPE.height as usize * common::SHAPE.width as usize * 7;
    replay.max_message_bytes = (10 * (item + 300)).max(1024);
    let server = TestServer::start(replay, None, false).await;
    let mut client = server.client().await;
    let acks = insert_all(
        &mut client,
        (0..5).map(|i| insert_request(i, 1.0)).collect(),
    )
    .await;
    assert!(acks.iter().all(Result::is_ok));

    let sample = |batch_size, timeout_ms| pb::SampleRequest {
        table: String::new(),
        batch_size,
        timeout_ms,
    };
    let refused = [
        (
            client.sample(sample(4_000_000_000, 0)).await.map(|_| ()),
            "`batch_size`: 4000000000",
            "limits.max_sample_batch",
        ),
        (
            client.sample(sample(60, 0)).await.map(|_| ()),
            "`batch_size`: 60",
            "max_message_bytes",
        ),
        (
            client.sample(sample(1, u32::MAX)).await.map(|_| ()),
            "`timeout_ms`",
            "limits.max_sample_timeout_ms",
        ),
        (
            client
                .update_priorities(pb::UpdatePrioritiesRequest {
                    table: String::new(),
                    updates: (1..=9)
                        .map(|key| pb::PriorityUpdate { key, priority: 2.0 })
                        .collect(),
                })
                .await
                .map(|_| ()),
            "`updates`: 9",
            "limits.max_priority_updates",
        ),
        (
            client
                .list_items(pb::ListItemsRequest {
                    limit: u32::MAX,
                    ..Default::default()
                })
                .await
                .map(|_| ()),
            "`limit`",
            "limits.max_list_items",
        ),
        (
            client
                .priority_histogram(pb::PriorityHistogramRequest {
                    bins: 21,
                    ..Default::default()
                })
                .await
                .map(|_| ()),
            "`bins`: 21",
            "limits.max_histogram_bins",
        ),
    ];
    for (result, field, key) in refused {
        let status = result.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().contains(field), "{}", status.message());
        assert!(status.message().contains(key), "{}", status.message());
    }
    // Within the bounds every call works, and nothing was lost.
    let batch = client.sample(sample(10, 1_000)).await.unwrap().into_inner();
    assert_eq!(batch.items.len(), 10);
    client
        .update_priorities(pb::UpdatePrioritiesRequest {
            table: String::new(),
            updates: (1..=8)
                .map(|key| pb::PriorityUpdate { key, priority: 2.0 })
                .collect(),
        })
        .await
        .unwrap();
    assert_eq!(table_info(&mut client).await.size, 5);

    // One SampleStream may be open: a second is RESOURCE_EXHAUSTED until the first ends.
    let endless = || pb::SampleStreamRequest {
        batch: Some(sample(1, 1_000)),
        batches: 0,
        max_in_flight: 1,
    };
    let mut open = client.sample_stream(endless()).await.unwrap().into_inner();
    open.next().await.unwrap().unwrap();
    let status = client.sample_stream(endless()).await.err().unwrap();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(
        status.message().contains("limits.max_sample_streams"),
        "{}",
        status.message()
    );
    drop(open);
    let mut again = stream_once_free(&mut client, endless(), "the first stream's").await;
    again.next().await.unwrap().unwrap();
    // An endless stream whose client stops reading holds the server's graceful shutdown
    // (as any open stream does): end it first.
    drop(again);

    // A SampleOnDemand call takes its permit before it reads a request: one that never
    // sends its first request holds the only one, and gives it back when it ends. The
    // permit of the stream dropped above comes back asynchronously: until it does, a new
    // call is refused at once, so the silent call is retried until it stays open (a call
    // still open after 200 ms got past the permit), and only then is the permit probed.
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    let (silent, call) = loop {
        let (silent, rx) = tokio::sync::mpsc::channel::<pb::SampleCreditRequest>(1);
        let mut waiting = client.clone();
        let call = tokio::spawn(async move {
            waiting
                .sample_on_demand(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await
                .map(|_| ())
        });
        tokio::time::sleep(Duration::from_millis(200)).await;
        if !call.is_finished() {
            break (silent, call);
        }
        let status = call.await.unwrap().unwrap_err();
        assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
        assert!(
            std::time::Instant::now() < deadline,
            "the dropped stream's permit never came back: {status:?}"
        );
    };
    match client.sample_stream(endless()).await {
        Err(status) => assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}"),
        Ok(_) => panic!("a silent SampleOnDemand call held no permit"),
    }
    drop(silent);
    let status = call.await.unwrap().unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    let mut last = stream_once_free(&mut client, endless(), "the silent call's").await;
    last.next().await.unwrap().unwrap();
    drop(last);
    server.stop().await;
}

/// A `SampleStream` opened as soon as a permit is free again (RESOURCE_EXHAUSTED until
/// then); panics naming `whose` permit after 5 s.
async fn stream_once_free(
    client: &mut ReplayClient<Channel>,
    request: pb::SampleStreamRequest,
    whose: &str,
) -> tonic::Streaming<pb::SampleResponse> {
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    loop {
        match client.sample_stream(request.clone()).await {
            Ok(stream) => return stream.into_inner(),
            Err(status) if std::time::Instant::now() < deadline => {
                assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Err(status) => panic!("{whose} permit never came back: {status:?}"),
        }
    }
}

/// An endless `SampleStream` whose client stopped reading does not hold shutdown: after
/// `shutdown_grace_ms` its connection is dropped and the final checkpoint still holds every
/// accepted item.
#[tokio::test]
async fn a_stalled_stream_holds_shutdown_only_for_the_grace() {
    let dir = tempfile::tempdir().unwrap();
    let grace_ms = 300;
    let server = TestServer::start(
        ReplayConfig {
            shutdown_grace_ms: grace_ms,
            ..config(vec![table_config(100)])
        },
        Some(dir.path()),
        false,
    )
    .await;
    let mut client = server.client().await;
    let acks = insert_all(
        &mut client,
        (0..5).map(|i| insert_request(i, 1.0)).collect(),
    )
    .await;
    assert!(acks.iter().all(Result::is_ok), "{acks:?}");
    let mut stalled = client
        .sample_stream(pb::SampleStreamRequest {
            batch: Some(pb::SampleRequest {
                table: String::new(),
                batch_size: 1,
                timeout_ms: 1_000,
            }),
            batches: 0,
            max_in_flight: 1,
        })
        .await
        .unwrap()
        .into_inner();
    stalled.next().await.unwrap().unwrap();
    // The client keeps the stream open and reads no more.
    let began = std::time::Instant::now();
    tokio::time::timeout(Duration::from_secs(30), server.stop())
        .await
        .expect("shutdown waited on the stalled stream past its grace");
    assert!(
        began.elapsed() >= Duration::from_millis(grace_ms),
        "shutdown did not wait for the grace: {:?}",
        began.elapsed()
    );
    let store = ReplayStore::new(&config(vec![table_config(100)])).unwrap();
    let report = Checkpointer::restore(&store, dir.path()).unwrap();
    assert_eq!(
        report.items, 5,
        "the final checkpoint holds every accepted item"
    );
    drop(stalled);
}

/// With tokens set, every call of the `Replay` service needs one: none or a wrong one is
/// UNAUTHENTICATED and changes nothing, the read-only token inspects but may not write
/// (PERMISSION_DENIED), the read-write token does everything; health stays open.
#[tokio::test]
async fn calls_without_the_right_token_are_refused_and_change_nothing() {
    let tokens = Tokens::new(Some("s3cret-write".into()), Some("look-only".into())).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let server = TestServer::start_with(
        config(vec![table_config(100)]),
        Some(dir.path()),
        false,
        tokens.clone(),
    )
    .await;
    let channel = Channel::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let open =
        ReplayClient::with_interceptor(channel.clone(), fa_ddqn_replay::BearerToken::default());
    let wrong = ReplayClient::with_interceptor(
        channel.clone(),
        Tokens::new(Some("guess".into()), None)
            .unwrap()
            .client(false),
    );
    let reader = ReplayClient::with_interceptor(channel.clone(), tokens.client(true));
    let writer = ReplayClient::with_interceptor(channel.clone(), tokens.client(false));
    let insert = || {
        tokio_stream::iter(vec![pb::InsertRequest {
            table: String::new(),
            transition: Some(wire_transition(8)),
            priority: 1.0,
        }])
    };
    let info = || pb::InfoRequest {
        table: String::new(),
    };
    let reset = || pb::ResetRequest {
        table: String::new(),
    };

    for (name, mut client, want) in [
        ("no token", open, Code::Unauthenticated),
        ("a wrong token", wrong, Code::Unauthenticated),
    ] {
        assert_eq!(
            client.info(info()).await.unwrap_err().code(),
            want,
            "{name}"
        );
        assert_eq!(
            client.insert(insert()).await.err().map(|s| s.code()),
            Some(want),
            "{name}"
        );
        assert_eq!(
            client.reset(reset()).await.unwrap_err().code(),
            want,
            "{name}"
        );
        let checkpoint = client.checkpoint(pb::CheckpointRequest {}).await;
        assert_eq!(checkpoint.unwrap_err().code(), want, "{name}");
    }
    let mut reader = reader;
    assert_eq!(
        reader.info(info()).await.unwrap().into_inner().tables[0].size,
        0
    );
    let refused = reader.insert(insert()).await.err().map(|s| s.code());
    assert_eq!(refused, Some(Code::PermissionDenied));
    let updates = tokio_stream::iter(vec![pb::UpdatePrioritiesRequest::default()]);
    let refused = reader.update_priorities_stream(updates).await;
    assert_eq!(
        refused.err().map(|s| s.code()),
        Some(Code::PermissionDenied)
    );
    assert_eq!(
        reader.reset(reset()).await.unwrap_err().code(),
        Code::PermissionDenied
    );
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "no refused call wrote a checkpoint"
    );

    let mut writer = writer;
    let mut acks = writer.insert(insert()).await.unwrap().into_inner();
    assert!(acks.next().await.unwrap().is_ok());
    assert_eq!(
        reader.info(info()).await.unwrap().into_inner().tables[0].size,
        1
    );
    // Health stays open to orchestrators.
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let serving = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap();
    assert_eq!(serving.into_inner().status, 1);
    server.stop().await;
}

/// A server on its port and on a Unix socket serves one set of tables: what goes in through
/// the socket comes out over TCP and through the socket intact, the tokens apply on both,
/// health answers on the socket, and the socket's file goes with the server.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_unix_socket_serves_the_same_tables_with_the_same_tokens() {
    use fa_ddqn_replay::{BearerToken, UnixSocket, dial};
    let tokens = Tokens::new(Some("s3cret-write".into()), Some("look-only".into())).unwrap();
    let table = TableConfig {
        capacity: 8,
        shape: LARGE,
        ..TableConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("replay.sock");
    let unix = UnixSocket::bind(&path).unwrap();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let replay_config = config(vec![table]);
    let server = ReplayServer {
        store: Arc::new(ReplayStore::new(&replay_config).unwrap()),
        config: replay_config,
        checkpointer: None,
        tokens: tokens.clone(),
        tls: None,
    };
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        server
            .serve_also_on(listener, Some(unix), async {
                let _ = stopped.await;
            })
            .await
            .unwrap();
    });
    let socket = dial(&format!("unix:{}", path.display()), None)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let tcp = dial(&format!("http://{addr}"), None)
        .unwrap()
        .connect()
        .await
        .unwrap();

    let mut open = ReplayClient::with_interceptor(socket.clone(), BearerToken::default());
    let refused = open.info(pb::InfoRequest::default()).await.unwrap_err();
    assert_eq!(refused.code(), Code::Unauthenticated, "{refused:?}");
    let mut writer = ReplayClient::with_interceptor(socket.clone(), tokens.client(false))
        .max_decoding_message_size(64 << 20);
    let wire = |id: u32| transition_of(LARGE, id).to_proto();
    let requests = (0..3).map(|id| pb::InsertRequest {
        table: String::new(),
        transition: Some(wire(id)),
        priority: 1.0,
    });
    let mut acks = writer
        .insert(tokio_stream::iter(requests.collect::<Vec<_>>()))
        .await
        .unwrap()
        .into_inner();
    let mut acked = 0;
    while let Some(ack) = acks.next().await {
        ack.unwrap();
        acked += 1;
    }
    assert_eq!(acked, 3);

    let request = pb::SampleRequest {
        table: String::new(),
        batch_size: 2,
        timeout_ms: 1000,
    };
    let mut reader = ReplayClient::with_interceptor(tcp.clone(), tokens.client(true));
    let info = reader.info(pb::InfoRequest::default()).await.unwrap();
    assert_eq!(
        info.into_inner().tables[0].size,
        3,
        "inserted through the socket"
    );
    let mut over_tcp = ReplayClient::with_interceptor(tcp, tokens.client(false))
        .max_decoding_message_size(64 << 20);
    for (how, client) in [("TCP", &mut over_tcp), ("the socket", &mut writer)] {
        let batch = client.sample(request.clone()).await.unwrap().into_inner();
        assert_eq!(batch.items.len(), 2, "{how}");
        for item in &batch.items {
            let id = (item.info.as_ref().unwrap().key - 1) as u32;
            assert_eq!(
                item.transition.as_ref().unwrap(),
                &wire(id),
                "{how}: item {id}"
            );
        }
    }
    let mut health = tonic_health::pb::health_client::HealthClient::new(socket);
    let serving = health
        .check(tonic_health::pb::HealthCheckRequest::default())
        .await
        .unwrap();
    assert_eq!(serving.into_inner().status, 1);

    let _ = stop.send(());
    task.await.unwrap();
    assert!(
        !path.exists(),
        "the socket's file is removed when the server stops"
    );
}
