//! Writing observations as PNG images a person can look at.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use crate::camera::RgbdFrame;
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
    let height = height_image(&obs.height);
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

/// Heights as 8-bit grey: 0 → black, [`HEIGHT_IMAGE_MAX_M`] and above → white.
pub fn height_image(height: &[f32]) -> Vec<u8> {
    height
        .iter()
        .map(|h| (h / HEIGHT_IMAGE_MAX_M * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// Writes a camera frame as `camera-color.png` (8-bit RGB) and `camera-depth.png` (16-bit
/// grey, depth in millimetres, 0 for missing pixels: the convention of depth cameras' own
/// tools) into `dir` with `prefix`.
pub fn write_frame_pngs(frame: &RgbdFrame, dir: &Path, prefix: &str) -> Result<(), SimError> {
    let (w, h) = (frame.intrinsics.width, frame.intrinsics.height);
    let color = dir.join(format!("{prefix}camera-color.png"));
    write_image(
        &color,
        w,
        h,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &frame.rgb,
    )?;
    let depth: Vec<u8> = frame
        .depth
        .iter()
        .map(|&d| {
            if d.is_finite() && d > 0.0 {
                (d * 1000.0).round().clamp(0.0, f32::from(u16::MAX)) as u16
            } else {
                0
            }
        })
        .flat_map(u16::to_be_bytes)
        .collect();
    let path = dir.join(format!("{prefix}camera-depth.png"));
    write_image(
        &path,
        w,
        h,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &depth,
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
    write_image(path, side, side, color, png::BitDepth::Eight, data)
}

/// Writes a `width`×`height` image; 16-bit samples are big-endian, as PNG stores them.
fn write_image(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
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
    let mut encoder = png::Encoder::new(BufWriter::new(file), width as u32, height as u32);
    encoder.set_color(color);
    encoder.set_depth(depth);
    let mut writer = encoder.write_header().map_err(png_error)?;
    writer.write_image_data(data).map_err(png_error)?;
    writer.finish().map_err(png_error)
}
