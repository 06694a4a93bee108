//! Simulator configuration: workspace and heightmap, the perspective camera, physics, the Shovel-and-Grasp primitive,
//! rotations, episodes and rendering. Every threshold the simulator uses lives here.

use serde::{Deserialize, Serialize};

use fa_ddqn_check::{
    InvalidField, at_least, at_most, in_range, less_than, non_negative, positive, require,
};

use crate::camera::CameraConfig;
use crate::error::SimError;

/// Everything that parameterises the simulator. Deserialises from the `[sim]` table of a run
/// config; every field has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Workspace square and heightmap resolution.
    pub workspace: WorkspaceConfig,
    /// Rigid-body solver settings.
    pub physics: PhysicsConfig,
    /// The Shovel-and-Grasp primitive and its success rule.
    pub grasp: GraspConfig,
    /// The discrete rotations an action may use.
    pub rotations: RotationSet,
    /// Episode termination.
    pub episode: EpisodeConfig,
    /// Rendering options (noise, colours).
    pub render: RenderConfig,
    /// The perspective RGB-D camera ([`Env::observe_camera`](crate::Env::observe_camera)).
    pub camera: CameraConfig,
    /// What the built-in scene generators vary.
    pub generators: GeneratorConfig,
}

impl SimConfig {
    /// Checks every field; returns the first problem found, naming the field by its key in
    /// a run config (`sim.grasp.push_distance_m`).
    pub fn validate(&self) -> Result<(), SimError> {
        let ws = &self.workspace;
        positive("sim.workspace.size_m", ws.size_m)?;
        in_range("sim.workspace.resolution_px", ws.resolution_px, 8, 4096)?;
        let ph = &self.physics;
        positive("sim.physics.timestep_s", ph.timestep_s)?;
        at_most("sim.physics.timestep_s", ph.timestep_s, 0.02)
            .map_err(|e| e.because("longer steps make contacts unstable"))?;
        at_least("sim.physics.solver_iterations", ph.solver_iterations, 1)?;
        non_negative("sim.physics.gravity_m_s2", ph.gravity_m_s2)?;
        non_negative("sim.physics.table_friction", ph.table_friction)?;
        let g = &self.grasp;
        positive("sim.grasp.push_distance_m", g.push_distance_m)?;
        positive("sim.grasp.push_speed_m_s", g.push_speed_m_s)?;
        positive("sim.grasp.finger_width_m", g.finger_width_m)?;
        positive("sim.grasp.finger_thickness_m", g.finger_thickness_m)?;
        positive("sim.grasp.finger_height_m", g.finger_height_m)?;
        non_negative("sim.grasp.finger_clearance_m", g.finger_clearance_m)?;
        positive("sim.grasp.gripper_opening_m", g.gripper_opening_m)?;
        non_negative("sim.grasp.min_scoop_depth_m", g.min_scoop_depth_m)?;
        require(
            g.min_scoop_depth_m <= g.push_distance_m,
            "sim.grasp.min_scoop_depth_m",
            format!(
                "must not exceed sim.grasp.push_distance_m ({}), got {}",
                g.push_distance_m, g.min_scoop_depth_m
            ),
        )?;
        non_negative(
            "sim.grasp.pin_normal_tolerance_deg",
            g.pin_normal_tolerance_deg,
        )?;
        less_than(
            "sim.grasp.pin_normal_tolerance_deg",
            g.pin_normal_tolerance_deg,
            90.0,
        )?;
        non_negative("sim.grasp.pin_motion_tolerance_m", g.pin_motion_tolerance_m)?;
        non_negative("sim.grasp.contact_tolerance_m", g.contact_tolerance_m)?;
        non_negative("sim.grasp.block_speed_ratio", g.block_speed_ratio)?;
        less_than("sim.grasp.block_speed_ratio", g.block_speed_ratio, 1.0)?;
        at_least("sim.grasp.block_steps", g.block_steps, 1)?;
        self.rotations.validate()?;
        at_least("sim.episode.max_steps", self.episode.max_steps, 1)?;
        non_negative("sim.render.depth_noise_m", self.render.depth_noise_m)?;
        non_negative("sim.render.color_jitter", self.render.color_jitter)?;
        self.camera.validate()?;
        Ok(())
    }
}

