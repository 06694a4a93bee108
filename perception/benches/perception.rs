//! Criterion benchmark of one perception step on a phase 3 scene at 224²: segment, match and
//! apply Algorithm 1, paint S/F/𝒢, and crop every object for Ψ_T.
//!
//! `CARGO_TARGET_DIR=/work/target-perception cargo bench -p fa-ddqn-perception --bench perception`

#![allow(clippy::unwrap_used)] // Bench code: a panic is the failure report.
#![allow(missing_docs)] // criterion's macros generate undocumented functions.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use fa_ddqn_perception::{
    ClassicalSegmenter, FixtureTracker, PerceptionConfig, Segmenter, match_objects, object_crop,
    paint_channels,
};
use fa_ddqn_sim::{Action, Env, Heightmap, SceneGenerator, SimConfig};

/// A phase 3 scene before and after a push at the target, and the action.
fn scene() -> (Heightmap, Heightmap, Action) {
    let sim = SimConfig::default();
    let mut env = Env::generate(&sim, SceneGenerator::Phase3, 3).unwrap();
    let before = env.observe();
    let target = env.target();
    let position = env.objects()[target.index()].position;
    // Up the image through the target, the finger starting 8.5 cm below its centre (beyond
    // any of its corners).
    let action = Action {
        x: position[0],
        y: position[1] - 0.085 + 0.07,
        phi: 0.0,
    };
    let outcome = env.step(action).unwrap();
    assert!(outcome.refused.is_none() && outcome.acted_on == Some(target));
    (before, env.observe(), action)
}

fn perception_step(c: &mut Criterion) {
    let sim = SimConfig::default();
    let config = PerceptionConfig::default();
    let segmenter = ClassicalSegmenter::new(&config, &sim.workspace);
    let (before, after, action) = scene();
    let initial = segmenter.segment(&before).unwrap();
    let n = sim.workspace.resolution_px;

    let step = |tracker: &mut FixtureTracker| {
        let objects = segmenter.segment(&after).unwrap();
        let update = tracker.update(&action, objects);
        let similarities = vec![0.5; tracker.objects().len()];
        let channels =
            paint_channels(n, tracker.objects(), &similarities, tracker.likelihoods()).unwrap();
        let crops: Vec<Vec<f32>> = tracker
            .objects()
            .iter()
            .map(|m| object_crop(&after, m, &config))
            .collect();
        (update, channels, crops)
    };

    // A plain wall-clock figure next to criterion's, for the README.
    let rounds = 200;
    let started = Instant::now();
    for _ in 0..rounds {
        let mut tracker = FixtureTracker::from_sim(&config, &sim);
        tracker.reset(initial.clone());
        black_box(step(&mut tracker));
    }
    println!(
        "perception step (segment + match + Algorithm 1 + paint + crops, {} objects): {:.3} ms",
        initial.len(),
        started.elapsed().as_secs_f64() * 1e3 / f64::from(rounds)
    );

    c.bench_function("segment 224² (classical)", |b| {
        b.iter(|| black_box(segmenter.segment(black_box(&after)).unwrap()))
    });
    let next = segmenter.segment(&after).unwrap();
    c.bench_function("match_objects", |b| {
        b.iter(|| {
            black_box(match_objects(
                &initial,
                &next,
                &sim.workspace,
                config.match_gate_m,
            ))
        })
    });
    c.bench_function(
        "perception step (segment, match, Algorithm 1, paint, crops)",
        |b| {
            b.iter_batched(
                || {
                    let mut tracker = FixtureTracker::from_sim(&config, &sim);
                    tracker.reset(initial.clone());
                    tracker
                },
                |mut tracker| black_box(step(&mut tracker)),
                criterion::BatchSize::SmallInput,
            )
        },
    );
}

criterion_group!(benches, perception_step);
criterion_main!(benches);
