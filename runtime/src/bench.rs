//! `fa-ddqn bench-cluster`: env steps/s and learner updates/s of the embedded mode and of
//! local clusters with 1, 2, … actors, measured one after the other in one run on the same
//! config (so the ratios compare like with like), with each cluster role's busy time and
//! from it how many actors one learner keeps up with; and the learner's own sampling path, the
//! rows `fa-ddqn replay bench` adds beside the gRPC figures ([`learner_sampling`]).

use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crate::cluster::{ClusterSettings, run_cluster};
use crate::error::{Result, RuntimeError};
use fa_ddqn_training::config::{RunConfig, SelectionKind};
use fa_ddqn_training::train::{NoProgress, train};
use fa_ddqn_training::{IoContext as _, TrainingError};

/// One measured mode.
#[derive(Debug, Clone, PartialEq)]
pub struct Throughput {
    /// Actors of the cluster; 0 for the embedded mode.
    pub actors: u32,
    /// Env steps per second over the run (all actors).
    pub steps_per_s: f64,
    /// Learner updates per second.
    pub updates_per_s: f64,
    /// The learner's busy time per update, from its `metrics.csv` (cluster modes only: the
    /// embedded loop does not time its parts).
    pub learner: Option<LearnerCost>,
    /// Wall-clock seconds of the whole run, process start-up included.
    pub wall_s: f64,
}

/// Mean milliseconds of one learner update: fetching its batch from the replay server
/// (`sample_ms`) and the Double-DQN step (`learn_ms`); waits for inserts are left out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnerCost {
    /// Mean `sample_ms` over the run's updates.
    pub sample_ms: f64,
    /// Mean `learn_ms` over the run's updates.
    pub learn_ms: f64,
}

impl Throughput {
    /// `embedded` or `N actor(s)`.
    pub fn mode(&self) -> String {
        match self.actors {
            0 => "embedded".into(),
            1 => "1 actor".into(),
            n => format!("{n} actors"),
        }
    }

    /// Milliseconds one actor takes per env step (its share of the run's step rate).
    pub fn actor_step_ms(&self) -> Option<f64> {
        (self.actors > 0 && self.steps_per_s > 0.0)
            .then(|| 1e3 * f64::from(self.actors) / self.steps_per_s)
    }

    /// How many actors stepping at this run's pace one learner keeps up with at
    /// `updates_per_step` updates per transition (the embedded loop's replay ratio): an
    /// actor inserts one transition every [`actor_step_ms`](Self::actor_step_ms), the
    /// learner needs `updates_per_step` updates of its measured busy time per transition.
    /// (`sample_ms` is the wait for a batch prefetched during the previous update, so it
    /// hides sampling's own cost: it is no bound for a learner whose step is much faster.)
    pub fn actors_per_learner(&self, updates_per_step: usize) -> Option<f64> {
        let step = self.actor_step_ms()?;
        let cost = self.learner?;
        let per_update = cost.sample_ms + cost.learn_ms;
        (per_update > 0.0).then(|| step / (per_update * updates_per_step as f64))
    }
}

/// The figures of one benchmark run.
#[derive(Debug, Clone, PartialEq)]
pub struct ThroughputReport {
    /// Transitions per run.
    pub iterations: u64,
    /// Learner updates per transition (`train.updates_per_step`).
    pub updates_per_step: usize,
    /// Whether the cluster actors waited for the learner at every step
    /// (`distributed.lockstep`); their step time then includes the learner's.
    pub lockstep: bool,
    /// One row per mode; the first is the embedded mode.
    pub rows: Vec<Throughput>,
}

