//! Geometry of a Shovel-and-Grasp push on the pixel grid: which object it acts on, and which
//! objects lie in the way of the pushed one.
//!
//! An action `a = (x, y, φ)` moves the finger's centre from `s = p − d·u(φ)` to `p = (x, y)`
//! with `u(φ) = (−sin φ, cos φ)` ([`fa_ddqn_sim::push_direction`]) and `d` the push distance.
//! A point `q` has push coordinates `along = (q − s)·u` and `across = (q − s)·v` with
//! `v = (u_y, −u_x)`. The finger is `finger_thickness` along `u` and `finger_width` across
//! it, so during the push it covers the **finger sweep**
//! `−t/2 ≤ along ≤ d + t/2, |across| ≤ w/2` — the rectangle of width `w` along the segment,
//! lengthened by the finger's own half thickness at both ends.
//!
//! Masks are sets of pixel squares: a pixel counts as inside a region when its centre lies
//! within the region grown by half a pixel, since the object's outline extends up to half a
//! pixel beyond its outermost pixel centres.

use fa_ddqn_sim::{Action, WorkspaceConfig, push_direction};

use crate::mask::ObjectMask;

/// The finger and push parameters of the Shovel-and-Grasp primitive (`[sim.grasp]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Finger {
    /// Push distance `d` in metres.
    pub push_distance_m: f32,
    /// Finger extent across the push.
    pub width_m: f32,
    /// Finger extent along the push.
    pub thickness_m: f32,
}

/// Where a push meets an object first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Contact {
    /// Index of the object acted on.
    pub object: usize,
    /// Finger travel (metres from the start) at which its leading face reaches the object.
    pub travel_m: f32,
}

/// One action's frame on the heightmap, with the finger sweep grown by half a pixel.
struct PushFrame<'a> {
    ws: &'a WorkspaceConfig,
    start: (f32, f32),
    u: (f32, f32),
    /// The sweep spans `lo ≤ along ≤ hi`, `|across| ≤ half_width`.
    lo: f32,
    hi: f32,
    half_width: f32,
    /// Distance from the finger's centre to its leading face, plus the half-pixel margin:
    /// pixels of the sweep with `along ≤ lead` lie under the finger where it descends, and a
    /// pixel at `along` is reached after `along − lead` of travel.
    lead: f32,
}

impl<'a> PushFrame<'a> {
    fn new(ws: &'a WorkspaceConfig, action: &Action, finger: &Finger) -> Self {
        let u = push_direction(action.phi);
        let start = (
            action.x - finger.push_distance_m * u.0,
            action.y - finger.push_distance_m * u.1,
        );
        let margin = 0.5 * ws.pixel_size();
        let half_thickness = 0.5 * finger.thickness_m;
        Self {
            ws,
            start,
            u,
            lo: -half_thickness - margin,
            hi: finger.push_distance_m + half_thickness + margin,
            half_width: 0.5 * finger.width_m + margin,
            lead: half_thickness + margin,
        }
    }

    /// `(along, across)` of the centre of flat pixel `pixel`.
    fn coordinates(&self, pixel: u32) -> (f32, f32) {
        let n = self.ws.resolution_px;
        let (x, y) = self
            .ws
            .pixel_to_world(pixel as usize / n, pixel as usize % n);
        let (dx, dy) = (x - self.start.0, y - self.start.1);
        (dx * self.u.0 + dy * self.u.1, dx * self.u.1 - dy * self.u.0)
    }

    /// Whether push coordinates `(along, across)` lie in the finger sweep.
    fn in_sweep(&self, along: f32, across: f32) -> bool {
        (self.lo..=self.hi).contains(&along) && across.abs() <= self.half_width
    }
}

