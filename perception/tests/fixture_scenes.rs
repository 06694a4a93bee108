//! Algorithm 1 on scripted scenes with real physics: the classical segmenter on the
//! simulator's images, the tracker fed with the actions executed.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use fa_ddqn_perception::{
    ClassicalSegmenter, FixtureTracker, ObjectMask, PerceptionConfig, Segmenter, match_objects,
};
use fa_ddqn_sim::{Action, Env, SceneSpec, SimConfig, StepOutcome};

const SEED: u64 = 5;

/// The parcel of `scenes/decoy-beside-wall.toml` at the origin (10 × 10 × 1.5 cm).
const PARCEL: &str = r#"
[[objects]]
name = "parcel"
role = "target"
shape = { kind = "box", size = [0.10, 0.10, 0.015] }
placement = { kind = "fixed", x = 0.0, y = 0.0 }
mass_kg = 0.15
color = [35, 35, 40]
"#;

/// An 8 × 8 × 6 cm box at `(x, y)`: anchored (a fixture) or light (a decoy). Both look the
/// same.
fn heavy_box(name: &str, x: f32, y: f32, anchored: bool) -> String {
    let role = if anchored { "fixture" } else { "decoy" };
    format!(
        r#"
[[objects]]
name = "{name}"
role = "{role}"
anchored = {anchored}
shape = {{ kind = "box", size = [0.08, 0.08, 0.06] }}
placement = {{ kind = "fixed", x = {x}, y = {y} }}
mass_kg = 0.2
color = [225, 225, 220]
"#
    )
}

/// A clutter cube of side `side` at `(x, y)`.
fn cube(name: &str, x: f32, y: f32, side: f32) -> String {
    format!(
        r#"
[[objects]]
name = "{name}"
role = "clutter"
shape = {{ kind = "box", size = [{side}, {side}, {side}] }}
placement = {{ kind = "fixed", x = {x}, y = {y} }}
mass_kg = 0.05
color = [220, 50, 40]
"#
    )
}

/// A scripted episode: the environment, the perception pipeline and the tracker.
struct Episode {
    env: Env,
    sim: SimConfig,
    segmenter: ClassicalSegmenter,
    tracker: FixtureTracker,
}

impl Episode {
    fn new(toml: &str, perception: &PerceptionConfig) -> Self {
        let sim = SimConfig::default();
        let scene = SceneSpec::from_toml_str(toml).unwrap();
        let env = Env::new(&sim, &scene, SEED).unwrap();
        let segmenter = ClassicalSegmenter::new(perception, &sim.workspace);
        let mut tracker = FixtureTracker::from_sim(perception, &sim);
        tracker.reset(segmenter.segment(&env.observe()).unwrap());
        Self {
            env,
            sim,
            segmenter,
            tracker,
        }
    }

    fn segment(&self) -> Vec<ObjectMask> {
        self.segmenter.segment(&self.env.observe()).unwrap()
    }

    /// Executes `action` and updates the tracker with the new masks.
    fn step(&mut self, action: Action) -> (StepOutcome, fa_ddqn_perception::FixtureUpdate) {
        let outcome = self.env.step(action).unwrap();
        let update = self.tracker.update(&action, self.segment());
        (outcome, update)
    }

    /// Index of the tracked mask whose centre is nearest world point `(x, y)`, checked to be
    /// within 3 cm of it.
    fn mask_near(&self, x: f32, y: f32) -> usize {
        let (index, distance) = self
            .tracker
            .objects()
            .iter()
            .map(|m| {
                let (mx, my) = m.centre_world(&self.sim.workspace);
                (mx - x).hypot(my - y)
            })
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!(
            distance < 0.03,
            "no mask near ({x}, {y}): nearest at {distance} m"
        );
        index
    }

    /// Fixture likelihood of the tracked object named `name`, located through the ground
    /// truth position (the test's check only; the tracker never sees it).
    fn likelihood_of(&self, name: &str) -> f32 {
        let state = self
            .env
            .objects()
            .into_iter()
            .find(|o| o.name == name)
            .unwrap();
        assert!(state.present, "{name} is gone");
        self.tracker.likelihoods()[self.mask_near(state.position[0], state.position[1])]
    }
}

