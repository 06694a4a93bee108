//! The fixture likelihood module Λ_F (Section IV-D, Algorithm 1).
//!
//! Every object starts an episode at `l = 0.5`. After each action the masks of the new
//! observation are matched to the previous ones ([`match_objects`]) and, for every matched
//! object `o` with centre motion `m = ‖o_{t+1} − o_t‖₂`:
//!
//! ```text
//! if o is o^π (acted on):             if m < δ: l ← min(l⁻ + 0.25, 1)
//! else if was_in_way(o, o^π) and m < δ:         l ← min(l⁻ + 0.25, 1)
//! if m ≥ δ:                                     l ← 0
//! (otherwise l = l⁻)
//! ```
//!
//! New objects (appeared, unmatched) start at 0.5; objects that disappeared (lifted, pushed
//! off the table, or moved farther than the gate) are dropped.
//!
//! The push geometry, on the previous step's masks: an action `a = (x, y, φ)` moves the
//! finger's centre from `s = p − d·u(φ)` to `p = (x, y)`, `u(φ) = (−sin φ, cos φ)`. In push
//! coordinates `along = (q − s)·u`, `across = (q − s)·v` with `v = (u_y, −u_x)`, a finger of
//! thickness `t` (along `u`) and width `w` covers the **finger sweep**
//! `−t/2 ≤ along ≤ d + t/2, |across| ≤ w/2`: the rectangle of width `w` along the segment,
//! lengthened by the finger's half thickness at both ends. A mask pixel is inside a region
//! when its centre lies within the region grown by half a pixel (an object's outline reaches
//! up to half a pixel beyond its outermost pixel centres).
//!
//! - `o^π` is the object whose mask the finger sweep meets first: the smallest `along` of
//!   any of its pixels in the sweep (ties to the lower index; see
//!   [`FixtureTracker::acted_on`]). The finger reaches it after `c = along − t/2` of travel.
//! - `was_in_way(o, o^π)`: `o`'s mask comes within a pixel of the region `o^π`'s mask sweeps
//!   when translated along `u(φ)` by the push left after the finger meets it (`0 … d − c`,
//!   `c` the finger travel at contact), or of the finger sweep itself. The region is
//!   rasterised exactly by sweeping the mask's boundary pixels in half-pixel steps.
//! - A refused action — a mask under the finger where it descends (`along ≤ t/2`), which the
//!   robot refuses to do — acts on nothing, so nothing gains likelihood from it.

use fa_ddqn_sim::config::GraspConfig;
use fa_ddqn_sim::{Action, SimConfig, WorkspaceConfig};

use crate::config::PerceptionConfig;
use crate::mask::ObjectMask;
use crate::matching::match_objects;
use crate::push::{Finger, first_contact, in_the_way};

/// The neutral fixture likelihood every object starts with.
pub const PRIOR_LIKELIHOOD: f32 = 0.5;

/// The increase of an object's likelihood each time it stays put under a push.
pub const LIKELIHOOD_STEP: f32 = 0.25;

/// Algorithm 1 for one matched object: its new likelihood from its prior, whether it was
/// acted on, whether it was in the way of the acted-on object, and whether it moved
/// (centre motion ≥ δ).
pub fn updated_likelihood(prior: f32, acted_on: bool, in_way: bool, moved: bool) -> f32 {
    if moved {
        0.0
    } else if acted_on || in_way {
        (prior + LIKELIHOOD_STEP).min(1.0)
    } else {
        prior
    }
}