/// The square workspace on the table, centred on the world origin, and its heightmap.
///
/// Pixel `(row, col)` covers the square whose centre is
/// `x = -size/2 + (col + 0.5)·px`, `y = size/2 - (row + 0.5)·px` with `px = size / resolution`:
/// the image shows the table from above with +x to the right and +y up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkspaceConfig {
    /// Side of the workspace square in metres (VPG: 0.448).
    pub size_m: f32,
    /// Heightmap side in pixels (VPG: 224, so 2 mm per pixel).
    pub resolution_px: usize,
}

impl Default for WorkspaceConfig {
    fn default() -> Self {
        Self {
            size_m: 0.448,
            resolution_px: 224,
        }
    }
}

impl WorkspaceConfig {
    /// Side of one pixel in metres.
    pub fn pixel_size(&self) -> f32 {
        self.size_m / self.resolution_px as f32
    }

    /// Half the workspace side in metres.
    pub fn half_size(&self) -> f32 {
        0.5 * self.size_m
    }

    /// World coordinates of the centre of pixel `(row, col)`.
    pub fn pixel_to_world(&self, row: usize, col: usize) -> (f32, f32) {
        let px = self.pixel_size();
        let h = self.half_size();
        (-h + (col as f32 + 0.5) * px, h - (row as f32 + 0.5) * px)
    }

    /// The pixel `(row, col)` containing world point `(x, y)`, if it lies in the workspace.
    pub fn world_to_pixel(&self, x: f32, y: f32) -> Option<(usize, usize)> {
        if !self.contains(x, y) {
            return None;
        }
        let px = self.pixel_size();
        let h = self.half_size();
        let n = self.resolution_px;
        let col = (((x + h) / px) as usize).min(n - 1);
        let row = (((h - y) / px) as usize).min(n - 1);
        Some((row, col))
    }

    /// Whether world point `(x, y)` lies inside the workspace square.
    pub fn contains(&self, x: f32, y: f32) -> bool {
        let h = self.half_size();
        x.is_finite() && y.is_finite() && x.abs() <= h && y.abs() <= h
    }
}

/// Rigid-body solver settings (rapier3d).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Fixed integration timestep in seconds.
    pub timestep_s: f32,
    /// Solver iterations per step (rapier's `num_solver_iterations`).
    pub solver_iterations: usize,
    /// Gravity magnitude, pointing down (−z).
    pub gravity_m_s2: f32,
    /// Friction coefficient of the table top.
    pub table_friction: f32,
    /// Steps simulated after a reset so that placed objects come to rest.
    pub settle_steps: usize,
    /// Steps simulated after each primitive, with the finger gone, before the next observation.
    pub post_action_settle_steps: usize,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            timestep_s: 1.0 / 240.0,
            solver_iterations: 8,
            gravity_m_s2: 9.81,
            table_friction: 0.5,
            settle_steps: 60,
            post_action_settle_steps: 60,
        }
    }
}

