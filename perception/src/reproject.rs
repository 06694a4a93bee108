//! Reprojection of a perspective RGB-D frame into the orthographic heightmap the pipeline
//! uses (VPG's method): back-project every pixel with a depth, move it into the table frame
//! with the camera pose, bin it by x/y into the workspace's cells and keep one point per
//! cell: the highest, as VPG does ([`CellPoint::Highest`]), or the one nearest the cell's
//! centre ([`CellPoint::Nearest`], the default), which is what the orthographic render
//! samples: with the highest point, every cell an object's edge crosses reads as the
//! object, so each object grows by about half a cell all round (occupancy IoU 0.953 against
//! the orthographic render on clean frames, against 0.99 with the nearest; `camera_reprojection`
//! example).
//!
//! A cell no point falls into is either a *gap* between samples (the far side of a tilted
//! view samples the table more sparsely than 2 mm; missing depth pixels) or *occluded* (the
//! shadow behind a tall object, which the camera does not see). Gaps are closed from their
//! neighbours: a cell with at least [`ReprojectOptions::fill_min_neighbours`] of its eight
//! neighbours sampled takes their median height (and that neighbour's colour), repeated
//! [`ReprojectOptions::fill_passes`] times. A straight shadow edge has three sampled
//! neighbours, so an object does not grow into its shadow. What stays empty is taken to be
//! the bare table (height 0, the table colour), as VPG does.

use fa_ddqn_check::InvalidField;
use fa_ddqn_sim::config::RenderConfig;
use fa_ddqn_sim::{Env, Heightmap, RgbdFrame, WorkspaceConfig};

use crate::config::{ObservationSource, PerceptionConfig};
use crate::error::PerceptionError;

/// Which of the points binned into a cell gives its height and colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CellPoint {
    /// The point nearest the cell's centre in x/y (what an orthographic camera sees there).
    #[default]
    Nearest,
    /// The highest point (VPG's `get_heightmap`).
    Highest,
}

/// How points become cells, and how cells without a point are filled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReprojectOptions {
    /// Which point of a cell counts.
    pub cell_point: CellPoint,
    /// Sampled neighbours (of 8) a cell needs to be filled from them.
    pub fill_min_neighbours: usize,
    /// Passes of gap filling.
    pub fill_passes: usize,
    /// Colour of cells left empty (the bare table); the default is `sim.render`'s default.
    pub table_color: [u8; 3],
}

impl Default for ReprojectOptions {
    fn default() -> Self {
        Self {
            cell_point: CellPoint::default(),
            fill_min_neighbours: 5,
            fill_passes: 2,
            table_color: RenderConfig::default().table_color,
        }
    }
}

/// A reprojected frame and how its cells were obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct Reprojection {
    /// The orthographic heightmap; instance ids are all 0 (a camera does not give them).
    pub heightmap: Heightmap,
    /// Frame pixels with a valid depth.
    pub points: usize,
    /// Of those, points that fell inside the workspace.
    pub points_in_workspace: usize,
    /// Cells that received at least one point.
    pub sampled_cells: usize,
    /// Cells filled from their neighbours.
    pub filled_cells: usize,
    /// Cells left as bare table (occluded, or outside the view).
    pub empty_cells: usize,
}

