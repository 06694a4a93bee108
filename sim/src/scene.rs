//! Scenes as data: the objects on the table, their shapes, materials, roles and placement.
//!
//! A scene file is TOML with one `[[objects]]` table per object:
//!
//! ```toml
//! [[objects]]
//! name = "parcel"
//! role = "target"                      # target | fixture | decoy | clutter
//! shape = { kind = "box", size = [0.10, 0.09, 0.015] }   # metres, x y z
//! placement = { kind = "fixed", x = 0.02, y = -0.03, yaw_deg = 10 }
//! mass_kg = 0.15
//! friction = 0.5
//! color = [40, 40, 45]
//! anchored = false
//!
//! [[objects]]
//! name = "wall"
//! role = "fixture"
//! shape = { kind = "box", size = [0.25, 0.04, 0.06] }
//! placement = { kind = "random", x = [-0.1, 0.0], y = [0.08, 0.12], yaw_deg = [-10, 10] }
//! anchored = true
//! ```
//!
//! Shapes: `box` (`size = [x, y, z]`), `cylinder` (`radius`, `height`), `disk` (a plate:
//! `radius`, `thickness`). Placement: `fixed` (`x`, `y`, `yaw_deg`) or `random` (ranges
//! `x`, `y`, `yaw_deg`, sampled from the episode seed until the object fits).

use std::path::Path;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::WorkspaceConfig;
use crate::error::{SceneError, SimError};

/// What an object is for. Ground truth: learning code must not read it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// The flat object to grasp.
    Target,
    /// An object the target can be pinned against (normally anchored).
    Fixture,
    /// An object that looks like a fixture but slides.
    Decoy,
    /// Anything else.
    Clutter,
}

impl Role {
    /// The role as one word, as CSV files spell it (its serde name, as in scene files).
    pub fn name(self) -> &'static str {
        match self {
            Self::Target => "target",
            Self::Fixture => "fixture",
            Self::Decoy => "decoy",
            Self::Clutter => "clutter",
        }
    }
}

/// The solid shape of an object. Objects rest on the table with their local z axis up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Shape {
    /// A cuboid with full extents `size = [x, y, z]` in metres.
    Box {
        /// Full extents along the object's local x, y and z.
        size: [f32; 3],
    },
    /// An upright cylinder.
    Cylinder {
        /// Radius in metres.
        radius: f32,
        /// Height in metres.
        height: f32,
    },
    /// A flat disk (plate).
    Disk {
        /// Radius in metres.
        radius: f32,
        /// Thickness in metres.
        thickness: f32,
    },
}

impl Shape {
    /// Full height of the shape resting on the table.
    pub fn height(&self) -> f32 {
        match *self {
            Shape::Box { size } => size[2],
            Shape::Cylinder { height, .. } => height,
            Shape::Disk { thickness, .. } => thickness,
        }
    }

    /// Half extents of the bounding box in the object's frame.
    pub fn half_extents(&self) -> [f32; 3] {
        match *self {
            Shape::Box { size } => [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0],
            Shape::Cylinder { radius, height } => [radius, radius, height / 2.0],
            Shape::Disk { radius, thickness } => [radius, radius, thickness / 2.0],
        }
    }

    /// The narrowest horizontal width of the shape.
    pub fn min_width(&self) -> f32 {
        match *self {
            Shape::Box { size } => size[0].min(size[1]),
            Shape::Cylinder { radius, .. } | Shape::Disk { radius, .. } => 2.0 * radius,
        }
    }

    fn validate(&self) -> Result<(), SceneError> {
        let check = |field: &str, v: f32| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(
                    SceneError::new(format!("must be a positive length in metres, got {v}"))
                        .field(format!("shape.{field}")),
                )
            }
        };
        match *self {
            Shape::Box { size } => {
                for (axis, v) in ["size[0]", "size[1]", "size[2]"].iter().zip(size) {
                    check(axis, v)?;
                }
            }
            Shape::Cylinder { radius, height } => {
                check("radius", radius)?;
                check("height", height)?;
            }
            Shape::Disk { radius, thickness } => {
                check("radius", radius)?;
                check("thickness", thickness)?;
            }
        }
        Ok(())
    }
}

