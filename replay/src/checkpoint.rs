//! Checkpoints: every table's items, priorities, keys and counters, written atomically and
//! verified on restore.
//!
//! Layout under the checkpoint root: one directory `ckpt-<sequence>` per checkpoint, holding
//! `<table>.items` (see `proto/fa_ddqn/replay/v1/checkpoint.proto`) and `MANIFEST.json`
//! (each file's size and SHA-256), written last. A checkpoint is built in a temporary
//! directory, every file fsynced, then renamed into place, so a crash leaves either the old
//! set or the new one. Restoring verifies sizes and checksums; a truncated or corrupt
//! checkpoint is refused with an error naming the file and the next older one is used.

use std::cell::Cell;
use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};

use fa_ddqn_proto::replay::v1 as pb;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use prost::Message;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tracing::{info, warn};

use crate::error::CheckpointError;
use crate::rate_limiter::LimiterCounters;
use crate::store::ReplayStore;
use fa_ddqn_experience::Transition;

use crate::table::TableSnapshot;
use crate::transition::TransitionWire;

/// Version of the on-disk format written by this build.
pub const FORMAT_VERSION: u32 = 1;
const MANIFEST: &str = "MANIFEST.json";
const PREFIX: &str = "ckpt-";

#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    format_version: u32,
    sequence: u64,
    created_at_ms: u64,
    files: Vec<ManifestFile>,
}

#[derive(Debug, Serialize, Deserialize)]
struct ManifestFile {
    name: String,
    table: String,
    items: u64,
    bytes: u64,
    sha256: String,
}

/// A written checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointSummary {
    /// Its directory.
    pub path: PathBuf,
    /// Items written, all tables together.
    pub items: u64,
}

/// What a restore used and what it refused.
#[derive(Debug)]
pub struct RestoreReport {
    /// The checkpoint restored.
    pub path: PathBuf,
    /// Items restored.
    pub items: u64,
    /// Newer checkpoints refused, with why.
    pub refused: Vec<CheckpointError>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    }
}

fn corrupt(path: &Path, message: impl Into<String>) -> CheckpointError {
    CheckpointError::Corrupt {
        path: path.to_owned(),
        message: message.into(),
    }
}

/// What the checkpoints written through one [`Checkpointer`] and its clones did: the
/// replay server's `fa_ddqn_replay_checkpoint*` metrics.
#[derive(Debug, Clone, Default)]
pub struct CheckpointStats {
    /// Checkpoints written.
    pub written: Counter,
    /// Attempts that failed (each one's error is in the log).
    pub failed: Counter,
    /// Attempts that failed since the last checkpoint written: 0 while checkpoints work.
    pub failing: Gauge,
    /// When the newest checkpoint was written, seconds since the Unix epoch (0: none yet).
    pub last_written: Gauge<f64, AtomicU64>,
}

impl CheckpointStats {
    /// Registers the figures in `registry`.
    pub fn register(&self, registry: &mut Registry) {
        registry.register(
            "fa_ddqn_replay_checkpoints_written",
            "Replay checkpoints written.",
            self.written.clone(),
        );
        registry.register(
            "fa_ddqn_replay_checkpoint_failures",
            "Replay checkpoint attempts that failed (disk full, read-only, I/O error).",
            self.failed.clone(),
        );
        registry.register(
            "fa_ddqn_replay_checkpoint_failing",
            "Checkpoint attempts failed since the last one written (0: checkpoints work).",
            self.failing.clone(),
        );
        registry.register(
            "fa_ddqn_replay_checkpoint_last_written_seconds",
            "When the newest replay checkpoint was written, Unix time (0: none yet).",
            self.last_written.clone(),
        );
    }
}

/// Writes and finds checkpoints under one root directory. Its clones share one write lock:
/// the periodic writer and any number of `Checkpoint` calls write one checkpoint at a time,
/// each with its own sequence number (overlapping writes would pick the same number and
/// build it in the same temporary directory).
#[derive(Debug, Clone)]
pub struct Checkpointer {
    root: PathBuf,
    keep: usize,
    stats: CheckpointStats,
    writing: Arc<Mutex<()>>,
}

