//! Error types of the simulator.

use std::fmt;
use std::path::PathBuf;

use fa_ddqn_check::InvalidField;
use thiserror::Error;

/// A scene that cannot be used, with where the problem is: the file (if the scene came from
/// one), the object (by name, else by index) and the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub struct SceneError {
    /// The scene file, when the scene was read from one.
    pub file: Option<PathBuf>,
    /// The object's name (or `#index` when it has none), when the problem is in one object.
    pub object: Option<String>,
    /// The offending field, e.g. `shape.size`.
    pub field: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl SceneError {
    pub(crate) fn new(message: impl Into<String>) -> Self {
        Self {
            file: None,
            object: None,
            field: None,
            message: message.into(),
        }
    }

    pub(crate) fn object(mut self, object: impl Into<String>) -> Self {
        self.object = Some(object.into());
        self
    }

    pub(crate) fn field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    pub(crate) fn in_file(mut self, file: impl Into<PathBuf>) -> Self {
        self.file = Some(file.into());
        self
    }
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("invalid scene")?;
        if let Some(file) = &self.file {
            write!(f, " in `{}`", file.display())?;
        }
        if let Some(object) = &self.object {
            write!(f, ", object `{object}`")?;
        }
        if let Some(field) = &self.field {
            write!(f, ", field `{field}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// An action that cannot be executed at all (as opposed to one the robot refuses safely).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ActionError {
    /// A coordinate or angle is NaN or infinite.
    #[error("action has a non-finite component: x={x}, y={y}, phi={phi}")]
    NonFinite {
        /// x in metres.
        x: f32,
        /// y in metres.
        y: f32,
        /// Rotation in radians.
        phi: f32,
    },
    /// The action point lies outside the workspace square.
    #[error("action point ({x:.4}, {y:.4}) m lies outside the workspace (half size {half_size} m)")]
    OutsideWorkspace {
        /// x in metres.
        x: f32,
        /// y in metres.
        y: f32,
        /// Half the workspace side.
        half_size: f32,
    },
    /// A pixel coordinate outside the heightmap.
    #[error("pixel ({row}, {col}) lies outside the {resolution}×{resolution} heightmap")]
    PixelOutOfRange {
        /// Row.
        row: usize,
        /// Column.
        col: usize,
        /// Heightmap side.
        resolution: usize,
    },
    /// The episode already ended; reset first.
    #[error("the episode has ended ({0}); reset the environment before stepping")]
    EpisodeOver(crate::env::EpisodeEnd),
}

/// Any simulator failure.
#[derive(Debug, Error)]
pub enum SimError {
    /// A configuration value out of range, naming its key (`sim.grasp.push_distance_m`).
    /// Its message includes the field's own, so it has no `source()`: an error chain
    /// (anyhow's `Caused by:`) prints the field once.
    #[error("invalid sim config: {0}")]
    Config(InvalidField),
    /// Bad scene.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// Bad action.
    #[error(transparent)]
    Action(#[from] ActionError),
    /// A file could not be read or written.
    #[error("{action} `{path}`: {source}")]
    Io {
        /// What was being done, e.g. "cannot read scene file".
        action: &'static str,
        /// The path involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An image could not be encoded.
    #[error("cannot encode PNG `{path}`: {message}")]
    Png {
        /// The path being written.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
}

/// `?` on a failed check (`fa_ddqn_check`) gives the config error.
impl From<InvalidField> for SimError {
    fn from(invalid: InvalidField) -> Self {
        Self::Config(invalid)
    }
}
