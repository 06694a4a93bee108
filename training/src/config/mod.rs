//! The run config file: one TOML document whose tables configure each library. The
//! sections of this crate's own loops live in its submodules; this module imports nothing
//! from the modules that use the config (no cycles between them).

use std::path::Path;

use fa_ddqn_actor::RewardConfig;
use fa_ddqn_check::{InvalidField, require};
use fa_ddqn_experience::TransitionShape;
use fa_ddqn_learner::LearnerConfig;
use fa_ddqn_models::{DescentFootprint, QNetConfig, QNetGeometry};
use fa_ddqn_perception::PerceptionConfig;
use fa_ddqn_replay::{AuthConfig, ReplayConfig, TableConfig, TlsConfig};
use fa_ddqn_sim::SimConfig;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainingError};
use crate::systems::System;

mod distributed;
mod eval;
pub mod extends;
pub mod settings;
mod siamese;
mod train;

pub use distributed::{ApexEpsilon, Backoff, DistributedConfig, Transport, WEIGHT_CHUNK_BYTES};
pub use eval::EvalConfig;
pub use settings::{Setting, SettingError};
pub use siamese::SiameseSection;
pub use train::{DeviceChoice, SelectionConfig, SelectionKind, TrainConfig};

/// The whole run config. Every table and key is optional; defaults are the paper's settings
/// where the paper gives them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// The simulator (`[sim]`, `[sim.grasp]`, …).
    pub sim: SimConfig,
    /// The replay server (`[replay]`, `[[replay.tables]]`).
    pub replay: ReplayConfig,
    /// Segmentation, Algorithm 1 and object crops (`[perception]`).
    pub perception: PerceptionConfig,
    /// The Siamese target-similarity net and its training (`[siamese]`, `[siamese.net]`).
    pub siamese: SiameseSection,
    /// The Q-network (`[model]`).
    pub model: QNetConfig,
    /// The Double-DQN learner (`[learner]`, `[learner.optimiser]`, `[learner.target_update]`).
    pub learner: LearnerConfig,
    /// The reward of eq. 8 (`[reward]`).
    pub reward: RewardConfig,
    /// The training loop (`[train]`).
    pub train: TrainConfig,
    /// The Table I evaluation protocol (`[eval]`).
    pub eval: EvalConfig,
    /// The distributed roles (`[distributed]`).
    pub distributed: DistributedConfig,
    /// Bearer tokens of the gRPC services (`[auth]`; off unless a token is set).
    pub auth: AuthConfig,
    /// TLS of the gRPC services (`[tls]`; off unless a file is named).
    pub tls: TlsConfig,
}

impl RunConfig {
    /// Reads the config at `path`, or the defaults when there is none; validates it.
    pub fn load(path: Option<&Path>) -> Result<Self> {
        Self::load_with(path, |_| {})
    }

    /// Reads the config at `path` (or the defaults; with the files it `extends`, see
    /// [`extends`]), applies `overrides` (a command's
    /// flags), derives what is derived and validates the result once: a flag is checked like
    /// the key it sets.
    pub fn load_with(path: Option<&Path>, overrides: impl FnOnce(&mut Self)) -> Result<Self> {
        Self::load_layered(path, &[], overrides)
    }

    /// [`load_with`](Self::load_with) with `settings` (`--set KEY=VALUE`, see [`settings`])
    /// laid over the file in order before the command's own flags, which win.
    pub fn load_layered(
        path: Option<&Path>,
        settings: &[Setting],
        overrides: impl FnOnce(&mut Self),
    ) -> Result<Self> {
        let (config, chain) = match path {
            Some(path) => extends::read(path)?,
            None => (RunConfig::default(), Vec::new()),
        };
        let mut config = settings::set_all(config, path, settings)?;
        overrides(&mut config);
        config.derive_replay_shapes();
        let files = match chain.split_first() {
            Some((file, [])) => format!("file `{}`", file.display()),
            Some((file, bases)) => format!(
                "file `{}`, which extends `{}`,",
                file.display(),
                bases
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join("`, which extends `")
            ),
            None => "the defaults".to_owned(),
        };
        let origin = match settings {
            [] => format!("{files} with the command's flags"),
            _ => format!(
                "{files} with {} and the command's flags",
                settings::listed(settings)
            ),
        };
        let checked = |result: Result<(), Box<dyn std::error::Error + Send + Sync>>| {
            result.map_err(|source| TrainingError::Config {
                origin: origin.clone(),
                source,
            })
        };
        checked(config.sim.validate().map_err(Into::into))?;
        checked(config.replay.validate().map_err(Into::into))?;
        checked(config.perception.validate().map_err(Into::into))?;
        checked(config.siamese.net.validate().map_err(Into::into))?;
        checked(config.learner.validate().map_err(Into::into))?;
        checked(config.reward.validate().map_err(Into::into))?;
        checked(config.train.validate().map_err(Into::into))?;
        checked(config.eval.validate().map_err(Into::into))?;
        checked(config.distributed.validate().map_err(Into::into))?;
        checked(config.tls.validate().map_err(Into::into))?;
        checked(config.check_consistency().map_err(Into::into))?;
        Ok(config)
    }

