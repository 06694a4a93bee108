//! What every role writes into a run directory and reads back from it: the resolved
//! config, `metrics.csv`, atomic `checkpoints/iter-N/` directories and their `state.json`,
//! and the learner they restore. The embedded loop and the distributed roles share these.

use std::fs;
use std::io::{BufRead as _, Read as _, Seek as _, SeekFrom, Write as _};
use std::path::{Path, PathBuf};

use fa_ddqn_learner::Learner;
use serde::Serialize;

use crate::config::RunConfig;
use crate::error::{IoContext as _, Result, TrainingError};
use crate::systems::System;

/// The directory of the newest complete checkpoint of `run_dir`.
pub fn latest_checkpoint(run_dir: &Path) -> Result<Option<PathBuf>> {
    Ok(checkpoint_dirs(&run_dir.join("checkpoints"))
        .into_iter()
        .rev()
        .map(|(_, path)| path)
        .find(|path| path.join("state.json").exists()))
}

/// The `iter-N` directories under `root`, oldest first (none when `root` is missing).
fn checkpoint_dirs(root: &Path) -> Vec<(u64, PathBuf)> {
    let Ok(entries) = fs::read_dir(root) else {
        return Vec::new();
    };
    let mut found: Vec<(u64, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let n = e
                .file_name()
                .to_str()?
                .strip_prefix("iter-")?
                .parse()
                .ok()?;
            Some((n, e.path()))
        })
        .collect();
    found.sort();
    found
}

/// The subdirectory of an embedded run's checkpoint that holds its replay.
pub const REPLAY_DIR: &str = "replay";

/// Writes checkpoint `iter-<iteration>` of `run_dir` atomically: `fill` writes the files
/// into a temporary directory, `state` goes to its `state.json` (which marks it complete),
/// and the directory is renamed into place; only the newest `keep` are kept whole. An older
/// one whose iteration `retained` names (a candidate of `[train.selection]`) keeps its
/// networks and loses only its [`REPLAY_DIR`].
pub fn write_checkpoint(
    run_dir: &Path,
    iteration: u64,
    keep: usize,
    retained: &dyn Fn(u64) -> bool,
    state: &impl Serialize,
    fill: impl FnOnce(&Path) -> Result<()>,
) -> Result<PathBuf> {
    let root = run_dir.join("checkpoints");
    let name = format!("iter-{iteration:08}");
    let tmp = root.join(format!("{name}.tmp"));
    let done = root.join(&name);
    if tmp.exists() {
        fs::remove_dir_all(&tmp).io("clear", &tmp)?;
    }
    fs::create_dir_all(&tmp).io("create", &tmp)?;
    fill(&tmp)?;
    let state_path = tmp.join("state.json");
    let json = serde_json::to_string_pretty(state).map_err(|e| TrainingError::Corrupt {
        path: state_path.clone(),
        what: "serialisable".into(),
        reason: e.to_string(),
    })?;
    fs::write(&state_path, json).io("write", &state_path)?;
    if done.exists() {
        fs::remove_dir_all(&done).io("replace", &done)?;
    }
    fs::rename(&tmp, &done).io("rename", &tmp)?;
    prune(&root, keep, retained)?;
    tracing::info!(checkpoint = %done.display(), "checkpoint written");
    Ok(done)
}

/// Opens the run's `metrics.csv` under `header`: started anew for a fresh run (`resume_at`
/// `None`), appended to by a resumed one. `resume_at` is the key (first column: iteration or
/// update) of the first row the resumed process writes; the rows from it on were written
/// after the checkpoint by the process that stopped, and would be written twice, so they
/// are dropped first (with a row that a killed process left without its line break). A file
/// an older build wrote with fewer columns (each of them in `header`, in its order) gets
/// `header`, its rows empty in the new columns; one with other columns is refused, untouched.
pub fn open_metrics(run_dir: &Path, resume_at: Option<u64>, header: &str) -> Result<fs::File> {
    let path = run_dir.join("metrics.csv");
    if let Some(next) = resume_at {
        rewrite_for_resume(&path, next, header)?;
    }
    open_csv(&path, header, resume_at.is_some())
}

