//! Shared-memory ingest over real iceoryx2 services.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use common::{table_config, transition};
use fa_ddqn_experience::{GridAction, Observation, Transition};
use fa_ddqn_replay::shm::{ShmIngest, ShmPublisher, service_name};
use fa_ddqn_replay::{ItemOrder, Table, TableConfig};

/// A table whose name (and so iceoryx2 service) no other test or process uses.
fn unique_table(test: &str) -> Arc<Table> {
    let name = format!("test-{test}-{}", std::process::id());
    Arc::new(
        Table::new(TableConfig {
            name,
            ..table_config(100)
        })
        .unwrap(),
    )
}

fn wait_for(what: &str, done: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn transitions_published_in_shared_memory_arrive_intact() {
    let table = unique_table("intact");
    let service = service_name(1, table.name());
    let ingest = ShmIngest::start(Arc::clone(&table), &service, Duration::from_secs(5)).unwrap();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let publisher = std::thread::spawn(move || {
        let publisher = ShmPublisher::new(&service, 8, 6, Duration::from_secs(10)).unwrap();
        // More than the subscriber buffers (16): the publisher must wait for the ingest.
        for i in 0..50 {
            publisher
                .publish(&transition(i), 1.0 + f64::from(i), "shm-actor")
                .unwrap();
        }
        // Keep the publisher (and its shared memory) alive until everything is stored.
        done_rx.recv().unwrap();
    });
    wait_for("50 inserts", || table.info().size == 50);
    done_tx.send(()).unwrap();
    publisher.join().unwrap();
    let items = table.list(ItemOrder::Insertion, 100);
    for (i, info) in items.iter().enumerate() {
        let (_, stored) = table.get(info.key).unwrap();
        let mut expected = transition(i as u32);
        expected.actor = "shm-actor".into();
        assert_eq!(*stored, expected, "item {i}");
        assert_eq!(info.priority, 1.0 + i as f64);
    }
    assert_eq!(ingest.stats().rejected.load(Ordering::Relaxed), 0);
    ingest.stop().unwrap();
}

#[test]
fn invalid_shared_memory_transitions_are_rejected_and_nothing_is_lost() {
    let table = unique_table("invalid");
    let service = service_name(1, table.name());
    let ingest = ShmIngest::start(Arc::clone(&table), &service, Duration::from_secs(5)).unwrap();
    let publisher = ShmPublisher::new(&service, 8, 6, Duration::from_secs(10)).unwrap();
    publisher.publish(&transition(0), 1.0, "a").unwrap();
    // 4x4 observations where the table expects 8x6.
    let n = 16;
    let small = Observation::encode(
        4,
        4,
        &vec![0; 3 * n],
        &vec![0.0; n],
        &vec![0.0; n],
        &vec![0.0; n],
        &vec![false; n],
    )
    .unwrap();
    let wrong = Transition {
        state: small.clone(),
        next_state: small,
        action: GridAction {
            row: 0,
            col: 0,
            rotation: 0,
        },
        ..transition(1)
    };
    publisher.publish(&wrong, 1.0, "a").unwrap();
    let mut nan = transition(2);
    nan.reward = f32::NAN;
    publisher.publish(&nan, 1.0, "a").unwrap();
    publisher.publish(&transition(3), f64::NAN, "a").unwrap();
    publisher.publish(&transition(4), 1.0, "a").unwrap();
    wait_for("five samples", || {
        ingest.stats().received.load(Ordering::Relaxed) == 5
    });
    wait_for("two inserts", || table.info().size == 2);
    assert_eq!(ingest.stats().rejected.load(Ordering::Relaxed), 3);
    assert!(
        publisher
            .publish(&transition(5), 1.0, &"x".repeat(40))
            .is_err(),
        "an actor id too long is refused"
    );
    ingest.stop().unwrap();
}

#[test]
fn a_publisher_without_a_receiver_reports_the_transition_undelivered() {
    let name = service_name(1, &format!("test-nobody-{}", std::process::id()));
    let publisher = ShmPublisher::new(&name, 8, 6, Duration::from_millis(50)).unwrap();
    let err = publisher.publish(&transition(0), 1.0, "a").unwrap_err();
    assert!(err.to_string().contains("no receiver"), "{err}");
}

#[test]
fn replay_servers_on_other_ports_do_not_receive_each_others_transitions() {
    // Two servers of one table name on one host, as two runs would have.
    let here = unique_table("ports");
    let there = unique_table("ports");
    let ingest_here = ShmIngest::start(
        Arc::clone(&here),
        &service_name(50051, here.name()),
        Duration::from_secs(5),
    )
    .unwrap();
    let ingest_there = ShmIngest::start(
        Arc::clone(&there),
        &service_name(50052, there.name()),
        Duration::from_secs(5),
    )
    .unwrap();
    let publisher = ShmPublisher::new(
        &service_name(50051, here.name()),
        8,
        6,
        Duration::from_secs(10),
    )
    .unwrap();
    for i in 0..5 {
        publisher.publish(&transition(i), 1.0, "a").unwrap();
    }
    wait_for("5 inserts", || here.info().size == 5);
    // Give a wrongly connected receiver time to show itself.
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(
        there.info().size,
        0,
        "the other server received transitions"
    );
    ingest_here.stop().unwrap();
    ingest_there.stop().unwrap();
}