    /// The Q-network's geometry: the heightmap side and the push directions of `[sim]`.
    pub fn qnet_geometry(&self) -> QNetGeometry {
        QNetGeometry {
            heightmap: self.sim.workspace.resolution_px,
            angles_deg: self.sim.rotations.angles_deg(),
        }
    }

    /// Applies `system`'s preset (its target rule and curriculum), so the resolved config
    /// shows what ran.
    pub fn apply_system(&mut self, system: System) {
        self.train.system = system;
        self.learner.target_rule = system.target_rule();
        self.train.curriculum.enabled = system.curriculum();
    }

    /// Sets every replay table's transition shape from the simulator (the one place the
    /// heightmap size and the rotation count are entered).
    fn derive_replay_shapes(&mut self) {
        let shape = self.transition_shape();
        for table in &mut self.replay.tables {
            table.shape = shape;
        }
    }

    /// The replay server's config with every table's shape derived from the simulator.
    pub fn replay_config(&self) -> ReplayConfig {
        let mut replay = self.replay.clone();
        let shape = self.transition_shape();
        for table in &mut replay.tables {
            table.shape = shape;
        }
        replay
    }

    /// Checks that the sections agree.
    fn check_consistency(&self) -> Result<(), InvalidField> {
        let shape = self.transition_shape();
        for (i, table) in self.replay.tables.iter().enumerate() {
            if let Some(given) = table.shape_in_file {
                require(
                    given == shape,
                    format!("replay.tables[{i}].shape"),
                    format!(
                        "is {}x{} with {} rotations in table `{}`, but the simulator's is {}x{} \
                         with {} rotations; the shape is derived from `sim.workspace` and \
                         `sim.rotations`: remove the key",
                        given.height,
                        given.width,
                        given.rotations,
                        table.name,
                        shape.height,
                        shape.width,
                        shape.rotations
                    ),
                )?;
            }
        }
        require(
            !(self.tls.enabled()
                && fa_ddqn_replay::unix_socket_of(&self.distributed.replay).is_some()),
            "distributed.replay",
            format!(
                "is the Unix socket `{}`, which carries no TLS, but [tls] is configured: dial \
                 the replay at https://HOST:PORT, or leave TLS out on this host",
                self.distributed.replay
            ),
        )?;
        // The learner's credits ahead are bounded by the server it samples from.
        let in_flight = self.replay.limits.max_sample_in_flight;
        require(
            self.distributed.prefetch_batches <= in_flight,
            "distributed.prefetch_batches",
            format!(
                "is {}, more than the replay server grants a sample stream ahead \
                 (replay.limits.max_sample_in_flight = {in_flight})",
                self.distributed.prefetch_batches
            ),
        )?;
        // The learner samples `batch_size` items per update and does `updates_per_step`
        // updates per insert: a limiter that wants more samples per insert than that holds
        // the actors back for good once its error buffer is used up.
        let sampled_per_insert = (self.learner.batch_size * self.train.updates_per_step) as f64;
        for (i, table) in self.replay.tables.iter().enumerate() {
            if let Some(spi) = table.rate_limiter.samples_per_insert {
                require(
                    spi <= sampled_per_insert,
                    format!("replay.tables[{i}].rate_limiter.samples_per_insert"),
                    format!(
                        "is {spi} in table `{}`, more than the learner samples per insert \
                         (learner.batch_size × train.updates_per_step = {sampled_per_insert}): \
                         actors and learner would wait on each other",
                        table.name
                    ),
                )?;
                // The learner samples nothing before the replay holds
                // `train.learning_starts` items, so the limiter must let that many in on
                // inserts alone: (learning_starts − min_size_to_sample) × spi within the
                // error buffer.
                let limiter = &table.rate_limiter;
                let unsampled = self
                    .train
                    .learning_starts
                    .saturating_sub(limiter.min_size_to_sample as usize);
                let needed = unsampled as f64 * spi;
                require(
                    limiter.error_buffer >= needed,
                    format!("replay.tables[{i}].rate_limiter.error_buffer"),
                    format!(
                        "is {} in table `{}`, less than (train.learning_starts − \
                         min_size_to_sample) × samples_per_insert = {needed}: the actors \
                         could not store the {} transitions the learner waits for before \
                         it samples, and both would wait for good",
                        limiter.error_buffer, table.name, self.train.learning_starts
                    ),
                )?;
            }
        }
        let selection = &self.train.selection;
        require(
            selection.kind != SelectionKind::Validation || selection.seed != self.eval.seed,
            "train.selection.seed",
            format!(
                "is eval.seed ({}): checkpoints would be selected on Table I's own scenes; \
                 pick a validation seed of its own",
                self.eval.seed
            ),
        )?;
        let side = self.sim.workspace.resolution_px;
        require(
            side.is_multiple_of(self.model.qmap_downsample.max(1)),
            "model.qmap_downsample",
            format!(
                "must divide sim.workspace.resolution_px ({side}), got {}",
                self.model.qmap_downsample
            ),
        )
    }

