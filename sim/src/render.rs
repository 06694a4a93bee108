//! Orthographic top-down rendering of the physics state: colour, height above the table and
//! instance ids, by analytic ray casting of each object's exact shape at its current pose.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::Vector;

use crate::camera::{RgbdFrame, degrade};
use crate::config::SimConfig;
use crate::scene::Shape;
use crate::world::World;

/// Height the vertical camera rays start from (metres above the table).
const RAY_ORIGIN_Z: f32 = 1.0;

/// One rendered observation, the orthographic RGB-D heightmap: three row-major images of `resolution × resolution` pixels, laid out as
/// described in [`WorkspaceConfig`](crate::config::WorkspaceConfig).
#[derive(Debug, Clone, PartialEq)]
pub struct Heightmap {
    /// Image side in pixels.
    pub resolution: usize,
    /// Colour, RGB interleaved.
    pub rgb: Vec<u8>,
    /// Height above the table top, metres.
    pub height: Vec<f32>,
    /// Instance id per pixel: 0 for the table, `object index + 1` for objects. Ground truth
    /// for tests and the `oracle` perception mode only.
    pub instance: Vec<u16>,
}

impl Heightmap {
    /// Height at pixel `(row, col)`.
    pub fn height_at(&self, row: usize, col: usize) -> f32 {
        self.height[row * self.resolution + col]
    }

    /// Instance id at pixel `(row, col)`.
    pub fn instance_at(&self, row: usize, col: usize) -> u16 {
        self.instance[row * self.resolution + col]
    }

    /// Number of pixels showing instance `id`.
    pub fn pixel_count(&self, id: u16) -> usize {
        self.instance.iter().filter(|&&i| i == id).count()
    }
}

/// Renders the world. `noise_seed` seeds the optional depth and colour noise.
pub(crate) fn render(world: &World, config: &SimConfig, noise_seed: u64) -> Heightmap {
    let ws = &config.workspace;
    let n = ws.resolution_px;
    let px = ws.pixel_size();
    let half = ws.half_size();
    let mut obs = Heightmap {
        resolution: n,
        rgb: config.render.table_color.repeat(n * n),
        height: vec![0.0; n * n],
        instance: vec![0; n * n],
    };

    for index in 0..world.object_count() {
        let Some(pose) = world.pose(index) else {
            continue;
        };
        let spec = world.spec(index);
        let shape = spec.shape;
        let extents = shape.half_extents();
        let reach = Vector::from(extents).length();
        // Pixel window covering the object's bounding sphere.
        let to_col = |x: f32| ((x + half) / px).floor();
        let to_row = |y: f32| ((half - y) / px).floor();
        let clamp = |v: f32| v.clamp(0.0, (n - 1) as f32) as usize;
        let (t, r) = (pose.translation, pose.rotation);
        let (c0, c1) = (clamp(to_col(t.x - reach)), clamp(to_col(t.x + reach)));
        let (r0, r1) = (clamp(to_row(t.y + reach)), clamp(to_row(t.y - reach)));
        let inverse = r.conjugate();
        let dir = inverse * Vector::new(0.0, 0.0, -1.0);
        for row in r0..=r1 {
            for col in c0..=c1 {
                let (x, y) = ws.pixel_to_world(row, col);
                let origin = inverse * (Vector::new(x, y, RAY_ORIGIN_Z) - t);
                let Some((distance, local_normal)) = ray_hit(&shape, extents, origin, dir) else {
                    continue;
                };
                let height = RAY_ORIGIN_Z - distance;
                let i = row * n + col;
                if height <= obs.height[i] {
                    continue;
                }
                obs.height[i] = height;
                obs.instance[i] = (index + 1) as u16;
                let facing_up = (r * local_normal).z.abs();
                let shade = 0.55 + 0.45 * facing_up;
                for (channel, &c) in obs.rgb[3 * i..3 * i + 3].iter_mut().zip(&spec.color) {
                    *channel = (f32::from(c) * shade).round() as u8;
                }
            }
        }
    }

    add_noise(&mut obs, config, noise_seed);
    obs
}

