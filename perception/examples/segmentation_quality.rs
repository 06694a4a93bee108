//! Segmentation quality of the configured segmenter on every scene generator.
//!
//! ```sh
//! CARGO_TARGET_DIR=/work/target-perception cargo run --release -p fa-ddqn-perception \
//!     --example segmentation_quality -- [SCENES] [--pushes K] [--seed S] \
//!     [--depth-noise M] [--color-jitter C]
//! ```
//!
//! For each generator it prints [`segmentation_report`] on the first observation of `SCENES`
//! scenes (default 500, seed 0), and with `--pushes K` also the score after each of up to K
//! random pushes through a random object (objects then touch, tilt and pile up), which is
//! where segmentation gets hard. The pushes are chosen with ground truth: this is a
//! measurement tool, not a policy.

#![allow(clippy::print_stdout)]

use std::error::Error;

mod common;
use common::random_push;

use fa_ddqn_perception::{
    MaskScore, OracleSegmenter, PerceptionConfig, Segmenter, score_masks, segmentation_report,
    segmenter,
};
use fa_ddqn_sim::{Env, SceneGenerator, SimConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

struct Args {
    scenes: usize,
    pushes: usize,
    seed: u64,
    depth_noise_m: f32,
    color_jitter: f32,
}

fn parse_args() -> Result<Args, Box<dyn Error>> {
    let mut args = Args {
        scenes: 500,
        pushes: 0,
        seed: 0,
        depth_noise_m: 0.0,
        color_jitter: 0.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--pushes" => args.pushes = value()?.parse()?,
            "--seed" => args.seed = value()?.parse()?,
            "--depth-noise" => args.depth_noise_m = value()?.parse()?,
            "--color-jitter" => args.color_jitter = value()?.parse()?,
            other => args.scenes = other.parse()?,
        }
    }
    Ok(args)
}

/// Scores after up to `pushes` random pushes through random objects, per scene.
fn after_pushes(
    sim: &SimConfig,
    segment: &dyn Segmenter,
    generator: SceneGenerator,
    args: &Args,
) -> Result<MaskScore, Box<dyn Error>> {
    let mut total = MaskScore::default();
    let angles = sim.rotations.angles_deg();
    for i in 0..args.scenes {
        let seed = args.seed + i as u64;
        let mut env = Env::generate(sim, generator, seed)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        for _ in 0..args.pushes {
            let Some(outcome) = random_push(&mut env, &mut rng, &angles)? else {
                break;
            };
            if outcome.refused.is_some() {
                continue;
            }
            let obs = env.observe();
            total.add(score_masks(
                &segment.segment(&obs)?,
                &OracleSegmenter.segment(&obs)?,
            ));
        }
    }
    Ok(total)
}

fn main() -> Result<(), Box<dyn Error>> {
    let args = parse_args()?;
    let mut sim = SimConfig::default();
    sim.render.depth_noise_m = args.depth_noise_m;
    sim.render.color_jitter = args.color_jitter;
    let perception = PerceptionConfig::default();
    let segment = segmenter(&perception, &sim.workspace);
    println!(
        "segmenter {:?}, depth noise {} m, colour jitter {}",
        perception.segmenter, args.depth_noise_m, args.color_jitter
    );
    for generator in SceneGenerator::ALL {
        let report = segmentation_report(&sim, &perception, generator, args.scenes, args.seed)?;
        println!("{report}");
        if args.pushes > 0 {
            let s = after_pushes(&sim, segment.as_ref(), generator, &args)?;
            println!(
                "{generator} after up to {} pushes: {} objects, mean IoU {:.4}, missed {}, \
                 spurious {}",
                args.pushes,
                s.objects,
                s.mean_iou(),
                s.missed,
                s.spurious
            );
        }
    }
    Ok(())
}
