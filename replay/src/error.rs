//! Error types of the replay crate, and their gRPC status codes.

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use fa_ddqn_check::InvalidField;
use thiserror::Error;

/// A replay setting out of range: the table it belongs to, if any, and the field with what
/// is wrong with it.
#[derive(Debug, Clone, PartialEq, Error)]
pub struct ConfigError {
    /// The table, for one table's settings (`None`: a setting of the server).
    pub table: Option<String>,
    /// The field (inside the table's entry, e.g. `rate_limiter.error_buffer`; or a key of
    /// `[replay]`, e.g. `replay.keep_checkpoints`) and what is wrong with it.
    pub invalid: InvalidField,
}

impl ConfigError {
    /// A problem with a setting of table `table`.
    pub(crate) fn in_table(table: &str, invalid: InvalidField) -> Self {
        Self {
            table: Some(table.to_owned()),
            invalid,
        }
    }
}

/// A problem with a setting of the server itself.
impl From<InvalidField> for ConfigError {
    fn from(invalid: InvalidField) -> Self {
        Self {
            table: None,
            invalid,
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("invalid replay config")?;
        if let Some(table) = &self.table {
            write!(f, " for table `{table}`")?;
        }
        write!(f, ": {}", self.invalid)
    }
}

/// Why a table operation failed. Nothing stored before is lost in any of these cases.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// Bad input.
    #[error("invalid argument: {0}")]
    Invalid(#[from] InvalidField),
    /// No table of that name.
    #[error("field `table`: no table named `{0}`")]
    UnknownTable(String),
    /// No item with that key.
    #[error("table `{table}` has no item with key {key}")]
    UnknownKey {
        /// The table.
        table: String,
        /// The key.
        key: u64,
    },
    /// The rate limiter did not allow the call within its timeout.
    #[error(
        "{operation} on table `{table}` was held back by the rate limiter for {waited:?} and timed out"
    )]
    RateLimited {
        /// `insert` or `sample`.
        operation: &'static str,
        /// The table.
        table: String,
        /// How long the call waited.
        waited: Duration,
    },
    /// The item alone is larger than the table's byte budget.
    #[error(
        "an item of {bytes} bytes does not fit the byte budget of table `{table}` ({max_bytes} bytes)"
    )]
    TooLarge {
        /// The table.
        table: String,
        /// The item's size.
        bytes: u64,
        /// The budget.
        max_bytes: u64,
    },
    /// The table is shutting down.
    #[error("table `{0}` is shutting down")]
    Closed(String),
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

/// A checkpoint problem, naming the file.
#[derive(Debug, Error)]
pub enum CheckpointError {
    /// Reading or writing failed.
    #[error("checkpoint I/O on `{path}`: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file's contents are not what the manifest says (truncated, corrupt, or from
    /// another format version).
    #[error("corrupt checkpoint file `{path}`: {message}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// No complete checkpoint exists under the directory.
    #[error("no complete checkpoint under `{0}`")]
    NotFound(PathBuf),
}

impl CheckpointError {
    /// The gRPC code of a `Checkpoint` call that failed so: a full disk is
    /// RESOURCE_EXHAUSTED, a directory the server may not write FAILED_PRECONDITION (both
    /// need an operator, not a retry), anything else INTERNAL.
    pub fn code(&self) -> tonic::Code {
        use std::io::ErrorKind;
        match self {
            CheckpointError::Io { source, .. } => match source.kind() {
                ErrorKind::StorageFull | ErrorKind::QuotaExceeded | ErrorKind::FileTooLarge => {
                    tonic::Code::ResourceExhausted
                }
                ErrorKind::ReadOnlyFilesystem
                | ErrorKind::PermissionDenied
                | ErrorKind::NotADirectory => tonic::Code::FailedPrecondition,
                _ => tonic::Code::Internal,
            },
            CheckpointError::Corrupt { .. } | CheckpointError::NotFound(_) => tonic::Code::Internal,
        }
    }
}

impl From<ReplayError> for tonic::Status {
    fn from(e: ReplayError) -> Self {
        use tonic::Code;
        let code = match &e {
            ReplayError::Invalid(_) => Code::InvalidArgument,
            ReplayError::UnknownTable(_) => Code::InvalidArgument,
            ReplayError::UnknownKey { .. } => Code::NotFound,
            ReplayError::RateLimited { .. } => Code::DeadlineExceeded,
            ReplayError::TooLarge { .. } => Code::ResourceExhausted,
            ReplayError::Closed(_) => Code::Unavailable,
            ReplayError::Checkpoint(e) => e.code(),
        };
        tonic::Status::new(code, e.to_string())
    }
}