fn add_noise(obs: &mut Heightmap, config: &SimConfig, seed: u64) {
    let depth_sigma = config.render.depth_noise_m;
    let color_sigma = config.render.color_jitter;
    if depth_sigma == 0.0 && color_sigma == 0.0 {
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    if depth_sigma > 0.0 {
        for h in &mut obs.height {
            *h += depth_sigma * standard_normal(&mut rng);
        }
    }
    if color_sigma > 0.0 {
        jitter_colors(&mut obs.rgb, color_sigma, &mut rng);
    }
}

/// Adds Gaussian noise of `sigma` (0–255 units) to every colour channel.
fn jitter_colors(rgb: &mut [u8], sigma: f32, rng: &mut impl Rng) {
    for c in rgb {
        *c = (f32::from(*c) + sigma * standard_normal(rng))
            .round()
            .clamp(0.0, 255.0) as u8;
    }
}

/// Renders the world through the perspective camera of `config.camera`: exact ray casts of
/// every object and the table plane, then the camera's depth noise and missing pixels and
/// the colour jitter of `config.render`. Shading is the orthographic render's, so an
/// object's top has the same colour in both.
pub(crate) fn render_camera(world: &World, config: &SimConfig, noise_seed: u64) -> RgbdFrame {
    let camera = &config.camera;
    let k = camera.intrinsics;
    let pose = camera
        .pose()
        .expect("the camera config is validated with the sim config");
    let origin = Vector::from(pose.translation_m);
    struct Visible {
        index: usize,
        centre: Vector,
        reach_sq: f32,
        rotation: rapier3d::prelude::Rotation,
        shape: Shape,
        extents: [f32; 3],
    }
    let objects: Vec<Visible> = (0..world.object_count())
        .filter_map(|index| {
            let pose = world.pose(index)?;
            let shape = world.spec(index).shape;
            let extents = shape.half_extents();
            Some(Visible {
                index,
                centre: pose.translation,
                reach_sq: Vector::from(extents).length_squared(),
                rotation: pose.rotation,
                shape,
                extents,
            })
        })
        .collect();
    let n = k.pixel_count();
    let mut rgb = config.render.table_color.repeat(n);
    let mut depth = vec![0.0f32; n];
    for v in 0..k.height {
        for u in 0..k.width {
            let dir = Vector::from(pose.direction_to_table(k.ray(u as f32, v as f32)));
            let i = v * k.width + u;
            // The table plane z = 0 (it extends beyond the workspace).
            let mut nearest = if dir.z < 0.0 {
                -origin.z / dir.z
            } else {
                f32::INFINITY
            };
            let mut hit = None;
            let dir_sq = dir.length_squared();
            for object in &objects {
                let to_centre = object.centre - origin;
                let along = to_centre.dot(dir) / dir_sq;
                if (to_centre - dir * along).length_squared() > object.reach_sq {
                    continue;
                }
                let inverse = object.rotation.conjugate();
                let local_origin = inverse * (origin - object.centre);
                let local_dir = inverse * dir;
                let Some((s, normal)) =
                    ray_hit(&object.shape, object.extents, local_origin, local_dir)
                else {
                    continue;
                };
                if s > 0.0 && s < nearest {
                    nearest = s;
                    hit = Some((object.index, object.rotation * normal));
                }
            }
            if !nearest.is_finite() {
                continue;
            }
            depth[i] = nearest;
            if let Some((index, normal)) = hit {
                let shade = 0.55 + 0.45 * normal.z.abs();
                let color = &world.spec(index).color;
                for (channel, &c) in rgb[3 * i..3 * i + 3].iter_mut().zip(color) {
                    *channel = (f32::from(c) * shade).round() as u8;
                }
            }
        }
    }
    degrade(&mut depth, &k, camera, noise_seed);
    let color_sigma = config.render.color_jitter;
    if color_sigma > 0.0 {
        let mut rng = ChaCha8Rng::seed_from_u64(noise_seed ^ 0xC010_u64);
        jitter_colors(&mut rgb, color_sigma, &mut rng);
    }
    RgbdFrame {
        intrinsics: k,
        pose,
        rgb,
        depth,
    }
}

/// A standard normal sample (Box–Muller).
pub(crate) fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Entry distance along the ray and the local outward normal there, if the ray (in the
/// object's frame) hits the shape.
fn ray_hit(shape: &Shape, half: [f32; 3], origin: Vector, dir: Vector) -> Option<(f32, Vector)> {
    match shape {
        Shape::Box { .. } => {
            let mut t_enter = f32::NEG_INFINITY;
            let mut t_exit = f32::INFINITY;
            let mut axis = 2;
            for a in 0..3 {
                let (o, d, h) = (origin[a], dir[a], half[a]);
                if d.abs() < 1e-9 {
                    if o.abs() > h {
                        return None;
                    }
                    continue;
                }
                let (t1, t2) = ((-h - o) / d, (h - o) / d);
                let (near, far) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                if near > t_enter {
                    t_enter = near;
                    axis = a;
                }
                t_exit = t_exit.min(far);
            }
            if t_enter > t_exit || t_exit < 0.0 {
                return None;
            }
            let mut normal = Vector::ZERO;
            normal[axis] = -dir[axis].signum();
            Some((t_enter, normal))
        }
        Shape::Cylinder { radius, .. } | Shape::Disk { radius, .. } => {
            let hh = half[2];
            let a = dir.x * dir.x + dir.y * dir.y;
            let (side_in, side_out) = if a < 1e-12 {
                if origin.x * origin.x + origin.y * origin.y > radius * radius {
                    return None;
                }
                (f32::NEG_INFINITY, f32::INFINITY)
            } else {
                let b = 2.0 * (origin.x * dir.x + origin.y * dir.y);
                let c = origin.x * origin.x + origin.y * origin.y - radius * radius;
                let disc = b * b - 4.0 * a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                ((-b - s) / (2.0 * a), (-b + s) / (2.0 * a))
            };
            let (cap_in, cap_out) = if dir.z.abs() < 1e-9 {
                if origin.z.abs() > hh {
                    return None;
                }
                (f32::NEG_INFINITY, f32::INFINITY)
            } else {
                let (t1, t2) = ((-hh - origin.z) / dir.z, (hh - origin.z) / dir.z);
                if t1 < t2 { (t1, t2) } else { (t2, t1) }
            };
            let t_enter = side_in.max(cap_in);
            let t_exit = side_out.min(cap_out);
            if t_enter > t_exit || t_exit < 0.0 {
                return None;
            }
            let normal = if cap_in >= side_in {
                Vector::new(0.0, 0.0, -dir.z.signum())
            } else {
                let p = origin + dir * t_enter;
                Vector::new(p.x, p.y, 0.0).normalize_or_zero()
            };
            Some((t_enter, normal))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertical_ray_hits_the_top_of_an_upright_box() {
        let shape = Shape::Box {
            size: [0.1, 0.1, 0.02],
        };
        let (t, n) = ray_hit(
            &shape,
            shape.half_extents(),
            Vector::new(0.0, 0.0, 1.0),
            Vector::new(0.0, 0.0, -1.0),
        )
        .unwrap();
        assert!((t - 0.99).abs() < 1e-6);
        assert_eq!(n, Vector::new(0.0, 0.0, 1.0));
        assert!(
            ray_hit(
                &shape,
                shape.half_extents(),
                Vector::new(0.06, 0.0, 1.0),
                Vector::new(0.0, 0.0, -1.0)
            )
            .is_none()
        );
    }

    #[test]
    fn vertical_ray_hits_a_cylinder_cap_and_misses_beside_it() {
        let shape = Shape::Cylinder {
            radius: 0.03,
            height: 0.06,
        };
        let down = Vector::new(0.0, 0.0, -1.0);
        let (t, _) = ray_hit(
            &shape,
            shape.half_extents(),
            Vector::new(0.02, 0.02, 1.0),
            down,
        )
        .unwrap();
        assert!((t - 0.97).abs() < 1e-6);
        assert!(
            ray_hit(
                &shape,
                shape.half_extents(),
                Vector::new(0.025, 0.025, 1.0),
                down
            )
            .is_none()
        );
    }

    #[test]
    fn a_tilted_ray_hits_a_lying_cylinder_on_its_side() {
        // Direction in the frame of a cylinder lying on its side: along local y.
        let shape = Shape::Cylinder {
            radius: 0.03,
            height: 0.2,
        };
        let (t, n) = ray_hit(
            &shape,
            shape.half_extents(),
            Vector::new(0.0, 1.0, 0.0),
            Vector::new(0.0, -1.0, 0.0),
        )
        .unwrap();
        assert!((t - 0.97).abs() < 1e-5);
        assert!((n - Vector::new(0.0, 1.0, 0.0)).length() < 1e-5);
    }
}
