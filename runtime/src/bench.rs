//! `fa-ddqn bench-cluster`: env steps/s and learner updates/s of the embedded mode and of
//! local clusters with 1, 2, … actors, measured one after the other in one run on the same
//! config (so the ratios compare like with like); and the learner's own sampling path, the
//! rows `fa-ddqn replay bench` adds beside the gRPC figures ([`learner_sampling`]).

use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::cluster::{ClusterSettings, run_cluster};
use crate::error::{Result, RuntimeError};
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::train::{NoProgress, train};
use fa_ddqn_training::{IoContext as _, TrainingError};

/// One measured mode.
#[derive(Debug, Clone, PartialEq)]
pub struct Throughput {
    /// `embedded` or `N actor(s)`.
    pub mode: String,
    /// Env steps per second over the run (all actors).
    pub steps_per_s: f64,
    /// Learner updates per second.
    pub updates_per_s: f64,
    /// Wall-clock seconds of the whole run, process start-up included.
    pub wall_s: f64,
}

/// The figures of one benchmark run.
#[derive(Debug, Clone, PartialEq)]
pub struct ThroughputReport {
    /// Transitions per run.
    pub iterations: u64,
    /// One row per mode; the first is the embedded mode.
    pub rows: Vec<Throughput>,
}

impl fmt::Display for ThroughputReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} transitions per run; rates over the run's own steps (first to last row)",
            self.iterations
        )?;
        writeln!(
            f,
            "| mode | env steps/s | learner updates/s | vs embedded (steps) | wall s |"
        )?;
        writeln!(f, "|---|---|---|---|---|")?;
        let base = self.rows.first().map_or(1.0, |r| r.steps_per_s);
        for r in &self.rows {
            writeln!(
                f,
                "| {} | {:.2} | {:.2} | {:.2}× | {:.1} |",
                r.mode,
                r.steps_per_s,
                r.updates_per_s,
                r.steps_per_s / base,
                r.wall_s
            )?;
        }
        Ok(())
    }
}

/// The values of column `name` of a run's CSV file.
fn read_column(path: &Path, name: &str) -> Result<Vec<String>> {
    let text = fs::read_to_string(path).io("read", path)?;
    let corrupt = |reason: String| TrainingError::Corrupt {
        path: path.to_owned(),
        what: "a run's CSV file".into(),
        reason,
    };
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    let column = header
        .split(',')
        .position(|c| c == name)
        .ok_or_else(|| corrupt(format!("no {name} column")))?;
    Ok(lines
        .map(|line| {
            line.split(',')
                .nth(column)
                .map(str::to_owned)
                .ok_or_else(|| corrupt(format!("short row: {line}")))
        })
        .collect::<Result<_, _>>()?)
}

/// The `elapsed_s` column of a run's CSV file.
fn elapsed_column(path: &Path) -> Result<Vec<f64>> {
    read_column(path, "elapsed_s")?
        .iter()
        .map(|v| {
            v.parse().map_err(|_| {
                RuntimeError::from(TrainingError::Corrupt {
                    path: path.to_owned(),
                    what: "a run's CSV file".into(),
                    reason: format!("bad elapsed_s `{v}`"),
                })
            })
        })
        .collect()
}

/// Rows per second between a file's first and last row.
fn rate(elapsed: &[f64]) -> f64 {
    match (elapsed.first(), elapsed.last()) {
        (Some(first), Some(last)) if last > first => (elapsed.len() - 1) as f64 / (last - first),
        _ => 0.0,
    }
}

/// Measures the embedded mode and a cluster of each size in `actors`, `iterations`
/// transitions each, in run directories under `work`.
pub fn cluster_throughput(
    config: &RunConfig,
    iterations: u64,
    actors: &[u32],
    executable: PathBuf,
    work: &Path,
) -> Result<ThroughputReport> {
    let stop = AtomicBool::new(false);
    let mut config = config.clone();
    config.train.iterations = iterations;
    config.train.checkpoint_every = 0;
    // One Siamese net for every mode, trained before any clock starts.
    let siamese_dir = work.join("siamese");
    fs::create_dir_all(&siamese_dir).io("create", &siamese_dir)?;
    if config.siamese.weights.is_none() {
        fa_ddqn_training::siamese::load_or_train(&config, &siamese_dir)?;
        config.siamese.weights = Some(siamese_dir.join(fa_ddqn_training::siamese::WEIGHTS_FILE));
    }
    let mut rows = Vec::new();

    let mut embedded = config.clone();
    embedded.train.run_dir = work.join("embedded");
    let began = Instant::now();
    train(&embedded, false, &stop, &mut NoProgress)?;
    let wall_s = began.elapsed().as_secs_f64();
    let metrics = embedded.train.run_dir.join("metrics.csv");
    let steps = elapsed_column(&metrics)?;
    let learned = read_column(&metrics, "loss")?
        .iter()
        .filter(|v| !v.is_empty())
        .count();
    let steps_per_s = rate(&steps);
    rows.push(Throughput {
        mode: "embedded".into(),
        steps_per_s,
        updates_per_s: steps_per_s * learned as f64 / steps.len().max(1) as f64,
        wall_s,
    });

    for &n in actors {
        let mut cluster = config.clone();
        cluster.train.run_dir = work.join(format!("cluster-{n}"));
        let settings = ClusterSettings {
            actors: n,
            executable: executable.clone(),
            resume: false,
        };
        let began = Instant::now();
        run_cluster(&cluster, &settings, &stop)?;
        let wall_s = began.elapsed().as_secs_f64();
        let run = &cluster.train.run_dir;
        let steps_per_s: f64 = (0..n)
            .map(|i| elapsed_column(&run.join("actors").join(format!("actor-{i}.csv"))))
            .collect::<Result<Vec<_>>>()?
            .iter()
            .map(|e| rate(e))
            .sum();
        let updates_per_s = rate(&elapsed_column(&run.join("metrics.csv"))?);
        rows.push(Throughput {
            mode: format!("{n} actor{}", if n == 1 { "" } else { "s" }),
            steps_per_s,
            updates_per_s,
            wall_s,
        });
    }
    Ok(ThroughputReport { iterations, rows })
}

