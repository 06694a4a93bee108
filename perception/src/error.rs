//! The error type of the perception crate.

use fa_ddqn_check::InvalidField;
use fa_ddqn_sim::SimError;
use thiserror::Error;

/// Anything perception refuses to work with, named precisely enough to fix.
#[derive(Debug, Error)]
pub enum PerceptionError {
    /// A configuration value out of range, naming its key (`perception.motion_threshold_m`).
    /// Its message includes the field's own, so it has no `source()`: an error chain
    /// (anyhow's `Caused by:`) prints the field once.
    #[error("invalid perception config: {0}")]
    Config(InvalidField),
    /// A camera frame that cannot be reprojected, naming its field (`frame.depth`).
    #[error("invalid camera frame: {0}")]
    Frame(InvalidField),
    /// The observation's side does not match the workspace the pipeline was built for.
    #[error(
        "image is {got}×{got} but the perception config expects {expected}×{expected} \
         (sim.workspace.resolution_px)"
    )]
    ImageSize {
        /// Side of the observation.
        got: usize,
        /// Side the segmenter was built for.
        expected: usize,
    },
    /// One of the observation's buffers has the wrong length for its declared side.
    #[error(
        "observation `{buffer}` has {got} values, expected {expected} for a \
         {resolution}×{resolution} image"
    )]
    BufferLength {
        /// `rgb`, `height` or `instance`.
        buffer: &'static str,
        /// Its length.
        got: usize,
        /// The length its side implies.
        expected: usize,
        /// The observation's side.
        resolution: usize,
    },
    /// A per-object list whose length differs from the number of objects.
    #[error("{what} has {got} values but there are {objects} objects")]
    LengthMismatch {
        /// Which list, e.g. `similarities`.
        what: &'static str,
        /// Its length.
        got: usize,
        /// Number of objects.
        objects: usize,
    },
    /// A per-object value outside `[0, 1]` (or not a number).
    #[error("{what}[{index}] is {value}, outside [0, 1]")]
    ValueOutOfRange {
        /// Which list, e.g. `likelihoods`.
        what: &'static str,
        /// Index of the object.
        index: usize,
        /// The value found.
        value: f32,
    },
    /// A mask with a pixel index beyond the image it is painted into.
    #[error(
        "object {object}'s mask holds pixel {pixel}, outside a {resolution}×{resolution} image"
    )]
    MaskOutsideImage {
        /// Index of the object.
        object: usize,
        /// The flat pixel index.
        pixel: u32,
        /// Side of the image.
        resolution: usize,
    },
    /// The simulator failed (scene generation in [`segmentation_report`](crate::segmentation_report)).
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// `?` on a failed check (`fa_ddqn_check`) gives the config error.
impl From<InvalidField> for PerceptionError {
    fn from(invalid: InvalidField) -> Self {
        Self::Config(invalid)
    }
}
