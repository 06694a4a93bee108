//! `fa-ddqn eval`: the Table I protocol (known fixtures: 4 trials × 50 episodes with 0–2
//! clutter objects; novel fixture, a cylinder: 1 × 50) for any list of systems, or trials on
//! users' own scene files. Greedy policies; every system sees the same scenes for a seed.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use fa_ddqn_actor::eval::{TrialResult, run_trial, success_summary};
use fa_ddqn_actor::{Perceiver, Policy, Rollout, SceneSource};
use fa_ddqn_models::{QNetGeometry, QNetwork, TargetSimilarity};
use fa_ddqn_sim::{SceneGenerator, SceneSpec};
use serde::{Deserialize, Serialize};

use crate::config::RunConfig;
use crate::siamese::{WEIGHTS_FILE, load_or_train, load_siamese};
use crate::systems::System;

/// The `[eval]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Trials on the known-fixture scenes.
    pub known_trials: usize,
    /// Episodes per known-fixture trial.
    pub known_episodes: usize,
    /// Trials with the novel (cylindrical) fixture.
    pub novel_trials: usize,
    /// Episodes per novel-fixture trial.
    pub novel_episodes: usize,
    /// Seed of the evaluation scenes (shared by all systems).
    pub seed: u64,
    /// Exploration during evaluation (0: greedy).
    pub epsilon: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            known_trials: 4,
            known_episodes: 50,
            novel_trials: 1,
            novel_episodes: 50,
            seed: 1000,
            epsilon: 0.0,
        }
    }
}

impl EvalConfig {
    /// Checks ranges, naming the field.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            (0.0..=1.0).contains(&self.epsilon),
            "eval.epsilon must be in [0, 1], got {}",
            self.epsilon
        );
        Ok(())
    }

    /// The two sets of Table I.
    pub fn table_sets(&self) -> Vec<EvalSet> {
        vec![
            EvalSet {
                name: "Known Fixture".into(),
                scenes: SceneSource::Generator(SceneGenerator::Known),
                trials: self.known_trials,
                episodes: self.known_episodes,
            },
            EvalSet {
                name: "Novel Fixture".into(),
                scenes: SceneSource::Generator(SceneGenerator::NovelFixture),
                trials: self.novel_trials,
                episodes: self.novel_episodes,
            },
        ]
    }
}

/// One column of the table: a scene family and its trials.
#[derive(Debug, Clone)]
pub struct EvalSet {
    /// Column title.
    pub name: String,
    /// Where the scenes come from.
    pub scenes: SceneSource,
    /// Trials.
    pub trials: usize,
    /// Episodes per trial.
    pub episodes: usize,
}

impl EvalSet {
    /// A set of trials on a user's scene file.
    pub fn from_scene_file(path: &Path, trials: usize, episodes: usize) -> Result<Self> {
        let spec = SceneSpec::from_file(path)?;
        Ok(Self {
            name: path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("scene")
                .to_owned(),
            scenes: SceneSource::Spec(Box::new(spec)),
            trials,
            episodes,
        })
    }
}

/// The results of one system.
#[derive(Debug, Clone)]
pub struct SystemResult {
    /// The system.
    pub system: System,
    /// The policy weights evaluated (none for Random).
    pub checkpoint: Option<PathBuf>,
    /// Per set: its name and trials.
    pub sets: Vec<(String, Vec<TrialResult>)>,
}

/// The policy file inside a checkpoint path (a `policy.safetensors` or a directory with one).
pub fn policy_file(checkpoint: &Path) -> PathBuf {
    if checkpoint.is_dir() {
        checkpoint.join("policy.safetensors")
    } else {
        checkpoint.to_path_buf()
    }
}