/// Reprojects `frame` into the heightmap of `workspace`. Heights below the table (depth
/// noise) are clipped to 0. Refuses a frame whose images do not match its intrinsics or
/// whose pose is not a rotation, naming the field.
pub fn reproject(
    frame: &RgbdFrame,
    workspace: &WorkspaceConfig,
    options: &ReprojectOptions,
) -> Result<Reprojection, InvalidField> {
    frame.validate()?;
    let k = &frame.intrinsics;
    let n = workspace.resolution_px;
    let mut height = vec![f32::NEG_INFINITY; n * n];
    // Squared x/y distance of the kept point from its cell's centre (`Nearest`).
    let mut offset = vec![f32::INFINITY; n * n];
    let mut rgb = options.table_color.repeat(n * n);
    let (mut points, mut inside) = (0, 0);
    for v in 0..k.height {
        for u in 0..k.width {
            let i = v * k.width + u;
            let d = frame.depth[i];
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            points += 1;
            let ray = k.ray(u as f32, v as f32);
            let p = frame.pose.to_table([d * ray[0], d * ray[1], d]);
            let Some((row, col)) = workspace.world_to_pixel(p[0], p[1]) else {
                continue;
            };
            inside += 1;
            let cell = row * n + col;
            let keep = match options.cell_point {
                CellPoint::Highest => p[2] > height[cell],
                CellPoint::Nearest => {
                    let (x, y) = workspace.pixel_to_world(row, col);
                    let d2 = (p[0] - x).powi(2) + (p[1] - y).powi(2);
                    let nearer = d2 < offset[cell];
                    if nearer {
                        offset[cell] = d2;
                    }
                    nearer
                }
            };
            if keep {
                height[cell] = p[2];
                rgb[3 * cell..3 * cell + 3].copy_from_slice(&frame.rgb[3 * i..3 * i + 3]);
            }
        }
    }
    let sampled = height.iter().filter(|h| h.is_finite()).count();
    let mut filled = 0;
    for _ in 0..options.fill_passes {
        let fills = gap_fills(&height, n, options.fill_min_neighbours);
        if fills.is_empty() {
            break;
        }
        for (cell, from) in fills {
            height[cell] = height[from];
            let (a, b) = (3 * cell, 3 * from);
            rgb.copy_within(b..b + 3, a);
            filled += 1;
        }
    }
    let empty = height.iter().filter(|h| !h.is_finite()).count();
    for h in &mut height {
        *h = if h.is_finite() { h.max(0.0) } else { 0.0 };
    }
    Ok(Reprojection {
        heightmap: Heightmap {
            resolution: n,
            rgb,
            height,
            instance: vec![0; n * n],
        },
        points,
        points_in_workspace: inside,
        sampled_cells: sampled,
        filled_cells: filled,
        empty_cells: empty,
    })
}

/// Empty cells (non-finite height) with at least `min` finite 8-neighbours, each with the
/// neighbour holding the median of those heights.
fn gap_fills(height: &[f32], n: usize, min: usize) -> Vec<(usize, usize)> {
    let mut fills = Vec::new();
    let mut around = Vec::with_capacity(8);
    for row in 0..n {
        for col in 0..n {
            let cell = row * n + col;
            if height[cell].is_finite() {
                continue;
            }
            around.clear();
            for dr in -1i64..=1 {
                for dc in -1i64..=1 {
                    let (r, c) = (row as i64 + dr, col as i64 + dc);
                    if (dr, dc) == (0, 0) || r < 0 || c < 0 || r >= n as i64 || c >= n as i64 {
                        continue;
                    }
                    let j = r as usize * n + c as usize;
                    if height[j].is_finite() {
                        around.push(j);
                    }
                }
            }
            if around.len() >= min {
                around.sort_by(|&a, &b| height[a].total_cmp(&height[b]));
                fills.push((cell, around[around.len() / 2]));
            }
        }
    }
    fills
}

/// How a reprojected heightmap compares with the orthographic render of the same state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeightmapAgreement {
    /// Intersection over union of the occupied cells (height above the threshold).
    pub occupancy_iou: f64,
    /// Median absolute height difference over the cells occupied in either map, metres.
    pub median_height_error_m: f64,
    /// Cells occupied in either map.
    pub occupied_cells: usize,
    /// Cells occupied in the reprojection only.
    pub spurious_cells: usize,
    /// Cells occupied in the orthographic render only.
    pub missed_cells: usize,
}

/// Compares `reprojected` with the orthographic `truth` over the cells taller than
/// `occupied_above_m` in either.
pub fn compare_heightmaps(
    reprojected: &Heightmap,
    truth: &Heightmap,
    occupied_above_m: f32,
) -> HeightmapAgreement {
    let mut errors = Vec::new();
    let (mut both, mut either, mut spurious, mut missed) = (0usize, 0usize, 0usize, 0usize);
    for (&a, &b) in reprojected.height.iter().zip(&truth.height) {
        let (occ_a, occ_b) = (a > occupied_above_m, b > occupied_above_m);
        if occ_a || occ_b {
            either += 1;
            errors.push((a - b).abs());
        }
        match (occ_a, occ_b) {
            (true, true) => both += 1,
            (true, false) => spurious += 1,
            (false, true) => missed += 1,
            (false, false) => {}
        }
    }
    errors.sort_by(f32::total_cmp);
    let median = errors.get(errors.len() / 2).copied().unwrap_or(0.0);
    HeightmapAgreement {
        occupancy_iou: if either == 0 {
            1.0
        } else {
            both as f64 / either as f64
        },
        median_height_error_m: f64::from(median),
        occupied_cells: either,
        spurious_cells: spurious,
        missed_cells: missed,
    }
}

