//! `fa-ddqn qmap`: the input channels and the Q-maps of one state, with the greedy action
//! drawn (like the paper's Fig. 6).
//!
//! `qmap-sheet.png` is the picture to read: the input channels (RGB, depth, target
//! similarity S, fixture likelihood F) in its first row, then one tile per rotation, each
//! the scene with that rotation's Q-map upscaled to the heightmap and overlaid in one
//! colour scale (viridis, the bar on the right; cells that are not valid actions are left
//! uncoloured and dimmed), the rotation's best value in its caption, and on the greedy
//! rotation's tile the push drawn as an arrow from where the finger starts to the chosen
//! pixel. The channels are also written as single PNGs (`rgb.png`, `depth.png`,
//! `similarity.png`, `fixture.png`).

use std::path::Path;

use anyhow::{Context, Result};
use fa_ddqn_actor::Perceiver;
use fa_ddqn_models::{masks_to_grid, valid_actions};
use fa_ddqn_sim::Env;
use fa_ddqn_sim::export::write_png;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::evaluation::{TargetReference, load_policy, siamese_for};
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::curves::{FONT, register_font};
use fa_ddqn_training::images::grey_levels;
use fa_ddqn_training::systems::System;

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

/// Renders `env`'s current state through perception (S for `target`) and `system`'s
/// network from `checkpoint`, and writes `qmap-sheet.png` (every rotation) and the channels as PNGs.
pub fn write_qmaps(
    config: &RunConfig,
    system: System,
    checkpoint: &Path,
    target: &TargetReference,
    env: &Env,
    out: &Path,
) -> Result<QmapSummary> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create `{}`", out.display()))?;
    let cell = config.model.qmap_downsample;
    let footprint = config.descent_footprint();
    let policy = load_policy(config, system, checkpoint)?;
    let mut perceiver = Perceiver::new(
        &config.perception,
        &config.sim,
        siamese_for(config, Some(checkpoint))?,
    )?;
    if let Some(reference) = target.crop(config, config.eval.seed)? {
        perceiver.similarity_mut().set_reference(&reference)?;
    }
    let (_, perceived) = perceiver.start(env)?;
    let choice = policy.choose(&perceived, 0.0, &mut ChaCha8Rng::seed_from_u64(0))?;
    let maps = policy
        .q_maps(&perceived)?
        .context("the policy has no network")?;
    let side = perceived.stored.width as usize;
    let depth = grey_levels(&perceived.stored.depth_m(), 0.0, 0.1);
    let mut files = Vec::new();
    let mut save = |name: &str, color: png::ColorType, pixels: &[u8]| -> Result<()> {
        write_png(&out.join(name), side, color, pixels)?;
        files.push(name.to_string());
        Ok(())
    };
    save("rgb.png", png::ColorType::Rgb, &perceived.stored.rgb)?;
    save("depth.png", png::ColorType::Grayscale, &depth)?;
    save(
        "similarity.png",
        png::ColorType::Grayscale,
        &perceived.stored.similarity,
    )?;
    save(
        "fixture.png",
        png::ColorType::Grayscale,
        &perceived.stored.fixture,
    )?;
    let angles = config.sim.rotations.angles_deg();
    let grid = maps.size()[1] as usize;
    let values = Vec::<f32>::try_from(maps.flatten(0, -1))?;
    let valid = masks_to_grid(
        &valid_actions(
            &perceived.stored,
            system.action_mask(),
            &angles,
            footprint.as_ref(),
        ),
        side,
        cell,
    );
    let chosen = choice.action.rotation as usize;
    let q = choice.q.unwrap_or(f32::NAN);
    let sheet = Sheet {
        title: format!(
            "{system}, {}: greedy push at row {}, col {}, φ = {:.1}°, Q = {q:.3}",
            checkpoint.display(),
            choice.action.row,
            choice.action.col,
            angles[chosen],
        ),
        side,
        channels: [
            ("RGB", perceived.stored.rgb.to_vec()),
            ("depth (0–10 cm)", grey_to_rgb(&depth)),
            (
                "target similarity S",
                grey_to_rgb(&perceived.stored.similarity),
            ),
            (
                "fixture likelihood F",
                grey_to_rgb(&perceived.stored.fixture),
            ),
        ],
        grid,
        values: &values,
        valid: &valid,
        angles_deg: &angles,
        greedy: Some(Greedy {
            rotation: chosen,
            row: choice.action.row as usize,
            col: choice.action.col as usize,
        }),
        push_px: config.sim.grasp.push_distance_m / config.sim.workspace.pixel_size(),
    };
    let (w, h) = sheet.size();
    let name = "qmap-sheet.png";
    let path = out.join(name);
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        sheet.draw(&root)?;
        root.present()
            .with_context(|| format!("cannot write `{}`", path.display()))?;
    }
    files.push(name.to_string());
    Ok(QmapSummary {
        action: (choice.action.row, choice.action.col, choice.action.rotation),
        angle_deg: angles[chosen],
        q,
        files,
    })
}