/// Where an object goes on the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Placement {
    /// An exact pose: centre `(x, y)` in metres and yaw in degrees.
    Fixed {
        /// Centre x.
        x: f32,
        /// Centre y.
        y: f32,
        /// Yaw about the vertical axis.
        #[serde(default)]
        yaw_deg: f32,
    },
    /// A pose sampled uniformly from ranges, retried until the object fits.
    Random {
        /// Range of centre x.
        x: [f32; 2],
        /// Range of centre y.
        y: [f32; 2],
        /// Range of yaw.
        #[serde(default = "full_turn")]
        yaw_deg: [f32; 2],
    },
}

fn full_turn() -> [f32; 2] {
    [0.0, 360.0]
}

fn default_mass() -> f32 {
    0.1
}

fn default_friction() -> f32 {
    0.5
}

fn default_color() -> [u8; 3] {
    [200, 200, 200]
}

/// One object of a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// A name for messages and files; unique within the scene.
    pub name: String,
    /// Ground-truth role.
    pub role: Role,
    /// Solid shape.
    pub shape: Shape,
    /// Where it goes.
    pub placement: Placement,
    /// Mass in kilograms (ignored when anchored).
    #[serde(default = "default_mass")]
    pub mass_kg: f32,
    /// Friction coefficient.
    #[serde(default = "default_friction")]
    pub friction: f32,
    /// Flat colour, RGB.
    #[serde(default = "default_color")]
    pub color: [u8; 3],
    /// Fixed to the table (cannot move).
    #[serde(default)]
    pub anchored: bool,
}

/// A scene: the objects on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    /// The objects, in the order they are placed.
    pub objects: Vec<ObjectSpec>,
}

/// A placed object: its spec with a concrete pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedObject {
    /// The object.
    pub spec: ObjectSpec,
    /// Centre x in metres.
    pub x: f32,
    /// Centre y in metres.
    pub y: f32,
    /// Yaw in radians.
    pub yaw: f32,
}

/// How many poses a `random` placement tries before giving up.
const PLACEMENT_ATTEMPTS: usize = 500;

impl SceneSpec {
    /// Reads and validates a scene file. Errors name the file, object and field.
    pub fn from_file(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            action: "cannot read scene file",
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml_str(&text).map_err(|e| SimError::Scene(e.in_file(path)))
    }

