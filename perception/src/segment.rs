//! Object segmentation Ψ_M: object masks from an RGB-D heightmap.
//!
//! The paper segments with the Unseen Object Clustering network (UCN) and its pretrained
//! weights, which cannot be fetched here. [`ClassicalSegmenter`] stands in: it uses only the
//! colour and height images, as UCN would, behind the [`Segmenter`] trait that a learned
//! segmenter can implement later. [`OracleSegmenter`] reads the simulator's instance image
//! (ground truth) for ablations and tests.

use fa_ddqn_sim::{Heightmap, WorkspaceConfig};

use crate::config::{PerceptionConfig, SegmenterKind};
use crate::error::PerceptionError;
use crate::mask::ObjectMask;

/// Ψ_M: turns one observation into object masks.
pub trait Segmenter: Send + Sync {
    /// The objects in `obs`, disjoint masks in a deterministic order. An empty table gives
    /// `Ok(vec![])`; an observation of the wrong size is an error.
    fn segment(&self, obs: &Heightmap) -> Result<Vec<ObjectMask>, PerceptionError>;
}

/// The segmenter `config.segmenter` names, for observations of workspace `ws`.
pub fn segmenter(config: &PerceptionConfig, ws: &WorkspaceConfig) -> Box<dyn Segmenter> {
    match config.segmenter {
        SegmenterKind::Classical => Box::new(ClassicalSegmenter::new(config, ws)),
        SegmenterKind::Oracle => Box::new(OracleSegmenter),
    }
}

/// Checks that `obs` is an `expected × expected` observation (when `expected` is given)
/// whose colour and height buffers — and, with `instance`, its instance buffer — match its
/// side.
fn check_observation(
    obs: &Heightmap,
    expected: Option<usize>,
    instance: bool,
) -> Result<(), PerceptionError> {
    if let Some(expected) = expected
        && obs.resolution != expected
    {
        return Err(PerceptionError::ImageSize {
            got: obs.resolution,
            expected,
        });
    }
    let n2 = obs.resolution * obs.resolution;
    for (buffer, got, expected, checked) in [
        ("rgb", obs.rgb.len(), 3 * n2, true),
        ("height", obs.height.len(), n2, true),
        ("instance", obs.instance.len(), n2, instance),
    ] {
        if checked && got != expected {
            return Err(PerceptionError::BufferLength {
                buffer,
                got,
                expected,
                resolution: obs.resolution,
            });
        }
    }
    Ok(())
}

/// The simulator's instance image as masks, in id order: ground truth. For ablations
/// (`segmenter = "oracle"`), tests and [`segmentation_report`](crate::segmentation_report)
/// only — learning must not depend on it.
#[derive(Debug, Clone, Copy, Default)]
pub struct OracleSegmenter;

impl Segmenter for OracleSegmenter {
    fn segment(&self, obs: &Heightmap) -> Result<Vec<ObjectMask>, PerceptionError> {
        check_observation(obs, None, true)?;
        let ids = usize::from(obs.instance.iter().copied().max().unwrap_or(0));
        let mut pixels: Vec<Vec<u32>> = vec![Vec::new(); ids];
        for (i, &id) in obs.instance.iter().enumerate() {
            if id > 0 {
                pixels[usize::from(id) - 1].push(i as u32);
            }
        }
        Ok(pixels
            .into_iter()
            .filter_map(|p| ObjectMask::from_pixels(p, obs.resolution))
            .collect())
    }
}

/// A classical RGB-D segmenter standing in for UCN.
///
/// 1. **Foreground**: pixels higher than `min_object_height_m` above the table.
/// 2. **Region growing** over 4-connected foreground pixels: two neighbours join the same
///    segment only if their heights differ by less than `split_height_step_m` and their
///    colours by less than `split_color_distance` (Euclidean RGB). Touching objects are
///    thereby split where either the height or the colour jumps; one object's top face is
///    smooth in both. (4-connectivity keeps two objects that touch only at a corner apart.)
/// 3. **Fragments**: segments smaller than `min_object_area_px` (shading slivers on tilted
///    faces, depth-noise specks) are merged, smallest first, into the neighbouring segment
///    they share the longest border with; those that touch none are dropped.
///
/// Masks come out ordered by their first pixel in row-major order. Two identical objects
/// pressed flush together at the same height are one segment: nothing in a top-down RGB-D
/// image separates them (UCN would have the same difficulty without a seam).
#[derive(Debug, Clone)]
pub struct ClassicalSegmenter {
    resolution: usize,
    min_height: f32,
    min_area: usize,
    height_step: f32,
    color_distance_sq: f32,
}

/// Segment label of a background pixel.
const NONE: u32 = u32::MAX;

impl ClassicalSegmenter {
    /// A segmenter with `config`'s thresholds for `ws`'s heightmap (validate `config` with
    /// [`PerceptionConfig::validate`] first).
    pub fn new(config: &PerceptionConfig, ws: &WorkspaceConfig) -> Self {
        Self {
            resolution: ws.resolution_px,
            min_height: config.min_object_height_m,
            min_area: config.min_object_area_px,
            height_step: config.split_height_step_m,
            color_distance_sq: config.split_color_distance * config.split_color_distance,
        }
    }

