//! `fa-ddqn qmap`: the input channels and the Q-maps of one state as PNGs, with the greedy
//! action drawn (like the paper's Fig. 6).

use std::path::Path;

use anyhow::{Context, Result};
use fa_ddqn_actor::{Perceiver, Policy};
use fa_ddqn_models::{QNetGeometry, QNetwork};
use fa_ddqn_sim::Env;
use fa_ddqn_sim::export::write_png;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::RunConfig;
use crate::evaluation::{policy_file, siamese_for};
use crate::images::grey_levels;
use crate::systems::System;

/// What `qmap` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct QmapSummary {
    /// The greedy action: row, column, rotation index.
    pub action: (u32, u32, u32),
    /// Its rotation in degrees.
    pub angle_deg: f32,
    /// Its Q-value.
    pub q: f32,
    /// Files written.
    pub files: Vec<String>,
}

/// Renders `env`'s current state through perception and `system`'s network from
/// `checkpoint`, and writes `rgb.png`, `depth.png`, `similarity.png`, `fixture.png` and
/// `q-rot-<deg>.png` for `rotations` evenly spaced rotations plus the chosen one.
pub fn write_qmaps(
    config: &RunConfig,
    system: System,
    checkpoint: &Path,
    env: &Env,
    rotations: usize,
    out: &Path,
) -> Result<QmapSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create `{}`", out.display()))?;
    let geometry = QNetGeometry {
        heightmap: config.sim.workspace.resolution_px,
        angles_deg: config.sim.rotations.angles_deg(),
    };
    let mut net = QNetwork::new(&config.model, &geometry, config.train.device.device()?)?;
    let file = policy_file(checkpoint);
    net.load(&file)
        .with_context(|| format!("cannot load `{}`", file.display()))?;
    let cell = config.model.qmap_downsample;
    let policy = Policy::q_network(
        net,
        system.channels(),
        system.action_mask(),
        config.descent_footprint(),
    );
    let mut perceiver = Perceiver::new(
        &config.perception,
        &config.sim,
        siamese_for(config, Some(checkpoint))?,
    )?;
    let perceived = perceiver.reset(&env.observe())?;
    let choice = policy.choose(&perceived, 0.0, &mut ChaCha8Rng::seed_from_u64(0))?;
    let maps = policy
        .q_maps(&perceived)?
        .context("the policy has no network")?;
    let side = perceived.stored.width as usize;
    let mut files = Vec::new();
    let mut save =
        |name: String, width: usize, color: png::ColorType, pixels: &[u8]| -> Result<()> {
            write_png(&out.join(&name), width, color, pixels)?;
            files.push(name);
            Ok(())
        };
    save(
        "rgb.png".into(),
        side,
        png::ColorType::Rgb,
        &perceived.stored.rgb,
    )?;
    save(
        "depth.png".into(),
        side,
        png::ColorType::Grayscale,
        &grey_levels(&perceived.stored.depth_m(), 0.0, 0.1),
    )?;
    save(
        "similarity.png".into(),
        side,
        png::ColorType::Grayscale,
        &perceived.stored.similarity,
    )?;
    save(
        "fixture.png".into(),
        side,
        png::ColorType::Grayscale,
        &perceived.stored.fixture,
    )?;
    let count = maps.size()[0] as usize;
    let grid = maps.size()[1] as usize;
    let all = Vec::<f32>::try_from(maps.flatten(0, -1))?;
    let (low, high) = all
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    let chosen = choice.action.rotation as usize;
    let mut shown: Vec<usize> = (0..rotations.max(1))
        .map(|i| i * count / rotations.max(1))
        .collect();
    shown.push(chosen);
    shown.sort_unstable();
    shown.dedup();
    for r in shown {
        let map = &all[r * grid * grid..(r + 1) * grid * grid];
        let mut rgb: Vec<u8> = grey_levels(map, low, high)
            .into_iter()
            .flat_map(|g| [g, g, g])
            .collect();
        if r == chosen {
            let (ar, ac) = (
                choice.action.row as usize / cell,
                choice.action.col as usize / cell,
            );
            // A red cross, three cells each way, on the chosen cell.
            for d in -3i64..=3 {
                for (rr, cc) in [(ar as i64 + d, ac as i64), (ar as i64, ac as i64 + d)] {
                    if (0..grid as i64).contains(&rr) && (0..grid as i64).contains(&cc) {
                        let i = 3 * (rr as usize * grid + cc as usize);
                        rgb[i..i + 3].copy_from_slice(&[255, 0, 0]);
                    }
                }
            }
        }
        let angle = config.sim.rotations.angle_deg(r);
        save(
            format!("q-rot-{angle:05.1}.png"),
            grid,
            png::ColorType::Rgb,
            &rgb,
        )?;
    }
    Ok(QmapSummary {
        action: (choice.action.row, choice.action.col, choice.action.rotation),
        angle_deg: config.sim.rotations.angle_deg(chosen),
        q: choice.q.unwrap_or(f32::NAN),
        files,
    })
}
