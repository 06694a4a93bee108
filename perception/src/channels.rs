//! The extra input channels of FA-DDQN (S, F and the occupancy 𝒢) and the object crops the
//! Siamese network Ψ_T compares with the target's anchor image.

use fa_ddqn_sim::Heightmap;

use crate::config::PerceptionConfig;
use crate::error::PerceptionError;
use crate::mask::ObjectMask;

/// Per-pixel maps painted from object masks, each `resolution²` values, row-major.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Channels {
    /// S: each object's target similarity (eq. 6) on its mask, 0 elsewhere.
    pub similarity: Vec<f32>,
    /// F: each object's fixture likelihood (Algorithm 1) on its mask, 0 elsewhere.
    pub fixture: Vec<f32>,
    /// 𝒢: the union of all masks (occupied pixels, used for eq. 4's action masking).
    pub occupancy: Vec<bool>,
}

/// Paints S and F on the masks and 𝒢 as their union. `similarities[i]` and
/// `likelihoods[i]` belong to `objects[i]` and must lie in `[0, 1]`. Masks from a
/// [`Segmenter`](crate::Segmenter) are disjoint; where masks overlap the later object's
/// values win. No objects give all-zero channels.
pub fn paint_channels(
    resolution: usize,
    objects: &[ObjectMask],
    similarities: &[f32],
    likelihoods: &[f32],
) -> Result<Channels, PerceptionError> {
    for (what, values) in [("similarities", similarities), ("likelihoods", likelihoods)] {
        if values.len() != objects.len() {
            return Err(PerceptionError::LengthMismatch {
                what,
                got: values.len(),
                objects: objects.len(),
            });
        }
        if let Some((index, &value)) = values
            .iter()
            .enumerate()
            .find(|(_, v)| !(0.0..=1.0).contains(*v))
        {
            return Err(PerceptionError::ValueOutOfRange { what, index, value });
        }
    }
    let n2 = resolution * resolution;
    let mut channels = Channels {
        similarity: vec![0.0; n2],
        fixture: vec![0.0; n2],
        occupancy: vec![false; n2],
    };
    for (object, mask) in objects.iter().enumerate() {
        if let Some(&pixel) = mask.pixels.last().filter(|&&p| p as usize >= n2) {
            return Err(PerceptionError::MaskOutsideImage {
                object,
                pixel,
                resolution,
            });
        }
        for &p in &mask.pixels {
            let p = p as usize;
            channels.similarity[p] = similarities[object];
            channels.fixture[p] = likelihoods[object];
            channels.occupancy[p] = true;
        }
    }
    Ok(channels)
}

/// Channels of an [`object_crop`]: R, G, B, height.
pub const CROP_CHANNELS: usize = 4;

/// Height that maps to 1 in a crop's height channel (metres); taller is clamped.
pub const CROP_HEIGHT_SCALE_M: f32 = 0.1;

/// Side in pixels of the crops [`object_crop`] makes: `crop_px / crop_stride`.
pub fn crop_side(config: &PerceptionConfig) -> usize {
    config.crop_px / config.crop_stride.max(1)
}