/// The object `action` acts on among `objects` (`o^π`): the one whose mask the finger sweep
/// meets first, i.e. with the smallest `along` of any pixel inside the sweep, and the travel
/// at which the finger's leading face reaches it. Ties go to the lower index.
///
/// `None` when the sweep touches no mask, and also when a mask lies under the finger where it
/// descends (`|along| ≤ t/2`): the robot refuses such an action and nothing is pushed.
pub(crate) fn first_contact(
    objects: &[ObjectMask],
    ws: &WorkspaceConfig,
    action: &Action,
    finger: &Finger,
) -> Option<Contact> {
    let frame = PushFrame::new(ws, action, finger);
    let mut best: Option<(usize, f32)> = None;
    for (index, mask) in objects.iter().enumerate() {
        for &pixel in &mask.pixels {
            let (along, across) = frame.coordinates(pixel);
            if !frame.in_sweep(along, across) {
                continue;
            }
            if along <= frame.lead {
                // Under the finger where it would descend: the action is refused.
                return None;
            }
            if best.is_none_or(|(_, a)| along < a) {
                best = Some((index, along));
            }
        }
    }
    best.map(|(object, along)| Contact {
        object,
        travel_m: (along - frame.lead).max(0.0),
    })
}

/// For every object, whether it was in the way of the push that met `contact`: its mask
/// comes within one pixel of the region the acted-on mask sweeps when translated along
/// `u(φ)` by the push left after contact (`0 … d − travel`), or of the finger sweep. The
/// acted-on object itself is `false`.
pub(crate) fn in_the_way(
    objects: &[ObjectMask],
    ws: &WorkspaceConfig,
    action: &Action,
    finger: &Finger,
    contact: Contact,
) -> Vec<bool> {
    let n = ws.resolution_px;
    let px = ws.pixel_size();
    let mut swept = vec![false; n * n];
    let frame = PushFrame::new(ws, action, finger);

    let remaining_px = (finger.push_distance_m - contact.travel_m).max(0.0) / px;
    let (ux, uy) = frame.u;
    // Image rows grow towards −y.
    let shift = (-remaining_px * uy, remaining_px * ux);
    mark_translations(&mut swept, &objects[contact.object], n, shift, true);

    mark_finger_sweep(&mut swept, &frame);

    objects
        .iter()
        .enumerate()
        .map(|(index, mask)| {
            index != contact.object
                && mask.pixels.iter().any(|&p| {
                    let p = p as usize;
                    let (row, col) = (p / n, p % n);
                    swept[p]
                        || (row > 0 && swept[p - n])
                        || (row + 1 < n && swept[p + n])
                        || (col > 0 && swept[p - 1])
                        || (col + 1 < n && swept[p + 1])
                })
        })
        .collect()
}

/// Marks in `swept` the pixels of the finger sweep (grown by half a pixel), testing the
/// pixels of its bounding box.
fn mark_finger_sweep(swept: &mut [bool], frame: &PushFrame<'_>) {
    let ws = frame.ws;
    let n = ws.resolution_px;
    let px = ws.pixel_size();
    let (ux, uy) = frame.u;
    let (vx, vy) = (uy, -ux);
    let (mut min_x, mut max_x, mut min_y, mut max_y) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for along in [frame.lo, frame.hi] {
        for across in [-frame.half_width, frame.half_width] {
            let x = frame.start.0 + along * ux + across * vx;
            let y = frame.start.1 + along * uy + across * vy;
            (min_x, max_x) = (min_x.min(x), max_x.max(x));
            (min_y, max_y) = (min_y.min(y), max_y.max(y));
        }
    }
    let h = ws.half_size();
    let to_index = |v: f32| ((v / px).floor().max(0.0) as usize).min(n - 1);
    let (c0, c1) = (to_index(min_x + h), to_index(max_x + h));
    let (r0, r1) = (to_index(h - max_y), to_index(h - min_y));
    for row in r0..=r1 {
        for col in c0..=c1 {
            let (along, across) = frame.coordinates((row * n + col) as u32);
            if frame.in_sweep(along, across) {
                swept[row * n + col] = true;
            }
        }
    }
}