    /// The finger's descent footprint in heightmap pixels, when refused actions are masked
    /// (`train.mask_refused_actions`).
    pub fn descent_footprint(&self) -> Option<DescentFootprint> {
        let px = self.sim.workspace.pixel_size();
        let g = &self.sim.grasp;
        self.train.mask_refused_actions.then(|| DescentFootprint {
            push_px: g.push_distance_m / px,
            along_px: g.finger_thickness_m / px,
            across_px: g.finger_width_m / px,
        })
    }

    /// The replay's default table: its first (the server's when a request names none).
    pub fn default_table(&self) -> Option<&TableConfig> {
        self.replay.tables.first()
    }

    /// The transitions' shape: the simulator's heightmap and rotation count.
    pub fn transition_shape(&self) -> TransitionShape {
        let side = self.sim.workspace.resolution_px as u32;
        TransitionShape {
            height: side,
            width: side,
            rotations: self.sim.rotations.count() as u32,
        }
    }

    /// Writes the resolved config (every value, defaults included) to `path`.
    pub fn write_resolved(&self, path: &Path) -> Result<()> {
        let text = toml::to_string(self).map_err(|e| TrainingError::Internal {
            what: "serialise the config",
            reason: e.to_string(),
        })?;
        // Atomically: the roles of a local cluster read the run's config.toml while the
        // learner writes its own resolved copy there (a reader once saw it truncated, and
        // ran on the defaults).
        Ok(fa_ddqn_models::weights::write_atomic(
            path,
            text.as_bytes(),
        )?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learners_batches_ahead_are_bounded_by_what_the_server_lets_a_stream_have() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        let load = |text: &str| {
            std::fs::write(&path, text).unwrap();
            RunConfig::load(Some(&path))
        };
        let config = load("[distributed]\nprefetch_batches = 4\n").unwrap();
        assert_eq!(config.distributed.prefetch_batches, 4);
        let err = crate::report(&load("[distributed]\nprefetch_batches = 5\n").unwrap_err());
        assert!(
            err.contains(
                "`distributed.prefetch_batches`: is 5, more than the replay server grants a \
                 sample stream ahead (replay.limits.max_sample_in_flight = 4)"
            ),
            "{err}"
        );
        let raised =
            "[distributed]\nprefetch_batches = 5\n[replay.limits]\nmax_sample_in_flight = 8\n";
        assert_eq!(load(raised).unwrap().distributed.prefetch_batches, 5);
        let err = crate::report(&load("[distributed]\nprefetch_batches = 0\n").unwrap_err());
        assert!(err.contains("distributed.prefetch_batches"), "{err}");
    }

    #[test]
    fn a_replay_socket_is_taken_without_tls_and_refused_with_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        let socket = "[distributed]\nreplay = \"unix:/run/fa-ddqn/replay.sock\"\n";
        std::fs::write(&path, socket).unwrap();
        let config = RunConfig::load(Some(&path)).unwrap();
        assert_eq!(config.distributed.replay, "unix:/run/fa-ddqn/replay.sock");
        let with_tls = format!(
            "{socket}[tls]\ncert_file = \"a.pem\"\nkey_file = \"a.key\"\nca_file = \"ca.pem\"\n"
        );
        std::fs::write(&path, with_tls).unwrap();
        let err = crate::report(&RunConfig::load(Some(&path)).unwrap_err());
        assert!(
            err.contains(
                "`distributed.replay`: is the Unix socket `unix:/run/fa-ddqn/replay.sock`, which \
                 carries no TLS, but [tls] is configured"
            ),
            "{err}"
        );
    }