/// Rewrites the CSV file at `path` (atomically; untouched when nothing changes) for a
/// process that resumes at key `next` under `header`: without its rows keyed `next` or later
/// and without an unterminated last line, and under `header` if the file's own columns are
/// all in it, in the same order (each row's values moved to their columns, the new ones
/// empty). The first line and rows whose key is not a number stay: only rows known to be
/// repeated go.
fn rewrite_for_resume(path: &Path, next: u64, header: &str) -> Result<()> {
    let text = match fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).io("read", path),
    };
    let written = text.lines().next().unwrap_or_default();
    // For each of today's columns, where the file holds it (None: added since).
    let mut sources: Vec<Option<usize>> = Vec::new();
    if !written.is_empty() && written != header {
        let old: Vec<&str> = written.split(',').collect();
        let mut from = 0;
        for column in header.split(',') {
            let found = old[from..].iter().position(|&c| c == column);
            sources.push(found.map(|i| from + i));
            from += found.map_or(0, |i| i + 1);
        }
        if sources.iter().flatten().count() != old.len() {
            return Err(TrainingError::Refused(format!(
                "{} has the columns `{written}`, this build writes `{header}`: move it aside to resume",
                path.display()
            )));
        }
    }
    let mut kept = String::with_capacity(text.len() + 8 * sources.len());
    let mut dropped = 0usize;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        let key = line.split(',').next().and_then(|k| k.parse::<u64>().ok());
        if !line.ends_with('\n') || (i > 0 && key.is_some_and(|k| k >= next)) {
            dropped += 1;
        } else if sources.is_empty() {
            kept.push_str(line);
        } else if i == 0 {
            kept.push_str(header);
            kept.push('\n');
        } else {
            let values: Vec<&str> = line.trim_end_matches('\n').split(',').collect();
            let row: Vec<&str> = sources
                .iter()
                .map(|s| s.and_then(|i| values.get(i).copied()).unwrap_or_default())
                .collect();
            kept.push_str(&row.join(","));
            kept.push('\n');
        }
    }
    if dropped == 0 && sources.is_empty() {
        return Ok(());
    }
    let tmp = path.with_extension("csv.tmp");
    fs::write(&tmp, kept).io("write", &tmp)?;
    fs::rename(&tmp, path).io("rename", &tmp)?;
    tracing::info!(
        path = %path.display(),
        dropped,
        from = next,
        upgraded = !sources.is_empty(),
        "metrics rewritten for the resumed process"
    );
    Ok(())
}

/// Opens the CSV file `path` for rows under `header`: appended to when `append` (a row that
/// a killed process left without its line break is closed first), else started anew; the
/// header goes first into an empty file. Write each row with one `write_all`, so that a
/// killed process leaves it whole or absent.
pub fn open_csv(path: &Path, header: &str, append: bool) -> Result<fs::File> {
    if let Some(dir) = path.parent() {
        fs::create_dir_all(dir).io("create", dir)?;
    }
    let mut file = fs::OpenOptions::new()
        .create(true)
        .append(append)
        .write(true)
        .truncate(!append)
        .open(path)
        .io("open", path)?;
    if file.metadata().map(|m| m.len() == 0).unwrap_or(true) {
        writeln!(file, "{header}").io("write", path)?;
    } else if !ends_with_line_break(path).io("read", path)? {
        writeln!(file).io("write", path)?;
    }
    Ok(file)
}

/// Whether the CSV file at `path` exists and its first line is `header`.
pub fn written_under(path: &Path, header: &str) -> bool {
    fs::File::open(path).ok().is_some_and(|file| {
        let mut first = String::new();
        std::io::BufReader::new(file).read_line(&mut first).is_ok() && first.trim_end() == header
    })
}