/// Marks in `swept` (an `n × n` bitmap) every pixel that `mask` covers when translated by
/// `t · shift` for `t ∈ [0, 1]` (`shift = (rows, cols)`, in pixels), in half-pixel steps so
/// that consecutive copies leave no gaps.
///
/// All pixels move by the same rounded offset at each step, and consecutive offsets differ
/// by at most one pixel per axis. With `boundary_only`, only the mask itself and the paths of
/// its boundary pixels (those with an 8-neighbour outside the mask) are marked, which gives
/// exactly the same union for a fraction of the work: walking a reached pixel back through
/// the offsets leads from inside the mask to outside it in 8-neighbour steps, so the last
/// pixel inside on that walk is a boundary pixel whose path reaches it.
fn mark_translations(
    swept: &mut [bool],
    mask: &ObjectMask,
    n: usize,
    shift: (f32, f32),
    boundary_only: bool,
) {
    let in_mask =
        |row: usize, col: usize| mask.pixels.binary_search(&((row * n + col) as u32)).is_ok();
    // Pixels with an 8-neighbour outside the mask (or on the image border).
    let on_boundary = |p: u32| {
        let (row, col) = (p as usize / n, p as usize % n);
        if row == 0 || col == 0 || row + 1 == n || col + 1 == n {
            return true;
        }
        (row - 1..=row + 1).any(|r| (col - 1..=col + 1).any(|c| !in_mask(r, c)))
    };
    let moving: Vec<u32> = if boundary_only {
        mask.pixels
            .iter()
            .copied()
            .filter(|&p| on_boundary(p))
            .collect()
    } else {
        mask.pixels.clone()
    };
    for &p in &mask.pixels {
        swept[p as usize] = true;
    }
    let steps = (2.0 * shift.0.hypot(shift.1)).ceil() as usize;
    let n = n as isize;
    for k in 1..=steps {
        let t = k as f32 / steps as f32;
        let (drow, dcol) = (
            (t * shift.0).round() as isize,
            (t * shift.1).round() as isize,
        );
        for &p in &moving {
            let (row, col) = (p as isize / n + drow, p as isize % n + dcol);
            if (0..n).contains(&row) && (0..n).contains(&col) {
                swept[(row * n + col) as usize] = true;
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const FINGER: Finger = Finger {
        push_distance_m: 0.07,
        width_m: 0.02,
        thickness_m: 0.01,
    };

    /// A filled rectangle of pixels, rows `r0..=r1`, columns `c0..=c1`, on 224².
    fn rect(r0: usize, c0: usize, r1: usize, c1: usize) -> ObjectMask {
        let pixels = (r0..=r1)
            .flat_map(|r| (c0..=c1).map(move |c| (r * 224 + c) as u32))
            .collect();
        ObjectMask::from_pixels(pixels, 224).unwrap()
    }

    /// Push towards +y (φ = 0, up the image) ending at pixel `(row, col)`.
    fn push_up_to(ws: &WorkspaceConfig, row: usize, col: usize) -> Action {
        Action::from_pixel(ws, row, col, 0.0).unwrap()
    }

    #[test]
    fn the_first_mask_along_the_push_is_acted_on() {
        let ws = WorkspaceConfig::default();
        // Push up column 112 from row 147 (35 px = 7 cm below row 112).
        let near = rect(125, 105, 135, 120); // met first
        let far = rect(100, 105, 110, 120);
        let aside = rect(120, 140, 140, 150); // off the finger's path
        let action = push_up_to(&ws, 112, 112);
        let objects = [far.clone(), near, aside];
        let contact = first_contact(&objects, &ws, &action, &FINGER).unwrap();
        assert_eq!(contact.object, 1);
        // Start centre at row 147 + 0.5 → y; leading face 2.5 px ahead; row 135's lower edge
        // lies 147.5 − 136 = 11.5 px from the start centre: travel 11.5 − 2.5 = 9 px.
        assert!(
            (contact.travel_m - 0.018).abs() < 1e-4,
            "{}",
            contact.travel_m
        );
        let in_way = in_the_way(&objects, &ws, &action, &FINGER, contact);
        assert_eq!(in_way, vec![true, false, false]);
        assert_eq!(
            first_contact(
                std::slice::from_ref(&far),
                &ws,
                &push_up_to(&ws, 200, 112),
                &FINGER
            ),
            None
        );
    }

    #[test]
    fn a_mask_under_the_descending_finger_means_a_refused_action() {
        let ws = WorkspaceConfig::default();
        let under_start = rect(140, 100, 150, 125);
        let action = push_up_to(&ws, 112, 112);
        assert_eq!(first_contact(&[under_start], &ws, &action, &FINGER), None);
    }

    #[test]
    fn objects_beyond_the_remaining_push_are_not_in_the_way() {
        let ws = WorkspaceConfig::default();
        let action = push_up_to(&ws, 112, 112);
        // The pushed block is met after 9 px of travel and can go 35 − 9 = 26 px further:
        // its top row 125 sweeps up to row 99.
        let pushed = rect(125, 100, 135, 124);
        let within = rect(90, 95, 99, 130);
        // Beyond the swept block and beyond the finger's reach (row 147 − 38 px = 109).
        let beyond = rect(30, 95, 40, 130);
        let contact = first_contact(std::slice::from_ref(&pushed), &ws, &action, &FINGER).unwrap();
        let objects = [pushed, within, beyond];
        assert_eq!(
            in_the_way(&objects, &ws, &action, &FINGER, contact),
            vec![false, true, false]
        );
    }

    #[test]
    fn diagonal_pushes_sweep_diagonally() {
        let ws = WorkspaceConfig::default();
        // φ = 90°: push towards −x (left in the image) ending at pixel (112, 100).
        let action = Action::from_pixel(&ws, 112, 100, 90.0).unwrap();
        let pushed = rect(105, 110, 119, 125);
        let left = rect(105, 80, 119, 95);
        let right = rect(105, 150, 119, 160);
        let objects = [right, pushed, left];
        let contact = first_contact(&objects, &ws, &action, &FINGER).unwrap();
        assert_eq!(contact.object, 1);
        assert_eq!(
            in_the_way(&objects, &ws, &action, &FINGER, contact),
            vec![false, false, true]
        );
    }

    #[test]
    fn sweeping_the_boundary_covers_what_sweeping_every_pixel_covers() {
        let n = 224;
        // A disk of radius 20 px and a rotated-looking staircase blob.
        let disk: Vec<u32> = (0..n * n)
            .filter(|&p| {
                let (r, c) = ((p / n) as f32 - 100.0, (p % n) as f32 - 110.0);
                r.hypot(c) <= 20.0
            })
            .map(|p| p as u32)
            .collect();
        let stairs: Vec<u32> = (0..n * n)
            .filter(|&p| {
                let (r, c) = (p / n, p % n);
                (90..130).contains(&r) && (r / 3 + 60..r / 3 + 95).contains(&c)
            })
            .map(|p| p as u32)
            .collect();
        for pixels in [disk, stairs] {
            let mask = ObjectMask::from_pixels(pixels, n).unwrap();
            for phi_deg in [0.0f32, 5.0, 30.0, 45.0, 62.5, 90.0, 135.0, 200.0, 300.0] {
                let (ux, uy) = push_direction(phi_deg.to_radians());
                let shift = (-27.3 * uy, 27.3 * ux);
                let mut fast = vec![false; n * n];
                let mut full = vec![false; n * n];
                mark_translations(&mut fast, &mask, n, shift, true);
                mark_translations(&mut full, &mask, n, shift, false);
                let missing = full.iter().zip(&fast).filter(|&(&f, &b)| f && !b).count();
                let extra = full.iter().zip(&fast).filter(|&(&f, &b)| b && !f).count();
                assert_eq!((missing, extra), (0, 0), "φ = {phi_deg}°");
            }
        }
    }
}
