//! The learner on real replay items: learning moves Q(s, a) towards its target, checkpoints
//! restore exactly, and bad transitions are refused with their key.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use std::sync::Arc;

use fa_ddqn_experience::{GridAction, ItemInfo, Observation, SampledItem, Transition};
use fa_ddqn_learner::{Learner, LearnerConfig, LrSchedule, OptimiserConfig, TargetRule};
use fa_ddqn_models::{ActionMask, InputChannels};
use fa_ddqn_models::{QNetConfig, QNetGeometry};
use tch::Device;

const SIDE: u32 = 32;

fn geometry() -> QNetGeometry {
    QNetGeometry {
        heightmap: SIDE as usize,
        angles_deg: vec![0.0, 45.0, 90.0],
    }
}

fn model() -> QNetConfig {
    QNetConfig {
        qmap_downsample: 4,
        ..QNetConfig::default()
    }
}

/// An observation with one square object at rows/cols 8..16.
fn observation(side: u32, shade: u8) -> Observation {
    let n = (side * side) as usize;
    let inside =
        |i: usize| (8..16).contains(&(i / side as usize)) && (8..16).contains(&(i % side as usize));
    let rgb: Vec<u8> = (0..n)
        .flat_map(|i| {
            if inside(i) {
                [shade, 40, 40]
            } else {
                [150, 150, 150]
            }
        })
        .collect();
    let depth: Vec<f32> = (0..n).map(|i| if inside(i) { 0.03 } else { 0.0 }).collect();
    let s: Vec<f32> = (0..n).map(|i| if inside(i) { 0.9 } else { 0.0 }).collect();
    let f: Vec<f32> = (0..n).map(|i| if inside(i) { 0.5 } else { 0.0 }).collect();
    let occupied: Vec<bool> = (0..n).map(inside).collect();
    Observation::encode(side, side, &rgb, &depth, &s, &f, &occupied).unwrap()
}

fn item(key: u64, reward: f32, terminal: bool) -> SampledItem {
    SampledItem {
        info: ItemInfo {
            key,
            priority: 1.0,
            times_sampled: 0,
            inserted_at_ms: 0,
            bytes: 0,
        },
        transition: Arc::new(Transition {
            state: observation(SIDE, 200),
            action: GridAction {
                row: 12,
                col: 12,
                rotation: 1,
            },
            reward,
            next_state: observation(SIDE, 120),
            terminal,
            actor: "test".into(),
            episode: 1,
            step: 1,
        }),
        probability: 0.5,
        weight: 1.0,
    }
}

fn learner(seed: i64, rule: TargetRule) -> Learner {
    learner_with(seed, rule, LrSchedule::Constant)
}

fn learner_with(seed: i64, rule: TargetRule, lr_schedule: LrSchedule) -> Learner {
    tch::manual_seed(seed);
    let config = LearnerConfig {
        target_rule: rule,
        optimiser: OptimiserConfig::Adam {
            learning_rate: 1e-3,
            weight_decay: 0.0,
        },
        lr_schedule,
        ..LearnerConfig::default()
    };
    Learner::new(
        &config,
        &model(),
        &geometry(),
        InputChannels::Full,
        ActionMask::Occupancy,
        None,
        Device::Cpu,
    )
    .unwrap()
}

#[test]
fn repeated_updates_shrink_the_td_error_of_a_terminal_success() {
    let mut learner = learner(0, TargetRule::DoubleDqn);
    let batch = vec![item(1, 1.0, true), item(2, 1.0, true)];
    let first = learner.learn(&batch).unwrap();
    assert!(
        (first.mean_target - 1.0).abs() < 1e-6,
        "terminal target is the reward"
    );
    assert!(
        first.priorities.iter().all(|(_, p)| *p > 0.9),
        "{:?}",
        first.priorities
    );
    let mut last = first.clone();
    for _ in 0..40 {
        last = learner.learn(&batch).unwrap();
    }
    assert!(
        last.priorities[0].1 < 0.3,
        "TD error did not shrink: {:?}",
        last.priorities
    );
    assert!(last.mean_q > 0.7, "Q(s, a) = {}", last.mean_q);
    assert_eq!(learner.updates(), 41);
    assert_eq!(
        last.priorities.iter().map(|p| p.0).collect::<Vec<_>>(),
        vec![1, 2]
    );
}