fn grey_to_rgb(grey: &[u8]) -> Vec<u8> {
    grey.iter().flat_map(|&g| [g, g, g]).collect()
}

/// The greedy action on the heightmap.
#[derive(Debug, Clone, Copy)]
struct Greedy {
    rotation: usize,
    row: usize,
    col: usize,
}

/// What a sheet shows (everything in heightmap pixels, RGB rows of `side` pixels).
struct Sheet<'a> {
    title: String,
    side: usize,
    channels: [(&'static str, Vec<u8>); 4],
    /// The Q-map side (`side / qmap_downsample`).
    grid: usize,
    /// Rotations × grid², row-major.
    values: &'a [f32],
    /// Valid actions on the grid, as `values`.
    valid: &'a [bool],
    angles_deg: &'a [f32],
    greedy: Option<Greedy>,
    /// The push distance in pixels (the arrow's length).
    push_px: f32,
}

const COLUMNS: usize = 4;
const GAP: usize = 8;
const CAPTION: usize = 22;
const HEADER: usize = 34;
const BAR: usize = 90;
const ARROW: RGBColor = RGBColor(230, 20, 20);

impl Sheet<'_> {
    fn rotations(&self) -> usize {
        self.angles_deg.len()
    }

    fn rows(&self) -> usize {
        1 + self.rotations().div_ceil(COLUMNS)
    }

    fn size(&self) -> (u32, u32) {
        let w = GAP + COLUMNS * (self.side + GAP) + BAR;
        let h = HEADER + self.rows() * (self.side + CAPTION + GAP);
        (w as u32, h as u32)
    }

    /// The top-left corner of tile `i` (row-major, the channels first).
    fn origin(&self, i: usize) -> (i32, i32) {
        let (r, c) = (i / COLUMNS, i % COLUMNS);
        (
            (GAP + c * (self.side + GAP)) as i32,
            (HEADER + r * (self.side + CAPTION + GAP) + CAPTION) as i32,
        )
    }

    /// The range of the valid values (all values when none is valid).
    fn range(&self) -> (f32, f32) {
        let valid: Vec<f32> = self
            .values
            .iter()
            .zip(self.valid)
            .filter(|(_, v)| **v)
            .map(|(&q, _)| q)
            .collect();
        let pool = if valid.is_empty() {
            self.values
        } else {
            &valid
        };
        let (low, high) = pool
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        if low.is_finite() && high > low {
            (low, high)
        } else {
            (low.min(0.0), low.max(0.0) + 1.0)
        }
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()> {
        register_font()?;
        let fail = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
        root.fill(&WHITE).map_err(fail)?;
        root.draw(&Text::new(
            self.title.clone(),
            (GAP as i32, 8),
            (FONT, 16).into_font().color(&BLACK),
        ))
        .map_err(fail)?;
        let side = self.side;
        for (i, (name, rgb)) in self.channels.iter().enumerate() {
            let (x0, y0) = self.origin(i);
            self.caption(root, x0, y0, name.to_string())?;
            for r in 0..side {
                for c in 0..side {
                    let p = 3 * (r * side + c);
                    let colour = RGBColor(rgb[p], rgb[p + 1], rgb[p + 2]);
                    root.draw_pixel((x0 + c as i32, y0 + r as i32), &colour)
                        .map_err(fail)?;
                }
            }
        }
        let (low, high) = self.range();
        let cell = (side / self.grid.max(1)).max(1);
        let scene = &self.channels[0].1;
        let g2 = self.grid * self.grid;
        for rot in 0..self.rotations() {
            let (x0, y0) = self.origin(COLUMNS + rot);
            let map = &self.values[rot * g2..(rot + 1) * g2];
            let valid = &self.valid[rot * g2..(rot + 1) * g2];
            let best = map
                .iter()
                .zip(valid)
                .filter(|(_, v)| **v)
                .map(|(&q, _)| q)
                .fold(f32::NEG_INFINITY, f32::max);
            let best = if best.is_finite() {
                format!("best {best:.3}")
            } else {
                "no valid action".into()
            };
            self.caption(
                root,
                x0,
                y0,
                format!("φ = {:.1}°: {best}", self.angles_deg[rot]),
            )?;
            for r in 0..side {
                for c in 0..side {
                    let p = 3 * (r * side + c);
                    let px = [scene[p], scene[p + 1], scene[p + 2]];
                    let gi =
                        (r / cell).min(self.grid - 1) * self.grid + (c / cell).min(self.grid - 1);
                    let colour = if valid[gi] {
                        let v = ViridisRGB::get_color_normalized(map[gi], low, high);
                        blend(px, [v.0, v.1, v.2], 0.7)
                    } else {
                        blend(px, [255, 255, 255], 0.55)
                    };
                    root.draw_pixel(
                        (x0 + c as i32, y0 + r as i32),
                        &RGBColor(colour[0], colour[1], colour[2]),
                    )
                    .map_err(fail)?;
                }
            }
            if let Some(g) = self.greedy.filter(|g| g.rotation == rot) {
                self.arrow(root, x0, y0, g, self.angles_deg[rot])?;
            }
        }
        self.colour_bar(root, low, high)
    }

    fn caption<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        x0: i32,
        y0: i32,
        text: String,
    ) -> Result<()> {
        root.draw(&Text::new(
            text,
            (x0, y0 - CAPTION as i32 + 4),
            (FONT, 14).into_font().color(&BLACK),
        ))
        .map_err(|e| anyhow::anyhow!("{e:?}"))
    }

    /// The push of `g`: the finger starts `push_px` behind the chosen pixel, against
    /// the push direction u(φ) = (−sin φ, cos φ) of the table plane (image rows grow
    /// towards −y), and moves to it.
    fn arrow<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        x0: i32,
        y0: i32,
        g: Greedy,
        angle_deg: f32,
    ) -> Result<()> {
        let fail = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
        let phi = angle_deg.to_radians();
        // u(φ) in image coordinates: column +x, row −y.
        let (dc, dr) = (-phi.sin(), -phi.cos());
        let end = (g.col as f32 + 0.5, g.row as f32 + 0.5);
        let start = (end.0 - self.push_px * dc, end.1 - self.push_px * dr);
        let at = |(c, r): (f32, f32)| (x0 + c.round() as i32, y0 + r.round() as i32);
        root.draw(&PathElement::new(
            vec![at(start), at(end)],
            ARROW.stroke_width(3),
        ))
        .map_err(fail)?;
        // The head: a triangle at the chosen pixel.
        let head = 9.0;
        let (nc, nr) = (-dr, dc);
        let back = (end.0 - head * dc, end.1 - head * dr);
        root.draw(&Polygon::new(
            vec![
                at(end),
                at((back.0 + 0.5 * head * nc, back.1 + 0.5 * head * nr)),
                at((back.0 - 0.5 * head * nc, back.1 - 0.5 * head * nr)),
            ],
            ARROW.filled(),
        ))
        .map_err(fail)?;
        root.draw(&Circle::new(at(start), 4, ARROW.filled()))
            .map_err(fail)?;
        Ok(())
    }

    fn colour_bar<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        low: f32,
        high: f32,
    ) -> Result<()> {
        let fail = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
        let (w, _) = self.size();
        let x0 = w as i32 - BAR as i32 + 10;
        let (_, y0) = self.origin(COLUMNS);
        let height = (self.rows() - 1) * (self.side + CAPTION + GAP) - CAPTION - GAP;
        for i in 0..height {
            let v = high - (high - low) * i as f32 / (height.max(2) - 1) as f32;
            let colour = ViridisRGB::get_color_normalized(v, low, high);
            root.draw(&Rectangle::new(
                [(x0, y0 + i as i32), (x0 + 18, y0 + i as i32 + 1)],
                colour.filled(),
            ))
            .map_err(fail)?;
        }
        let label = |v: f32, y: i32| {
            Text::new(
                format!("{v:.3}"),
                (x0 + 22, y),
                (FONT, 13).into_font().color(&BLACK),
            )
        };
        root.draw(&label(high, y0)).map_err(fail)?;
        root.draw(&label(0.5 * (low + high), y0 + height as i32 / 2))
            .map_err(fail)?;
        root.draw(&label(low, y0 + height as i32 - 12))
            .map_err(fail)?;
        root.draw(&Text::new(
            "Q",
            (x0, y0 - CAPTION as i32 + 4),
            (FONT, 14).into_font().color(&BLACK),
        ))
        .map_err(fail)?;
        Ok(())
    }
}

