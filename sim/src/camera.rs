//! A perspective RGB-D camera: pinhole intrinsics, a pose in the table frame, and frames
//! rendered from the physics state with the noise and missing pixels of a stereo depth
//! camera.
//!
//! # Frames and units
//! - **Table frame** (the world): metres, origin at the centre of the workspace square on the
//!   table top, +x to the right and +y away from the viewer in the heightmap, +z up.
//! - **Camera frame** (OpenCV's): origin at the optical centre, +x along image columns
//!   (right), +y along image rows (down), +z along the optical axis (into the scene).
//! - **Pixels**: `(u, v)` = (column, row); integer coordinates are pixel *centres*, so the
//!   ray through pixel `(u, v)` is `((u − cx)/fx, (v − cy)/fy, 1)` in the camera frame.
//! - **Depth**: the camera-frame z of the surface point (not the ray length), metres, as depth
//!   cameras report it; `0` marks a missing pixel.
//! - **Pose**: camera → table, `p_table = R · p_camera + t`; `t` is the optical centre in the
//!   table frame and R's columns are the camera axes in the table frame. A calibration that
//!   gives table → camera (`solvePnP`'s `R_tc, t_tc`) inverts to `R = R_tcᵀ`, `t = −R_tcᵀ t_tc`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use fa_ddqn_check::{InvalidField, at_least, at_most, in_range, less_than, positive, require};

/// Pinhole intrinsics of an undistorted image (OpenCV convention, pixel centres at integers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraIntrinsics {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point, x (column), pixels.
    pub cx: f32,
    /// Principal point, y (row), pixels.
    pub cy: f32,
}

impl Default for CameraIntrinsics {
    /// 640 × 480 with a 60° horizontal field of view (46.8° vertical), square pixels and the
    /// principal point at the image centre: the depth stream of a common RGB-D camera.
    fn default() -> Self {
        Self::with_horizontal_fov(640, 480, 60.0)
    }
}

impl CameraIntrinsics {
    /// Square pixels, the principal point at the centre, and the given horizontal field of
    /// view in degrees.
    pub fn with_horizontal_fov(width: usize, height: usize, fov_deg: f32) -> Self {
        let f = 0.5 * width as f32 / (0.5 * fov_deg.to_radians()).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * (width as f32 - 1.0),
            cy: 0.5 * (height as f32 - 1.0),
        }
    }

    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width * self.height
    }

    /// Horizontal field of view, degrees.
    pub fn horizontal_fov_deg(&self) -> f32 {
        2.0 * (0.5 * self.width as f32 / self.fx).atan().to_degrees()
    }

    /// The camera-frame ray through pixel `(u, v)`, scaled to z = 1 (so a point at depth d
    /// is `d · ray`).
    pub fn ray(&self, u: f32, v: f32) -> [f32; 3] {
        [(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0]
    }

    /// Checks the intrinsics; `prefix` names their table (`sim.camera.intrinsics`).
    pub fn validate(&self, prefix: &str) -> Result<(), InvalidField> {
        in_range(format!("{prefix}.width"), self.width, 8, 8192)?;
        in_range(format!("{prefix}.height"), self.height, 8, 8192)?;
        positive(format!("{prefix}.fx"), self.fx)?;
        positive(format!("{prefix}.fy"), self.fy)?;
        for (key, value, side) in [("cx", self.cx, self.width), ("cy", self.cy, self.height)] {
            require(
                value.is_finite() && (-0.5..=side as f32 - 0.5).contains(&value),
                format!("{prefix}.{key}"),
                format!(
                    "must lie within the image (−0.5 to {}), got {value}",
                    side as f32 - 0.5
                ),
            )?;
        }
        Ok(())
    }
}

/// Where the camera is: camera → table, `p_table = rotation · p_camera + translation_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraPose {
    /// Row-major 3 × 3 rotation; its columns are the camera's x, y, z axes in the table frame.
    pub rotation: [[f32; 3]; 3],
    /// The optical centre in the table frame, metres.
    pub translation_m: [f32; 3],
}

/// Largest deviation from orthonormality a pose's rotation may have (entries of RᵀR − I).
const ORTHONORMAL_TOLERANCE: f32 = 1e-3;

