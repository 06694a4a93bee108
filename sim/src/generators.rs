//! Built-in scene generators: the three curriculum phases and the evaluation sets.
//!
//! | name            | target | fixtures                                   | clutter |
//! |-----------------|--------|--------------------------------------------|---------|
//! | `phase1`        | parcel | one anchored wall or box                   | 1       |
//! | `phase2`        | parcel | two anchored walls or boxes                | 1       |
//! | `phase3`        | parcel | two identical boxes: one anchored, one light decoy | 1 |
//! | `known`         | parcel | a phase 1, 2 or 3 layout, uniformly        | 0–2     |
//! | `novel-fixture` | parcel | one anchored cylinder (a round wall)       | 0–2     |
//! | `novel-target`  | plate  | a phase 1, 2 or 3 layout, uniformly        | 0–2     |
//!
//! Sizes, slants, masses and frictions are drawn as [`GeneratorVariety`] says
//! (`sim.generators`): `standard` (the default) is the table above with parcels of 0.15 kg
//! and friction 0.5; `randomised` widens the same layouts (domain randomisation, NOTES
//! round 18).
//!
//! Targets are flat and (with `standard`) wider than the gripper opening in every direction.
//! Fixtures are placed beside the target in directions the configured rotations can push
//! towards (for the paper's 0°–90° rotations: towards −x and +y), a small gap away, so that
//! every scene has a successful trajectory. The novel cylinder is placed so too unless
//! `sim.generators.novel_fixture = "anywhere"` (the paper's novel set, which Table I's
//! protocol uses through `eval.novel_fixture`) puts it anywhere in the workspace.

use std::f32::consts::{FRAC_PI_2, PI, TAU};
use std::fmt;
use std::str::FromStr;

use rand::Rng;

use crate::config::{GeneratorVariety, NovelFixturePlacement, SimConfig};
use crate::error::SceneError;
use crate::scene::{Footprint, ObjectSpec, Placement, Role, SceneSpec, Shape, sample};

/// A built-in family of scenes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SceneGenerator {
    /// Curriculum phase 1: one fixture.
    Phase1,
    /// Curriculum phase 2: two fixtures.
    Phase2,
    /// Curriculum phase 3: two identical boxes, one anchored, one decoy.
    Phase3,
    /// Evaluation on the training distribution, with 0–2 clutter objects.
    Known,
    /// Evaluation with a cylindrical wall as the only fixture.
    NovelFixture,
    /// Evaluation with a plate as the target.
    NovelTarget,
}

impl SceneGenerator {
    /// Every generator, in the order above.
    pub const ALL: [SceneGenerator; 6] = [
        Self::Phase1,
        Self::Phase2,
        Self::Phase3,
        Self::Known,
        Self::NovelFixture,
        Self::NovelTarget,
    ];

    /// The generator's name as written in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Phase1 => "phase1",
            Self::Phase2 => "phase2",
            Self::Phase3 => "phase3",
            Self::Known => "known",
            Self::NovelFixture => "novel-fixture",
            Self::NovelTarget => "novel-target",
        }
    }

    /// Whether this is a training (curriculum) generator.
    pub fn is_training(self) -> bool {
        matches!(self, Self::Phase1 | Self::Phase2 | Self::Phase3)
    }

    /// Generates one scene with fixed placements, drawing from `rng`.
    pub fn generate(self, config: &SimConfig, rng: &mut impl Rng) -> Result<SceneSpec, SceneError> {
        const SCENE_ATTEMPTS: usize = 200;
        for _ in 0..SCENE_ATTEMPTS {
            if let Some(scene) = Layout::new(config).try_generate(self, rng) {
                return Ok(scene);
            }
        }
        Err(SceneError::new(format!(
            "generator `{}` could not place its objects in a {} m workspace after {SCENE_ATTEMPTS} attempts",
            self.name(),
            config.workspace.size_m
        )))
    }
}

impl fmt::Display for SceneGenerator {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SceneGenerator {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|g| g.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Self::ALL.iter().map(|g| g.name()).collect();
                format!(
                    "unknown scene generator `{s}`; expected one of {}",
                    names.join(", ")
                )
            })
    }
}