/// The masked RGB-D crop of one object for Ψ_T.
///
/// A `crop_px × crop_px` window is centred on the mask centre (its top-left pixel is
/// `round(centre) − crop_px/2`), pixels outside the mask or outside the image are 0, and each
/// `crop_stride × crop_stride` block is averaged into one value. Channels: R, G, B in
/// `[0, 1]` (`/255`), height `/0.1 m` clamped to `[0, 1]`. Layout CHW, `f32`,
/// [`CROP_CHANNELS`] × [`crop_side`] × [`crop_side`].
pub fn object_crop(obs: &Heightmap, mask: &ObjectMask, config: &PerceptionConfig) -> Vec<f32> {
    let window = config.crop_px;
    let stride = config.crop_stride.max(1);
    let side = crop_side(config);
    let plane = side * side;
    let mut crop = vec![0.0; CROP_CHANNELS * plane];
    let n = obs.resolution;
    if n == 0 || side == 0 {
        return crop;
    }
    let top = mask.centre[0].round() as isize - (window / 2) as isize;
    let left = mask.centre[1].round() as isize - (window / 2) as isize;
    let scale = 1.0 / (stride * stride) as f32;
    for &p in &mask.pixels {
        let p = p as usize;
        if p >= n * n || 3 * p + 2 >= obs.rgb.len() || p >= obs.height.len() {
            continue;
        }
        let (row, col) = ((p / n) as isize - top, (p % n) as isize - left);
        if row < 0 || col < 0 || row as usize >= side * stride || col as usize >= side * stride {
            continue;
        }
        let cell = (row as usize / stride) * side + col as usize / stride;
        let rgb = &obs.rgb[3 * p..3 * p + 3];
        for (channel, &value) in rgb.iter().enumerate() {
            crop[channel * plane + cell] += f32::from(value) / 255.0 * scale;
        }
        let height = (obs.height[p] / CROP_HEIGHT_SCALE_M).clamp(0.0, 1.0);
        crop[3 * plane + cell] += height * scale;
    }
    crop
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn mask(pixels: Vec<u32>, n: usize) -> ObjectMask {
        ObjectMask::from_pixels(pixels, n).unwrap()
    }

    #[test]
    fn channels_are_painted_on_masks_only() {
        let objects = [mask(vec![0, 1], 3), mask(vec![8], 3)];
        let c = paint_channels(3, &objects, &[0.9, 0.1], &[0.5, 1.0]).unwrap();
        assert_eq!(
            c.similarity,
            vec![0.9, 0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1]
        );
        assert_eq!(c.fixture, vec![0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(c.occupancy.iter().filter(|&&o| o).count(), 3);
        let empty = paint_channels(3, &[], &[], &[]).unwrap();
        assert!(empty.similarity.iter().all(|&v| v == 0.0));
        assert!(empty.occupancy.iter().all(|&o| !o));
    }

    #[test]
    fn bad_inputs_name_the_problem() {
        let objects = [mask(vec![0], 3)];
        let err = paint_channels(3, &objects, &[0.5, 0.5], &[0.5]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "similarities has 2 values but there are 1 objects"
        );
        let err = paint_channels(3, &objects, &[0.5], &[1.5]).unwrap_err();
        assert_eq!(err.to_string(), "likelihoods[0] is 1.5, outside [0, 1]");
        let err = paint_channels(3, &objects, &[f32::NAN], &[0.5]).unwrap_err();
        assert!(
            err.to_string().starts_with("similarities[0] is NaN"),
            "{err}"
        );
        let err = paint_channels(2, &[mask(vec![5], 3)], &[0.5], &[0.5]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "object 0's mask holds pixel 5, outside a 2×2 image"
        );
    }

    #[test]
    fn crop_layout_is_chw_centred_masked_and_pooled() {
        let n = 8;
        let mut obs = Heightmap {
            resolution: n,
            rgb: vec![0; 3 * n * n],
            height: vec![0.0; n * n],
            instance: vec![0; n * n],
        };
        // Pixel (3, 4) is red, 5 cm tall; (3, 5) green, 20 cm (clamped); (0, 0) off-mask.
        let at = |r: usize, c: usize| r * n + c;
        obs.rgb[3 * at(3, 4)..3 * at(3, 4) + 3].copy_from_slice(&[255, 0, 0]);
        obs.height[at(3, 4)] = 0.05;
        obs.rgb[3 * at(3, 5)..3 * at(3, 5) + 3].copy_from_slice(&[0, 255, 0]);
        obs.height[at(3, 5)] = 0.2;
        obs.rgb[0..3].copy_from_slice(&[255, 255, 255]);
        obs.height[0] = 0.05;
        let m = mask(vec![at(3, 4) as u32, at(3, 5) as u32], n);
        // Centre (3, 4.5) rounds (half away from zero) to (3, 5): with crop_px 4 the window
        // covers rows 1..5 and columns 3..7.
        let config = PerceptionConfig {
            crop_px: 4,
            crop_stride: 1,
            ..PerceptionConfig::default()
        };
        assert_eq!(crop_side(&config), 4);
        let crop = object_crop(&obs, &m, &config);
        assert_eq!(crop.len(), CROP_CHANNELS * 16);
        let get = |channel: usize, r: usize, c: usize| crop[channel * 16 + r * 4 + c];
        // (3, 4) → crop (2, 1); (3, 5) → crop (2, 2).
        assert_eq!(get(0, 2, 1), 1.0);
        assert_eq!(get(1, 2, 2), 1.0);
        assert!((get(3, 2, 1) - 0.5).abs() < 1e-6);
        assert_eq!(get(3, 2, 2), 1.0);
        assert_eq!(crop.iter().filter(|&&v| v != 0.0).count(), 4);

        // Pooling by 2: both pixels land in cell (1, 0) and (1, 1) of a 2 × 2 crop.
        let pooled = PerceptionConfig {
            crop_px: 4,
            crop_stride: 2,
            ..PerceptionConfig::default()
        };
        let crop = object_crop(&obs, &m, &pooled);
        assert_eq!(crop.len(), CROP_CHANNELS * 4);
        assert!((crop[2] - 0.25).abs() < 1e-6, "R of cell (1, 0): {crop:?}");
        assert!(
            (crop[4 + 3] - 0.25).abs() < 1e-6,
            "G of cell (1, 1): {crop:?}"
        );
    }

    #[test]
    fn crops_near_the_border_are_zero_outside_the_image() {
        let n = 8;
        let obs = Heightmap {
            resolution: n,
            rgb: vec![255; 3 * n * n],
            height: vec![0.1; n * n],
            instance: vec![0; n * n],
        };
        let corner = mask(vec![0, 1, 8, 9], n);
        let config = PerceptionConfig {
            crop_px: 6,
            crop_stride: 1,
            ..PerceptionConfig::default()
        };
        let crop = object_crop(&obs, &corner, &config);
        // Centre (0.5, 0.5) rounds to (1, 1): window starts at (−2, −2), so the mask lies in
        // crop rows and columns 2..4.
        let plane = 36;
        for channel in 0..CROP_CHANNELS {
            for r in 0..6 {
                for c in 0..6 {
                    let expected = if (2..4).contains(&r) && (2..4).contains(&c) {
                        1.0
                    } else {
                        0.0
                    };
                    assert_eq!(
                        crop[channel * plane + r * 6 + c],
                        expected,
                        "{channel} {r} {c}"
                    );
                }
            }
        }
    }
}
