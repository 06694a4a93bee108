//! The prioritized table: eviction, sampling, priorities, rate limiting, snapshots.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use common::{table_config, transition};
use fa_ddqn_replay::{ItemOrder, RateLimiterConfig, ReplayError, Table, TableConfig};
use proptest::prelude::*;

const NOW: Duration = Duration::ZERO;

fn filled(config: TableConfig, priorities: &[f64]) -> (Table, Vec<u64>) {
    let table = Table::new(config).unwrap();
    let keys = priorities
        .iter()
        .enumerate()
        .map(|(i, &p)| table.insert(transition(i as u32), p, NOW).unwrap())
        .collect();
    (table, keys)
}

proptest! {
    /// The table keeps the newest `capacity` items, oldest evicted first, and its size,
    /// byte count and priority total stay consistent with what it holds.
    #[test]
    fn fifo_eviction_keeps_the_newest_items(capacity in 1usize..20, inserts in 0usize..60) {
        let priorities: Vec<f64> = (0..inserts).map(|i| 1.0 + i as f64).collect();
        let (table, keys) = filled(table_config(capacity), &priorities);
        let listed: Vec<u64> = table.list(ItemOrder::Insertion, usize::MAX).iter().map(|i| i.key).collect();
        let expected: Vec<u64> = keys.iter().copied().skip(inserts.saturating_sub(capacity)).collect();
        prop_assert_eq!(&listed, &expected);
        let info = table.info();
        prop_assert_eq!(info.size, expected.len());
        prop_assert_eq!(info.evictions as usize, inserts.saturating_sub(capacity));
        let bytes: u64 = table.list(ItemOrder::Insertion, usize::MAX).iter().map(|i| i.bytes).sum();
        prop_assert_eq!(info.bytes, bytes);
        let total: f64 = table.list(ItemOrder::Insertion, usize::MAX).iter().map(|i| i.priority.powf(0.6)).sum();
        prop_assert!((info.priority_total - total).abs() <= 1e-9 * total.max(1.0));
    }

    /// Priority updates of random keys keep the total equal to the sum over held items.
    #[test]
    fn totals_stay_consistent_under_updates(updates in prop::collection::vec((1u64..40, 0.0f64..50.0), 0..100)) {
        let (table, _) = filled(table_config(16), &[1.0; 30]);
        for (key, p) in updates {
            table.update_priorities(&[(key, p)]).unwrap();
        }
        let items = table.list(ItemOrder::Insertion, usize::MAX);
        let total: f64 = items.iter().map(|i| i.priority.powf(0.6)).sum();
        prop_assert!((table.info().priority_total - total).abs() <= 1e-9 * total.max(1.0));
    }
}

#[test]
fn the_byte_budget_evicts_oldest_first() {
    let one = transition(0).memory_bytes();
    let config = TableConfig {
        max_bytes: 3 * one + one / 2,
        ..table_config(100)
    };
    let (table, keys) = filled(config, &[1.0; 5]);
    let held: Vec<u64> = table
        .list(ItemOrder::Insertion, 10)
        .iter()
        .map(|i| i.key)
        .collect();
    assert_eq!(held, keys[2..].to_vec());
    assert!(table.info().bytes <= 3 * one + one / 2);
}

#[test]
fn an_item_larger_than_the_budget_is_refused_and_nothing_is_lost() {
    let config = TableConfig {
        max_bytes: 100,
        ..table_config(10)
    };
    let table = Table::new(config).unwrap();
    assert!(matches!(
        table.insert(transition(0), 1.0, NOW),
        Err(ReplayError::TooLarge { .. })
    ));
    assert_eq!(table.info().size, 0);
}

#[test]
fn sampling_follows_priority_to_the_alpha_with_importance_weights() {
    let config = TableConfig {
        alpha: 1.0,
        beta: 1.0,
        ..table_config(10)
    };
    let (table, keys) = filled(config, &[1.0, 2.0, 3.0, 4.0]);
    let mut counts = [0u64; 4];
    let draws = 40_000;
    for _ in 0..draws / 8 {
        for item in table.sample(8, NOW).unwrap() {
            let i = keys.iter().position(|&k| k == item.info.key).unwrap();
            counts[i] += 1;
            let expected_p = (i + 1) as f64 / 10.0;
            assert!((item.probability - expected_p).abs() < 1e-12);
            // w = (P_min / P)^β with β = 1.
            assert!((item.weight - 0.1 / expected_p).abs() < 1e-12);
        }
    }
    let chi2: f64 = counts
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let e = draws as f64 * (i + 1) as f64 / 10.0;
            (c as f64 - e).powi(2) / e
        })
        .sum();
    assert!(
        chi2 < 16.27,
        "chi-square {chi2} (3 dof, 0.999 quantile 16.27), counts {counts:?}"
    );
    let info = table.info();
    assert_eq!(info.samples, draws as u64);
    let sampled: u64 = table
        .list(ItemOrder::Insertion, 10)
        .iter()
        .map(|i| u64::from(i.times_sampled))
        .sum();
    assert_eq!(sampled, draws as u64);
}