/// What one [`FixtureTracker::update`] did. Indices refer to the new objects.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FixtureUpdate {
    /// The acted-on object `o^π`, if it is still tracked.
    pub acted_on: Option<usize>,
    /// `o^π`'s likelihood before the action (`None`: the action acted on nothing).
    pub acted_on_before: Option<f32>,
    /// `o^π`'s likelihood after the action (`None`: nothing acted on, or `o^π` left tracking).
    pub acted_on_after: Option<f32>,
    /// Matched objects whose centres moved by at least δ (their likelihood is now 0).
    pub moved: Vec<usize>,
    /// Objects other than `o^π` that were in its way and stayed (their likelihood rose).
    pub in_way: Vec<usize>,
    /// Number of previous objects that were not matched (dropped).
    pub disappeared: usize,
    /// Number of new objects that were not matched (started at 0.5).
    pub appeared: usize,
}

impl FixtureUpdate {
    /// The condition of the paper's eq. 8 reward: the acted-on object's likelihood changed
    /// by more than `threshold` (0.2 in the paper).
    ///
    /// An acted-on object that left tracking (lifted, pushed off the table, or pushed beyond
    /// the matching gate) certainly moved, so it counts as having changed from its prior to
    /// 0 — exactly what Algorithm 1 would have given it had it stayed in view. An action that
    /// acted on nothing changed nothing.
    pub fn likelihood_changed_by_more_than(&self, threshold: f32) -> bool {
        self.acted_on_before.is_some_and(|before| {
            let after = self.acted_on_after.unwrap_or(0.0);
            (after - before).abs() > threshold
        })
    }
}

/// Algorithm 1's state for one episode: the tracked masks and their fixture likelihoods.
#[derive(Debug, Clone)]
pub struct FixtureTracker {
    ws: WorkspaceConfig,
    finger: Finger,
    motion_threshold_m: f32,
    gate_m: f32,
    objects: Vec<ObjectMask>,
    likelihoods: Vec<f32>,
}

impl FixtureTracker {
    /// A tracker for pushes of `push_distance_m` with a finger `finger_width_m` wide, using
    /// `config`'s δ and matching gate. The finger's thickness along the push (which decides
    /// where a descending finger would be refused) is the simulator's default
    /// (`sim.grasp.finger_thickness_m`); [`FixtureTracker::from_sim`] takes every finger
    /// parameter from a sim config instead.
    pub fn new(
        config: &PerceptionConfig,
        ws: WorkspaceConfig,
        push_distance_m: f32,
        finger_width_m: f32,
    ) -> Self {
        let finger = Finger {
            push_distance_m,
            width_m: finger_width_m,
            thickness_m: GraspConfig::default().finger_thickness_m,
        };
        Self::with_finger(config, ws, finger)
    }

    /// A tracker with the workspace and finger of `sim` (`[sim.workspace]`, `[sim.grasp]`).
    pub fn from_sim(config: &PerceptionConfig, sim: &SimConfig) -> Self {
        let g = &sim.grasp;
        let finger = Finger {
            push_distance_m: g.push_distance_m,
            width_m: g.finger_width_m,
            thickness_m: g.finger_thickness_m,
        };
        Self::with_finger(config, sim.workspace.clone(), finger)
    }

    fn with_finger(config: &PerceptionConfig, ws: WorkspaceConfig, finger: Finger) -> Self {
        Self {
            ws,
            finger,
            motion_threshold_m: config.motion_threshold_m,
            gate_m: config.match_gate_m,
            objects: Vec::new(),
            likelihoods: Vec::new(),
        }
    }

    /// Starts an episode: tracks `objects`, each at the neutral 0.5.
    pub fn reset(&mut self, objects: Vec<ObjectMask>) {
        self.likelihoods = vec![PRIOR_LIKELIHOOD; objects.len()];
        self.objects = objects;
    }

