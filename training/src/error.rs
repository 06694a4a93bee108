//! [`TrainingError`]: why a run, its config or one of its files failed, with the path or
//! the key that is wrong; the binary adds what it was doing (`anyhow` context).

use std::path::{Path, PathBuf};

use fa_ddqn_actor::ActorError;
use fa_ddqn_experience::ExperienceError;
use fa_ddqn_learner::LearnerError;
use fa_ddqn_models::ModelError;
use fa_ddqn_perception::PerceptionError;
use fa_ddqn_replay::{CheckpointError, ConfigError, ReplayError};
use fa_ddqn_sim::SimError;

/// What can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum TrainingError {
    /// A file or directory could not be read, written, created, renamed or removed.
    #[error("cannot {action} `{}`", path.display())]
    Io {
        /// What was done to it (`read`, `create`, …).
        action: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// Why the system refused.
        #[source]
        source: std::io::Error,
    },
    /// The config file is not a run config (TOML syntax, an unknown key, a wrong type).
    #[error("invalid config file `{}`", path.display())]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// What the TOML reader found.
        #[source]
        source: toml::de::Error,
    },
    /// A config file's `extends` names no readable file, is not a string, closes a cycle or
    /// makes the chain too long.
    #[error("invalid `extends` in config file `{}`: {reason}", path.display())]
    ConfigExtends {
        /// The extending file.
        path: PathBuf,
        /// What is wrong with its `extends`.
        reason: String,
    },
    /// A `--set KEY=VALUE` names a key the config does not have or a value of the wrong type.
    #[error("invalid `--set {setting}`")]
    ConfigSetting {
        /// The setting as given.
        setting: String,
        /// What the TOML reader found.
        #[source]
        source: toml::de::Error,
    },
    /// Settings that pass alone do not fit the file they are laid over (as a `kind` that
    /// leaves the file's keys of another kind behind).
    #[error("invalid config: {layers} do not fit together")]
    ConfigLayers {
        /// The file (or the defaults) and the settings, in order.
        layers: String,
        /// What the TOML reader found.
        #[source]
        source: toml::de::Error,
    },
    /// A value of the config (a key or the flag that sets it) is out of its range or
    /// disagrees with another.
    #[error("invalid config ({origin})")]
    Config {
        /// Where the config came from (the file and the command's flags).
        origin: String,
        /// The key and what is wrong with it.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A file of a run directory does not hold what it should.
    #[error("`{}` is not {what}: {reason}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What it should hold.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// What was asked cannot be done (a resume of another system, no checkpoint, no GPU, …).
    #[error("{0}")]
    Refused(String),
    /// Something that cannot fail on valid input did (a bug, not the user's input): the
    /// embedded font does not load, a config does not serialise.
    #[error("internal error: cannot {what}: {reason} (a bug; please report it)")]
    Internal {
        /// What was being done.
        what: &'static str,
        /// What the library reported.
        reason: String,
    },
    /// A figure (the learning curves) could not be drawn.
    #[error("cannot draw `{}`: {reason}", path.display())]
    Draw {
        /// The picture.
        path: PathBuf,
        /// What the plotting library reported.
        reason: String,
    },
    /// The learner's networks could not be restored from a checkpoint.
    #[error("cannot restore the learner from `{}`", dir.display())]
    RestoreLearner {
        /// The checkpoint.
        dir: PathBuf,
        /// Why.
        #[source]
        source: LearnerError,
    },
    /// The in-process replay could not be restored from a checkpoint.
    #[error("cannot restore the replay from `{}`", dir.display())]
    RestoreReplay {
        /// The checkpoint.
        dir: PathBuf,
        /// Why.
        #[source]
        source: CheckpointError,
    },
    /// The Siamese weights could not be loaded.
    #[error("cannot load the Siamese weights `{}`", path.display())]
    LoadSiamese {
        /// The weights file.
        path: PathBuf,
        /// Why.
        #[source]
        source: ModelError,
    },
    /// The Ctrl-C / SIGTERM handler could not be installed.
    #[error("cannot install the Ctrl-C handler")]
    Signal(#[source] ctrlc::Error),
    /// The simulator.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Perception (segmentation, the Siamese net, images).
    #[error(transparent)]
    Perception(#[from] PerceptionError),
    /// The Q-network.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The learner.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// The actor loop.
    #[error(transparent)]
    Actor(#[from] ActorError),
    /// Storing or sampling experience.
    #[error(transparent)]
    Experience(#[from] ExperienceError),
    /// The in-process replay tables.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// The in-process replay's config.
    #[error(transparent)]
    ReplayConfig(#[from] ConfigError),
    /// The replay's checkpoints.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// libtorch.
    #[error(transparent)]
    Torch(#[from] tch::TchError),
}

/// This crate's results.
pub type Result<T, E = TrainingError> = std::result::Result<T, E>;

/// `.io("read", path)` on an I/O result: the error names the path and what was done.
pub trait IoContext<T> {
    /// The result, its error as [`TrainingError::Io`].
    fn io(self, action: &'static str, path: &Path) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn io(self, action: &'static str, path: &Path) -> Result<T> {
        self.map_err(|source| TrainingError::Io {
            action,
            path: path.to_owned(),
            source,
        })
    }
}

/// `error` with its sources, `: `-separated (as `anyhow` prints `{:#}`): for logs.
pub fn report(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}

/// A checkpoint's `state.json` that does not hold an embedded run's state.
pub(crate) fn corrupt_state(reason: &str) -> TrainingError {
    TrainingError::Corrupt {
        path: PathBuf::from("state.json"),
        what: "an embedded run's checkpoint state".into(),
        reason: reason.into(),
    }
}