/// The Shovel-and-Grasp primitive and the rule that decides whether its lift succeeds.
///
/// A kinematic finger (a box `finger_thickness_m` along the push, `finger_width_m` across it,
/// `finger_height_m` tall, its bottom `finger_clearance_m` above the table) descends at
/// `p − push_distance_m·u(φ)` and moves at `push_speed_m_s` towards `p`. The finger stops
/// early when what it touches has not kept up with it (speed along the push below
/// `block_speed_ratio` of the finger's) for `block_steps` consecutive steps: it is blocked.
///
/// When the push ends (blocked or complete) the gripper closes and lifts. The lift succeeds
/// for the object the finger acted on (the first it touched) when all of these hold:
/// 1. the finger is still touching it (it was pushing it);
/// 2. it touches another object on the far side: the contact normal, pointing away from it,
///    lies within `pin_normal_tolerance_deg` of the push direction;
/// 3. that other object moved at most `pin_motion_tolerance_m` during the push (a sliding
///    decoy does not pin);
/// 4. at least `min_scoop_depth_m` of the push was left when the finger stopped (the finger
///    slides that far under the pinned object; a target met late is only partly scooped).
///
/// Touching means a contact point within `contact_tolerance_m`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspConfig {
    /// Push distance `d` in metres (TO-DQN code: 0.07).
    pub push_distance_m: f32,
    /// Finger speed during the push.
    pub push_speed_m_s: f32,
    /// Finger extent across the push direction.
    pub finger_width_m: f32,
    /// Finger extent along the push direction.
    pub finger_thickness_m: f32,
    /// Finger height.
    pub finger_height_m: f32,
    /// Gap between the finger's bottom and the table.
    pub finger_clearance_m: f32,
    /// Widest object the gripper could grasp without a fixture; targets are wider.
    pub gripper_opening_m: f32,
    /// Push distance that must remain after the finger is stopped by a pinned object.
    pub min_scoop_depth_m: f32,
    /// Largest angle between the pin contact normal and the push direction.
    pub pin_normal_tolerance_deg: f32,
    /// Largest motion of the pinning body during the push.
    pub pin_motion_tolerance_m: f32,
    /// Distance under which two shapes count as touching.
    pub contact_tolerance_m: f32,
    /// An object touched by the finger that moves slower than this fraction of the finger's
    /// speed along the push is holding the finger back.
    pub block_speed_ratio: f32,
    /// Consecutive held-back steps after which the finger stops.
    pub block_steps: usize,
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            push_distance_m: 0.07,
            push_speed_m_s: 0.1,
            finger_width_m: 0.02,
            finger_thickness_m: 0.01,
            finger_height_m: 0.05,
            finger_clearance_m: 0.001,
            gripper_opening_m: 0.085,
            min_scoop_depth_m: 0.015,
            pin_normal_tolerance_deg: 35.0,
            pin_motion_tolerance_m: 0.003,
            contact_tolerance_m: 0.002,
            block_speed_ratio: 0.3,
            block_steps: 4,
        }
    }
}

/// The discrete rotations φ of an action, with push direction `u(φ) = (−sin φ, cos φ)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "profile", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RotationSet {
    /// The paper's: 19 rotations over 0°–90° in 5° steps. Scene generators place fixtures
    /// where pushes in that quadrant (towards −x and +y) can reach them.
    #[default]
    Paper,
    /// 36 rotations over 0°–350° in 10° steps, fixtures anywhere.
    Full,
    /// `count` rotations from `start_deg` to `end_deg`, the end included when `include_end`.
    Custom {
        /// Number of rotations.
        count: usize,
        /// First angle in degrees.
        start_deg: f32,
        /// Last angle (or the open end of the range) in degrees.
        end_deg: f32,
        /// Whether `end_deg` itself is one of the rotations.
        include_end: bool,
    },
}

impl RotationSet {
    fn parts(&self) -> (usize, f32, f32, bool) {
        match *self {
            Self::Paper => (19, 0.0, 90.0, true),
            Self::Full => (36, 0.0, 360.0, false),
            Self::Custom {
                count,
                start_deg,
                end_deg,
                include_end,
            } => (count, start_deg, end_deg, include_end),
        }
    }

    fn validate(&self) -> Result<(), InvalidField> {
        let (count, start, end, include_end) = self.parts();
        require(
            count > 0 && (!include_end || count >= 2 || start == end),
            "sim.rotations.count",
            format!("must be at least 1 (2 with include_end), got {count}"),
        )?;
        require(
            start.is_finite() && end.is_finite() && end >= start && end - start <= 360.0,
            "sim.rotations.end_deg",
            format!("the range {start}..{end} must be finite, ascending and at most 360°"),
        )
    }

    /// Number of rotations.
    pub fn count(&self) -> usize {
        self.parts().0
    }