    /// After `action`, with `objects` segmented from the new observation: finds `o^π` in the
    /// previous state, matches the masks, applies Algorithm 1 and tracks the new masks.
    pub fn update(&mut self, action: &Action, objects: Vec<ObjectMask>) -> FixtureUpdate {
        let contact = first_contact(&self.objects, &self.ws, action, &self.finger);
        let in_way = match contact {
            Some(contact) => in_the_way(&self.objects, &self.ws, action, &self.finger, contact),
            None => vec![false; self.objects.len()],
        };
        let acted = contact.map(|c| c.object);
        let matching = match_objects(&self.objects, &objects, &self.ws, self.gate_m);

        let mut likelihoods = vec![PRIOR_LIKELIHOOD; objects.len()];
        let mut update = FixtureUpdate {
            acted_on_before: acted.map(|k| self.likelihoods[k]),
            disappeared: matching.disappeared.len(),
            appeared: matching.appeared.len(),
            ..FixtureUpdate::default()
        };
        for &(prev, next) in &matching.pairs {
            let motion = self.objects[prev].centre_distance_m(&objects[next], &self.ws);
            let moved = motion >= self.motion_threshold_m;
            let is_acted = acted == Some(prev);
            let l = updated_likelihood(self.likelihoods[prev], is_acted, in_way[prev], moved);
            likelihoods[next] = l;
            if moved {
                update.moved.push(next);
            } else if in_way[prev] && !is_acted {
                update.in_way.push(next);
            }
            if is_acted {
                update.acted_on = Some(next);
                update.acted_on_after = Some(l);
            }
        }
        update.moved.sort_unstable();
        update.in_way.sort_unstable();
        self.objects = objects;
        self.likelihoods = likelihoods;
        update
    }

    /// The tracked masks (those of the latest observation).
    pub fn objects(&self) -> &[ObjectMask] {
        &self.objects
    }

    /// The fixture likelihood of each tracked mask, in the order of [`objects`](Self::objects).
    pub fn likelihoods(&self) -> &[f32] {
        &self.likelihoods
    }