impl CameraPose {
    /// A camera at `position` whose optical axis passes through `target`, its image rows
    /// running from the far side down to the near side (image x stays horizontal). Looking
    /// straight down, image up is +y. `None` when the two points coincide.
    pub fn look_at(position: [f32; 3], target: [f32; 3]) -> Option<Self> {
        let z = normalize(sub(target, position))?;
        let x = normalize(cross(z, [0.0, 0.0, 1.0]))
            .or_else(|| normalize(cross(z, [0.0, 1.0, 0.0])))?;
        let y = cross(z, x);
        Some(Self {
            rotation: [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]],
            translation_m: position,
        })
    }

    /// A camera-frame point in the table frame.
    pub fn to_table(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        let t = self.translation_m;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }

    /// A camera-frame direction in the table frame (rotation only).
    pub fn direction_to_table(&self, d: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }

    /// Checks that the rotation is a proper rotation (orthonormal, determinant +1) and every
    /// value finite; `field` names the pose.
    pub fn validate(&self, field: &str) -> Result<(), InvalidField> {
        let r = &self.rotation;
        let finite = r
            .iter()
            .flatten()
            .chain(&self.translation_m)
            .all(|v| v.is_finite());
        require(finite, field, "every entry must be a finite number")?;
        let mut worst = 0.0f32;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
                worst = worst.max((dot - if i == j { 1.0 } else { 0.0 }).abs());
            }
        }
        let columns = |j: usize| [r[0][j], r[1][j], r[2][j]];
        let det = dot(cross(columns(0), columns(1)), columns(2));
        require(
            worst <= ORTHONORMAL_TOLERANCE && det > 0.0,
            field,
            format!(
                "the rotation must be orthonormal with determinant +1 (largest |RᵀR − I| entry \
                 {worst:.2e}, determinant {det:.4})"
            ),
        )
    }
}

/// One RGB-D frame: what a depth camera delivers, with its calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// The camera's intrinsics.
    pub intrinsics: CameraIntrinsics,
    /// The camera's pose in the table frame.
    pub pose: CameraPose,
    /// Colour, RGB interleaved, row-major, `width × height × 3` bytes.
    pub rgb: Vec<u8>,
    /// Depth (camera-frame z) in metres, row-major; `0` (or any non-finite or negative
    /// value) is a missing pixel.
    pub depth: Vec<f32>,
}

impl RgbdFrame {
    /// Checks the intrinsics, the pose and that both images have the intrinsics' size.
    pub fn validate(&self) -> Result<(), InvalidField> {
        self.intrinsics.validate("frame.intrinsics")?;
        self.pose.validate("frame.pose")?;
        let n = self.intrinsics.pixel_count();
        require(
            self.rgb.len() == 3 * n,
            "frame.rgb",
            format!(
                "must hold 3 × {} × {} = {} bytes, got {}",
                self.intrinsics.width,
                self.intrinsics.height,
                3 * n,
                self.rgb.len()
            ),
        )?;
        require(
            self.depth.len() == n,
            "frame.depth",
            format!(
                "must hold {} × {} = {n} values, got {}",
                self.intrinsics.width,
                self.intrinsics.height,
                self.depth.len()
            ),
        )
    }

    /// Pixels with a valid depth.
    pub fn valid_depth_count(&self) -> usize {
        self.depth
            .iter()
            .filter(|d| d.is_finite() && **d > 0.0)
            .count()
    }
}

/// The simulated camera: `[sim.camera]` of a run config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Pinhole intrinsics.
    pub intrinsics: CameraIntrinsics,
    /// Optical centre in the table frame, metres.
    pub position_m: [f32; 3],
    /// A point on the optical axis (table frame, metres). Give this or `rotation`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub look_at_m: Option<[f32; 3]>,
    /// Camera → table rotation, row-major (its columns are the camera axes in the table
    /// frame), as a calibration gives it. Give this or `look_at_m`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotation: Option<[[f32; 3]; 3]>,
    /// Depth noise: a Gaussian of standard deviation `depth_noise_m_at_1m · z²` (stereo
    /// depth error grows with the square of the distance z, metres). 0: off.
    pub depth_noise_m_at_1m: f32,
    /// Fraction of pixels missing at random (depth 0).
    pub missing_fraction: f32,
    /// Fraction of the pixels beside a depth edge that are missing: stereo matching fails
    /// where a surface occludes another.
    pub edge_missing_fraction: f32,
    /// A depth step between neighbouring pixels at least this large is an edge (metres).
    pub edge_jump_m: f32,
    /// Nearest and farthest depth the camera measures (metres); beyond either, depth 0.
    pub range_m: [f32; 2],
}

