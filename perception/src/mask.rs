//! One segmented object: its pixels, bounding box and centre.

use fa_ddqn_sim::WorkspaceConfig;

/// One segmented object on a `resolution × resolution` heightmap.
///
/// The mask does not store the image side; functions that need rows and columns take it
/// from the observation, the [`WorkspaceConfig`] or an explicit `resolution`.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectMask {
    /// Flat row-major pixel indices (`row · resolution + col`), sorted ascending, no
    /// duplicates.
    pub pixels: Vec<u32>,
    /// Bounding box `[row_min, col_min, row_max, col_max]`, inclusive.
    pub bbox: [usize; 4],
    /// Mean `(row, col)` of the pixels.
    pub centre: [f32; 2],
}

impl ObjectMask {
    /// The mask of `pixels` (any order, duplicates allowed) on an image of side `resolution`.
    /// Returns `None` when `pixels` is empty.
    pub fn from_pixels(mut pixels: Vec<u32>, resolution: usize) -> Option<Self> {
        if pixels.is_empty() || resolution == 0 {
            return None;
        }
        pixels.sort_unstable();
        pixels.dedup();
        let mut bbox = [usize::MAX, usize::MAX, 0, 0];
        let (mut sum_row, mut sum_col) = (0.0_f64, 0.0_f64);
        for &p in &pixels {
            let (row, col) = (p as usize / resolution, p as usize % resolution);
            bbox[0] = bbox[0].min(row);
            bbox[1] = bbox[1].min(col);
            bbox[2] = bbox[2].max(row);
            bbox[3] = bbox[3].max(col);
            sum_row += row as f64;
            sum_col += col as f64;
        }
        let count = pixels.len() as f64;
        let centre = [(sum_row / count) as f32, (sum_col / count) as f32];
        Some(Self {
            pixels,
            bbox,
            centre,
        })
    }

    /// Number of pixels.
    pub fn area(&self) -> usize {
        self.pixels.len()
    }

    /// World coordinates `(x, y)` of the centre in metres (the pixel-centre convention of
    /// [`WorkspaceConfig::pixel_to_world`], at sub-pixel precision).
    pub fn centre_world(&self, ws: &WorkspaceConfig) -> (f32, f32) {
        let px = ws.pixel_size();
        let h = ws.half_size();
        (
            -h + (self.centre[1] + 0.5) * px,
            h - (self.centre[0] + 0.5) * px,
        )
    }

    /// Distance in metres between this mask's centre and `other`'s.
    pub fn centre_distance_m(&self, other: &ObjectMask, ws: &WorkspaceConfig) -> f32 {
        let dr = self.centre[0] - other.centre[0];
        let dc = self.centre[1] - other.centre[1];
        dr.hypot(dc) * ws.pixel_size()
    }

    /// Number of pixels in both masks.
    pub fn intersection(&self, other: &ObjectMask) -> usize {
        let (a, b) = (&self.pixels, &other.pixels);
        let (mut i, mut j, mut count) = (0, 0, 0);
        while i < a.len() && j < b.len() {
            match a[i].cmp(&b[j]) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    count += 1;
                    i += 1;
                    j += 1;
                }
            }
        }
        count
    }

    /// Intersection over union of the two pixel sets; 0 when both are empty.
    pub fn iou(&self, other: &ObjectMask) -> f32 {
        let disjoint_boxes = self.bbox[0] > other.bbox[2]
            || other.bbox[0] > self.bbox[2]
            || self.bbox[1] > other.bbox[3]
            || other.bbox[1] > self.bbox[3];
        if disjoint_boxes {
            return 0.0;
        }
        let intersection = self.intersection(other);
        let union = self.area() + other.area() - intersection;
        if union == 0 {
            0.0
        } else {
            intersection as f32 / union as f32
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A filled rectangle of rows `r0..=r1` and columns `c0..=c1`.
    fn rect(r0: usize, c0: usize, r1: usize, c1: usize, n: usize) -> ObjectMask {
        let pixels = (r0..=r1)
            .flat_map(|r| (c0..=c1).map(move |c| (r * n + c) as u32))
            .collect();
        ObjectMask::from_pixels(pixels, n).unwrap()
    }

    #[test]
    fn bbox_centre_and_area_follow_the_pixels() {
        let m = rect(2, 3, 4, 7, 10);
        assert_eq!(m.area(), 15);
        assert_eq!(m.bbox, [2, 3, 4, 7]);
        assert_eq!(m.centre, [3.0, 5.0]);
        assert!(m.pixels.windows(2).all(|w| w[0] < w[1]));
        assert!(ObjectMask::from_pixels(vec![], 10).is_none());
    }

    #[test]
    fn pixels_are_sorted_and_deduplicated() {
        let m = ObjectMask::from_pixels(vec![12, 3, 12, 7], 10).unwrap();
        assert_eq!(m.pixels, vec![3, 7, 12]);
        assert_eq!(m.bbox, [0, 2, 1, 7]);
    }

    #[test]
    fn iou_of_identical_overlapping_and_disjoint_masks() {
        let a = rect(0, 0, 3, 3, 10);
        assert_eq!(a.iou(&a), 1.0);
        // Shifted by two columns: 8 shared of 24 in the union.
        let b = rect(0, 2, 3, 5, 10);
        assert!((a.iou(&b) - 8.0 / 24.0).abs() < 1e-6);
        assert_eq!(a.iou(&b), b.iou(&a));
        let c = rect(6, 6, 8, 8, 10);
        assert_eq!(a.iou(&c), 0.0);
    }

    #[test]
    fn centre_world_uses_the_pixel_centre_convention() {
        let ws = WorkspaceConfig::default();
        let m = ObjectMask::from_pixels(vec![(10 * 224 + 20) as u32], 224).unwrap();
        let (x, y) = m.centre_world(&ws);
        let (ex, ey) = ws.pixel_to_world(10, 20);
        assert!((x - ex).abs() < 1e-6 && (y - ey).abs() < 1e-6);
        // The centre of a 2 × 2 block lies on the shared corner.
        let block = rect(10, 20, 11, 21, 224);
        let (bx, by) = block.centre_world(&ws);
        assert!((bx - (ex + 0.001)).abs() < 1e-6 && (by - (ey - 0.001)).abs() < 1e-6);
        assert!((m.centre_distance_m(&block, &ws) - 0.001 * 2f32.sqrt()).abs() < 1e-6);
    }
}