    /// The object `action` would act on in the current state: the tracked mask the finger
    /// sweep meets first (the smallest distance along the push of any of its pixels inside
    /// the sweep). `None` when the sweep touches nothing, or when a mask lies under the
    /// finger where it would descend (the robot refuses such an action).
    pub fn acted_on(&self, action: &Action) -> Option<usize> {
        first_contact(&self.objects, &self.ws, action, &self.finger).map(|c| c.object)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn algorithm_1_arithmetic() {
        // Acted on and stayed: +0.25, capped at 1.
        assert_eq!(updated_likelihood(0.5, true, false, false), 0.75);
        assert_eq!(updated_likelihood(0.75, true, false, false), 1.0);
        assert_eq!(updated_likelihood(1.0, true, false, false), 1.0);
        // In the way and stayed: the same.
        assert_eq!(updated_likelihood(0.5, false, true, false), 0.75);
        assert_eq!(updated_likelihood(0.9, false, true, false), 1.0);
        // Moved: 0 whatever else held.
        assert_eq!(updated_likelihood(1.0, true, false, true), 0.0);
        assert_eq!(updated_likelihood(0.75, false, true, true), 0.0);
        assert_eq!(updated_likelihood(0.5, false, false, true), 0.0);
        // Untouched and still: unchanged.
        assert_eq!(updated_likelihood(0.5, false, false, false), 0.5);
        assert_eq!(updated_likelihood(0.0, false, false, false), 0.0);
    }

    #[test]
    fn eq_8_condition() {
        let mut u = FixtureUpdate {
            acted_on: Some(0),
            acted_on_before: Some(0.5),
            acted_on_after: Some(0.75),
            ..FixtureUpdate::default()
        };
        assert!(u.likelihood_changed_by_more_than(0.2));
        assert!(!u.likelihood_changed_by_more_than(0.25));
        u.acted_on_after = Some(0.5);
        assert!(!u.likelihood_changed_by_more_than(0.2));
        // Left tracking: counts as moved, 0.5 → 0.
        u.acted_on = None;
        u.acted_on_after = None;
        assert!(u.likelihood_changed_by_more_than(0.2));
        // An object already at 0 that leaves tracking did not change.
        u.acted_on_before = Some(0.0);
        assert!(!u.likelihood_changed_by_more_than(0.2));
        // Nothing acted on.
        assert!(!FixtureUpdate::default().likelihood_changed_by_more_than(0.2));
    }

    fn rect(r0: usize, c0: usize, r1: usize, c1: usize) -> ObjectMask {
        let pixels = (r0..=r1)
            .flat_map(|r| (c0..=c1).map(move |c| (r * 224 + c) as u32))
            .collect();
        ObjectMask::from_pixels(pixels, 224).unwrap()
    }

    fn shifted(mask: &ObjectMask, rows: isize) -> ObjectMask {
        let pixels = mask
            .pixels
            .iter()
            .map(|&p| (p as isize + rows * 224) as u32)
            .collect();
        ObjectMask::from_pixels(pixels, 224).unwrap()
    }

    #[test]
    fn tracker_applies_algorithm_1_to_matched_masks() {
        let ws = WorkspaceConfig::default();
        let mut tracker = FixtureTracker::new(&PerceptionConfig::default(), ws.clone(), 0.07, 0.02);
        let target = rect(120, 100, 135, 124);
        let wall = rect(105, 90, 115, 134);
        let far = rect(10, 10, 20, 20);
        tracker.reset(vec![target.clone(), wall.clone(), far.clone()]);
        assert_eq!(tracker.likelihoods(), &[0.5, 0.5, 0.5]);
        let push = Action::from_pixel(&ws, 110, 112, 0.0).unwrap();
        assert_eq!(tracker.acted_on(&push), Some(0));

        // The target slides 2 px into the wall and stays; a new object appears; the order
        // of the new masks differs.
        let moved_target = shifted(&target, -2);
        let newcomer = rect(200, 200, 210, 210);
        let update = tracker.update(
            &push,
            vec![wall.clone(), newcomer, far.clone(), moved_target],
        );
        assert_eq!(update.acted_on, Some(3));
        assert_eq!(update.acted_on_before, Some(0.5));
        assert_eq!(update.acted_on_after, Some(0.75));
        assert_eq!(update.in_way, vec![0]);
        assert!(update.moved.is_empty());
        assert_eq!((update.appeared, update.disappeared), (1, 0));
        assert_eq!(tracker.likelihoods(), &[0.75, 0.5, 0.5, 0.75]);

        // Now the far block is pushed directly and slides 6 px (12 mm ≥ δ): 0.
        let push_far = Action::from_pixel(&ws, 5, 15, 0.0).unwrap();
        assert_eq!(tracker.acted_on(&push_far), Some(2));
        let mut next = tracker.objects().to_vec();
        next[2] = shifted(&far, -6);
        let update = tracker.update(&push_far, next);
        assert_eq!(update.acted_on, Some(2));
        assert_eq!(update.acted_on_after, Some(0.0));
        assert_eq!(update.moved, vec![2]);
        assert_eq!(tracker.likelihoods(), &[0.75, 0.5, 0.0, 0.75]);
    }

    #[test]
    fn zero_objects_and_disappearing_objects() {
        let ws = WorkspaceConfig::default();
        let mut tracker = FixtureTracker::new(&PerceptionConfig::default(), ws.clone(), 0.07, 0.02);
        tracker.reset(Vec::new());
        let push = Action::from_pixel(&ws, 112, 112, 0.0).unwrap();
        assert_eq!(tracker.acted_on(&push), None);
        let update = tracker.update(&push, Vec::new());
        assert_eq!(update, FixtureUpdate::default());

        let block = rect(100, 100, 110, 124);
        tracker.reset(vec![block]);
        let update = tracker.update(&Action::from_pixel(&ws, 100, 112, 0.0).unwrap(), vec![]);
        assert_eq!(update.acted_on, None);
        assert_eq!(update.acted_on_before, Some(0.5));
        assert_eq!(update.disappeared, 1);
        assert!(update.likelihood_changed_by_more_than(0.2));
        assert!(tracker.objects().is_empty() && tracker.likelihoods().is_empty());
    }
}
