//! The set of tables a replay server holds, with its settings.

use std::collections::BTreeMap;
use std::sync::Arc;

use fa_ddqn_check::{InvalidField, at_least, require};
use serde::{Deserialize, Serialize};

use crate::error::{ConfigError, ReplayError};
use crate::table::{Table, TableConfig};

/// Settings of a replay server (the `[replay]` table of a run config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// The tables; the first is the default for requests that name none.
    pub tables: Vec<TableConfig>,
    /// Largest gRPC message accepted or sent, bytes; larger ones get RESOURCE_EXHAUSTED.
    pub max_message_bytes: usize,
    /// How long one insert waits for the rate limiter before failing, milliseconds.
    pub insert_timeout_ms: u64,
    /// How long the calls still open when shutdown begins get to finish, milliseconds;
    /// then their connections are dropped and the final checkpoint is written (an open
    /// `SampleStream` whose client stopped reading would otherwise hold shutdown forever).
    pub shutdown_grace_ms: u64,
    /// Seconds between periodic checkpoints (0: only on request and at shutdown).
    pub checkpoint_interval_s: u64,
    /// Complete checkpoints kept; older ones are deleted after a new one is written.
    pub keep_checkpoints: usize,
    /// Also receive transitions from same-host actors over iceoryx2 shared memory (one
    /// service per table, `fa-ddqn/replay/<grpc port>/<table>`).
    pub shm_ingest: bool,
    /// Bounds on what one request may ask for, checked before anything is allocated.
    pub limits: RequestLimits,
}

/// Bounds on the counts and sizes a client puts in one request (the `[replay.limits]`
/// table). The service checks every one of them before it allocates, so no request can make
/// the server allocate beyond what these and `max_message_bytes` allow; a request over a
/// bound gets INVALID_ARGUMENT naming the field and the bound.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RequestLimits {
    /// Largest `Sample.batch_size`; a batch must also fit `max_message_bytes` at the
    /// table's item size.
    pub max_sample_batch: u32,
    /// Largest `Sample.timeout_ms` (a call held by the rate limiter occupies a worker
    /// thread that long).
    pub max_sample_timeout_ms: u32,
    /// Largest `SampleStream.max_in_flight`: batches a stream may hold ready ahead of its
    /// client (each up to `max_message_bytes`); also the most credits a `SampleOnDemand`
    /// stream may have granted and not yet had answered.
    pub max_sample_in_flight: u32,
    /// `SampleStream`s and `SampleOnDemand` streams open at once (a `SampleStream` holds a
    /// sampling thread while it is open, a `SampleOnDemand` stream one while a draw waits for
    /// the rate limiter); one more is RESOURCE_EXHAUSTED.
    pub max_sample_streams: u32,
    /// Largest number of keys in one `UpdatePriorities` call.
    pub max_priority_updates: usize,
    /// Largest `ListItems.limit`.
    pub max_list_items: u32,
    /// Largest `PriorityHistogram.bins`.
    pub max_histogram_bins: u32,
}

impl Default for RequestLimits {
    fn default() -> Self {
        Self {
            max_sample_batch: 4096,
            max_sample_timeout_ms: 60_000,
            max_sample_in_flight: 4,
            max_sample_streams: 16,
            max_priority_updates: 65_536,
            max_list_items: 10_000,
            max_histogram_bins: 10_000,
        }
    }
}

impl RequestLimits {
    fn check(&self) -> Result<(), InvalidField> {
        at_least("replay.limits.max_sample_batch", self.max_sample_batch, 1)?;
        at_least(
            "replay.limits.max_sample_in_flight",
            self.max_sample_in_flight,
            1,
        )?;
        at_least(
            "replay.limits.max_sample_streams",
            self.max_sample_streams,
            1,
        )?;
        at_least(
            "replay.limits.max_priority_updates",
            self.max_priority_updates,
            1,
        )?;
        at_least("replay.limits.max_list_items", self.max_list_items, 1)?;
        at_least(
            "replay.limits.max_histogram_bins",
            self.max_histogram_bins,
            1,
        )?;
        Ok(())
    }
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            tables: vec![TableConfig::default()],
            max_message_bytes: 64 << 20,
            insert_timeout_ms: 10_000,
            shutdown_grace_ms: 5_000,
            checkpoint_interval_s: 300,
            keep_checkpoints: 3,
            shm_ingest: false,
            limits: RequestLimits::default(),
        }
    }
}

impl ReplayConfig {
    /// Checks the tables and limits, naming the table (if any) and the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        require(
            !self.tables.is_empty(),
            "replay.tables",
            "must hold at least one table, got none",
        )?;
        for (i, table) in self.tables.iter().enumerate() {
            table.validate()?;
            if self.tables[..i].iter().any(|t| t.name == table.name) {
                return Err(ConfigError::in_table(
                    &table.name,
                    InvalidField::new("name", "is used by an earlier table"),
                ));
            }
        }
        at_least("replay.max_message_bytes", self.max_message_bytes, 1024)?;
        at_least("replay.keep_checkpoints", self.keep_checkpoints, 1)?;
        self.limits.check().map_err(ConfigError::from)
    }
}

/// Tables by name.
pub struct ReplayStore {
    tables: BTreeMap<String, Arc<Table>>,
    default: String,
}

impl ReplayStore {
    /// Creates empty tables from validated settings.
    pub fn new(config: &ReplayConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let mut tables = BTreeMap::new();
        for t in &config.tables {
            tables.insert(t.name.clone(), Arc::new(Table::new(t.clone())?));
        }
        Ok(Self {
            tables,
            default: config.tables[0].name.clone(),
        })
    }

    /// The table called `name`, or the default table for an empty name.
    pub fn table(&self, name: &str) -> Result<&Arc<Table>, ReplayError> {
        let name = if name.is_empty() { &self.default } else { name };
        self.tables
            .get(name)
            .ok_or_else(|| ReplayError::UnknownTable(name.to_owned()))
    }

    /// Every table, by name.
    pub fn tables(&self) -> impl Iterator<Item = &Arc<Table>> {
        self.tables.values()
    }

    /// Wakes and fails every blocked call (shutdown).
    pub fn close(&self) {
        for t in self.tables.values() {
            t.close();
        }
    }
}