impl Checkpointer {
    /// Checkpoints under `root` (created when missing), keeping the newest `keep`.
    pub fn new(root: impl Into<PathBuf>, keep: usize) -> Self {
        Self {
            root: root.into(),
            keep: keep.max(1),
            stats: CheckpointStats::default(),
            writing: Arc::default(),
        }
    }

    /// What its writes did so far.
    pub fn stats(&self) -> &CheckpointStats {
        &self.stats
    }

    /// The root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Complete-looking checkpoint directories, newest first (by sequence number).
    fn checkpoints(root: &Path) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
        let mut found = Vec::new();
        let entries = match fs::read_dir(root) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(found),
            Err(e) => return Err(io(root)(e)),
        };
        for entry in entries {
            let entry = entry.map_err(io(root))?;
            let name = entry.file_name();
            let Some(seq) = name
                .to_str()
                .and_then(|n| n.strip_prefix(PREFIX))
                .and_then(|s| s.parse().ok())
            else {
                continue;
            };
            found.push((seq, entry.path()));
        }
        found.sort_by_key(|entry| std::cmp::Reverse(entry.0));
        Ok(found)
    }

    /// Snapshots every table (briefly holding each table's lock) and writes the checkpoint.
    /// A write that fails (a full or read-only disk) removes what it had written of the new
    /// checkpoint and leaves every earlier one as it was; it is counted in
    /// [`stats`](Self::stats). Writes through clones of one `Checkpointer` wait for each other.
    pub fn write(&self, store: &ReplayStore) -> Result<CheckpointSummary, CheckpointError> {
        // A write that panicked left nothing this lock guards: the next one starts afresh.
        let _one_at_a_time = self
            .writing
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let tmp = Cell::new(None);
        let written = self.write_new(store, &tmp);
        match &written {
            Ok(_) => {
                self.stats.written.inc();
                self.stats.failing.set(0);
                let now = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64());
                self.stats.last_written.set(now);
            }
            Err(_) => {
                self.stats.failed.inc();
                self.stats.failing.inc();
                if let Some(tmp) = tmp.take()
                    && let Err(e) = fs::remove_dir_all(&tmp)
                    && e.kind() != std::io::ErrorKind::NotFound
                {
                    warn!(path = %tmp.display(), error = %e, "cannot remove a failed checkpoint's files");
                }
            }
        }
        written
    }

    /// [`write`](Self::write) without the bookkeeping; `tmp` learns the temporary directory
    /// once there is one to clean up.
    fn write_new(
        &self,
        store: &ReplayStore,
        tmp_dir: &Cell<Option<PathBuf>>,
    ) -> Result<CheckpointSummary, CheckpointError> {
        let began = std::time::Instant::now();
        let snapshots: Vec<(String, TableSnapshot)> = store
            .tables()
            .map(|t| (t.name().to_owned(), t.snapshot()))
            .collect();
        fs::create_dir_all(&self.root).map_err(io(&self.root))?;
        let sequence = Self::checkpoints(&self.root)?
            .first()
            .map_or(1, |(s, _)| s + 1);
        let tmp = self.root.join(format!(
            ".tmp-{PREFIX}{sequence:010}-{}",
            std::process::id()
        ));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
        }
        fs::create_dir_all(&tmp).map_err(io(&tmp))?;
        tmp_dir.set(Some(tmp.clone()));
        let mut files = Vec::new();
        let mut total_items = 0;
        for (table, snapshot) in &snapshots {
            let name = format!("{table}.items");
            let path = tmp.join(&name);
            let (bytes, sha256) = write_table(&path, table, snapshot)?;
            total_items += snapshot.items.len() as u64;
            files.push(ManifestFile {
                name,
                table: table.clone(),
                items: snapshot.items.len() as u64,
                bytes,
                sha256,
            });
        }
        let manifest = Manifest {
            format_version: FORMAT_VERSION,
            sequence,
            created_at_ms: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as u64),
            files,
        };
        let manifest_path = tmp.join(MANIFEST);
        let json = serde_json::to_vec_pretty(&manifest)
            .map_err(|e| corrupt(&manifest_path, e.to_string()))?;
        write_synced(&manifest_path, &json)?;
        sync_dir(&tmp)?;
        let final_path = self.root.join(format!("{PREFIX}{sequence:010}"));
        fs::rename(&tmp, &final_path).map_err(io(&final_path))?;
        tmp_dir.set(None);
        sync_dir(&self.root)?;
        for (_, old) in Self::checkpoints(&self.root)?.into_iter().skip(self.keep) {
            if let Err(e) = fs::remove_dir_all(&old) {
                warn!(path = %old.display(), error = %e, "cannot delete an old checkpoint");
            }
        }
        // From the snapshot on: what a kill during the write can cost beyond the interval.
        let seconds = began.elapsed().as_secs_f64();
        info!(path = %final_path.display(), items = total_items, seconds, "replay checkpoint written");
        Ok(CheckpointSummary {
            path: final_path,
            items: total_items,
        })
    }

    /// Restores `store` from `path`: a checkpoint directory itself, or a root whose newest
    /// verifiable checkpoint is used (newer corrupt ones are refused and reported).
    pub fn restore(store: &ReplayStore, path: &Path) -> Result<RestoreReport, CheckpointError> {
        if path.join(MANIFEST).exists() {
            let items = restore_one(store, path)?;
            return Ok(RestoreReport {
                path: path.to_owned(),
                items,
                refused: Vec::new(),
            });
        }
        let mut refused = Vec::new();
        for (_, candidate) in Self::checkpoints(path)? {
            match restore_one(store, &candidate) {
                Ok(items) => {
                    for e in &refused {
                        warn!(error = %e, "refused a newer checkpoint");
                    }
                    return Ok(RestoreReport {
                        path: candidate,
                        items,
                        refused,
                    });
                }
                Err(e) => refused.push(e),
            }
        }
        match refused.into_iter().next() {
            Some(e) => Err(e),
            None => Err(CheckpointError::NotFound(path.to_owned())),
        }
    }
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut file = File::create(path).map_err(io(path))?;
    file.write_all(bytes).map_err(io(path))?;
    file.sync_all().map_err(io(path))
}