/// `a` over `b` with `a`'s weight `alpha`.
fn blend(b: [u8; 3], a: [u8; 3], alpha: f32) -> [u8; 3] {
    let mix = |x: u8, y: u8| (alpha * f32::from(y) + (1.0 - alpha) * f32::from(x)).round() as u8;
    [mix(b[0], a[0]), mix(b[1], a[1]), mix(b[2], a[2])]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sheet_colours_valid_cells_dims_the_others_and_draws_the_push() {
        // A 32² scene in mid grey, a 4×4 Q-map (cells of 8 px), two rotations: 0° pushes
        // towards +y (up in the image), 90° towards −x (left).
        let side = 32;
        let grey = vec![100u8; side * side * 3];
        let values: Vec<f32> = (0..32).map(|i| i as f32 / 31.0).collect();
        let mut valid = vec![true; 32];
        valid[0] = false; // rotation 0, cell (0, 0)
        let angles = [0.0f32, 90.0];
        let sheet = Sheet {
            title: "test".into(),
            side,
            channels: [
                ("RGB", grey.clone()),
                ("depth", grey.clone()),
                ("S", grey.clone()),
                ("F", grey.clone()),
            ],
            grid: 4,
            values: &values,
            valid: &valid,
            angles_deg: &angles,
            greedy: Some(Greedy {
                rotation: 1,
                row: 20,
                col: 4,
            }),
            push_px: 20.0,
        };
        let (w, h) = sheet.size();
        let mut buffer = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
            sheet.draw(&root).unwrap();
            root.present().unwrap();
        }
        let pixel = |x: i32, y: i32| {
            let i = 3 * (y as usize * w as usize + x as usize);
            [buffer[i], buffer[i + 1], buffer[i + 2]]
        };
        // Rotation 0's tile: cell (1, 1) (value 5/31) is the scene under viridis; the
        // invalid cell (0, 0) is the scene under white.
        let (x0, y0) = sheet.origin(COLUMNS);
        let v = ViridisRGB::get_color_normalized(5.0 / 31.0, 1.0 / 31.0, 1.0);
        assert_eq!(
            pixel(x0 + 12, y0 + 12),
            blend([100; 3], [v.0, v.1, v.2], 0.7)
        );
        assert_eq!(pixel(x0 + 3, y0 + 3), blend([100; 3], [255; 3], 0.55));
        // Rotation 1's tile: the push at 90° goes from 20 px right of (row 20, col 4)
        // to it; its middle is red.
        let (x1, y1) = sheet.origin(COLUMNS + 1);
        assert_eq!(pixel(x1 + 15, y1 + 20), [ARROW.0, ARROW.1, ARROW.2]);
        // Rotation 0 has no arrow there.
        assert_ne!(pixel(x0 + 15, y0 + 20), [ARROW.0, ARROW.1, ARROW.2]);
        // The range leaves the invalid cell's value (0.0) out.
        assert_eq!(sheet.range(), (1.0 / 31.0, 1.0));
    }
}