#[test]
fn a_linear_schedule_lowers_the_rate_over_the_planned_updates_and_a_restore_resumes_it() {
    let schedule = LrSchedule::Linear {
        decay_from: 0.5,
        final_factor: 0.1,
    };
    let batch = vec![item(1, 1.0, true), item(2, 0.0, true)];
    // Without a plan the schedule has nothing to span: refused, naming the key.
    let err = learner_with(0, TargetRule::DoubleDqn, schedule)
        .learn(&batch)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`learner.lr_schedule`"), "{err}");
    let mut planned = learner_with(0, TargetRule::DoubleDqn, schedule).with_planned_updates(8);
    let rates: Vec<f64> = (0..10)
        .map(|_| planned.learn(&batch).unwrap().learning_rate)
        .collect();
    let expected = [1.0, 1.0, 1.0, 1.0, 1.0, 0.775, 0.55, 0.325, 0.1, 0.1];
    for (i, (rate, factor)) in rates.iter().zip(expected).enumerate() {
        assert!((rate - 1e-3 * factor).abs() < 1e-12, "step {i}: {rate}");
    }
    // The rate is a function of the update count: a learner restored from update 6
    // continues where this one was.
    let dir = tempfile::tempdir().unwrap();
    let mut source = learner_with(1, TargetRule::DoubleDqn, schedule).with_planned_updates(8);
    for _ in 0..6 {
        source.learn(&batch).unwrap();
    }
    source.save(dir.path()).unwrap();
    let mut restored = learner_with(2, TargetRule::DoubleDqn, schedule).with_planned_updates(8);
    restored.restore(dir.path()).unwrap();
    assert!((restored.learning_rate().unwrap() - 1e-3 * 0.55).abs() < 1e-12);
    // The constant schedule needs no plan and keeps the configured rate.
    let mut constant = learner(0, TargetRule::DoubleDqn);
    assert!((constant.learn(&batch).unwrap().learning_rate - 1e-3).abs() < 1e-15);
}

#[test]
fn non_terminal_targets_bootstrap_and_both_rules_run() {
    for rule in [TargetRule::DoubleDqn, TargetRule::Dqn] {
        let mut learner = learner(1, rule);
        let batch = vec![item(1, 0.25, false)];
        // Fresh network: Q ≡ 0 (zero output layer), so the target is the reward.
        let step = learner.learn(&batch).unwrap();
        assert!(
            (step.mean_target - 0.25).abs() < 1e-6,
            "{rule:?}: {}",
            step.mean_target
        );
        for _ in 0..30 {
            learner.learn(&[item(2, 1.0, true)]).unwrap();
        }
        // Now Q(s', ·) > 0 somewhere valid, so the bootstrapped target exceeds the reward.
        let step = learner.learn(&batch).unwrap();
        assert!(step.mean_target > 0.3, "{rule:?}: {}", step.mean_target);
    }
}

#[test]
fn restore_brings_back_networks_and_optimiser_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let batch = vec![item(1, 1.0, true), item(2, 0.25, false)];
    let mut a = learner(2, TargetRule::DoubleDqn);
    for _ in 0..3 {
        a.learn(&batch).unwrap();
    }
    a.save(dir.path()).unwrap();
    let mut b = learner(3, TargetRule::DoubleDqn);
    b.restore(dir.path()).unwrap();
    assert_eq!(b.updates(), 3);
    let next_a = a.learn(&batch).unwrap();
    let next_b = b.learn(&batch).unwrap();
    assert_eq!(next_a, next_b, "the step after a restore must be identical");
    assert!(dir.path().join("policy.safetensors").exists());

    std::fs::write(dir.path().join("learner.safetensors"), b"not a checkpoint").unwrap();
    let err = b.restore(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("learner.safetensors") && err.contains("not a readable"),
        "{err}"
    );
}

#[test]
fn bad_transitions_are_refused_with_their_key() {
    let mut learner = learner(4, TargetRule::DoubleDqn);
    let mut wrong_size = item(7, 1.0, true);
    Arc::get_mut(&mut wrong_size.transition).unwrap().state = observation(16, 200);
    let err = learner.learn(&[wrong_size]).unwrap_err().to_string();
    assert!(
        err.contains("transition 7") && err.contains("16x16"),
        "{err}"
    );
    // A next state of another size (a non-terminal transition bootstraps from it).
    let mut wrong_next = item(6, 1.0, false);
    Arc::get_mut(&mut wrong_next.transition).unwrap().next_state = observation(16, 200);
    let err = learner.learn(&[wrong_next]).unwrap_err().to_string();
    assert!(
        err.contains("transition 6") && err.contains("next state is 16x16"),
        "{err}"
    );
    let mut bad_action = item(8, 1.0, true);
    Arc::get_mut(&mut bad_action.transition)
        .unwrap()
        .action
        .rotation = 3;
    let err = learner.learn(&[bad_action]).unwrap_err().to_string();
    assert!(
        err.contains("transition 8") && err.contains("rotation 3"),
        "{err}"
    );
    let mut nan = item(9, f32::NAN, true);
    Arc::get_mut(&mut nan.transition).unwrap().reward = f32::NAN;
    let err = learner.learn(&[nan]).unwrap_err().to_string();
    assert!(
        err.contains("transition 9") && err.contains("not finite"),
        "{err}"
    );
    assert_eq!(learner.updates(), 0, "nothing was learned from bad input");
}