/// The fixture layouts of the curriculum phases.
#[derive(Debug, Clone, Copy)]
enum FixtureLayout {
    One,
    Two,
    BoxAndDecoy,
}

impl FixtureLayout {
    /// One of the three curriculum layouts, uniformly.
    fn random(rng: &mut impl Rng) -> Self {
        match rng.random_range(0..3) {
            0 => Self::One,
            1 => Self::Two,
            _ => Self::BoxAndDecoy,
        }
    }
}

const TARGET_COLOR: [u8; 3] = [35, 35, 40];
const PLATE_COLOR: [u8; 3] = [130, 60, 160];
const BOX_COLOR: [u8; 3] = [225, 225, 220];
const ROUND_WALL_COLOR: [u8; 3] = [100, 140, 110];
const WALL_COLORS: [[u8; 3]; 4] = [
    [120, 90, 60],
    [90, 110, 140],
    [170, 160, 130],
    [140, 70, 70],
];
const CLUTTER_COLORS: [[u8; 3]; 5] = [
    [220, 50, 40],
    [50, 180, 70],
    [230, 200, 40],
    [240, 130, 30],
    [40, 190, 200],
];
/// Smallest gap between generated objects.
const GAP_M: f32 = 0.006;
/// Largest gap between the target and a fixture it should be pushed to.
const MAX_FIXTURE_GAP_M: f32 = 0.06;

/// Scene under construction: objects with fixed placements and their outlines.
struct Layout<'a> {
    config: &'a SimConfig,
    ranges: Ranges,
    objects: Vec<ObjectSpec>,
    footprints: Vec<Footprint>,
}

impl<'a> Layout<'a> {
    fn new(config: &'a SimConfig) -> Self {
        Self {
            config,
            ranges: Ranges::of(config.generators.variety),
            objects: Vec::new(),
            footprints: Vec::new(),
        }
    }

    fn try_generate(mut self, generator: SceneGenerator, rng: &mut impl Rng) -> Option<SceneSpec> {
        let (plate, layout, clutter) = match generator {
            SceneGenerator::Phase1 => (false, Some(FixtureLayout::One), 1),
            SceneGenerator::Phase2 => (false, Some(FixtureLayout::Two), 1),
            SceneGenerator::Phase3 => (false, Some(FixtureLayout::BoxAndDecoy), 1),
            SceneGenerator::Known => {
                let layout = FixtureLayout::random(rng);
                (false, Some(layout), rng.random_range(0..=2))
            }
            SceneGenerator::NovelFixture => (false, None, rng.random_range(0..=2)),
            SceneGenerator::NovelTarget => {
                let layout = FixtureLayout::random(rng);
                (true, Some(layout), rng.random_range(0..=2))
            }
        };
        let target = self.place_target(plate, rng)?;
        match layout {
            Some(FixtureLayout::One) => {
                let fixture = self.ranges.fixture_shape(rng);
                self.place_beside(&target, fixture, "fixture", Role::Fixture, true, rng)?;
            }
            Some(FixtureLayout::Two) => {
                for name in ["fixture-1", "fixture-2"] {
                    let fixture = self.ranges.fixture_shape(rng);
                    self.place_beside(&target, fixture, name, Role::Fixture, true, rng)?;
                }
            }
            Some(FixtureLayout::BoxAndDecoy) => {
                // Identical boxes; which is placed first (nearer in the search) is random.
                let fixture = self.ranges.heavy_box(rng);
                let decoy_first = rng.random_bool(0.5);
                for decoy in [decoy_first, !decoy_first] {
                    let (name, role) = if decoy {
                        ("decoy", Role::Decoy)
                    } else {
                        ("fixture", Role::Fixture)
                    };
                    self.place_beside(&target, fixture, name, role, !decoy, rng)?;
                }
            }
            None => {
                let round_wall = FixtureShape {
                    shape: Shape::Cylinder {
                        radius: rng.random_range(0.04..0.06),
                        height: rng.random_range(0.06..0.08),
                    },
                    color: ROUND_WALL_COLOR,
                    is_wall: false,
                };
                match self.config.generators.novel_fixture {
                    NovelFixturePlacement::Beside => {
                        self.place_beside(&target, round_wall, "fixture", Role::Fixture, true, rng)?
                    }
                    NovelFixturePlacement::Anywhere => {
                        let pose = self.place_anywhere(&round_wall.shape, rng)?;
                        self.push_fixture(round_wall, "fixture", Role::Fixture, true, pose, rng);
                    }
                }
            }
        }
        for i in 0..clutter {
            self.place_clutter(&format!("clutter-{}", i + 1), rng)?;
        }
        Some(SceneSpec {
            objects: self.objects,
        })
    }