/// The Siamese model for evaluating `checkpoint`: `[siamese].weights`, else the one in the
/// checkpoint's run directory, else the configured run directory's (trained when missing).
pub fn siamese_for(config: &RunConfig, checkpoint: Option<&Path>) -> Result<TargetSimilarity> {
    if config.siamese.weights.is_none()
        && let Some(found) = checkpoint
            .into_iter()
            .flat_map(Path::ancestors)
            .map(|dir| dir.join(WEIGHTS_FILE))
            .find(|p| p.exists())
    {
        return load_siamese(config, &found);
    }
    load_or_train(config, &config.train.run_dir)
}

/// Evaluates `system` (with its policy weights from `checkpoint`) on `sets`. The Siamese
/// model comes from [`siamese_for`] with `checkpoint`, or `siamese_near` for systems
/// without one (Random), so that all systems of one table see the same S channel.
pub fn evaluate(
    config: &RunConfig,
    system: System,
    checkpoint: Option<&Path>,
    siamese_near: Option<&Path>,
    sets: &[EvalSet],
) -> Result<SystemResult> {
    let policy = if system.learns() {
        let checkpoint = checkpoint.with_context(|| format!("system `{system}` needs --checkpoint (a run's checkpoint directory or policy.safetensors)"))?;
        let geometry = QNetGeometry {
            heightmap: config.sim.workspace.resolution_px,
            angles_deg: config.sim.rotations.angles_deg(),
        };
        let mut net = QNetwork::new(&config.model, &geometry, config.train.device.device()?)?;
        let file = policy_file(checkpoint);
        net.load(&file).with_context(|| {
            format!(
                "cannot load the policy of `{system}` from `{}`",
                file.display()
            )
        })?;
        Policy::q_network(
            net,
            system.channels(),
            system.action_mask(),
            config.descent_footprint(),
        )
    } else {
        Policy::random(config.sim.rotations.count())
    };
    let similarity = siamese_for(config, checkpoint.or(siamese_near))?;
    let perceiver = Perceiver::new(&config.perception, &config.sim, similarity)?;
    let mut rollout = Rollout::new(
        &config.sim,
        perceiver,
        &config.reward,
        config.eval.seed,
        "eval",
    );
    let mut results = Vec::new();
    for set in sets {
        let mut trials = Vec::new();
        for trial in 0..set.trials {
            let result = run_trial(
                &mut rollout,
                &policy,
                &set.scenes,
                trial,
                set.episodes,
                config.eval.seed,
                config.eval.epsilon,
            )?;
            tracing::info!(system = %system, set = %set.name, trial, success = result.success_percent(), "trial done");
            trials.push(result);
        }
        results.push((set.name.clone(), trials));
    }
    Ok(SystemResult {
        system,
        checkpoint: checkpoint.map(Path::to_path_buf),
        sets: results,
    })
}

/// Table I as markdown: mean ± std of the grasp success per set.
pub fn markdown(results: &[SystemResult]) -> String {
    let Some(first) = results.first() else {
        return String::new();
    };
    let mut out = String::from("| Model |");
    for (name, _) in &first.sets {
        let _ = write!(out, " {name} (%) |");
    }
    out.push_str("\n|---|");
    out.push_str(&"---|".repeat(first.sets.len()));
    for r in results {
        let _ = write!(out, "\n| {} |", r.system.title());
        for (_, trials) in &r.sets {
            let (mean, std) = success_summary(trials);
            let _ = write!(out, " {mean:.1} ± {std:.1} |");
        }
    }
    out.push('\n');
    out
}

/// One CSV row per trial.
pub fn csv(results: &[SystemResult]) -> String {
    let mut out =
        String::from("system,set,trial,episodes,successes,success_percent,mean_steps,checkpoint\n");
    for r in results {
        for (set, trials) in &r.sets {
            for t in trials {
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{:.2},{:.3},{}",
                    r.system,
                    set,
                    t.trial,
                    t.episodes,
                    t.successes,
                    t.success_percent(),
                    t.mean_steps,
                    r.checkpoint
                        .as_ref()
                        .map(|p| p.display().to_string())
                        .unwrap_or_default()
                );
            }
        }
    }
    out
}