impl fmt::Display for ThroughputReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} transitions per run; rates over the run's own steps (first to last row); \
             cluster actors {}",
            self.iterations,
            if self.lockstep {
                "in lockstep (each step waits for the learner)"
            } else {
                "free-running"
            }
        )?;
        writeln!(
            f,
            "| mode | env steps/s | learner updates/s | vs embedded (steps) | wall s \
             | actor ms/step | learner ms/update (sample + learn) \
             | actors one learner feeds |"
        )?;
        writeln!(f, "|---|---|---|---|---|---|---|---|")?;
        let base = self.rows.first().map_or(1.0, |r| r.steps_per_s);
        let or_dash = |v: Option<String>| v.unwrap_or_else(|| "–".into());
        for r in &self.rows {
            // In lockstep an actor's step includes its wait for the learner: no role cost.
            let feeds = r
                .actors_per_learner(self.updates_per_step)
                .filter(|_| !self.lockstep);
            writeln!(
                f,
                "| {} | {:.2} | {:.2} | {:.2}× | {:.1} | {} | {} | {} |",
                r.mode(),
                r.steps_per_s,
                r.updates_per_s,
                r.steps_per_s / base,
                r.wall_s,
                or_dash(r.actor_step_ms().map(|ms| format!("{ms:.0}"))),
                or_dash(r.learner.map(|c| format!(
                    "{:.0} ({:.1} + {:.0})",
                    c.sample_ms + c.learn_ms,
                    c.sample_ms,
                    c.learn_ms
                ))),
                or_dash(feeds.map(|n| format!("{n:.2}"))),
            )?;
        }
        if !self.lockstep {
            writeln!(
                f,
                "(actors one learner feeds = actor ms/step ÷ (learner ms/update × {} \
                 update(s) per transition), each role on cores of its own)",
                self.updates_per_step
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

/// The numbers of column `name` of a run's CSV file.
fn number_column(path: &Path, name: &str) -> Result<Vec<f64>> {
    read_column(path, name)?
        .iter()
        .map(|v| {
            v.parse().map_err(|_| {
                RuntimeError::from(TrainingError::Corrupt {
                    path: path.to_owned(),
                    what: "a run's CSV file".into(),
                    reason: format!("bad {name} `{v}`"),
                })
            })
        })
        .collect()
}

/// The `elapsed_s` column of a run's CSV file.
fn elapsed_column(path: &Path) -> Result<Vec<f64>> {
    number_column(path, "elapsed_s")
}

/// The learner's mean busy time per update from its `metrics.csv`; `None` without rows.
fn learner_cost(metrics: &Path) -> Result<Option<LearnerCost>> {
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let sample = mean(number_column(metrics, "sample_ms")?);
    let learn = mean(number_column(metrics, "learn_ms")?);
    Ok(sample.zip(learn).map(|(sample_ms, learn_ms)| LearnerCost {
        sample_ms,
        learn_ms,
    }))
}

/// Rows per second between a file's first and last row.
fn rate(elapsed: &[f64]) -> f64 {
    match (elapsed.first(), elapsed.last()) {
        (Some(first), Some(last)) if last > first => (elapsed.len() - 1) as f64 / (last - first),
        _ => 0.0,
    }
}

/// `config` as every benchmarked mode runs it: `iterations` transitions, no checkpoints
/// and so no checkpoint selection (a config that validates checkpoints from iteration
/// 3000 on, as `configs/cpu.toml` does, would be refused by the cluster's roles).
fn bench_run_config(config: &RunConfig, iterations: u64) -> RunConfig {
    let mut config = config.clone();
    config.train.iterations = iterations;
    config.train.checkpoint_every = 0;
    config.train.selection.kind = SelectionKind::Final;
    config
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
    let mut config = bench_run_config(config, iterations);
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
        actors: 0,
        steps_per_s,
        updates_per_s: steps_per_s * learned as f64 / steps.len().max(1) as f64,
        learner: None,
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
        let metrics = run.join("metrics.csv");
        rows.push(Throughput {
            actors: n,
            steps_per_s,
            updates_per_s: rate(&elapsed_column(&metrics)?),
            learner: learner_cost(&metrics)?,
            wall_s,
        });
    }
    Ok(ThroughputReport {
        iterations,
        updates_per_step: config.train.updates_per_step,
        lockstep: config.distributed.lockstep,
        rows,
    })
}

/// The learner's own sampling path against the replay server at `url` (a separate
/// process, over TCP or its Unix socket as `placement` names it): `RemoteReplay` as the learner's update loop drives it (sample a batch from its
/// `SampleOnDemand` stream, grant the next batches' credits, use this one), each item's
/// state and next state made into the tensors the learner stacks
/// ([`stored_planes`](fa_ddqn_models::stored_planes): views of the response's buffers).
/// Three rows: that path with one batch granted ahead (`distributed.prefetch_batches = 1`,
/// the default) and with two, and the default with each batch's planes turned into the
/// network's float input as the learner does before its forward pass
/// ([`input_batch`](fa_ddqn_models::input_batch), here on the CPU), each over
/// `settings.transitions` transitions on a connection of its own. Bytes are the
/// transitions' payload, as in the gRPC figures. libtorch runs on one thread, as the CPU configuration's learner does
/// (`train.threads = 1`, deploy/config/cluster.toml): with more, its OpenMP workers spin
/// between operations and take the cores that the client's runtime and the server need (two
/// thirds of this row's samples on a 2-core VM were libgomp's spin loop). Call it outside
/// `runtime` (the client blocks on it).
pub fn learner_sampling(
    runtime: tokio::runtime::Handle,
    url: &str,
    placement: fa_ddqn_replay::bench::Placement,
    settings: &fa_ddqn_replay::bench::BenchSettings,
) -> Result<Vec<fa_ddqn_replay::bench::Figure>> {
    use fa_ddqn_experience::ExperienceSource as _;
    use fa_ddqn_models::{InputChannels, input_batch, stored_planes};
    use std::time::Duration;

    tch::set_num_threads(1);
    let connect = |ahead: u32| {
        crate::RemoteReplay::connect(
            runtime.clone(),
            url,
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
        )
        .map(|replay| replay.with_prefetch(ahead))
    };
    let batch = settings.batch as usize;
    let batches = (settings.transitions / batch).max(1);
    let mut figures = Vec::new();
    // `distributed.prefetch_batches` 1 (the default) and 2, then the default with the
    // network's float input.
    for (ahead, normalise) in [(1, false), (2, false), (1, true)] {
        let mut replay = connect(ahead)?;
        let started = Instant::now();
        let mut sampled = 0;
        for i in 0..batches {
            let items = replay.sample(batch)?;
            if i + (ahead as usize) < batches {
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
        let ahead = match ahead {
            1 => "1 batch".to_owned(),
            n => format!("{n} batches"),
        };
        let name = if normalise {
            format!(
                "learner sampling path + float input (batches of {batch}, {ahead} ahead, {placement})"
            )
        } else {
            format!(
                "learner sampling path (batches of {batch}, {ahead} ahead, into tensors, {placement})"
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

    fn row(actors: u32, steps_per_s: f64, learner: Option<LearnerCost>) -> Throughput {
        Throughput {
            actors,
            steps_per_s,
            updates_per_s: 1.0,
            learner,
            wall_s: 1.0,
        }
    }

    #[test]
    fn a_learner_feeds_as_many_actors_as_its_update_fits_into_their_step() {
        let cost = LearnerCost {
            sample_ms: 10.0,
            learn_ms: 40.0,
        };
        // Two actors at 8 steps/s together: 250 ms a step each; 50 ms an update.
        let two = row(2, 8.0, Some(cost));
        assert_eq!(two.actor_step_ms(), Some(250.0));
        assert_eq!(two.actors_per_learner(1), Some(5.0));
        // Two updates per transition halve it.
        assert_eq!(two.actors_per_learner(2), Some(2.5));
        // The embedded mode has no roles to set against each other.
        let embedded = row(0, 4.0, None);
        assert_eq!(
            (embedded.actor_step_ms(), embedded.actors_per_learner(1)),
            (None, None)
        );
        assert_eq!(embedded.mode(), "embedded");
        assert_eq!(row(1, 4.0, None).mode(), "1 actor");
        assert_eq!(two.mode(), "2 actors");
        // A run without learner rows, or without steps, gives no figure rather than infinity.
        assert_eq!(row(1, 4.0, None).actors_per_learner(1), None);
        assert_eq!(row(1, 0.0, Some(cost)).actors_per_learner(1), None);
        let free = LearnerCost {
            sample_ms: 0.0,
            learn_ms: 0.0,
        };
        assert_eq!(row(1, 4.0, Some(free)).actors_per_learner(1), None);
    }

    #[test]
    fn the_report_prints_the_role_costs_of_cluster_rows_only() {
        let cost = LearnerCost {
            sample_ms: 10.0,
            learn_ms: 40.0,
        };
        let report = ThroughputReport {
            iterations: 120,
            updates_per_step: 1,
            lockstep: false,
            rows: vec![row(0, 4.0, None), row(2, 8.0, Some(cost))],
        };
        let text = report.to_string();
        assert!(text.contains("free-running"), "{text}");
        let lockstep = ThroughputReport {
            lockstep: true,
            ..report.clone()
        }
        .to_string();
        assert!(lockstep.contains("in lockstep"), "{lockstep}");
        assert!(
            lockstep
                .contains("| 2 actors | 8.00 | 1.00 | 2.00× | 1.0 | 250 | 50 (10.0 + 40) | – |"),
            "{lockstep}"
        );
        assert!(
            text.contains("| embedded | 4.00 | 1.00 | 1.00× | 1.0 | – | – | – |"),
            "{text}"
        );
        assert!(
            text.contains("| 2 actors | 8.00 | 1.00 | 2.00× | 1.0 | 250 | 50 (10.0 + 40) | 5.00 |"),
            "{text}"
        );
    }

    #[test]
    fn the_learner_cost_is_the_mean_of_its_update_rows() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        fs::write(
            &path,
            "update,sample_ms,learn_ms,elapsed_s\n1,2,30,0.1\n2,4,50,0.2\n",
        )
        .unwrap();
        assert_eq!(
            learner_cost(&path).unwrap(),
            Some(LearnerCost {
                sample_ms: 3.0,
                learn_ms: 40.0
            })
        );
        fs::write(&path, "update,sample_ms,learn_ms,elapsed_s\n").unwrap();
        assert_eq!(learner_cost(&path).unwrap(), None);
        fs::write(&path, "update,sample_ms,learn_ms,elapsed_s\n1,x,30,0.1\n").unwrap();
        let err = learner_cost(&path).unwrap_err().to_string();
        assert!(
            err.contains("bad sample_ms `x`") && err.contains("metrics.csv"),
            "{err}"
        );
    }

    #[test]
    fn the_cpu_configuration_benchmarks_without_checkpoint_selection() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/cpu.toml");
        let config = RunConfig::load(Some(&path)).unwrap();
        assert_ne!(config.train.selection.kind, SelectionKind::Final);
        let mut short = config.clone();
        short.train.iterations = 120;
        assert!(
            short.train.validate().is_err(),
            "the case this guards against"
        );
        let bench = bench_run_config(&config, 120);
        assert_eq!(bench.train.iterations, 120);
        assert_eq!(bench.train.checkpoint_every, 0);
        bench.train.validate().unwrap();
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