    /// Parses and validates a scene from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, SceneError> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| SceneError::new(format!("not valid TOML: {e}")))?;
        for key in table.keys() {
            if key != "objects" {
                return Err(SceneError::new(
                    "unknown top-level key; only `[[objects]]` is allowed",
                )
                .field(key.clone()));
            }
        }
        let Some(objects) = table.get("objects") else {
            return Err(SceneError::new("the scene has no `[[objects]]`").field("objects"));
        };
        let toml::Value::Array(objects) = objects else {
            return Err(
                SceneError::new("must be an array of tables (`[[objects]]`)").field("objects"),
            );
        };
        let mut specs = Vec::with_capacity(objects.len());
        for (index, value) in objects.iter().enumerate() {
            let label = value
                .get("name")
                .and_then(toml::Value::as_str)
                .map_or_else(|| format!("#{index}"), str::to_owned);
            let spec: ObjectSpec =
                serde_path_to_error::deserialize(value.clone()).map_err(|e| {
                    let field = e.path().to_string();
                    let err = SceneError::new(e.into_inner().to_string()).object(label.clone());
                    if field == "." { err } else { err.field(field) }
                })?;
            specs.push(spec);
        }
        let scene = SceneSpec { objects: specs };
        scene.validate()?;
        Ok(scene)
    }

    /// Serialises the scene as TOML (the format [`SceneSpec::from_toml_str`] reads).
    pub fn to_toml(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// Checks values and roles: positive sizes and masses, unique names, exactly one target,
    /// which must be free to move.
    pub fn validate(&self) -> Result<(), SceneError> {
        let mut targets = 0;
        for (index, object) in self.objects.iter().enumerate() {
            let label = if object.name.is_empty() {
                format!("#{index}")
            } else {
                object.name.clone()
            };
            let in_object = |e: SceneError| e.object(label.clone());
            if object.name.trim().is_empty() {
                return Err(in_object(
                    SceneError::new("must not be empty").field("name"),
                ));
            }
            if self.objects[..index].iter().any(|o| o.name == object.name) {
                return Err(in_object(
                    SceneError::new("is used by an earlier object").field("name"),
                ));
            }
            object.shape.validate().map_err(in_object)?;
            let valid_mass = object.mass_kg.is_finite() && object.mass_kg > 0.0;
            if !object.anchored && !valid_mass {
                return Err(in_object(
                    SceneError::new(format!(
                        "must be positive for a free object, got {}",
                        object.mass_kg
                    ))
                    .field("mass_kg"),
                ));
            }
            if !(object.friction.is_finite() && object.friction >= 0.0) {
                return Err(in_object(
                    SceneError::new(format!("must be non-negative, got {}", object.friction))
                        .field("friction"),
                ));
            }
            validate_placement(&object.placement).map_err(in_object)?;
            if object.role == Role::Target {
                targets += 1;
                if object.anchored {
                    return Err(in_object(
                        SceneError::new("the target must be free to move").field("anchored"),
                    ));
                }
            }
        }
        match targets {
            1 => Ok(()),
            0 => {
                Err(SceneError::new("the scene has no object with role = \"target\"").field("role"))
            }
            n => Err(
                SceneError::new(format!("the scene has {n} targets; exactly one is allowed"))
                    .field("role"),
            ),
        }
    }

    /// Resolves every placement to a pose inside the workspace with no overlaps, in object
    /// order. `random` placements draw from `rng`.
    pub fn place(
        &self,
        workspace: &WorkspaceConfig,
        rng: &mut impl Rng,
    ) -> Result<Vec<PlacedObject>, SceneError> {
        let mut placed: Vec<PlacedObject> = Vec::with_capacity(self.objects.len());
        for object in &self.objects {
            let candidate = |x: f32, y: f32, yaw: f32| PlacedObject {
                spec: object.clone(),
                x,
                y,
                yaw,
            };
            match object.placement {
                Placement::Fixed { x, y, yaw_deg } => {
                    let p = candidate(x, y, yaw_deg.to_radians());
                    let fp = p.footprint();
                    if !fp.inside_square(workspace.half_size(), 0.0) {
                        return Err(SceneError::new(format!(
                            "the object at ({x}, {y}) does not fit inside the {} m workspace",
                            workspace.size_m
                        ))
                        .object(&object.name)
                        .field("placement"));
                    }
                    if let Some(other) = placed.iter().find(|o| o.footprint().overlaps(&fp, 0.0)) {
                        return Err(SceneError::new(format!(
                            "overlaps object `{}`",
                            other.spec.name
                        ))
                        .object(&object.name)
                        .field("placement"));
                    }
                    placed.push(p);
                }
                Placement::Random { x, y, yaw_deg } => {
                    let found = (0..PLACEMENT_ATTEMPTS).find_map(|_| {
                        let p = candidate(
                            sample(rng, x),
                            sample(rng, y),
                            sample(rng, yaw_deg).to_radians(),
                        );
                        let fp = p.footprint();
                        let fits = fp.inside_square(workspace.half_size(), 0.0)
                            && placed
                                .iter()
                                .all(|o| !o.footprint().overlaps(&fp, MIN_GAP_M));
                        fits.then_some(p)
                    });
                    let Some(p) = found else {
                        return Err(SceneError::new(format!(
                            "cannot be placed: no pose in the given ranges fits inside the workspace \
                             without overlapping another object after {PLACEMENT_ATTEMPTS} attempts"
                        ))
                        .object(&object.name)
                        .field("placement"));
                    };
                    placed.push(p);
                }
            }
        }
        Ok(placed)
    }
}

/// Clearance kept between randomly placed objects.
const MIN_GAP_M: f32 = 0.005;

/// A uniform draw from `range` (its lower end when it is empty).
pub(crate) fn sample(rng: &mut impl Rng, range: [f32; 2]) -> f32 {
    if range[1] > range[0] {
        rng.random_range(range[0]..range[1])
    } else {
        range[0]
    }
}