    fn push(&mut self, spec: ObjectSpec, footprint: Footprint) {
        self.objects.push(spec);
        self.footprints.push(footprint);
    }

    fn fits(&self, footprint: &Footprint) -> bool {
        footprint.inside_square(self.config.workspace.half_size(), 0.0)
            && self
                .footprints
                .iter()
                .all(|f| !f.overlaps(footprint, GAP_M))
    }

    fn place_target(&mut self, plate: bool, rng: &mut impl Rng) -> Option<Footprint> {
        let min_width = self.config.grasp.gripper_opening_m + 0.005;
        let (shape, color) = if plate {
            let radius = rng.random_range(min_width / 2.0..min_width / 2.0 + 0.012);
            (
                Shape::Disk {
                    radius,
                    thickness: 0.012,
                },
                PLATE_COLOR,
            )
        } else {
            let [lo, hi] = self.ranges.target_side_beyond_opening_m;
            let size = [
                rng.random_range(min_width + lo..min_width + hi),
                rng.random_range(min_width + lo..min_width + hi),
                rng.random_range(0.012..0.018),
            ];
            (Shape::Box { size }, TARGET_COLOR)
        };
        // Leave room on the side the rotations push towards.
        let cone = PushCone::of(self.config);
        let (ox, oy) = cone.mean_direction();
        let offset = 0.045;
        let x = -ox * offset + rng.random_range(-0.05..0.05);
        let y = -oy * offset + rng.random_range(-0.05..0.05);
        let yaw = rng.random_range(0.0..TAU);
        let footprint = Footprint::of(&shape, x, y, yaw);
        if !self.fits(&footprint) {
            return None;
        }
        let mut spec = object("target", Role::Target, shape, x, y, yaw, 0.15, color, false);
        if let Some(physics) = self.ranges.target_physics {
            spec.mass_kg = sample(rng, physics.mass_kg);
            spec.friction = sample(rng, physics.friction);
        }
        self.push(spec, footprint);
        Some(footprint)
    }

    #[allow(clippy::too_many_arguments)]
    fn place_beside(
        &mut self,
        target: &Footprint,
        fixture: FixtureShape,
        name: &str,
        role: Role,
        anchored: bool,
        rng: &mut impl Rng,
    ) -> Option<()> {
        const ATTEMPTS: usize = 100;
        let cone = PushCone::of(self.config);
        let center = target.center();
        for _ in 0..ATTEMPTS {
            let theta = cone.sample(rng);
            let dir = [theta.cos(), theta.sin()];
            let yaw = if fixture.is_wall {
                let slant = self.ranges.wall_slant_rad;
                theta + FRAC_PI_2 + rng.random_range(-slant..slant)
            } else {
                rng.random_range(0.0..TAU)
            };
            let probe = Footprint::of(&fixture.shape, 0.0, 0.0, yaw);
            let gap = rng.random_range(GAP_M..MAX_FIXTURE_GAP_M);
            let distance = target.extent_along(dir) + probe.extent_along(dir) + gap;
            let (x, y) = (center[0] + dir[0] * distance, center[1] + dir[1] * distance);
            let footprint = Footprint::of(&fixture.shape, x, y, yaw);
            if self.fits(&footprint) {
                self.push_fixture(fixture, name, role, anchored, (x, y, yaw), rng);
                return Some(());
            }
        }
        None
    }

