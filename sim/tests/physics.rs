//! Shovel-and-Grasp with real physics on scripted scenes.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use common::{box_above_target, clutter, object, scene, target};
use fa_ddqn_sim::{Action, Env, EpisodeEnd, Role, SimConfig};

const SEED: u64 = 11;

/// Push towards +y (φ = 0) ending at (0, 0.01): the finger starts below the target's lower
/// edge, meets it after 5 mm and pushes it 1 cm into whatever lies above it.
fn push_up() -> Action {
    Action {
        x: 0.0,
        y: 0.01,
        phi: 0.0,
    }
}

fn position(env: &Env, name: &str) -> [f32; 3] {
    env.objects()
        .into_iter()
        .find(|o| o.name == name)
        .unwrap()
        .position
}

fn horizontal_distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[test]
fn well_aimed_push_into_an_anchored_fixture_grasps_the_target() {
    let config = SimConfig::default();
    let mut env = Env::new(
        &config,
        &scene(vec![target(), box_above_target(true)]),
        SEED,
    )
    .unwrap();
    let outcome = env.step(push_up()).unwrap();
    assert!(outcome.refused.is_none());
    assert_eq!(outcome.acted_on, Some(env.target()));
    assert!(outcome.grasp_success, "{outcome:#?}");
    assert_eq!(outcome.lifted, Some(env.target()));
    assert_eq!(outcome.pinned_by.map(|id| id.index()), Some(1));
    assert_eq!(outcome.end, Some(EpisodeEnd::GraspSuccess));
    assert!(
        outcome.scoop_depth_m > 0.04,
        "pinned early, deep scoop: {}",
        outcome.scoop_depth_m
    );
    // The target is gone from the images.
    assert_eq!(env.observe().pixel_count(env.target().0), 0);
}

#[test]
fn the_same_push_against_a_decoy_fails_and_the_decoy_moves() {
    let config = SimConfig::default();
    let mut env = Env::new(
        &config,
        &scene(vec![target(), box_above_target(false)]),
        SEED,
    )
    .unwrap();
    let before = position(&env, "decoy");
    let outcome = env.step(push_up()).unwrap();
    assert_eq!(outcome.acted_on, Some(env.target()));
    assert!(!outcome.grasp_success, "{outcome:#?}");
    assert_eq!(outcome.lifted, None);
    assert_eq!(outcome.end, None);
    let moved = horizontal_distance(before, position(&env, "decoy"));
    assert!(moved > 0.03, "the decoy slid only {moved} m");
}

#[test]
fn a_target_far_from_the_fixture_is_only_partly_scooped_and_the_grasp_fails() {
    let config = SimConfig::default();
    // Gap of 6 cm: the target meets the wall after 6.5 cm of a 7 cm push.
    let wall = object(
        "fixture",
        Role::Fixture,
        [0.3, 0.04, 0.06],
        0.0,
        0.05 + 0.06 + 0.02,
        true,
    );
    let mut env = Env::new(&config, &scene(vec![target(), wall]), SEED).unwrap();
    let outcome = env.step(push_up()).unwrap();
    assert_eq!(outcome.acted_on, Some(env.target()));
    assert!(!outcome.grasp_success, "{outcome:#?}");
    assert!(outcome.scoop_depth_m < config.grasp.min_scoop_depth_m);
    // A second push from where it now lies succeeds.
    let y = position(&env, "target")[1];
    let outcome = env
        .step(Action {
            x: 0.0,
            y: y + 0.01,
            phi: 0.0,
        })
        .unwrap();
    assert!(outcome.grasp_success, "{outcome:#?}");
}

#[test]
fn a_push_away_from_every_fixture_fails() {
    let config = SimConfig::default();
    let mut env = Env::new(
        &config,
        &scene(vec![target(), box_above_target(true)]),
        SEED,
    )
    .unwrap();
    let before = position(&env, "target");
    // φ = 90°: push towards −x, away from the fixture at +y.
    let outcome = env
        .step(Action {
            x: -0.01,
            y: 0.0,
            phi: 90f32.to_radians(),
        })
        .unwrap();
    assert_eq!(outcome.acted_on, Some(env.target()));
    assert!(!outcome.grasp_success);
    let after = position(&env, "target");
    assert!(
        before[0] - after[0] > 0.04,
        "target moved from {before:?} to {after:?}"
    );
}