    /// Rotation `index` in degrees.
    pub fn angle_deg(&self, index: usize) -> f32 {
        let (count, start, end, include_end) = self.parts();
        let divisions = if include_end {
            count.saturating_sub(1).max(1)
        } else {
            count
        };
        start + (end - start) * index as f32 / divisions as f32
    }

    /// All rotations in degrees, in index order.
    pub fn angles_deg(&self) -> Vec<f32> {
        (0..self.count()).map(|i| self.angle_deg(i)).collect()
    }

    /// The range `[min, max]` of rotations in degrees.
    pub fn range_deg(&self) -> (f32, f32) {
        (self.angle_deg(0), self.angle_deg(self.count() - 1))
    }

    /// Index of the rotation nearest to `angle_deg` (modulo 360°).
    pub fn nearest_index(&self, angle_deg: f32) -> usize {
        let mut best = (0, f32::INFINITY);
        for i in 0..self.count() {
            let diff = (self.angle_deg(i) - angle_deg).rem_euclid(360.0);
            let dist = diff.min(360.0 - diff);
            if dist < best.1 {
                best = (i, dist);
            }
        }
        best.0
    }
}

/// What the built-in scene generators ([`SceneGenerator`](crate::SceneGenerator)) vary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct GeneratorConfig {
    /// How widely sizes, slants, masses and frictions are drawn.
    pub variety: GeneratorVariety,
    /// Where the `novel-fixture` generator puts its cylinder (`beside`: as the known
    /// fixtures; Table I's set takes `eval.novel_fixture` instead).
    pub novel_fixture: NovelFixturePlacement,
}

/// Where the `novel-fixture` generator puts its cylinder, the only fixture of its scenes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NovelFixturePlacement {
    /// Beside the target, 0.6–6 cm away in a direction the rotations push towards, as every
    /// known fixture is placed: one push can reach it.
    #[default]
    Beside,
    /// Anywhere in the workspace where it fits, uniformly: the paper's novel-fixture
    /// evaluation (Fig. 4: "a cylinder is always introduced as the fixture at random
    /// positions in the workspace"). With rotations that cover less than half a turn it
    /// can lie where no push leads.
    Anywhere,
}

/// How widely the generators draw what the shapes of their objects leave free.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum GeneratorVariety {
    /// The generators' table (module [`generators`](crate::generators)): parcels 0.15 kg with
    /// friction 0.5, walls 3–5 cm thick and 5–8 cm tall within ±14° of square to the push,
    /// boxes of 7–10 cm.
    #[default]
    Standard,
    /// Domain randomisation of the same layouts: parcels 2 cm below to 3 cm above the
    /// gripper opening per side, 0.08–0.35 kg, friction 0.25–0.7; walls 14–34 cm long,
    /// 1.5–5 cm thick, 3.5–9 cm tall within ±26° of square; boxes 5–10 cm, 4–9 cm tall;
    /// fixture and decoy friction 0.3–0.7, decoys 0.1–0.3 kg. Shapes stay boxes (the
    /// cylinder remains the novel fixture of Table I).
    Randomised,
}

impl GeneratorVariety {
    /// The name as written in a config.
    pub fn name(self) -> &'static str {
        match self {
            Self::Standard => "standard",
            Self::Randomised => "randomised",
        }
    }
}

/// Push direction `u(φ) = (−sin φ, cos φ)` for `phi` in radians.
pub fn push_direction(phi: f32) -> (f32, f32) {
    (-phi.sin(), phi.cos())
}

/// Episode termination.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeConfig {
    /// Steps after which an episode ends (the paper's K = 8).
    pub max_steps: u32,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self { max_steps: 8 }
    }
}