/// Whether the file at `path` ends with a line break (or is empty).
fn ends_with_line_break(path: &Path) -> std::io::Result<bool> {
    let mut file = fs::File::open(path)?;
    if file.seek(SeekFrom::End(0))? == 0 {
        return Ok(true);
    }
    file.seek(SeekFrom::End(-1))?;
    let mut last = [0u8];
    file.read_exact(&mut last)?;
    Ok(last[0] == b'\n')
}

/// Reads the `state.json` of checkpoint `dir`, which must be `what` (named in the error).
pub fn read_checkpoint_state<T: serde::de::DeserializeOwned>(dir: &Path, what: &str) -> Result<T> {
    let path = dir.join("state.json");
    let text = fs::read_to_string(&path).io("read", &path)?;
    serde_json::from_str(&text).map_err(|e| TrainingError::Corrupt {
        path,
        what: what.to_owned(),
        reason: e.to_string(),
    })
}

/// Restores `learner` from checkpoint `dir`, written for `checkpoint_system`, into a run of
/// `system`.
pub fn restore_learner(
    learner: &mut Learner,
    dir: &Path,
    checkpoint_system: System,
    system: System,
) -> Result<()> {
    if checkpoint_system != system {
        return Err(TrainingError::Refused(format!(
            "--resume: the checkpoint is of system `{checkpoint_system}`, the config trains `{system}`"
        )));
    }
    learner
        .restore(dir)
        .map_err(|source| TrainingError::RestoreLearner {
            dir: dir.to_owned(),
            source,
        })
}

/// Creates the run directory, fixes libtorch's thread count and seed, and writes the
/// resolved config (with the thread count used, which results depend on) into it.
pub fn prepare_run_dir(config: &RunConfig) -> Result<()> {
    let t = &config.train;
    fs::create_dir_all(&t.run_dir).io("create run directory", &t.run_dir)?;
    let mut resolved = config.clone();
    if t.threads > 0 {
        tch::set_num_threads(t.threads as i32);
    } else {
        resolved.train.threads = tch::get_num_threads().max(1) as usize;
    }
    resolved.write_resolved(&t.run_dir.join("config.toml"))?;
    tch::manual_seed(t.seed as i64);
    Ok(())
}

fn prune(root: &Path, keep: usize, retained: &dyn Fn(u64) -> bool) -> Result<()> {
    let whole: Vec<(u64, PathBuf)> = checkpoint_dirs(root)
        .into_iter()
        .filter(|(n, path)| !retained(*n) || path.join(REPLAY_DIR).exists())
        .collect();
    let excess = whole.len().saturating_sub(keep);
    for (n, path) in whole.into_iter().take(excess) {
        if retained(n) {
            let replay = path.join(REPLAY_DIR);
            fs::remove_dir_all(&replay).io("remove the replay of old checkpoint", &replay)?;
        } else {
            fs::remove_dir_all(&path).io("remove old checkpoint", &path)?;
        }
    }
    Ok(())
}

/// The complete `iter-N` checkpoints of `run_dir` from iteration `from` on, oldest first:
/// the candidates of `[train.selection]`.
pub fn checkpoints_from(run_dir: &Path, from: u64) -> Vec<(u64, PathBuf)> {
    checkpoints_in(&run_dir.join("checkpoints"), from)
}