#[test]
fn a_target_pushed_off_the_table_ends_the_episode() {
    let config = SimConfig::default();
    let parcel = object(
        "target",
        Role::Target,
        [0.10, 0.10, 0.015],
        -0.17,
        0.0,
        false,
    );
    let wall = object("fixture", Role::Fixture, [0.04, 0.2, 0.06], 0.18, 0.0, true);
    let mut env = Env::new(&config, &scene(vec![parcel, wall]), SEED).unwrap();
    let outcome = env
        .step(Action {
            x: -0.185,
            y: 0.0,
            phi: 90f32.to_radians(),
        })
        .unwrap();
    assert_eq!(
        outcome.end,
        Some(EpisodeEnd::TargetOutOfWorkspace),
        "{outcome:#?}"
    );
    assert!(
        env.step(push_up()).is_err(),
        "stepping an ended episode is an error"
    );
}

#[test]
fn clutter_moves_when_pushed() {
    let config = SimConfig::default();
    let mut env = Env::new(
        &config,
        &scene(vec![target(), box_above_target(true), clutter(0.12, -0.12)]),
        SEED,
    )
    .unwrap();
    let before = position(&env, "clutter");
    let outcome = env
        .step(Action {
            x: 0.12,
            y: -0.11,
            phi: 0.0,
        })
        .unwrap();
    assert_eq!(outcome.acted_on.map(|id| id.index()), Some(2));
    let after = position(&env, "clutter");
    assert!(
        after[1] - before[1] > 0.03,
        "clutter moved from {before:?} to {after:?}"
    );
}

#[test]
fn an_action_that_descends_into_an_object_is_refused_and_moves_nothing() {
    let config = SimConfig::default();
    let mut env = Env::new(
        &config,
        &scene(vec![target(), box_above_target(true), clutter(0.12, -0.12)]),
        SEED,
    )
    .unwrap();
    let obs_before = env.observe();
    let objects_before = env.objects();
    // The finger would start at (0, −0.01), inside the target.
    let outcome = env
        .step(Action {
            x: 0.0,
            y: 0.06,
            phi: 0.0,
        })
        .unwrap();
    let refusal = outcome.refused.expect("refused");
    assert_eq!(refusal.blocking, vec![env.target()]);
    assert_eq!(outcome.acted_on, None);
    assert_eq!(outcome.step, 1, "a refused action still counts as a step");
    let obs_after = env.observe();
    assert_eq!(obs_before.rgb, obs_after.rgb);
    assert_eq!(obs_before.instance, obs_after.instance);
    let bits = |h: &[f32]| h.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&obs_before.height), bits(&obs_after.height));
    assert_eq!(objects_before, env.objects());
}

#[test]
fn the_step_limit_ends_the_episode() {
    let mut config = SimConfig::default();
    config.episode.max_steps = 2;
    let mut env = Env::new(
        &config,
        &scene(vec![target(), box_above_target(true)]),
        SEED,
    )
    .unwrap();
    // Pushes into empty table far from everything.
    let empty = Action {
        x: -0.15,
        y: -0.15,
        phi: 0.0,
    };
    assert_eq!(env.step(empty).unwrap().end, None);
    let outcome = env.step(empty).unwrap();
    assert_eq!(outcome.acted_on, None);
    assert_eq!(outcome.end, Some(EpisodeEnd::StepLimit));
}

#[test]
fn bad_actions_are_errors_that_change_nothing() {
    let config = SimConfig::default();
    let mut env = Env::new(
        &config,
        &scene(vec![target(), box_above_target(true)]),
        SEED,
    )
    .unwrap();
    let err = env
        .step(Action {
            x: f32::NAN,
            y: 0.0,
            phi: 0.0,
        })
        .unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
    let err = env
        .step(Action {
            x: 0.5,
            y: 0.0,
            phi: 0.0,
        })
        .unwrap_err();
    assert!(err.to_string().contains("outside the workspace"), "{err}");
    assert_eq!(env.steps(), 0);
}