/// A push along φ (degrees) whose finger centre starts at `(x, y)`.
fn push_from(x: f32, y: f32, phi_deg: f32) -> Action {
    let phi = phi_deg.to_radians();
    let d = SimConfig::default().grasp.push_distance_m;
    let (ux, uy) = fa_ddqn_sim::push_direction(phi);
    Action {
        x: x + d * ux,
        y: y + d * uy,
        phi,
    }
}

#[test]
fn the_masks_of_a_scripted_scene_are_its_objects() {
    let toml = format!(
        "{PARCEL}{}{}{}",
        heavy_box("fixture", 0.0, 0.10, true),
        heavy_box("decoy", -0.10, 0.0, false),
        cube("clutter", 0.15, -0.15, 0.04)
    );
    let episode = Episode::new(&toml, &PerceptionConfig::default());
    assert_eq!(episode.tracker.objects().len(), 4);
    assert_eq!(episode.tracker.likelihoods(), &[0.5; 4]);
    for name in ["parcel", "fixture", "decoy", "clutter"] {
        assert_eq!(episode.likelihood_of(name), 0.5);
    }
}

#[test]
fn pushing_the_decoy_sets_its_likelihood_to_zero() {
    let toml = format!(
        "{PARCEL}{}{}{}",
        heavy_box("fixture", 0.0, 0.10, true),
        heavy_box("decoy", -0.10, 0.0, false),
        cube("clutter", 0.15, -0.15, 0.04)
    );
    let mut episode = Episode::new(&toml, &PerceptionConfig::default());
    // Up the image (+y) through the decoy, starting 2 cm below it.
    let action = push_from(-0.10, -0.06, 0.0);
    let decoy = episode.mask_near(-0.10, 0.0);
    assert_eq!(episode.tracker.acted_on(&action), Some(decoy));
    let (outcome, update) = episode.step(action);
    assert!(
        outcome.refused.is_none() && !outcome.grasp_success,
        "{outcome:#?}"
    );
    assert_eq!(update.acted_on_before, Some(0.5));
    assert_eq!(update.acted_on_after, Some(0.0));
    assert!(update.likelihood_changed_by_more_than(0.2));
    assert_eq!(update.moved, vec![update.acted_on.unwrap()]);
    assert_eq!(episode.likelihood_of("decoy"), 0.0);
    for name in ["parcel", "fixture", "clutter"] {
        assert_eq!(episode.likelihood_of(name), 0.5, "{name}");
    }
}

#[test]
fn pushing_the_target_into_the_decoy_moves_both() {
    let toml = format!(
        "{PARCEL}{}{}",
        heavy_box("fixture", 0.0, 0.10, true),
        heavy_box("decoy", -0.10, 0.0, false),
    );
    let mut episode = Episode::new(&toml, &PerceptionConfig::default());
    // Towards −x, the finger starting 1 cm right of the parcel: the parcel slides 1 cm and
    // then carries the decoy along.
    let action = push_from(0.065, 0.0, 90.0);
    let parcel = episode.mask_near(0.0, 0.0);
    assert_eq!(episode.tracker.acted_on(&action), Some(parcel));
    let (outcome, update) = episode.step(action);
    assert!(!outcome.grasp_success, "{outcome:#?}");
    assert_eq!(update.acted_on_after, Some(0.0));
    assert_eq!(update.moved.len(), 2, "{update:?}");
    assert_eq!(episode.likelihood_of("parcel"), 0.0);
    assert_eq!(episode.likelihood_of("decoy"), 0.0);
    assert_eq!(episode.likelihood_of("fixture"), 0.5);
}