impl Default for CameraConfig {
    /// 640 × 480, 60° horizontal field of view, 0.6 m above the table and 0.2 m in front of
    /// the workspace's centre, looking at it (tilted 18.4° from vertical); depth noise 1.1 mm
    /// at 0.65 m, 0.5 % of pixels missing at random and half of those beside a depth edge.
    fn default() -> Self {
        Self {
            intrinsics: CameraIntrinsics::default(),
            position_m: [0.0, -0.2, 0.6],
            look_at_m: Some([0.0, 0.0, 0.0]),
            rotation: None,
            depth_noise_m_at_1m: 0.0025,
            missing_fraction: 0.005,
            edge_missing_fraction: 0.5,
            edge_jump_m: 0.01,
            range_m: [0.2, 3.0],
        }
    }
}

impl CameraConfig {
    /// The camera's pose, from `look_at_m` or `rotation`.
    pub fn pose(&self) -> Result<CameraPose, InvalidField> {
        match (self.look_at_m, self.rotation) {
            (Some(target), None) => CameraPose::look_at(self.position_m, target).ok_or_else(|| {
                InvalidField::new(
                    "sim.camera.look_at_m",
                    "must differ from sim.camera.position_m".to_string(),
                )
            }),
            (None, Some(rotation)) => {
                let pose = CameraPose {
                    rotation,
                    translation_m: self.position_m,
                };
                pose.validate("sim.camera.rotation")?;
                Ok(pose)
            }
            _ => Err(InvalidField::new(
                "sim.camera",
                "give exactly one of `look_at_m` and `rotation`".to_string(),
            )),
        }
    }

    /// Checks every field, naming it by its key in a run config.
    pub fn validate(&self) -> Result<(), InvalidField> {
        self.intrinsics.validate("sim.camera.intrinsics")?;
        let finite = self.position_m.iter().all(|v| v.is_finite());
        require(
            finite,
            "sim.camera.position_m",
            "every entry must be a finite number",
        )?;
        self.pose()?;
        at_least(
            "sim.camera.depth_noise_m_at_1m",
            self.depth_noise_m_at_1m,
            0.0,
        )?;
        at_most(
            "sim.camera.depth_noise_m_at_1m",
            self.depth_noise_m_at_1m,
            0.1,
        )?;
        at_least("sim.camera.missing_fraction", self.missing_fraction, 0.0)?;
        at_most("sim.camera.missing_fraction", self.missing_fraction, 1.0)?;
        at_least(
            "sim.camera.edge_missing_fraction",
            self.edge_missing_fraction,
            0.0,
        )?;
        at_most(
            "sim.camera.edge_missing_fraction",
            self.edge_missing_fraction,
            1.0,
        )?;
        positive("sim.camera.edge_jump_m", self.edge_jump_m)?;
        positive("sim.camera.range_m", self.range_m[0])?;
        less_than("sim.camera.range_m", self.range_m[0], self.range_m[1])
    }
}

