//! Criterion benchmarks of the simulator: one reset, one Shovel-and-Grasp step (physics and
//! the render of the next observation), and one 224×224 render.
//!
//! `cargo bench -p fa-ddqn-sim --bench sim` (single-threaded: rapier runs without `parallel`).

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.
#![allow(missing_docs)] // criterion's macros generate undocumented functions.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use fa_ddqn_sim::{
    Action, Env, ObjectSpec, Placement, Role, SceneGenerator, SceneSpec, Shape, SimConfig,
};

fn reset(c: &mut Criterion) {
    let config = SimConfig::default();
    let mut seed = 0;
    c.bench_function("reset (phase3: generate, place, settle)", |b| {
        b.iter(|| {
            seed += 1;
            black_box(Env::generate(&config, SceneGenerator::Phase3, seed).unwrap())
        })
    });
}

/// A parcel at the origin with a fixture beside it: the worst case for one step is a push
/// that carries the target over the whole push distance without being stopped.
fn parcel_and_wall() -> SceneSpec {
    let object = |name: &str, role, size, y, anchored| ObjectSpec {
        name: name.to_owned(),
        role,
        shape: Shape::Box { size },
        placement: Placement::Fixed {
            x: 0.0,
            y,
            yaw_deg: 0.0,
        },
        mass_kg: 0.15,
        friction: 0.5,
        color: [200, 200, 200],
        anchored,
    };
    SceneSpec {
        objects: vec![
            object("target", Role::Target, [0.10, 0.10, 0.015], 0.0, false),
            object("wall", Role::Fixture, [0.30, 0.04, 0.06], 0.08, true),
        ],
    }
}

fn step(c: &mut Criterion) {
    let config = SimConfig::default();
    let scene = parcel_and_wall();
    // φ = 90°: push towards −x, away from the wall, meeting the target after 5 mm.
    let action = Action {
        x: -0.01,
        y: 0.0,
        phi: 90f32.to_radians(),
    };
    c.bench_function("shovel-and-grasp step (full push) + render", |b| {
        b.iter_batched(
            || Env::new(&config, &scene, 1).unwrap(),
            |mut env| {
                let outcome = env.step(action).unwrap();
                assert!(outcome.acted_on.is_some() && !outcome.grasp_success);
                black_box((outcome, env.observe()))
            },
            criterion::BatchSize::SmallInput,
        )
    });
}

fn render(c: &mut Criterion) {
    let config = SimConfig::default();
    let env = Env::generate(&config, SceneGenerator::Known, 3).unwrap();
    c.bench_function("render 224x224", |b| b.iter(|| black_box(env.observe())));
}

criterion_group!(benches, reset, step, render);
criterion_main!(benches);