    /// Whether neighbouring pixels `a` and `b` (both foreground) belong to one object.
    fn joins(&self, obs: &Heightmap, a: usize, b: usize) -> bool {
        if (obs.height[a] - obs.height[b]).abs() >= self.height_step {
            return false;
        }
        let (ca, cb) = (&obs.rgb[3 * a..3 * a + 3], &obs.rgb[3 * b..3 * b + 3]);
        let distance_sq: f32 = ca
            .iter()
            .zip(cb)
            .map(|(&x, &y)| {
                let d = f32::from(x) - f32::from(y);
                d * d
            })
            .sum();
        distance_sq < self.color_distance_sq
    }

    /// Labels every foreground pixel with a segment id (`NONE` elsewhere); returns the
    /// labels and the number of segments.
    fn grow_regions(&self, obs: &Heightmap) -> (Vec<u32>, usize) {
        let n = self.resolution;
        let mut labels = vec![NONE; n * n];
        let foreground = |i: usize| obs.height[i].is_finite() && obs.height[i] > self.min_height;
        let mut stack = Vec::new();
        let mut count = 0;
        for seed in 0..n * n {
            if labels[seed] != NONE || !foreground(seed) {
                continue;
            }
            let label = count as u32;
            count += 1;
            labels[seed] = label;
            stack.push(seed);
            while let Some(i) = stack.pop() {
                for j in neighbours4(i, n) {
                    if labels[j] == NONE && foreground(j) && self.joins(obs, i, j) {
                        labels[j] = label;
                        stack.push(j);
                    }
                }
            }
        }
        (labels, count)
    }

    /// Merges segments smaller than the minimum area into the neighbour sharing the most
    /// border; drops isolated ones. Returns the final label of every segment (`NONE` for
    /// dropped ones).
    fn absorb_fragments(&self, labels: &[u32], count: usize) -> Vec<u32> {
        let n = self.resolution;
        let mut area = vec![0usize; count];
        for &l in labels.iter().filter(|&&l| l != NONE) {
            area[l as usize] += 1;
        }
        let mut parent: Vec<u32> = (0..count as u32).collect();
        let small: Vec<usize> = (0..count).filter(|&s| area[s] < self.min_area).collect();
        if small.is_empty() {
            return parent;
        }
        // Border lengths between each small segment and its neighbours (right and down
        // neighbour pairs cover every 4-adjacency once).
        let mut borders: Vec<Vec<(u32, usize)>> = vec![Vec::new(); count];
        let add = |borders: &mut Vec<Vec<(u32, usize)>>, from: u32, to: u32| {
            let list = &mut borders[from as usize];
            match list.iter_mut().find(|(other, _)| *other == to) {
                Some((_, length)) => *length += 1,
                None => list.push((to, 1)),
            }
        };
        for i in 0..n * n {
            let a = labels[i];
            if a == NONE {
                continue;
            }
            let (row, col) = (i / n, i % n);
            let right = (col + 1 < n).then_some(i + 1);
            let down = (row + 1 < n).then_some(i + n);
            for j in right.into_iter().chain(down) {
                let b = labels[j];
                if b == NONE || b == a {
                    continue;
                }
                if area[a as usize] < self.min_area {
                    add(&mut borders, a, b);
                }
                if area[b as usize] < self.min_area {
                    add(&mut borders, b, a);
                }
            }
        }
        let find = |parent: &[u32], mut s: u32| {
            while s != NONE && parent[s as usize] != s {
                s = parent[s as usize];
            }
            s
        };
        let mut order = small;
        order.sort_by_key(|&s| (area[s], s));
        for s in order {
            let root = find(&parent, s as u32);
            if root == NONE || area[root as usize] >= self.min_area {
                // Already absorbed into a big segment by an earlier merge.
                continue;
            }
            // Merge into the neighbour (by its current root) with the longest border.
            let mut best: Option<(u32, usize)> = None;
            for &(other, length) in &borders[s] {
                let other_root = find(&parent, other);
                if other_root == NONE || other_root == root {
                    continue;
                }
                if best.is_none_or(|(b, l)| length > l || (length == l && other_root < b)) {
                    best = Some((other_root, length));
                }
            }
            match best {
                Some((into, _)) => {
                    parent[root as usize] = into;
                    area[into as usize] += area[root as usize];
                }
                None => parent[root as usize] = NONE,
            }
        }
        (0..count as u32).map(|s| find(&parent, s)).collect()
    }
}