#[test]
fn pinning_the_target_against_the_anchored_box_raises_both_up_to_one() {
    // The box 2 mm above the parcel; a clutter cube far away.
    let toml = format!(
        "{PARCEL}{}{}",
        heavy_box("fixture", 0.0, 0.05 + 0.002 + 0.04, true),
        cube("clutter", 0.15, -0.15, 0.04)
    );
    let mut episode = Episode::new(&toml, &PerceptionConfig::default());
    // Up the image, starting so far below the parcel that the finger meets it only after
    // 5.4 cm: the parcel slides 2 mm and is pinned, but too little push is left to scoop
    // it, so the lift fails and the parcel stays, pressed against the box.
    let action = push_from(0.0, -0.05 - 0.005 - 0.054, 0.0);
    let mut expected = 0.5;
    for step in 1..=3 {
        let parcel_before = episode.likelihood_of("parcel");
        let (outcome, update) = episode.step(action);
        assert!(outcome.refused.is_none(), "step {step}: {outcome:#?}");
        if step == 1 {
            let parcel = episode
                .env
                .objects()
                .into_iter()
                .find(|o| o.name == "parcel");
            let y = parcel.unwrap().position[1];
            assert!(
                (0.0015..0.003).contains(&y),
                "the parcel slid to y = {y}, not to the box"
            );
        }
        assert!(!outcome.grasp_success, "step {step}: {outcome:#?}");
        assert!(
            outcome.scoop_depth_m < episode.sim.grasp.min_scoop_depth_m,
            "step {step}: scoop {}",
            outcome.scoop_depth_m
        );
        expected = f32::min(expected + 0.25, 1.0);
        assert_eq!(update.acted_on_before, Some(parcel_before), "step {step}");
        assert_eq!(
            update.acted_on_after,
            Some(expected),
            "step {step}: {update:?}"
        );
        assert!(update.moved.is_empty(), "step {step}: {update:?}");
        assert_eq!(update.in_way.len(), 1, "step {step}: {update:?}");
        assert_eq!(episode.likelihood_of("parcel"), expected, "step {step}");
        assert_eq!(episode.likelihood_of("fixture"), expected, "step {step}");
        assert_eq!(episode.likelihood_of("clutter"), 0.5, "step {step}");
        // eq. 8 rewards the first two steps (+0.25 each), not the capped third.
        assert_eq!(update.likelihood_changed_by_more_than(0.2), step < 3);
    }
    assert_eq!(expected, 1.0);

    // A well-aimed push (the finger starts just below the parcel) now grasps it: the parcel
    // leaves tracking, the box stays and keeps its likelihood of 1.
    let parcel_y = episode
        .env
        .objects()
        .into_iter()
        .find(|o| o.name == "parcel")
        .unwrap()
        .position[1];
    let (outcome, update) = episode.step(push_from(0.0, parcel_y - 0.05 - 0.008, 0.0));
    assert!(outcome.grasp_success, "{outcome:#?}");
    assert_eq!(update.acted_on, None);
    assert_eq!(update.acted_on_before, Some(1.0));
    assert_eq!(update.disappeared, 1);
    assert_eq!(episode.tracker.objects().len(), 2);
    assert_eq!(episode.likelihood_of("fixture"), 1.0);
}

#[test]
fn an_untouched_object_keeps_its_likelihood_and_a_push_into_nothing_changes_nothing() {
    let toml = format!("{PARCEL}{}", cube("clutter", 0.15, -0.15, 0.04));
    let mut episode = Episode::new(&toml, &PerceptionConfig::default());
    let empty = push_from(-0.15, -0.2, 0.0);
    assert_eq!(episode.tracker.acted_on(&empty), None);
    let (outcome, update) = episode.step(empty);
    assert_eq!(outcome.acted_on, None);
    assert_eq!(update.acted_on_before, None);
    assert!(!update.likelihood_changed_by_more_than(0.2));
    assert!(update.moved.is_empty() && update.in_way.is_empty());
    assert_eq!(episode.tracker.likelihoods(), &[0.5, 0.5]);
}