fn validate_placement(placement: &Placement) -> Result<(), SceneError> {
    let finite = |field: &str, values: &[f32]| {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(SceneError::new("must be finite").field(format!("placement.{field}")))
        }
    };
    match *placement {
        Placement::Fixed { x, y, yaw_deg } => {
            finite("x", &[x])?;
            finite("y", &[y])?;
            finite("yaw_deg", &[yaw_deg])
        }
        Placement::Random { x, y, yaw_deg } => {
            for (field, range) in [("x", x), ("y", y), ("yaw_deg", yaw_deg)] {
                finite(field, &range)?;
                if range[1] < range[0] {
                    return Err(SceneError::new(format!(
                        "range must be [min, max] with min <= max, got [{}, {}]",
                        range[0], range[1]
                    ))
                    .field(format!("placement.{field}")));
                }
            }
            Ok(())
        }
    }
}

impl PlacedObject {
    /// The spec with its placement replaced by the pose it was given.
    pub fn resolved_spec(&self) -> ObjectSpec {
        ObjectSpec {
            placement: Placement::Fixed {
                x: self.x,
                y: self.y,
                yaw_deg: self.yaw.to_degrees(),
            },
            ..self.spec.clone()
        }
    }

    /// The object's outline on the table.
    pub fn footprint(&self) -> Footprint {
        Footprint::of(&self.spec.shape, self.x, self.y, self.yaw)
    }
}

/// The outline of an object on the table plane: a rotated rectangle or a circle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Footprint {
    /// Rectangle with centre, half extents and yaw.
    Rect {
        /// Centre.
        center: [f32; 2],
        /// Half extents along the local axes.
        half: [f32; 2],
        /// Yaw in radians.
        yaw: f32,
    },
    /// Circle with centre and radius.
    Circle {
        /// Centre.
        center: [f32; 2],
        /// Radius.
        radius: f32,
    },
}

impl Footprint {
    /// Footprint of `shape` at centre `(x, y)` and `yaw`.
    pub fn of(shape: &Shape, x: f32, y: f32, yaw: f32) -> Self {
        match *shape {
            Shape::Box { size } => Footprint::Rect {
                center: [x, y],
                half: [size[0] / 2.0, size[1] / 2.0],
                yaw,
            },
            Shape::Cylinder { radius, .. } | Shape::Disk { radius, .. } => Footprint::Circle {
                center: [x, y],
                radius,
            },
        }
    }

    /// Centre of the outline.
    pub fn center(&self) -> [f32; 2] {
        match *self {
            Footprint::Rect { center, .. } | Footprint::Circle { center, .. } => center,
        }
    }

    /// Half the outline's extent along unit direction `dir` (its support distance).
    pub fn extent_along(&self, dir: [f32; 2]) -> f32 {
        match *self {
            Footprint::Rect { half, yaw, .. } => {
                let (s, c) = yaw.sin_cos();
                let along_x = dir[0] * c + dir[1] * s;
                let along_y = -dir[0] * s + dir[1] * c;
                half[0] * along_x.abs() + half[1] * along_y.abs()
            }
            Footprint::Circle { radius, .. } => radius,
        }
    }

    /// Whether the outline lies inside the square `|x|, |y| <= half - margin`.
    pub fn inside_square(&self, half: f32, margin: f32) -> bool {
        let c = self.center();
        let limit = half - margin;
        c[0] + self.extent_along([1.0, 0.0]) <= limit
            && c[0] - self.extent_along([1.0, 0.0]) >= -limit
            && c[1] + self.extent_along([0.0, 1.0]) <= limit
            && c[1] - self.extent_along([0.0, 1.0]) >= -limit
    }