/// The complete `iter-N` checkpoints directly under `root` from iteration `from` on,
/// oldest first.
pub fn checkpoints_in(root: &Path, from: u64) -> Vec<(u64, PathBuf)> {
    checkpoint_dirs(root)
        .into_iter()
        .filter(|(n, path)| *n >= from && path.join("state.json").exists())
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

    use super::*;

    /// A complete checkpoint `iter-n` under `root` with a replay.
    fn checkpoint(root: &Path, n: u64) {
        let dir = root.join(format!("iter-{n:08}"));
        fs::create_dir_all(dir.join(REPLAY_DIR)).unwrap();
        fs::write(dir.join(REPLAY_DIR).join("items"), b"replay").unwrap();
        fs::write(dir.join("policy.safetensors"), b"net").unwrap();
        fs::write(dir.join("state.json"), b"{}").unwrap();
    }

    fn listing(root: &Path) -> Vec<(u64, bool, bool)> {
        checkpoint_dirs(root)
            .into_iter()
            .map(|(n, p)| {
                (
                    n,
                    p.join("policy.safetensors").exists(),
                    p.join(REPLAY_DIR).exists(),
                )
            })
            .collect()
    }

    #[test]
    fn a_resumed_run_drops_the_rows_written_after_its_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        // The stopped process got to iteration 13 (and half of 14) after checkpoint 12.
        let before = "iteration,x\n10,a\n11,b\nnote,kept\n12,c\n13,d\n14,";
        fs::write(&path, before).unwrap();
        let mut file = open_metrics(dir.path(), Some(12), "iteration,x").unwrap();
        file.write_all(b"12,C\n").unwrap();
        drop(file);
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "iteration,x\n10,a\n11,b\nnote,kept\n12,C\n"
        );
        // Nothing to drop: the file is appended to as it was; a fresh run starts anew.
        drop(open_metrics(dir.path(), Some(13), "iteration,x").unwrap());
        assert!(fs::read_to_string(&path).unwrap().ends_with("12,C\n"));
        drop(open_metrics(dir.path(), None, "iteration,x").unwrap());
        assert_eq!(fs::read_to_string(&path).unwrap(), "iteration,x\n");
        // A file of an older build with fewer columns gets the new header and empty values.
        fs::write(&path, "iteration,x,t\n10,a,1\nnote,kept\n11,b,2\n12,c,3\n").unwrap();
        drop(open_metrics(dir.path(), Some(12), "iteration,lr,x,y,t").unwrap());
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "iteration,lr,x,y,t\n10,,a,,1\nnote,,kept,,\n11,,b,,2\n"
        );
        // One with other columns (or the same in another order) is refused, left as it was.
        for other in ["iteration,z", "iteration,x,lr,t,y", "iteration,y,x,t,lr"] {
            let err = open_metrics(dir.path(), Some(12), other)
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("has the columns `iteration,lr,x,y,t`") && err.contains(other),
                "{err}"
            );
        }
        assert!(fs::read_to_string(&path).unwrap().ends_with("11,,b,,2\n"));
        // A resume into a directory without metrics starts them.
        let empty = tempfile::tempdir().unwrap();
        drop(open_metrics(empty.path(), Some(5), "iteration,x").unwrap());
        let fresh = empty.path().join("metrics.csv");
        assert_eq!(fs::read_to_string(fresh).unwrap(), "iteration,x\n");
    }

    #[test]
    fn pruning_keeps_the_newest_whole_and_the_candidates_networks() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("checkpoints");
        let candidate = |n: u64| n >= 20;
        for n in [10, 20, 30, 40] {
            checkpoint(&root, n);
            prune(&root, 2, &candidate).unwrap();
        }
        // iter-10 is gone; iter-20 lost its replay only; the newest two are whole.
        assert_eq!(
            listing(&root),
            [(20, true, false), (30, true, true), (40, true, true)]
        );
        checkpoint(&root, 50);
        prune(&root, 2, &candidate).unwrap();
        assert_eq!(
            listing(&root),
            [
                (20, true, false),
                (30, true, false),
                (40, true, true),
                (50, true, true)
            ]
        );
        // The newest complete one is what --resume takes; the candidates from 30 on.
        assert_eq!(
            latest_checkpoint(dir.path()).unwrap(),
            Some(root.join("iter-00000050"))
        );
        let from_30: Vec<u64> = checkpoints_from(dir.path(), 30)
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        assert_eq!(from_30, [30, 40, 50]);
        // Without candidates, pruning removes whole directories, as before.
        prune(&root, 1, &|_| false).unwrap();
        assert_eq!(listing(&root), [(50, true, true)]);
    }
}
