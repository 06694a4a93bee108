//! Writing observations as PNG images a person can look at.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use crate::error::SimError;
use crate::render::Heightmap;

/// Heights at or above this many metres are drawn white in the height image.
pub const HEIGHT_IMAGE_MAX_M: f32 = 0.1;

/// Writes `color.png`, `height.png` (8-bit, 0 → black, [`HEIGHT_IMAGE_MAX_M`] → white) and
/// `instance.png` (one distinct colour per object, the table black) into `dir` with `prefix`.
pub fn write_observation_pngs(obs: &Heightmap, dir: &Path, prefix: &str) -> Result<(), SimError> {
    let n = obs.resolution;
    write_png(
        &dir.join(format!("{prefix}color.png")),
        n,
        png::ColorType::Rgb,
        &obs.rgb,
    )?;
    let height: Vec<u8> = obs
        .height
        .iter()
        .map(|h| (h / HEIGHT_IMAGE_MAX_M * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect();
    write_png(
        &dir.join(format!("{prefix}height.png")),
        n,
        png::ColorType::Grayscale,
        &height,
    )?;
    let instance: Vec<u8> = obs
        .instance
        .iter()
        .flat_map(|&id| instance_color(id))
        .collect();
    write_png(
        &dir.join(format!("{prefix}instance.png")),
        n,
        png::ColorType::Rgb,
        &instance,
    )
}

/// A distinct colour for instance `id` (black for the table).
pub fn instance_color(id: u16) -> [u8; 3] {
    if id == 0 {
        return [0, 0, 0];
    }
    // Golden-angle hue steps keep neighbouring ids apart.
    let hue = (f32::from(id) * 137.508).rem_euclid(360.0) / 60.0;
    let x = 1.0 - (hue.rem_euclid(2.0) - 1.0).abs();
    let (r, g, b) = match hue as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// Writes a square 8-bit image (`Grayscale` or `Rgb`) of `side`×`side` pixels.
pub fn write_png(
    path: &Path,
    side: usize,
    color: png::ColorType,
    data: &[u8],
) -> Result<(), SimError> {
    let file = File::create(path).map_err(|source| SimError::Io {
        action: "cannot create image",
        path: path.to_owned(),
        source,
    })?;
    let png_error = |e: png::EncodingError| SimError::Png {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let mut encoder = png::Encoder::new(BufWriter::new(file), side as u32, side as u32);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(png_error)?;
    writer.write_image_data(data).map_err(png_error)?;
    writer.finish().map_err(png_error)
}