/// Adds the camera's depth noise and missing pixels to a clean depth image, in place.
pub(crate) fn degrade(
    depth: &mut [f32],
    intrinsics: &CameraIntrinsics,
    config: &CameraConfig,
    seed: u64,
) {
    let (w, h) = (intrinsics.width, intrinsics.height);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let edge = |i: usize| {
        let (u, v) = (i % w, i / w);
        let d = depth[i];
        let step = |j: usize| (depth[j] - d).abs() >= config.edge_jump_m;
        (u > 0 && step(i - 1))
            || (u + 1 < w && step(i + 1))
            || (v > 0 && step(i - w))
            || (v + 1 < h && step(i + w))
    };
    let edges: Vec<bool> = (0..depth.len()).map(edge).collect();
    let [near, far] = config.range_m;
    for (d, at_edge) in depth.iter_mut().zip(edges) {
        let drop = rng.random::<f32>() < config.missing_fraction
            || (at_edge && rng.random::<f32>() < config.edge_missing_fraction);
        let noise = config.depth_noise_m_at_1m * *d * *d * crate::render::standard_normal(&mut rng);
        if drop || *d < near || *d > far {
            *d = 0.0;
        } else {
            *d += noise;
        }
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalize(a: [f32; 3]) -> Option<[f32; 3]> {
    let n = dot(a, a).sqrt();
    (n > 1e-6).then(|| [a[0] / n, a[1] / n, a[2] / n])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_intrinsics_have_a_sixty_degree_field_of_view() {
        let k = CameraIntrinsics::default();
        assert!((k.horizontal_fov_deg() - 60.0).abs() < 1e-3);
        assert_eq!((k.cx, k.cy), (319.5, 239.5));
        assert_eq!(k.ray(319.5, 239.5), [0.0, 0.0, 1.0]);
        k.validate("k").unwrap();
        let bad = CameraIntrinsics { cx: 700.0, ..k };
        let err = bad.validate("sim.camera.intrinsics").unwrap_err();
        assert_eq!(err.field, "sim.camera.intrinsics.cx");
    }

    #[test]
    fn look_at_points_the_optical_axis_at_the_target_with_image_rows_running_toward_the_viewer() {
        let pose = CameraPose::look_at([0.0, -0.2, 0.6], [0.0, 0.0, 0.0]).unwrap();
        pose.validate("pose").unwrap();
        // The optical axis hits the target at depth |target − position|.
        let d = (0.2f32 * 0.2 + 0.6 * 0.6).sqrt();
        let p = pose.to_table([0.0, 0.0, d]);
        assert!(p.iter().all(|v| v.abs() < 1e-5), "{p:?}");
        // Image x is table +x; image y (down) points toward −y (the near side).
        let x = pose.direction_to_table([1.0, 0.0, 0.0]);
        let y = pose.direction_to_table([0.0, 1.0, 0.0]);
        assert!((x[0] - 1.0).abs() < 1e-6);
        assert!(y[1] < 0.0 && y[2] < 0.0, "{y:?}");
        // Straight down: image up is +y, as in the heightmap.
        let down = CameraPose::look_at([0.0, 0.0, 0.6], [0.0, 0.0, 0.0]).unwrap();
        down.validate("pose").unwrap();
        assert!(down.direction_to_table([0.0, -1.0, 0.0])[1] > 0.99);
        assert!(CameraPose::look_at([0.0; 3], [0.0; 3]).is_none());
    }

    #[test]
    fn a_pose_that_is_not_a_rotation_is_refused() {
        let mut pose = CameraPose::look_at([0.0, -0.2, 0.6], [0.0, 0.0, 0.0]).unwrap();
        pose.rotation[0][0] = 2.0;
        let err = pose.validate("frame.pose").unwrap_err();
        assert!(err.message.contains("orthonormal"), "{err}");
        // A reflection is orthonormal but not a rotation.
        let mut mirrored = CameraPose::look_at([0.0, -0.2, 0.6], [0.0, 0.0, 0.0]).unwrap();
        for row in &mut mirrored.rotation {
            row[0] = -row[0];
        }
        assert!(mirrored.validate("frame.pose").is_err());
    }

    #[test]
    fn the_camera_config_needs_exactly_one_orientation() {
        let mut c = CameraConfig::default();
        c.validate().unwrap();
        c.rotation = Some(c.pose().unwrap().rotation);
        assert_eq!(c.validate().unwrap_err().field, "sim.camera");
        c.look_at_m = None;
        c.validate().unwrap();
        c.look_at_m = Some(c.position_m);
        c.rotation = None;
        assert_eq!(c.validate().unwrap_err().field, "sim.camera.look_at_m");
        let parsed: CameraConfig = toml::from_str(
            "position_m = [0.0, 0.0, 0.7]\nrotation = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]\nlook_at_m = [0.0, 0.0, 0.0]\n",
        )
        .unwrap();
        assert!(parsed.validate().is_err(), "both given");
        let err = toml::from_str::<CameraConfig>("[intrinsics]\nfocal = 3.0\n").unwrap_err();
        assert!(err.to_string().contains("focal"), "{err}");
    }

    #[test]
    fn degrading_drops_pixels_beside_depth_edges_and_out_of_range() {
        let k = CameraIntrinsics {
            width: 8,
            height: 8,
            ..CameraIntrinsics::with_horizontal_fov(8, 8, 60.0)
        };
        let mut depth = vec![0.6f32; 64];
        for v in 0..8 {
            for u in 4..8 {
                depth[v * 8 + u] = 0.5;
            }
        }
        depth[0] = 5.0;
        let config = CameraConfig {
            depth_noise_m_at_1m: 0.0,
            missing_fraction: 0.0,
            edge_missing_fraction: 1.0,
            ..CameraConfig::default()
        };
        degrade(&mut depth, &k, &config, 1);
        for v in 0..8 {
            assert_eq!(depth[v * 8 + 3], 0.0, "left of the edge");
            assert_eq!(depth[v * 8 + 4], 0.0, "right of the edge");
            assert_eq!(depth[v * 8 + 6], 0.5);
        }
        assert_eq!(depth[0], 0.0, "beyond the range");
        assert_eq!(depth[8 * 2 + 1], 0.6);
    }
}