/// Rendering options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    /// Standard deviation of Gaussian noise added to each height pixel, metres (0: off).
    pub depth_noise_m: f32,
    /// Standard deviation of Gaussian noise added to each colour channel, in 0–255 units
    /// (0: off). Noise is per pixel, so identical objects stay statistically identical.
    pub color_jitter: f32,
    /// Colour of the bare table.
    pub table_color: [u8; 3],
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            depth_noise_m: 0.0,
            color_jitter: 0.0,
            table_color: [150, 150, 150],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_rotations_are_five_degree_steps_over_a_quadrant() {
        let r = RotationSet::Paper;
        assert_eq!(r.count(), 19);
        assert_eq!(r.angle_deg(0), 0.0);
        assert_eq!(r.angle_deg(1), 5.0);
        assert_eq!(r.angle_deg(18), 90.0);
        assert_eq!(r.nearest_index(47.0), 9);
    }

    #[test]
    fn full_rotations_cover_the_circle_without_repeating() {
        let r = RotationSet::Full;
        assert_eq!(r.count(), 36);
        assert_eq!(r.angle_deg(35), 350.0);
        assert_eq!(r.nearest_index(358.0), 0);
    }

    #[test]
    fn pixel_and_world_coordinates_round_trip() {
        let ws = WorkspaceConfig::default();
        assert!((ws.pixel_size() - 0.002).abs() < 1e-7);
        for &(row, col) in &[(0, 0), (223, 223), (10, 200), (111, 112)] {
            let (x, y) = ws.pixel_to_world(row, col);
            assert_eq!(ws.world_to_pixel(x, y), Some((row, col)));
        }
        let (x, y) = ws.pixel_to_world(0, 0);
        assert!(
            x < 0.0 && y > 0.0,
            "pixel (0, 0) is the top-left corner (−x, +y)"
        );
        assert_eq!(ws.world_to_pixel(0.3, 0.0), None);
    }

    #[test]
    fn push_direction_matches_the_paper() {
        let (ux, uy) = push_direction(0.0);
        assert!((ux - 0.0).abs() < 1e-6 && (uy - 1.0).abs() < 1e-6);
        let (ux, uy) = push_direction(std::f32::consts::FRAC_PI_2);
        assert!((ux + 1.0).abs() < 1e-6 && uy.abs() < 1e-6);
    }

    #[test]
    fn validation_names_the_field() {
        let mut c = SimConfig::default();
        c.validate().unwrap();
        c.grasp.push_distance_m = -1.0;
        let err = c.validate().unwrap_err();
        assert_eq!(
            err.to_string(),
            "invalid sim config: `sim.grasp.push_distance_m`: must be a positive number, got -1"
        );
        let c = SimConfig {
            rotations: RotationSet::Custom {
                count: 0,
                start_deg: 0.0,
                end_deg: 90.0,
                include_end: true,
            },
            ..SimConfig::default()
        };
        let SimError::Config(err) = c.validate().unwrap_err() else {
            panic!("a config error")
        };
        assert_eq!(err.field, "sim.rotations.count");
        assert_eq!(
            err.message,
            "must be at least 1 (2 with include_end), got 0"
        );
        let mut c = SimConfig::default();
        c.physics.timestep_s = 0.05;
        let message = c.validate().unwrap_err().to_string();
        assert!(
            message.contains("`sim.physics.timestep_s`: must be at most 0.02, got 0.05"),
            "{message}"
        );
        let mut c = SimConfig::default();
        c.grasp.block_speed_ratio = f32::NAN;
        assert!(c.validate().is_err(), "NaN is refused");
    }

    #[test]
    fn config_parses_from_toml_with_defaults_and_rejects_unknown_keys() {
        let c: SimConfig =
            toml::from_str("[grasp]\npush_distance_m = 0.05\n[rotations]\nprofile = \"full\"\n")
                .unwrap();
        assert_eq!(c.grasp.push_distance_m, 0.05);
        assert_eq!(c.rotations, RotationSet::Full);
        assert_eq!(c.workspace, WorkspaceConfig::default());
        let err = toml::from_str::<SimConfig>("[grasp]\npush_distanse_m = 0.05\n").unwrap_err();
        assert!(err.to_string().contains("push_distanse_m"), "{err}");
    }
}