    /// Adds a fixture (or decoy) at `pose` = (x, y, yaw), which must fit.
    fn push_fixture(
        &mut self,
        fixture: FixtureShape,
        name: &str,
        role: Role,
        anchored: bool,
        (x, y, yaw): (f32, f32, f32),
        rng: &mut impl Rng,
    ) {
        let mass = if anchored { 5.0 } else { 0.2 };
        let mut spec = object(
            name,
            role,
            fixture.shape,
            x,
            y,
            yaw,
            mass,
            fixture.color,
            anchored,
        );
        if let Some(physics) = self.ranges.fixture_physics {
            spec.friction = sample(rng, physics.friction);
            if !anchored {
                spec.mass_kg = sample(rng, physics.mass_kg);
            }
        }
        let footprint = Footprint::of(&fixture.shape, x, y, yaw);
        self.push(spec, footprint);
    }

    /// A pose (x, y, yaw) drawn uniformly over the workspace where `shape` fits beside what
    /// is placed already, if one of a hundred draws fits.
    fn place_anywhere(&self, shape: &Shape, rng: &mut impl Rng) -> Option<(f32, f32, f32)> {
        const ATTEMPTS: usize = 100;
        let half = self.config.workspace.half_size();
        (0..ATTEMPTS).find_map(|_| {
            let x = rng.random_range(-half..half);
            let y = rng.random_range(-half..half);
            let yaw = rng.random_range(0.0..TAU);
            self.fits(&Footprint::of(shape, x, y, yaw))
                .then_some((x, y, yaw))
        })
    }

    fn place_clutter(&mut self, name: &str, rng: &mut impl Rng) -> Option<()> {
        let shape = if rng.random_bool(0.5) {
            let side = rng.random_range(0.03..0.045);
            Shape::Box {
                size: [side, side, side],
            }
        } else {
            Shape::Cylinder {
                radius: rng.random_range(0.015..0.025),
                height: rng.random_range(0.03..0.05),
            }
        };
        let color = CLUTTER_COLORS[rng.random_range(0..CLUTTER_COLORS.len())];
        let (x, y, yaw) = self.place_anywhere(&shape, rng)?;
        let spec = object(name, Role::Clutter, shape, x, y, yaw, 0.05, color, false);
        self.push(spec, Footprint::of(&shape, x, y, yaw));
        Some(())
    }
}

/// A fixture's look, shared by identical boxes.
#[derive(Debug, Clone, Copy)]
struct FixtureShape {
    shape: Shape,
    color: [u8; 3],
    is_wall: bool,
}

/// Mass and friction drawn per object (ranges, kilograms and Coulomb coefficients).
#[derive(Debug, Clone, Copy)]
struct Physics {
    mass_kg: [f32; 2],
    friction: [f32; 2],
}

/// The ranges a [`GeneratorVariety`] draws from. Where a range is the same for every
/// variety the draw is the same, so `standard` scenes stay what they were before
/// `randomised` existed.
#[derive(Debug, Clone, Copy)]
struct Ranges {
    /// Each side of a box target, beyond the gripper opening + 5 mm.
    target_side_beyond_opening_m: [f32; 2],
    /// `None`: 0.15 kg and friction 0.5.
    target_physics: Option<Physics>,
    wall_length_m: [f32; 2],
    wall_thickness_m: [f32; 2],
    wall_height_m: [f32; 2],
    /// Largest deviation of a wall from square to the push that meets it.
    wall_slant_rad: f32,
    box_side_m: [f32; 2],
    box_height_m: [f32; 2],
    /// `None`: friction 0.5, decoys 0.2 kg (anchored fixtures are always 5 kg).
    fixture_physics: Option<Physics>,
}