#[test]
fn priority_updates_report_unknown_keys_and_reject_nan_atomically() {
    let (table, keys) = filled(table_config(2), &[1.0, 1.0, 1.0]);
    // keys[0] was evicted.
    let report = table
        .update_priorities(&[(keys[1], 5.0), (keys[0], 2.0), (999, 1.0)])
        .unwrap();
    assert_eq!(report.updated, 1);
    assert_eq!(report.unknown_keys, vec![keys[0], 999]);
    let before = table.list(ItemOrder::Insertion, 10);
    let err = table
        .update_priorities(&[(keys[2], 3.0), (keys[1], f64::NAN)])
        .unwrap_err();
    assert!(err.to_string().contains("updates[1].priority"), "{err}");
    assert_eq!(
        table.list(ItemOrder::Insertion, 10),
        before,
        "nothing changed"
    );
    assert!(table.insert(transition(9), f64::INFINITY, NOW).is_err());
    assert!(table.insert(transition(9), -1.0, NOW).is_err());
    assert_eq!(table.info().size, 2);
}

#[test]
fn top_k_lists_by_priority_and_histogram_counts_everything() {
    let (table, keys) = filled(table_config(10), &[0.5, 9.0, 3.0, 7.0, 1.0]);
    let top: Vec<u64> = table
        .list(ItemOrder::Priority, 2)
        .iter()
        .map(|i| i.key)
        .collect();
    assert_eq!(top, vec![keys[1], keys[3]]);
    let bins = table.histogram(3);
    // Bins of width 3 over [0, 9]: {0.5, 1}, {3}, {7, 9}.
    assert_eq!(bins.iter().map(|b| b.2).collect::<Vec<_>>(), vec![2, 1, 2]);
    assert_eq!(bins[2].1, 9.0);
}

#[test]
fn items_leave_after_max_times_sampled() {
    let config = TableConfig {
        max_times_sampled: 2,
        ..table_config(10)
    };
    let (table, _) = filled(config, &[1.0, 1.0]);
    let drawn: usize = (0..2).map(|_| table.sample(2, NOW).unwrap().len()).sum();
    assert_eq!(drawn, 4);
    assert_eq!(
        table.info().size,
        0,
        "each item was sampled twice and removed"
    );
    assert!(matches!(
        table.sample(1, NOW),
        Err(ReplayError::RateLimited { .. })
    ));
}

#[test]
fn the_rate_limiter_blocks_sampling_until_an_insert_releases_it() {
    let config = TableConfig {
        rate_limiter: RateLimiterConfig {
            min_size_to_sample: 2,
            samples_per_insert: None,
            error_buffer: 0.0,
        },
        ..table_config(10)
    };
    let table = Arc::new(Table::new(config).unwrap());
    table.insert(transition(0), 1.0, NOW).unwrap();
    let sampler = {
        let table = Arc::clone(&table);
        std::thread::spawn(move || {
            let started = Instant::now();
            let batch = table.sample(1, Duration::from_secs(30)).unwrap();
            (batch.len(), started.elapsed())
        })
    };
    // Wait until the sampler is seen blocked, then release it.
    let deadline = Instant::now() + Duration::from_secs(10);
    while table.info().waits.blocked_samples == 0 {
        assert!(Instant::now() < deadline, "the sampler never blocked");
        std::thread::yield_now();
    }
    table.insert(transition(1), 1.0, NOW).unwrap();
    let (n, _) = sampler.join().unwrap();
    assert_eq!(n, 1);
    let info = table.info();
    assert_eq!(info.waits.blocked_samples, 0);
    assert!(
        info.waits.sample_wait > Duration::ZERO,
        "the wait is visible"
    );
}

