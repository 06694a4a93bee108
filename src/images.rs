//! Small PNG writers for the figures the commands produce.

use std::path::Path;

use anyhow::{Context, Result};

/// Writes an 8-bit image (`Grayscale` or `Rgb`) of `width`×`height` pixels.
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    pixels: &[u8],
) -> Result<()> {
    let file = std::fs::File::create(path)
        .with_context(|| format!("cannot create `{}`", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    encoder.set_color(color);
    encoder.set_depth(png::BitDepth::Eight);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(pixels))
        .with_context(|| format!("cannot write `{}`", path.display()))
}

/// Maps `values` linearly from `[low, high]` to grey levels.
pub fn grey_levels(values: &[f32], low: f32, high: f32) -> Vec<u8> {
    let span = (high - low).max(1e-9);
    values
        .iter()
        .map(|&v| (((v - low) / span).clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect()
}