impl Segmenter for ClassicalSegmenter {
    fn segment(&self, obs: &Heightmap) -> Result<Vec<ObjectMask>, PerceptionError> {
        // The instance image is ground truth: a camera image has none, and none is read.
        check_observation(obs, Some(self.resolution), false)?;
        let (labels, count) = self.grow_regions(obs);
        let root = self.absorb_fragments(&labels, count);
        // Final segments numbered by first pixel in row-major order.
        let mut index = vec![NONE; count];
        let mut pixels: Vec<Vec<u32>> = Vec::new();
        for (i, &l) in labels.iter().enumerate() {
            if l == NONE {
                continue;
            }
            let r = root[l as usize];
            if r == NONE {
                continue;
            }
            let slot = &mut index[r as usize];
            if *slot == NONE {
                *slot = pixels.len() as u32;
                pixels.push(Vec::new());
            }
            pixels[*slot as usize].push(i as u32);
        }
        Ok(pixels
            .into_iter()
            .filter(|p| p.len() >= self.min_area)
            .filter_map(|p| ObjectMask::from_pixels(p, self.resolution))
            .collect())
    }
}

/// The 4-neighbours of flat pixel `i` on an `n × n` grid.
fn neighbours4(i: usize, n: usize) -> impl Iterator<Item = usize> {
    let (row, col) = (i / n, i % n);
    [
        (row > 0).then(|| i - n),
        (row + 1 < n).then(|| i + n),
        (col > 0).then(|| i - 1),
        (col + 1 < n).then(|| i + 1),
    ]
    .into_iter()
    .flatten()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const N: usize = 32;

    fn blank() -> Heightmap {
        Heightmap {
            resolution: N,
            rgb: vec![150; 3 * N * N],
            height: vec![0.0; N * N],
            instance: vec![0; N * N],
        }
    }

    fn paint(
        obs: &mut Heightmap,
        rows: std::ops::Range<usize>,
        cols: std::ops::Range<usize>,
        h: f32,
        rgb: [u8; 3],
        id: u16,
    ) {
        for r in rows {
            for c in cols.clone() {
                let i = r * N + c;
                obs.height[i] = h;
                obs.rgb[3 * i..3 * i + 3].copy_from_slice(&rgb);
                obs.instance[i] = id;
            }
        }
    }

    fn small_workspace() -> WorkspaceConfig {
        WorkspaceConfig {
            size_m: 0.064,
            resolution_px: N,
        }
    }

    fn config() -> PerceptionConfig {
        PerceptionConfig {
            min_object_area_px: 20,
            ..PerceptionConfig::default()
        }
    }

    #[test]
    fn touching_objects_split_at_height_and_colour_jumps() {
        let mut obs = blank();
        // A flat dark parcel touching a tall white box, and a red cube touching the parcel
        // at the same colour distance but a different height.
        paint(&mut obs, 4..20, 4..16, 0.015, [35, 35, 40], 1);
        paint(&mut obs, 4..20, 16..28, 0.06, [225, 225, 220], 2);
        paint(&mut obs, 20..28, 4..12, 0.015, [220, 50, 40], 3);
        let masks = ClassicalSegmenter::new(&config(), &small_workspace())
            .segment(&obs)
            .unwrap();
        let truth = OracleSegmenter.segment(&obs).unwrap();
        assert_eq!(masks.len(), 3);
        for t in &truth {
            assert!(masks.iter().any(|m| m.iou(t) == 1.0), "{t:?} not found");
        }
    }

    #[test]
    fn slivers_merge_into_their_neighbour_and_specks_are_dropped() {
        let mut obs = blank();
        paint(&mut obs, 4..20, 4..20, 0.06, [225, 225, 220], 1);
        // A shaded side face: a 1 px strip along the box, darker.
        paint(&mut obs, 4..20, 20..21, 0.05, [130, 130, 128], 1);
        // A noise speck on the table.
        paint(&mut obs, 28..29, 28..30, 0.01, [150, 150, 150], 0);
        let masks = ClassicalSegmenter::new(&config(), &small_workspace())
            .segment(&obs)
            .unwrap();
        assert_eq!(masks.len(), 1);
        assert_eq!(masks[0].area(), 16 * 17);
    }

    #[test]
    fn empty_table_gives_no_masks() {
        let masks = ClassicalSegmenter::new(&config(), &small_workspace())
            .segment(&blank())
            .unwrap();
        assert!(masks.is_empty());
        assert!(OracleSegmenter.segment(&blank()).unwrap().is_empty());
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let ws = WorkspaceConfig::default();
        let err = ClassicalSegmenter::new(&config(), &ws)
            .segment(&blank())
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "image is 32×32 but the perception config expects 224×224 \
             (sim.workspace.resolution_px)"
        );
        let mut obs = blank();
        obs.height.pop();
        let err = OracleSegmenter.segment(&obs).unwrap_err();
        assert!(
            err.to_string().contains("`height` has 1023 values"),
            "{err}"
        );
    }

    #[test]
    fn the_classical_segmenter_needs_no_instance_image() {
        let mut obs = blank();
        paint(&mut obs, 4..20, 4..20, 0.06, [225, 225, 220], 1);
        obs.instance.clear();
        let masks = ClassicalSegmenter::new(&config(), &small_workspace())
            .segment(&obs)
            .unwrap();
        assert_eq!(masks.len(), 1);
        assert!(OracleSegmenter.segment(&obs).is_err());
    }
}