impl Ranges {
    fn of(variety: GeneratorVariety) -> Self {
        match variety {
            GeneratorVariety::Standard => Self {
                target_side_beyond_opening_m: [0.0, 0.02],
                target_physics: None,
                wall_length_m: [0.18, 0.28],
                wall_thickness_m: [0.03, 0.05],
                wall_height_m: [0.05, 0.08],
                wall_slant_rad: 0.25,
                box_side_m: [0.07, 0.10],
                box_height_m: [0.05, 0.08],
                fixture_physics: None,
            },
            GeneratorVariety::Randomised => Self {
                target_side_beyond_opening_m: [-0.02, 0.03],
                target_physics: Some(Physics {
                    mass_kg: [0.08, 0.35],
                    friction: [0.25, 0.7],
                }),
                wall_length_m: [0.14, 0.34],
                wall_thickness_m: [0.015, 0.05],
                wall_height_m: [0.035, 0.09],
                wall_slant_rad: 0.45,
                box_side_m: [0.05, 0.10],
                box_height_m: [0.04, 0.09],
                fixture_physics: Some(Physics {
                    mass_kg: [0.1, 0.3],
                    friction: [0.3, 0.7],
                }),
            },
        }
    }

    /// A wall or a heavy box, evenly.
    fn fixture_shape(&self, rng: &mut impl Rng) -> FixtureShape {
        if rng.random_bool(0.5) {
            FixtureShape {
                shape: Shape::Box {
                    size: [
                        sample(rng, self.wall_length_m),
                        sample(rng, self.wall_thickness_m),
                        sample(rng, self.wall_height_m),
                    ],
                },
                color: WALL_COLORS[rng.random_range(0..WALL_COLORS.len())],
                is_wall: true,
            }
        } else {
            self.heavy_box(rng)
        }
    }