#[test]
fn a_blocked_call_times_out_visibly_and_insert_is_limited_by_the_ratio() {
    let config = TableConfig {
        rate_limiter: RateLimiterConfig {
            min_size_to_sample: 1,
            samples_per_insert: Some(1.0),
            error_buffer: 2.0,
        },
        ..table_config(10)
    };
    let table = Table::new(config).unwrap();
    // max_diff = 1 + 2 = 3: three inserts are allowed ahead of sampling, the fourth waits.
    for i in 0..3 {
        table.insert(transition(i), 1.0, NOW).unwrap();
    }
    let err = table
        .insert(transition(3), 1.0, Duration::from_millis(20))
        .unwrap_err();
    assert!(
        matches!(
            err,
            ReplayError::RateLimited {
                operation: "insert",
                ..
            }
        ),
        "{err}"
    );
    let info = table.info();
    assert_eq!(info.waits.insert_timeouts, 1);
    assert!(info.waits.insert_wait >= Duration::from_millis(20));
    assert_eq!(info.size, 3, "nothing was lost");
    table.sample(2, NOW).unwrap();
    table.insert(transition(3), 1.0, NOW).unwrap();
}

#[test]
fn close_releases_blocked_calls() {
    let table = Arc::new(Table::new(table_config(4)).unwrap());
    let sampler = {
        let table = Arc::clone(&table);
        std::thread::spawn(move || table.sample(1, Duration::from_secs(60)))
    };
    while table.info().waits.blocked_samples == 0 {
        std::thread::yield_now();
    }
    table.close();
    assert!(matches!(
        sampler.join().unwrap(),
        Err(ReplayError::Closed(_))
    ));
}

#[test]
fn snapshot_and_restore_bring_back_items_priorities_and_counters_exactly() {
    let config = TableConfig {
        rate_limiter: RateLimiterConfig {
            min_size_to_sample: 1,
            samples_per_insert: Some(2.0),
            error_buffer: 10.0,
        },
        ..table_config(4)
    };
    let (table, keys) = filled(config.clone(), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    table.update_priorities(&[(keys[3], 0.25)]).unwrap();
    table.sample(3, NOW).unwrap();
    let restored = Table::new(config).unwrap();
    restored.restore(table.snapshot());
    assert_eq!(
        restored.list(ItemOrder::Insertion, 10),
        table.list(ItemOrder::Insertion, 10)
    );
    let (a, b) = (table.info(), restored.info());
    assert_eq!(
        (a.inserts, a.samples, a.evictions, a.limiter),
        (b.inserts, b.samples, b.evictions, b.limiter)
    );
    assert_eq!(a.limiter_diff, b.limiter_diff);
    assert!((a.priority_total - b.priority_total).abs() < 1e-12);
    // Keys continue where they left off.
    let next = restored.insert(transition(50), 1.0, NOW).unwrap();
    assert_eq!(next, keys[5] + 1);
    let (_, t) = restored.get(keys[4]).unwrap();
    assert_eq!(*t, transition(4));
}

/// The in-process table through the experience interfaces: what goes in comes out, priority
/// updates name the keys gone, and a call the rate limiter holds back is the one error kind
/// that asks for a retry.
#[test]
fn local_replay_moves_experience_through_the_interfaces() {
    use fa_ddqn_experience::{ExperienceSource, TransitionSink};
    use fa_ddqn_replay::{LocalReplay, ReplayConfig, ReplayStore};

    let config = ReplayConfig {
        tables: vec![TableConfig {
            rate_limiter: RateLimiterConfig {
                min_size_to_sample: 2,
                samples_per_insert: None,
                error_buffer: 0.0,
            },
            ..table_config(2)
        }],
        ..ReplayConfig::default()
    };
    let store = Arc::new(ReplayStore::new(&config).unwrap());
    let mut replay = LocalReplay::new(store, Duration::from_millis(10)).unwrap();
    assert_eq!(replay.initial_priority().unwrap(), 1.0, "an empty table");
    let first = replay.insert(transition(0), 3.0).unwrap().unwrap();
    let held = replay.sample(1).unwrap_err();
    assert!(held.is_rate_limited(), "{held}");
    assert!(held.to_string().contains("replay table"), "{held}");
    replay.insert(transition(1), 0.5).unwrap();
    let third = replay.insert(transition(2), 0.5).unwrap().unwrap();
    assert_eq!(replay.stored().unwrap(), 2, "capacity 2 evicted the oldest");
    assert_eq!(
        replay.initial_priority().unwrap(),
        3.0,
        "the largest so far"
    );
    let batch = replay.sample(4).unwrap();
    assert_eq!(batch.len(), 4);
    assert!(batch.iter().all(|item| item.info.key != first));
    let gone = replay
        .update_priorities(&[(first, 1.0), (third, 2.0)])
        .unwrap();
    assert_eq!(gone, vec![first]);
    let refused = replay.insert(transition(3), f64::NAN).unwrap_err();
    assert!(!refused.is_rate_limited(), "{refused}");
}