/// The learner's own sampling path against the replay server at `addr` (a separate
/// process): `RemoteReplay` as the learner's update loop drives it (sample a batch,
/// prefetch the next, use this one), each item's state and next state copied out of the
/// replay's buffers into the tensors the learner stacks ([`stored_planes`](fa_ddqn_models::stored_planes)). Two rows: that
/// path, and the same with each batch's planes turned into the network's float input as the
/// learner does before its forward pass ([`input_batch`](fa_ddqn_models::input_batch), here on the CPU), each over
/// `settings.transitions` transitions. Bytes are the transitions' payload, as in the gRPC
/// figures. libtorch runs on one thread, as the CPU configuration's learner does
/// (`train.threads = 1`, deploy/config/cluster.toml): with more, its OpenMP workers spin
/// between operations and take the cores that the client's runtime and the server need (two
/// thirds of this row's samples on a 2-core VM were libgomp's spin loop). Call it outside
/// `runtime` (the client blocks on it).
pub fn learner_sampling(
    runtime: tokio::runtime::Handle,
    addr: std::net::SocketAddr,
    settings: &fa_ddqn_replay::bench::BenchSettings,
) -> Result<Vec<fa_ddqn_replay::bench::Figure>> {
    use fa_ddqn_experience::ExperienceSource as _;
    use fa_ddqn_models::{InputChannels, input_batch, stored_planes};
    use std::time::Duration;

    tch::set_num_threads(1);
    let mut replay = crate::RemoteReplay::connect(
        runtime,
        &format!("http://{addr}"),
        None,
        "",
        fa_ddqn_replay::bench::bench_shape(settings),
        fa_ddqn_training::config::Backoff {
            initial: Duration::from_millis(50),
            max: Duration::from_millis(500),
            give_up: Some(Duration::from_secs(10)),
        },
        Duration::from_secs(1),
        256 << 20,
        fa_ddqn_replay::BearerToken::default(),
    )?;
    let batch = settings.batch as usize;
    let batches = (settings.transitions / batch).max(1);
    let mut figures = Vec::new();
    for normalise in [false, true] {
        let started = Instant::now();
        let mut sampled = 0;
        for i in 0..batches {
            let items = replay.sample(batch)?;
            if i + 1 < batches || !normalise {
                replay.prefetch(batch);
            }
            let (states, next): (Vec<_>, Vec<_>) = items
                .iter()
                .map(|item| {
                    let t = &item.transition;
                    (
                        stored_planes(&t.state, InputChannels::Full),
                        stored_planes(&t.next_state, InputChannels::Full),
                    )
                })
                .unzip();
            if normalise {
                let _ = std::hint::black_box((
                    input_batch(&states, tch::Device::Cpu),
                    input_batch(&next, tch::Device::Cpu),
                ));
            } else {
                let _ = std::hint::black_box((states, next));
            }
            sampled += items.len();
        }
        let name = if normalise {
            format!(
                "learner sampling path + float input (batches of {batch}, prefetch, separate process)"
            )
        } else {
            format!(
                "learner sampling path (batches of {batch}, prefetch, into tensors, separate process)"
            )
        };
        figures.push(fa_ddqn_replay::bench::figure(
            name,
            sampled,
            Some(fa_ddqn_replay::bench::bench_payload_bytes(settings)),
            started.elapsed(),
        ));
    }
    Ok(figures)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_count_intervals_between_the_first_and_last_row() {
        assert_eq!(rate(&[1.0, 1.5, 2.0, 3.0]), 1.5);
        assert_eq!(rate(&[2.0]), 0.0);
        assert_eq!(rate(&[]), 0.0);
    }

    #[test]
    fn columns_are_read_by_name_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        fs::write(&path, "update,loss,elapsed_s\n1,0.5,0.25\n2,,0.75\n").unwrap();
        assert_eq!(read_column(&path, "loss").unwrap(), ["0.5", ""]);
        assert_eq!(elapsed_column(&path).unwrap(), [0.25, 0.75]);
        let err = read_column(&path, "nope").unwrap_err().to_string();
        assert!(
            err.contains("no nope column") && err.contains("m.csv"),
            "{err}"
        );
    }
}