    /// Whether two outlines come closer than `gap` (separating-axis test; for a circle the
    /// axis towards the nearest point of the rectangle).
    pub fn overlaps(&self, other: &Footprint, gap: f32) -> bool {
        let a = self.center();
        let b = other.center();
        let d = [b[0] - a[0], b[1] - a[1]];
        let mut axes: Vec<[f32; 2]> = Vec::with_capacity(5);
        for fp in [self, other] {
            if let Footprint::Rect { yaw, .. } = *fp {
                let (s, c) = yaw.sin_cos();
                axes.push([c, s]);
                axes.push([-s, c]);
            }
        }
        let circle_axis = |circle: [f32; 2], rect: &Footprint| -> Option<[f32; 2]> {
            let p = rect.closest_point(circle);
            let v = [circle[0] - p[0], circle[1] - p[1]];
            let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
            (n > 1e-9).then(|| [v[0] / n, v[1] / n])
        };
        match (self, other) {
            (Footprint::Circle { .. }, Footprint::Circle { .. }) => {
                let n = (d[0] * d[0] + d[1] * d[1]).sqrt();
                axes.push(if n > 1e-9 {
                    [d[0] / n, d[1] / n]
                } else {
                    [1.0, 0.0]
                });
            }
            (Footprint::Circle { center, .. }, rect @ Footprint::Rect { .. })
            | (rect @ Footprint::Rect { .. }, Footprint::Circle { center, .. }) => {
                axes.extend(circle_axis(*center, rect));
            }
            _ => {}
        }
        axes.iter().all(|axis| {
            let dist = (d[0] * axis[0] + d[1] * axis[1]).abs();
            dist < self.extent_along(*axis) + other.extent_along(*axis) + gap
        })
    }

