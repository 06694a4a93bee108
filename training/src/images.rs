//! Grey levels for the figures the commands write (with `fa_ddqn_sim::export::write_png`).

/// Maps `values` linearly from `[low, high]` to grey levels.
pub fn grey_levels(values: &[f32], low: f32, high: f32) -> Vec<u8> {
    let span = (high - low).max(1e-9);
    values
        .iter()
        .map(|&v| (((v - low) / span).clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect()
}