#[test]
fn a_refused_action_acts_on_nothing() {
    let toml = format!("{PARCEL}{}", cube("clutter", 0.15, -0.15, 0.04));
    let mut episode = Episode::new(&toml, &PerceptionConfig::default());
    // The finger would descend onto the parcel.
    let action = push_from(0.0, 0.0, 0.0);
    assert_eq!(episode.tracker.acted_on(&action), None);
    let (outcome, update) = episode.step(action);
    assert!(outcome.refused.is_some(), "{outcome:#?}");
    assert_eq!(update.acted_on_before, None);
    assert_eq!(episode.tracker.likelihoods(), &[0.5, 0.5]);
}

#[test]
fn an_object_pushed_off_the_table_leaves_tracking() {
    // A cube 2 cm from the left edge, pushed towards −x by 4.5 cm past contact.
    let toml = format!("{PARCEL}{}", cube("clutter", -0.20, 0.0, 0.04));
    let mut episode = Episode::new(&toml, &PerceptionConfig::default());
    let action = push_from(-0.15, 0.0, 90.0);
    let clutter = episode.mask_near(-0.20, 0.0);
    assert_eq!(episode.tracker.acted_on(&action), Some(clutter));
    let (outcome, update) = episode.step(action);
    assert!(outcome.acted_on.is_some(), "{outcome:#?}");
    assert_eq!(update.acted_on, None);
    assert_eq!(update.acted_on_after, None);
    assert_eq!(update.disappeared, 1);
    assert_eq!(update.appeared, 0);
    assert!(
        update.likelihood_changed_by_more_than(0.2),
        "left tracking counts as moved"
    );
    assert_eq!(episode.tracker.objects().len(), 1);
    assert_eq!(episode.likelihood_of("parcel"), 0.5);
}

#[test]
fn an_object_moved_farther_than_its_size_is_matched_only_within_the_gate() {
    // A 3 cm cube pushed about 6 cm: farther than its own size.
    let toml = format!("{PARCEL}{}", cube("clutter", 0.12, -0.15, 0.03));
    let action = push_from(0.12, -0.19, 0.0);
    let wide = PerceptionConfig::default();
    let narrow = PerceptionConfig {
        match_gate_m: 0.03,
        ..PerceptionConfig::default()
    };
    let mut wide_episode = Episode::new(&toml, &wide);
    let mut narrow_episode = Episode::new(&toml, &narrow);
    let before = wide_episode.segment();
    let (_, wide_update) = wide_episode.step(action);
    let (_, narrow_update) = narrow_episode.step(action);
    let after = wide_episode.segment();

    // The parcel covers 50 × 50 px, the cube 15 × 15.
    let cube_mask = |masks: &[ObjectMask]| masks.iter().find(|m| m.area() < 400).cloned();
    let clutter_before = cube_mask(&before).unwrap();
    let clutter_after = cube_mask(&after).expect("the cube is still on the table");
    let ws = &wide_episode.sim.workspace;
    let motion = clutter_before.centre_distance_m(&clutter_after, ws);
    assert!(motion > 0.045 && motion < 0.08, "the cube moved {motion} m");

    let matched = match_objects(&before, &after, ws, wide.match_gate_m);
    assert_eq!(matched.pairs.len(), 2);
    let unmatched = match_objects(&before, &after, ws, narrow.match_gate_m);
    assert_eq!(
        unmatched.pairs.len(),
        1,
        "only the parcel stays within 3 cm"
    );
    assert_eq!(
        (unmatched.disappeared.len(), unmatched.appeared.len()),
        (1, 1)
    );

    // The wide tracker sees the cube move (0); the narrow one loses it and starts the
    // newcomer at 0.5.
    assert_eq!(wide_update.acted_on_after, Some(0.0));
    assert_eq!(wide_episode.likelihood_of("clutter"), 0.0);
    assert_eq!(narrow_update.acted_on, None);
    assert_eq!((narrow_update.disappeared, narrow_update.appeared), (1, 1));
    assert_eq!(narrow_episode.likelihood_of("clutter"), 0.5);
}