    #[test]
    fn a_rate_limit_the_learner_cannot_meet_is_refused() {
        let text = "[learner]\nbatch_size = 2\n[[replay.tables]]\nname = \"transitions\"\n\
                    [replay.tables.rate_limiter]\nsamples_per_insert = 4.0\nerror_buffer = 8.0\n";
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, text).unwrap();
        let err = crate::report(&RunConfig::load(Some(&path)).unwrap_err());
        assert!(
            err.contains(
                "`replay.tables[0].rate_limiter.samples_per_insert`: is 4 in table `transitions`, \
                 more than the learner samples per insert (learner.batch_size × \
                 train.updates_per_step = 2)"
            ),
            "{err}"
        );
        std::fs::write(&path, text.replace("4.0", "2.0")).unwrap();
        RunConfig::load(Some(&path)).unwrap();
        // learning_starts 4 (the default) at 2 samples per insert needs an error buffer of
        // (4 − 1) × 2 = 6: with 2 the actor stops after 2 inserts and the learner never
        // starts (a run of round 10 that waited so).
        let tight = text.replace("4.0", "2.0").replace("8.0", "2.0");
        std::fs::write(&path, &tight).unwrap();
        let err = crate::report(&RunConfig::load(Some(&path)).unwrap_err());
        assert!(
            err.contains(
                "`replay.tables[0].rate_limiter.error_buffer`: is 2 in table `transitions`, \
                 less than (train.learning_starts − min_size_to_sample) × samples_per_insert = 6"
            ),
            "{err}"
        );
        std::fs::write(
            &path,
            tight.replace("error_buffer = 2.0", "error_buffer = 6.0"),
        )
        .unwrap();
        RunConfig::load(Some(&path)).unwrap();
    }

    /// Every leaf of a resolved config as `dotted.key = value` (arrays whole).
    fn leaves(config: &RunConfig) -> std::collections::BTreeMap<String, String> {
        fn walk(
            prefix: &str,
            value: &toml::Value,
            out: &mut std::collections::BTreeMap<String, String>,
        ) {
            match value {
                toml::Value::Table(table) => table.iter().for_each(|(k, v)| {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, out);
                }),
                leaf => {
                    out.insert(prefix.to_string(), leaf.to_string());
                }
            }
        }
        let mut out = std::collections::BTreeMap::new();
        walk("", &toml::Value::try_from(config).unwrap(), &mut out);
        out
    }

    /// README: the cluster's config "is configs/cpu.toml with the service addresses, the run
    /// directory and one libtorch thread per container". It was a hand copy that lost keys
    /// cpu.toml gained (`greedy_ties`, `[train.selection]`); this keeps the two together.
    #[test]
    fn the_clusters_config_is_the_cpu_configuration() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let cpu = leaves(&RunConfig::load(Some(&root.join("configs/cpu.toml"))).unwrap());
        let cluster =
            leaves(&RunConfig::load(Some(&root.join("deploy/config/cluster.toml"))).unwrap());
        // The cluster's own facts: where the services are, the run directory on the `runs`
        // volume, one thread per container, learner checkpoints (and replay checkpoints)
        // often enough that a restarted container loses little, and actors that run ahead
        // of the learner (Ape-X) as a scaled `actor` service must.
        let own = [
            "distributed.learner",
            "distributed.learner_listen",
            "distributed.lockstep",
            "distributed.replay",
            "replay.checkpoint_interval_s",
            "train.checkpoint_every",
            "train.run_dir",
            "train.threads",
        ];
        let keys: std::collections::BTreeSet<&String> = cpu.keys().chain(cluster.keys()).collect();
        let differing: Vec<String> = keys
            .into_iter()
            .filter(|k| !own.contains(&k.as_str()) && cpu.get(*k) != cluster.get(*k))
            .map(|k| {
                format!(
                    "{k}: cpu.toml {:?}, cluster.toml {:?}",
                    cpu.get(k),
                    cluster.get(k)
                )
            })
            .collect();
        assert!(differing.is_empty(), "{differing:#?}");
        // And the own keys are really the cluster's (a key dropped from the list above would
        // show here rather than pass unseen).
        for key in own {
            assert_ne!(
                cpu.get(key),
                cluster.get(key),
                "{key} is no longer the cluster's own"
            );
        }
    }

    #[test]
    fn replay_shapes_are_the_simulators() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/cpu.toml");
        let config = RunConfig::load(Some(&path)).unwrap();
        let want = TransitionShape {
            height: 224,
            width: 224,
            rotations: 16,
        };
        assert_eq!(config.transition_shape(), want);
        assert!(config.replay.tables.iter().all(|t| t.shape == want));
        // A config changed in code after loading still gives the server the right shape.
        let mut changed = config.clone();
        changed.sim.rotations = fa_ddqn_sim::RotationSet::default();
        let shape = changed.transition_shape();
        assert_eq!(shape.rotations, 19);
        assert!(
            changed
                .replay_config()
                .tables
                .iter()
                .all(|t| t.shape == shape)
        );
        // The default config agrees with itself too.
        let default = RunConfig::default();
        assert!(
            default
                .replay_config()
                .tables
                .iter()
                .all(|t| t.shape == default.transition_shape())
        );
    }
}
