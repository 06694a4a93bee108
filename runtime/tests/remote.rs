//! `RemoteReplay`'s sampling against a real replay server on 127.0.0.1: one batch drawn
//! ahead per prefetch and no more (two with `with_prefetch(2)`), none in lockstep, and a
//! batch asked for after a priority update drawn with it.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use std::time::Duration;

use fa_ddqn_experience::{ExperienceSource, GridAction, Observation, Transition, TransitionSink};
use fa_ddqn_replay::BearerToken;
use fa_ddqn_replay::bench::{BenchSettings, bench_shape, serve_bench_table};
use fa_ddqn_runtime::RemoteReplay;
use fa_ddqn_training::config::Backoff;

const SIDE: u32 = 8;

fn transition(step: u32) -> Transition {
    let n = (SIDE * SIDE) as usize;
    let rgb = vec![step as u8; 3 * n];
    let depth = vec![0.01; n];
    let s = vec![0.5; n];
    let g = vec![false; n];
    let observation = Observation::encode(SIDE, SIDE, &rgb, &depth, &s, &s, &g).unwrap();
    Transition {
        state: observation.clone(),
        action: GridAction {
            row: 0,
            col: 1,
            rotation: 2,
        },
        reward: 0.0,
        next_state: observation,
        terminal: false,
        actor: "test".into(),
        episode: 0,
        step,
    }
}

struct Server {
    runtime: tokio::runtime::Runtime,
    addr: std::net::SocketAddr,
    _stop: tokio::sync::oneshot::Sender<()>,
    settings: BenchSettings,
}

fn server() -> Server {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let settings = BenchSettings {
        side: SIDE,
        ..BenchSettings::default()
    };
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let served = settings.clone();
    runtime.spawn(async move {
        serve_bench_table(&served, listener, None, async {
            let _ = stopped.await;
        })
        .await
        .unwrap();
    });
    Server {
        runtime,
        addr,
        _stop: stop,
        settings,
    }
}

impl Server {
    fn connect(&self) -> RemoteReplay {
        RemoteReplay::connect(
            self.runtime.handle().clone(),
            &format!("http://{}", self.addr),
            None,
            "",
            bench_shape(&self.settings),
            Backoff {
                initial: Duration::from_millis(20),
                max: Duration::from_millis(200),
                give_up: Some(Duration::from_secs(10)),
            },
            Duration::from_secs(1),
            64 << 20,
            BearerToken::default(),
        )
        .unwrap()
    }
}

/// Inserts `count` transitions at the initial priority; their keys.
fn fill(replay: &mut RemoteReplay, count: u32) -> Vec<u64> {
    (0..count)
        .map(|step| {
            let priority = replay.initial_priority().unwrap();
            replay.insert(transition(step), priority).unwrap().unwrap()
        })
        .collect()
}

/// Asserts that the server has sampled exactly `expected` items: waits (up to 10 s) for what
/// is under way to land, then 300 ms more, in which a draw beyond `expected` would land too.
/// (A fixed 300 ms wait alone fails when the machine is slow rather than when the client
/// draws too little.)
#[track_caller]
fn assert_sampled(replay: &mut RemoteReplay, expected: u64) {
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while replay.info().unwrap().samples < expected && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(replay.info().unwrap().samples, expected, "items sampled");
}

#[test]
fn a_prefetch_draws_one_batch_ahead_and_a_later_sample_sees_the_updates_before_it() {
    let server = server();
    let mut replay = server.connect();
    let keys = fill(&mut replay, 8);

    assert_eq!(replay.sample(1).unwrap().len(), 1);
    assert_sampled(&mut replay, 1);
    // One batch ahead, and only one, however long the client takes.
    replay.prefetch(1);
    assert_sampled(&mut replay, 2);
    assert_sampled(&mut replay, 2);
    // The next sample is that batch: nothing more is drawn for it.
    assert_eq!(replay.sample(1).unwrap().len(), 1);
    assert_sampled(&mut replay, 2);

    // With nothing ahead, a sample asked for after an update is drawn with it.
    let heavy = keys[5];
    assert!(
        replay
            .update_priorities(&[(heavy, 1e12)])
            .unwrap()
            .is_empty()
    );
    for _ in 0..3 {
        let batch = replay.sample(1).unwrap();
        assert_eq!(batch[0].info.key, heavy);
    }
    // A batch drawn ahead before an update was drawn without it; the one after is not.
    replay.prefetch(1);
    assert_sampled(&mut replay, 6);
    let light = keys[2];
    assert!(
        replay
            .update_priorities(&[(heavy, 1e-6), (light, 1e12)])
            .unwrap()
            .is_empty()
    );
    assert_eq!(replay.sample(1).unwrap()[0].info.key, heavy, "drawn ahead");
    assert_eq!(replay.sample(1).unwrap()[0].info.key, light, "drawn after");

    // A batch of another size than the one drawn ahead is sampled anew.
    replay.prefetch(1);
    assert_eq!(replay.sample(3).unwrap().len(), 3);
}

#[test]
fn in_lockstep_nothing_is_drawn_ahead() {
    let server = server();
    let mut replay = server.connect().in_lockstep();
    fill(&mut replay, 4);
    for round in 1..=3u64 {
        assert_eq!(replay.sample(2).unwrap().len(), 2);
        replay.prefetch(2);
        assert_sampled(&mut replay, 2 * round);
    }
}

#[test]
fn with_two_batches_ahead_a_prefetch_keeps_exactly_two_drawn() {
    let server = server();
    let mut replay = server.connect().with_prefetch(2);
    let keys = fill(&mut replay, 8);
    assert_eq!(replay.sample(1).unwrap().len(), 1);
    assert_sampled(&mut replay, 1);
    // Two ahead, and only two, however often or long the client waits.
    replay.prefetch(1);
    assert_sampled(&mut replay, 3);
    replay.prefetch(1);
    assert_sampled(&mut replay, 3);
    // Each sample takes one of them; the next prefetch draws one more.
    assert_eq!(replay.sample(1).unwrap().len(), 1);
    assert_sampled(&mut replay, 3);
    replay.prefetch(1);
    assert_sampled(&mut replay, 4);
    // Both batches granted before an update were drawn without it, the next with it.
    let (heavy, light) = (keys[6], keys[2]);
    assert!(
        replay
            .update_priorities(&[(heavy, 1e12)])
            .unwrap()
            .is_empty()
    );
    let mut key_of_next = || replay.sample(1).unwrap()[0].info.key;
    // The two drawn before this update are used first; the one after is heavy's.
    key_of_next();
    key_of_next();
    assert_eq!(key_of_next(), heavy, "drawn after the update");
    replay.prefetch(1);
    assert_sampled(&mut replay, 7); // two ahead again
    assert!(
        replay
            .update_priorities(&[(heavy, 1e-6), (light, 1e12)])
            .unwrap()
            .is_empty()
    );
    let mut key_of_next = || replay.sample(1).unwrap()[0].info.key;
    assert_eq!(key_of_next(), heavy, "drawn ahead, before the update");
    assert_eq!(key_of_next(), heavy, "drawn ahead, before the update");
    assert_eq!(key_of_next(), light, "drawn after");
}
