//! How well the perspective camera's frames, reprojected, reproduce the orthographic
//! heightmap of the same state, on every scene generator.
//!
//! ```sh
//! cargo run --release -p fa-ddqn-perception --example camera_reprojection -- \
//!     [SCENES] [--pushes K] [--seed S] [--clean]
//! ```
//!
//! For `SCENES` scenes per generator (default 100, seeds from S = 0) it renders the first
//! observation and, with `--pushes K` (default 3), the state after each of up to K random
//! pushes through a random object, both ways: the orthographic render without noise (the
//! truth) and the default camera (`[sim.camera]`: 640 × 480, 60°, 0.6 m up, tilted 18°, with
//! its depth noise and missing pixels; `--clean` turns those off), reprojected by
//! [`reproject`]. It prints, per generator, the occupancy IoU (cells above the segmenter's
//! 4 mm) and the median absolute height error over the occupied cells, the worst frame of
//! each, the share of cells filled or left empty, and the classical segmenter's mean mask
//! IoU on the reprojected heightmap against the ground-truth masks of the orthographic one.

#![allow(clippy::print_stdout)]

use std::error::Error;
use std::time::{Duration, Instant};

mod common;
use common::random_push;

use fa_ddqn_perception::{
    MaskScore, OracleSegmenter, PerceptionConfig, ReprojectOptions, Segmenter, compare_heightmaps,
    reproject, score_masks, segmenter,
};
use fa_ddqn_sim::{Env, SceneGenerator, SimConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

struct Args {
    scenes: usize,
    pushes: usize,
    seed: u64,
    clean: bool,
}

fn parse_args() -> Result<Args, Box<dyn Error>> {
    let mut args = Args {
        scenes: 100,
        pushes: 3,
        seed: 0,
        clean: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--pushes" => args.pushes = value()?.parse()?,
            "--seed" => args.seed = value()?.parse()?,
            "--clean" => args.clean = true,
            other => args.scenes = other.parse()?,
        }
    }
    Ok(args)
}

#[derive(Default)]
struct Tally {
    frames: usize,
    iou_sum: f64,
    worst_iou: f64,
    errors: Vec<f64>,
    occupied: usize,
    spurious: usize,
    missed: usize,
    filled: usize,
    empty: usize,
    cells: usize,
    masks: MaskScore,
    render: Duration,
    reproject: Duration,
}

impl Tally {
    fn measure(
        &mut self,
        env: &Env,
        segment: &dyn Segmenter,
        options: &ReprojectOptions,
        occupied_above_m: f32,
    ) -> Result<(), Box<dyn Error>> {
        let truth = env.observe();
        let began = Instant::now();
        let frame = env.observe_camera();
        self.render += began.elapsed();
        let began = Instant::now();
        let out = reproject(&frame, &env.config().workspace, options)?;
        self.reproject += began.elapsed();
        let agreement = compare_heightmaps(&out.heightmap, &truth, occupied_above_m);
        if self.frames == 0 || agreement.occupancy_iou < self.worst_iou {
            self.worst_iou = agreement.occupancy_iou;
        }
        self.frames += 1;
        self.iou_sum += agreement.occupancy_iou;
        self.errors.push(agreement.median_height_error_m);
        self.occupied += agreement.occupied_cells;
        self.spurious += agreement.spurious_cells;
        self.missed += agreement.missed_cells;
        self.filled += out.filled_cells;
        self.empty += out.empty_cells;
        self.cells += truth.height.len();
        self.masks.add(score_masks(
            &segment.segment(&out.heightmap)?,
            &OracleSegmenter.segment(&truth)?,
        ));
        Ok(())
    }

    fn line(&mut self, name: &str) -> String {
        self.errors.sort_by(f64::total_cmp);
        let median = self
            .errors
            .get(self.errors.len() / 2)
            .copied()
            .unwrap_or(0.0);
        let worst = self.errors.last().copied().unwrap_or(0.0);
        let per = |d: Duration| d.as_secs_f64() * 1e3 / self.frames.max(1) as f64;
        format!(
            "{name}: {} frames, occupancy IoU mean {:.4} (worst {:.4}), median height error \
             {:.2} mm (worst frame {:.2} mm), spurious {:.2} % / missed {:.2} % of the \
             occupied cells, cells filled {:.2} % / empty {:.2} %, segment \
             IoU {:.4} (missed {}, spurious {}), render {:.1} ms, reproject {:.1} ms",
            self.frames,
            self.iou_sum / self.frames.max(1) as f64,
            self.worst_iou,
            median * 1e3,
            worst * 1e3,
            100.0 * self.spurious as f64 / self.occupied.max(1) as f64,
            100.0 * self.missed as f64 / self.occupied.max(1) as f64,
            100.0 * self.filled as f64 / self.cells.max(1) as f64,
            100.0 * self.empty as f64 / self.cells.max(1) as f64,
            self.masks.mean_iou(),
            self.masks.missed,
            self.masks.spurious,
            per(self.render),
            per(self.reproject),
        )
    }
}

fn main() -> Result<(), Box<dyn Error>> {
    let args = parse_args()?;
    let mut sim = SimConfig::default();
    if args.clean {
        sim.camera.depth_noise_m_at_1m = 0.0;
        sim.camera.missing_fraction = 0.0;
        sim.camera.edge_missing_fraction = 0.0;
    }
    let perception = PerceptionConfig::default();
    let segment = segmenter(&perception, &sim.workspace);
    let options = ReprojectOptions {
        table_color: sim.render.table_color,
        ..ReprojectOptions::default()
    };
    let angles = sim.rotations.angles_deg();
    println!(
        "camera {:?} at {:?} looking at {:?}; noise {} m at 1 m, missing {}, edges {}",
        sim.camera.intrinsics,
        sim.camera.position_m,
        sim.camera.look_at_m,
        sim.camera.depth_noise_m_at_1m,
        sim.camera.missing_fraction,
        sim.camera.edge_missing_fraction
    );
    let mut all = Tally::default();
    for generator in SceneGenerator::ALL {
        let mut tally = Tally::default();
        for i in 0..args.scenes {
            let seed = args.seed + i as u64;
            let mut env = Env::generate(&sim, generator, seed)?;
            tally.measure(
                &env,
                segment.as_ref(),
                &options,
                perception.min_object_height_m,
            )?;
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
            for _ in 0..args.pushes {
                let Some(outcome) = random_push(&mut env, &mut rng, &angles)? else {
                    break;
                };
                if outcome.refused.is_none() && env.end().is_none() {
                    tally.measure(
                        &env,
                        segment.as_ref(),
                        &options,
                        perception.min_object_height_m,
                    )?;
                }
            }
        }
        println!("{}", tally.line(&generator.to_string()));
        all.frames += tally.frames;
        all.iou_sum += tally.iou_sum;
        if all.worst_iou == 0.0 || tally.worst_iou < all.worst_iou {
            all.worst_iou = tally.worst_iou;
        }
        all.errors.extend(&tally.errors);
        all.occupied += tally.occupied;
        all.spurious += tally.spurious;
        all.missed += tally.missed;
        all.filled += tally.filled;
        all.empty += tally.empty;
        all.cells += tally.cells;
        all.masks.add(tally.masks);
        all.render += tally.render;
        all.reproject += tally.reproject;
    }
    println!("{}", all.line("all"));
    Ok(())
}