fn sync_dir(path: &Path) -> Result<(), CheckpointError> {
    File::open(path)
        .and_then(|d| d.sync_all())
        .map_err(io(path))
}

/// A writer that hashes what it writes.
struct HashingWriter<W> {
    inner: W,
    hasher: Sha256,
    bytes: u64,
}

impl<W: Write> Write for HashingWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

fn write_table(
    path: &Path,
    table: &str,
    snapshot: &TableSnapshot,
) -> Result<(u64, String), CheckpointError> {
    let file = File::create(path).map_err(io(path))?;
    let mut out = HashingWriter {
        inner: BufWriter::with_capacity(1 << 20, file),
        hasher: Sha256::new(),
        bytes: 0,
    };
    let header = pb::CheckpointHeader {
        format_version: FORMAT_VERSION,
        table: table.to_owned(),
        item_count: snapshot.items.len() as u64,
        next_key: snapshot.next_key,
        inserts: snapshot.inserts,
        samples: snapshot.samples,
        evictions: snapshot.evictions,
        limiter_inserts: snapshot.limiter.inserts,
        limiter_samples: snapshot.limiter.samples,
        limiter_deletes: snapshot.limiter.deletes,
    };
    let mut buf = Vec::new();
    header
        .encode_length_delimited(&mut buf)
        .map_err(|e| corrupt(path, e.to_string()))?;
    out.write_all(&buf).map_err(io(path))?;
    for (info, transition) in &snapshot.items {
        buf.clear();
        let item = pb::CheckpointItem {
            info: Some(crate::wire::item_info_to_proto(info)),
            transition: Some(transition.to_proto()),
        };
        item.encode_length_delimited(&mut buf)
            .map_err(|e| corrupt(path, e.to_string()))?;
        out.write_all(&buf).map_err(io(path))?;
    }
    out.flush().map_err(io(path))?;
    let HashingWriter {
        inner,
        hasher,
        bytes,
    } = out;
    let file = inner.into_inner().map_err(|e| io(path)(e.into_error()))?;
    file.sync_all().map_err(io(path))?;
    Ok((bytes, hex(&hasher.finalize())))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn restore_one(store: &ReplayStore, dir: &Path) -> Result<u64, CheckpointError> {
    let manifest_path = dir.join(MANIFEST);
    let text = fs::read(&manifest_path).map_err(io(&manifest_path))?;
    let manifest: Manifest = serde_json::from_slice(&text)
        .map_err(|e| corrupt(&manifest_path, format!("unreadable manifest: {e}")))?;
    if manifest.format_version != FORMAT_VERSION {
        return Err(corrupt(
            &manifest_path,
            format!(
                "format version {} is not {FORMAT_VERSION}",
                manifest.format_version
            ),
        ));
    }
    // Verify and decode everything before touching any table.
    let mut decoded = Vec::new();
    for file in &manifest.files {
        let path = dir.join(&file.name);
        let table = store.table(&file.table).map_err(|_| {
            corrupt(
                &path,
                format!(
                    "holds table `{}`, which this server does not configure",
                    file.table
                ),
            )
        })?;
        let data = read_verified(&path, file)?;
        let snapshot = decode_table(&path, data, &file.table, &table.config().shape)?;
        decoded.push((Arc::clone(table), snapshot));
    }
    let mut items = 0;
    for (table, snapshot) in decoded {
        items += snapshot.items.len() as u64;
        // Which keys survived: every one below `next_key` that was not evicted.
        info!(
            table = table.name(),
            items = snapshot.items.len(),
            next_key = snapshot.next_key,
            "table restored"
        );
        table.restore(snapshot);
    }
    info!(path = %dir.display(), items, "replay restored from checkpoint");
    Ok(items)
}

/// The file's bytes once its size and checksum match the manifest. Restored items keep
/// slices of this one buffer rather than copies.
fn read_verified(path: &Path, file: &ManifestFile) -> Result<bytes::Bytes, CheckpointError> {
    let mut data = Vec::new();
    BufReader::new(File::open(path).map_err(io(path))?)
        .read_to_end(&mut data)
        .map_err(io(path))?;
    if data.len() as u64 != file.bytes {
        return Err(corrupt(
            path,
            format!(
                "is {} bytes, the manifest says {} (truncated?)",
                data.len(),
                file.bytes
            ),
        ));
    }
    let sum = hex(&Sha256::digest(&data));
    if sum != file.sha256 {
        return Err(corrupt(
            path,
            format!(
                "SHA-256 {sum} does not match the manifest's {}",
                file.sha256
            ),
        ));
    }
    Ok(bytes::Bytes::from(data))
}

fn decode_table(
    path: &Path,
    mut buf: bytes::Bytes,
    table: &str,
    shape: &fa_ddqn_experience::TransitionShape,
) -> Result<TableSnapshot, CheckpointError> {
    let header = pb::CheckpointHeader::decode_length_delimited(&mut buf)
        .map_err(|e| corrupt(path, format!("bad header: {e}")))?;
    if header.format_version != FORMAT_VERSION || header.table != table {
        return Err(corrupt(
            path,
            format!(
                "header is for table `{}`, version {}",
                header.table, header.format_version
            ),
        ));
    }
    let mut items = Vec::with_capacity(header.item_count as usize);
    for index in 0..header.item_count {
        let item = pb::CheckpointItem::decode_length_delimited(&mut buf)
            .map_err(|e| corrupt(path, format!("bad item {index}: {e}")))?;
        let info = item
            .info
            .ok_or_else(|| corrupt(path, format!("item {index} has no info")))?;
        let transition = Transition::from_proto("transition", item.transition, shape)
            .map_err(|e| corrupt(path, format!("item {index}: {e}")))?;
        items.push((
            crate::wire::item_info_from_proto(info),
            Arc::new(transition),
        ));
    }
    if !buf.is_empty() {
        return Err(corrupt(
            path,
            format!("{} bytes follow the last item", buf.len()),
        ));
    }
    Ok(TableSnapshot {
        next_key: header.next_key,
        inserts: header.inserts,
        samples: header.samples,
        evictions: header.evictions,
        limiter: LimiterCounters {
            inserts: header.limiter_inserts,
            samples: header.limiter_samples,
            deletes: header.limiter_deletes,
        },
        items,
    })
}