    fn heavy_box(&self, rng: &mut impl Rng) -> FixtureShape {
        let side = sample(rng, self.box_side_m);
        FixtureShape {
            shape: Shape::Box {
                size: [
                    side,
                    side * rng.random_range(0.8..1.0),
                    sample(rng, self.box_height_m),
                ],
            },
            color: BOX_COLOR,
            is_wall: false,
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn object(
    name: &str,
    role: Role,
    shape: Shape,
    x: f32,
    y: f32,
    yaw: f32,
    mass_kg: f32,
    color: [u8; 3],
    anchored: bool,
) -> ObjectSpec {
    ObjectSpec {
        name: name.to_owned(),
        role,
        shape,
        placement: Placement::Fixed {
            x,
            y,
            yaw_deg: yaw.to_degrees(),
        },
        mass_kg,
        friction: 0.5,
        color,
        anchored,
    }
}

/// The directions (angles in the table plane) that the configured rotations push towards:
/// `u(φ)` points at angle `φ + 90°`.
struct PushCone {
    start: f32,
    span: f32,
}

impl PushCone {
    fn of(config: &SimConfig) -> Self {
        let (lo, hi) = config.rotations.range_deg();
        let span = (hi - lo).to_radians();
        if span >= PI {
            // Pushes reach every side: fixtures anywhere.
            Self {
                start: 0.0,
                span: TAU,
            }
        } else {
            Self {
                start: lo.to_radians() + FRAC_PI_2,
                span,
            }
        }
    }

    fn sample(&self, rng: &mut impl Rng) -> f32 {
        if self.span > 0.0 {
            self.start + rng.random_range(0.0..self.span)
        } else {
            self.start
        }
    }

    /// Unit vector of the cone's middle direction, or zero when it covers every side.
    fn mean_direction(&self) -> (f32, f32) {
        if self.span >= TAU {
            (0.0, 0.0)
        } else {
            let mid = self.start + self.span / 2.0;
            (mid.cos(), mid.sin())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_choices() {
        for g in SceneGenerator::ALL {
            assert_eq!(g.name().parse::<SceneGenerator>().unwrap(), g);
        }
        let err = "phase9".parse::<SceneGenerator>().unwrap_err();
        assert!(
            err.contains("phase1") && err.contains("novel-target"),
            "{err}"
        );
    }

    #[test]
    fn phase3_has_two_identical_boxes_one_anchored() {
        let config = SimConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let scene = SceneGenerator::Phase3.generate(&config, &mut rng).unwrap();
            let fixture = scene
                .objects
                .iter()
                .find(|o| o.role == Role::Fixture)
                .unwrap();
            let decoy = scene
                .objects
                .iter()
                .find(|o| o.role == Role::Decoy)
                .unwrap();
            assert_eq!(fixture.shape, decoy.shape);
            assert_eq!(fixture.color, decoy.color);
            assert!(fixture.anchored && !decoy.anchored);
        }
    }

    /// The centre of the first object of `role` in a generated scene.
    fn centre_of(scene: &SceneSpec, role: Role) -> (f32, f32) {
        let o = scene.objects.iter().find(|o| o.role == role).unwrap();
        let Placement::Fixed { x, y, .. } = o.placement else {
            unreachable!("generators place exactly")
        };
        (x, y)
    }

    /// Every number of `count` scenes of each training generator, rounded to 0.1 µm, summed.
    fn fingerprint(config: &SimConfig, count: u64) -> Vec<(&'static str, f64)> {
        fingerprint_of(
            &[
                SceneGenerator::Phase1,
                SceneGenerator::Phase2,
                SceneGenerator::Phase3,
            ],
            config,
            count,
        )
    }

    /// Every number of `count` scenes of each of `generators`, rounded to 0.1 µm, summed.
    fn fingerprint_of(
        generators: &[SceneGenerator],
        config: &SimConfig,
        count: u64,
    ) -> Vec<(&'static str, f64)> {
        generators
            .iter()
            .map(|&generator| {
                let mut rng = ChaCha8Rng::seed_from_u64(11);
                let mut sum = 0.0f64;
                for _ in 0..count {
                    let scene = generator.generate(config, &mut rng).unwrap();
                    for o in &scene.objects {
                        let size = match o.shape {
                            Shape::Box { size } => size.to_vec(),
                            Shape::Cylinder { radius, height } => vec![radius, height],
                            Shape::Disk { radius, thickness } => vec![radius, thickness],
                        };
                        let Placement::Fixed { x, y, yaw_deg } = o.placement else {
                            unreachable!("generators place exactly")
                        };
                        for v in
                            size.into_iter()
                                .chain([x, y, yaw_deg / 1000.0, o.mass_kg, o.friction])
                        {
                            sum += (f64::from(v) * 1e7).round() / 1e7;
                        }
                    }
                }
                (generator.name(), (sum * 1e4).round() / 1e4)
            })
            .collect()
    }

    #[test]
    fn standard_scenes_are_the_ones_every_earlier_run_trained_on() {
        // Recorded when `randomised` was added, and the same from the code before it (commit
        // 8f94474): the standard draws were left as they were.
        // A change here changes every training's scenes: Table I must then be measured again.
        let config = SimConfig::default();
        assert_eq!(fingerprint(&config, 40), PINNED);
    }
    const PINNED: [(&str, f64); 3] = [
        ("phase1", 314.0107),
        ("phase2", 552.0278),
        ("phase3", 354.2232),
    ];

    #[test]
    fn evaluation_scenes_beside_are_the_ones_of_every_earlier_table_i() {
        // Recorded from the code before the novel cylinder could stand anywhere (commit
        // 41e0543): Table I's sets until round 36, and the novel set beside the target.
        let config = SimConfig::default();
        let generators = [SceneGenerator::Known, SceneGenerator::NovelFixture];
        assert_eq!(
            fingerprint_of(&generators, &config, 40),
            [
                ("known", KNOWN_PINNED),
                ("novel-fixture", NOVEL_BESIDE_PINNED)
            ]
        );
    }
    const KNOWN_PINNED: f64 = 413.6251;
    const NOVEL_BESIDE_PINNED: f64 = 307.3743;

    #[test]
    fn the_novel_cylinder_anywhere_is_drawn_over_the_workspace() {
        let mut config = SimConfig::default();
        config.generators.novel_fixture = NovelFixturePlacement::Anywhere;
        let half = config.workspace.half_size();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let (mut far, mut near) = (0, 0);
        for _ in 0..200 {
            let scene = SceneGenerator::NovelFixture
                .generate(&config, &mut rng)
                .unwrap();
            scene.validate().unwrap();
            let fixtures: Vec<_> = scene
                .objects
                .iter()
                .filter(|o| o.role == Role::Fixture)
                .collect();
            assert_eq!(fixtures.len(), 1, "one fixture, the cylinder");
            let cylinder = fixtures[0];
            assert!(matches!(cylinder.shape, Shape::Cylinder { .. }) && cylinder.anchored);
            let (tx, ty) = centre_of(&scene, Role::Target);
            let (cx, cy) = centre_of(&scene, Role::Fixture);
            assert!(cx.abs() < half && cy.abs() < half);
            // Beside, the centres are at most half the target's diagonal, 6 cm and the
            // radius (≤ 6 cm) apart: below 0.2 m.
            let distance = (cx - tx).hypot(cy - ty);
            far += usize::from(distance > 0.2);
            near += usize::from(distance < 0.15);
        }
        assert!(far > 20 && near > 20, "far {far}, near {near} of 200");
        // Beside (the default) it never stands that far.
        config.generators.novel_fixture = NovelFixturePlacement::Beside;
        for _ in 0..200 {
            let scene = SceneGenerator::NovelFixture
                .generate(&config, &mut rng)
                .unwrap();
            let (tx, ty) = centre_of(&scene, Role::Target);
            let (cx, cy) = centre_of(&scene, Role::Fixture);
            assert!((cx - tx).hypot(cy - ty) < 0.2);
        }
    }

    #[test]
    fn randomised_scenes_vary_what_standard_fixes_within_their_ranges() {
        let mut config = SimConfig::default();
        config.generators.variety = GeneratorVariety::Randomised;
        assert_ne!(fingerprint(&config, 40), PINNED);
        let opening = config.grasp.gripper_opening_m;
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (mut thin_walls, mut light_targets, mut narrow_targets) = (0, 0, 0);
        for i in 0..300 {
            let generator = [
                SceneGenerator::Phase1,
                SceneGenerator::Phase2,
                SceneGenerator::Phase3,
            ][i % 3];
            let scene = generator.generate(&config, &mut rng).unwrap();
            scene.validate().unwrap();
            let target = scene
                .objects
                .iter()
                .find(|o| o.role == Role::Target)
                .unwrap();
            assert!((0.08..0.35).contains(&target.mass_kg), "{}", target.mass_kg);
            assert!(
                (0.25..0.7).contains(&target.friction),
                "{}",
                target.friction
            );
            light_targets += usize::from(target.mass_kg < 0.12);
            if let Shape::Box { size } = target.shape {
                assert!(size[0].min(size[1]) >= opening + 0.005 - 0.02 - 1e-6);
                narrow_targets += usize::from(size[0].min(size[1]) < opening);
            }
            for o in scene
                .objects
                .iter()
                .filter(|o| matches!(o.role, Role::Fixture | Role::Decoy))
            {
                let Shape::Box { size } = o.shape else {
                    panic!("training fixtures stay boxes (the cylinder is Table I's novel fixture)")
                };
                assert!((0.3..0.7).contains(&o.friction), "{}", o.friction);
                if o.anchored {
                    assert_eq!(o.mass_kg, 5.0);
                } else {
                    assert!((0.1..0.3).contains(&o.mass_kg), "{}", o.mass_kg);
                }
                thin_walls += usize::from(size[1] < 0.03 && size[0] > 0.12);
            }
            if generator == SceneGenerator::Phase3 {
                let of = |role| scene.objects.iter().find(|o| o.role == role).unwrap();
                let (fixture, decoy) = (of(Role::Fixture), of(Role::Decoy));
                assert_eq!((fixture.shape, fixture.color), (decoy.shape, decoy.color));
            }
        }
        assert!(
            thin_walls > 10 && light_targets > 10 && narrow_targets > 10,
            "thin walls {thin_walls}, light targets {light_targets}, narrow targets {narrow_targets}"
        );
    }

    #[test]
    fn paper_profile_fixtures_lie_where_pushes_reach() {
        let config = SimConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..100 {
            let scene = SceneGenerator::Phase1.generate(&config, &mut rng).unwrap();
            let (tx, ty) = centre_of(&scene, Role::Target);
            let (fx, fy) = centre_of(&scene, Role::Fixture);
            let angle = (fy - ty).atan2(fx - tx).to_degrees();
            assert!(
                (89.9..=180.1).contains(&angle),
                "fixture at {angle}° from the target"
            );
        }
    }
}