/// What the agent observes of `env` under `config.observation`: the orthographic heightmap,
/// or the camera frame reprojected onto its grid (instance ids all 0).
pub fn observe(env: &Env, config: &PerceptionConfig) -> Result<Heightmap, PerceptionError> {
    match config.observation {
        ObservationSource::Heightmap => Ok(env.observe()),
        ObservationSource::Camera => {
            let frame = env.observe_camera();
            reproject(
                &frame,
                &env.config().workspace,
                &ReprojectOptions::default(),
            )
            .map(|r| r.heightmap)
            .map_err(PerceptionError::Frame)
        }
    }
}

#[cfg(test)]
mod tests {
    use fa_ddqn_sim::{CameraConfig, Env, SceneGenerator, SimConfig};

    use super::*;

    fn clean_camera() -> SimConfig {
        SimConfig {
            camera: CameraConfig {
                depth_noise_m_at_1m: 0.0,
                missing_fraction: 0.0,
                edge_missing_fraction: 0.0,
                ..CameraConfig::default()
            },
            ..SimConfig::default()
        }
    }

    #[test]
    fn a_clean_frame_reprojects_onto_the_orthographic_render() {
        let config = clean_camera();
        for (generator, seed) in [(SceneGenerator::Phase1, 3), (SceneGenerator::Phase3, 11)] {
            let env = Env::generate(&config, generator, seed).unwrap();
            let out = reproject(
                &env.observe_camera(),
                &config.workspace,
                &ReprojectOptions::default(),
            )
            .unwrap();
            let agreement = compare_heightmaps(&out.heightmap, &env.observe(), 0.004);
            assert!(
                agreement.occupancy_iou > 0.96,
                "{generator:?}: {agreement:?}"
            );
            assert!(
                agreement.median_height_error_m < 0.002,
                "{generator:?}: {agreement:?}"
            );
            assert_eq!(out.points, 640 * 480, "the whole view is table or objects");
            assert!(out.sampled_cells > 224 * 224 * 9 / 10, "{out:?}");
        }
    }

    #[test]
    fn the_highest_point_grows_objects_by_their_edge_cells() {
        let config = clean_camera();
        let env = Env::generate(&config, SceneGenerator::Phase3, 11).unwrap();
        let frame = env.observe_camera();
        let truth = env.observe();
        let iou = |cell_point| {
            let options = ReprojectOptions {
                cell_point,
                ..ReprojectOptions::default()
            };
            let out = reproject(&frame, &config.workspace, &options).unwrap();
            compare_heightmaps(&out.heightmap, &truth, 0.004).occupancy_iou
        };
        let (nearest, highest) = (iou(CellPoint::Nearest), iou(CellPoint::Highest));
        assert!(
            nearest > 0.96 && nearest > highest,
            "{nearest} against {highest}"
        );
    }

    #[test]
    fn a_frame_that_does_not_match_its_intrinsics_is_refused_by_name() {
        let config = SimConfig::default();
        let env = Env::generate(&config, SceneGenerator::Phase1, 1).unwrap();
        let mut frame = env.observe_camera();
        frame.depth.pop();
        let err = reproject(&frame, &config.workspace, &ReprojectOptions::default()).unwrap_err();
        assert_eq!(err.field, "frame.depth");
        let mut frame = env.observe_camera();
        frame.pose.rotation[2][2] = 5.0;
        let err = reproject(&frame, &config.workspace, &ReprojectOptions::default()).unwrap_err();
        assert_eq!(err.field, "frame.pose");
    }

    #[test]
    fn gaps_are_filled_but_a_shadow_edge_does_not_grow_the_object() {
        let n = 6;
        let nan = f32::NEG_INFINITY;
        // An object (0.05) in columns 0–2; columns 3–5 unseen, one isolated gap at (1, 1).
        let mut height = vec![nan; n * n];
        for row in 0..n {
            for col in 0..3 {
                height[row * n + col] = 0.05;
            }
        }
        height[n + 1] = nan;
        let fills = gap_fills(&height, n, 5);
        assert_eq!(fills.len(), 1, "{fills:?}");
        assert_eq!(fills[0].0, n + 1);
    }
}