    /// The point of the outline (boundary or inside) nearest to `p`.
    pub fn closest_point(&self, p: [f32; 2]) -> [f32; 2] {
        match *self {
            Footprint::Rect { center, half, yaw } => {
                let (s, c) = yaw.sin_cos();
                let d = [p[0] - center[0], p[1] - center[1]];
                let lx = (d[0] * c + d[1] * s).clamp(-half[0], half[0]);
                let ly = (-d[0] * s + d[1] * c).clamp(-half[1], half[1]);
                [center[0] + lx * c - ly * s, center[1] + lx * s + ly * c]
            }
            Footprint::Circle { center, radius } => {
                let d = [p[0] - center[0], p[1] - center[1]];
                let n = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-9);
                [center[0] + d[0] / n * radius, center[1] + d[1] / n * radius]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_roles_name_is_its_serde_name() {
        #[derive(Serialize)]
        struct Row {
            role: Role,
        }
        for role in [Role::Target, Role::Fixture, Role::Decoy, Role::Clutter] {
            let toml = toml::to_string(&Row { role }).expect("a row serialises");
            assert_eq!(toml.trim(), format!("role = \"{}\"", role.name()));
        }
    }
    use proptest::prelude::*;

    const GOOD: &str = r#"
[[objects]]
name = "parcel"
role = "target"
shape = { kind = "box", size = [0.10, 0.09, 0.015] }
placement = { kind = "fixed", x = 0.0, y = 0.0, yaw_deg = 0 }

[[objects]]
name = "wall"
role = "fixture"
anchored = true
shape = { kind = "box", size = [0.25, 0.04, 0.06] }
placement = { kind = "random", x = [-0.05, 0.05], y = [0.1, 0.15], yaw_deg = [-5, 5] }
"#;

    #[test]
    fn parses_a_good_scene_and_round_trips_it() {
        let scene = SceneSpec::from_toml_str(GOOD).unwrap();
        assert_eq!(scene.objects.len(), 2);
        assert_eq!(scene.objects[0].mass_kg, 0.1, "default mass");
        let again = SceneSpec::from_toml_str(&scene.to_toml()).unwrap();
        assert_eq!(scene, again);
    }

    fn error_of(text: &str) -> SceneError {
        SceneSpec::from_toml_str(text).unwrap_err()
    }

    #[test]
    fn negative_size_names_object_and_field() {
        let e = error_of(&GOOD.replace("0.25, 0.04, 0.06", "0.25, -0.04, 0.06"));
        assert_eq!(e.object.as_deref(), Some("wall"));
        assert_eq!(e.field.as_deref(), Some("shape.size[1]"));
    }

    #[test]
    fn unknown_shape_names_object_and_field() {
        let e = error_of(&GOOD.replace(
            "kind = \"box\", size = [0.25",
            "kind = \"sphere\", size = [0.25",
        ));
        assert_eq!(e.object.as_deref(), Some("wall"));
        assert_eq!(e.field.as_deref(), Some("shape.kind"));
        assert!(e.message.contains("sphere"), "{e}");
    }

    #[test]
    fn missing_target_is_refused() {
        let e = error_of(&GOOD.replace("role = \"target\"", "role = \"clutter\""));
        assert!(e.message.contains("no object with role"), "{e}");
    }

    #[test]
    fn unknown_field_names_it() {
        let e = error_of(&GOOD.replace("anchored = true", "anchord = true"));
        assert_eq!(e.object.as_deref(), Some("wall"));
        assert!(e.message.contains("anchord"), "{e}");
    }

    #[test]
    fn overlapping_fixed_objects_cannot_be_placed() {
        let text = GOOD.replace(
            "{ kind = \"random\", x = [-0.05, 0.05], y = [0.1, 0.15], yaw_deg = [-5, 5] }",
            "{ kind = \"fixed\", x = 0.01, y = 0.0 }",
        );
        let scene = SceneSpec::from_toml_str(&text).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let e = scene
            .place(&WorkspaceConfig::default(), &mut rng)
            .unwrap_err();
        assert_eq!(e.object.as_deref(), Some("wall"));
        assert!(e.message.contains("overlaps object `parcel`"), "{e}");
    }

    #[test]
    fn impossible_random_placement_is_refused() {
        let text = GOOD.replace("y = [0.1, 0.15]", "y = [0.3, 0.4]");
        let scene = SceneSpec::from_toml_str(&text).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let e = scene
            .place(&WorkspaceConfig::default(), &mut rng)
            .unwrap_err();
        assert!(e.message.contains("cannot be placed"), "{e}");
    }

    use rand::SeedableRng;

    fn rect(x: f32, y: f32, hx: f32, hy: f32, yaw: f32) -> Footprint {
        Footprint::Rect {
            center: [x, y],
            half: [hx, hy],
            yaw,
        }
    }

    #[test]
    fn footprints_detect_overlap_and_separation() {
        assert!(rect(0.0, 0.0, 0.05, 0.05, 0.0).overlaps(&rect(0.09, 0.0, 0.05, 0.05, 0.0), 0.0));
        assert!(!rect(0.0, 0.0, 0.05, 0.05, 0.0).overlaps(&rect(0.11, 0.0, 0.05, 0.05, 0.0), 0.0));
        // A rotated square reaches further along the diagonal.
        assert!(rect(0.0, 0.0, 0.05, 0.05, 0.785).overlaps(&rect(0.11, 0.0, 0.05, 0.05, 0.0), 0.0));
        let circle = Footprint::Circle {
            center: [0.0, 0.1],
            radius: 0.03,
        };
        assert!(!circle.overlaps(&rect(0.0, 0.0, 0.05, 0.05, 0.0), 0.0));
        assert!(circle.overlaps(&rect(0.0, 0.0, 0.05, 0.08, 0.0), 0.0));
        // Corner case: the circle is near the corner but outside it.
        let near_corner = Footprint::Circle {
            center: [0.07, 0.07],
            radius: 0.025,
        };
        assert!(!near_corner.overlaps(&rect(0.0, 0.0, 0.05, 0.05, 0.0), 0.0));
    }

    proptest! {
        #[test]
        fn overlap_is_symmetric(
            ax in -0.2f32..0.2, ay in -0.2f32..0.2, bx in -0.2f32..0.2, by in -0.2f32..0.2,
            ayaw in 0f32..6.3, byaw in 0f32..6.3, r in 0.01f32..0.08,
        ) {
            let a = rect(ax, ay, 0.05, 0.02, ayaw);
            let b = rect(bx, by, 0.03, 0.04, byaw);
            let c = Footprint::Circle { center: [bx, by], radius: r };
            prop_assert_eq!(a.overlaps(&b, 0.0), b.overlaps(&a, 0.0));
            prop_assert_eq!(a.overlaps(&c, 0.0), c.overlaps(&a, 0.0));
        }

        #[test]
        fn separated_centres_never_overlap(
            ax in -0.2f32..0.2, ay in -0.2f32..0.2, yaw in 0f32..6.3, dir in 0f32..6.3,
        ) {
            let a = rect(ax, ay, 0.05, 0.02, yaw);
            // Circumradius of both shapes is below 0.06: centres 0.13 apart are separate.
            let b = rect(ax + 0.13 * dir.cos(), ay + 0.13 * dir.sin(), 0.03, 0.04, -yaw);
            prop_assert!(!a.overlaps(&b, 0.0));
        }
    }
}
