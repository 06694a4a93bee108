//! `fa-ddqn eval`: the Table I protocol (known fixtures: 4 trials × 50 episodes with 0–2
//! clutter objects; novel fixture, a cylinder: 1 × 50) for any list of systems, or trials on
//! users' own scene files. Greedy policies; every system sees the same scenes for a seed.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};

use anyhow::{Context, Result};
use fa_ddqn_actor::eval::{EpisodeResult, TrialResult, run_trial, success_summary};
use fa_ddqn_actor::siamese_data::scene_target_reference;
use fa_ddqn_actor::{Belief, Perceiver, Policy, Rollout, SceneSource};
use fa_ddqn_models::{QNetwork, TargetSimilarity};
use fa_ddqn_sim::{SceneGenerator, SceneSpec};

use fa_ddqn_training::config::{EvalConfig, RunConfig};
use fa_ddqn_training::siamese::{WEIGHTS_FILE, load_or_train, load_siamese};
use fa_ddqn_training::systems::System;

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
    /// The object the Siamese similarity S looks for in this set.
    pub target: TargetReference,
}

/// Which object the S channel marks as the target.
#[derive(Debug, Clone, Default)]
pub enum TargetReference {
    /// The reference the Siamese net was trained with (the generators' target).
    #[default]
    Trained,
    /// The target of a scene (a user's own, from a scene file): its crop becomes the
    /// reference, the paper's zero-shot swap of Section IV-C.
    SceneTarget(Box<SceneSpec>),
}

impl TargetReference {
    /// The target of the scene file at `path`.
    pub fn from_scene_file(path: &Path) -> Result<Self> {
        Ok(Self::SceneTarget(Box::new(SceneSpec::from_file(path)?)))
    }

    /// The reference crop (`None`: the trained one), the scene placed with `seed`.
    pub fn crop(&self, config: &RunConfig, seed: u64) -> Result<Option<Vec<f32>>> {
        Ok(match self {
            Self::Trained => None,
            Self::SceneTarget(spec) => Some(scene_target_reference(
                &config.sim,
                &config.perception,
                spec,
                seed,
            )?),
        })
    }
}

impl EvalSet {
    /// The two sets of Table I under `eval`, less any of no trials or no episodes
    /// (`--set eval.known_trials=0` scores the novel set alone).
    ///
    /// Their scenes come from the generators of the config they are evaluated with;
    /// `fa-ddqn eval` uses [`protocol_config`]'s, whose variety is `eval.generators`'.
    pub fn table(eval: &EvalConfig) -> Vec<EvalSet> {
        let sets = vec![
            EvalSet {
                name: "Known Fixture".into(),
                scenes: SceneSource::Generator(SceneGenerator::Known),
                trials: eval.known_trials,
                episodes: eval.known_episodes,
                target: TargetReference::Trained,
            },
            EvalSet {
                name: "Novel Fixture".into(),
                scenes: SceneSource::Generator(SceneGenerator::NovelFixture),
                trials: eval.novel_trials,
                episodes: eval.novel_episodes,
                target: TargetReference::Trained,
            },
        ];
        sets.into_iter()
            .filter(|set| set.trials > 0 && set.episodes > 0)
            .collect()
    }

    /// A set of trials on a user's scene file, whose own target is the S channel's reference.
    pub fn from_scene_file(path: &Path, trials: usize, episodes: usize) -> Result<Self> {
        let spec = SceneSpec::from_file(path)?;
        Ok(Self {
            name: path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("scene")
                .to_owned(),
            target: TargetReference::SceneTarget(Box::new(spec.clone())),
            scenes: SceneSource::Spec(Box::new(spec)),
            trials,
            episodes,
        })
    }
}

/// `config` as Table I's protocol draws its scenes: the generators' variety is
/// `eval.generators` (the standard one unless set), whatever `[sim.generators]` trained on,
/// so that policies trained on randomised scenes are scored on the same sets as the others,
/// and the novel cylinder stands where `eval.novel_fixture` says.
pub fn protocol_config(config: &RunConfig) -> RunConfig {
    let mut protocol = config.clone();
    protocol.sim.generators.variety = config.eval.generators;
    protocol.sim.generators.novel_fixture = config.eval.novel_fixture;
    protocol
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

/// The resolved run config a checkpoint was trained with: the first `config.toml` among the
/// checkpoint's ancestors (`<run>/checkpoints/iter-N/` → `<run>/config.toml`; every run
/// writes one), if any. The network must be built as it was trained, so a command reads
/// this one unless it is given a `--config`.
pub fn config_file_of_checkpoint(checkpoint: &Path) -> Option<PathBuf> {
    checkpoint
        .ancestors()
        .map(|dir| dir.join("config.toml"))
        .find(|path| path.is_file())
}

/// The Siamese weights file for evaluating `checkpoint`: `[siamese].weights`, else the one
/// in the checkpoint's run directory, else the configured run directory's (trained first
/// when missing).
pub fn siamese_file_for(config: &RunConfig, checkpoint: Option<&Path>) -> Result<PathBuf> {
    if let Some(path) = &config.siamese.weights {
        return Ok(path.clone());
    }
    if let Some(found) = checkpoint
        .into_iter()
        .flat_map(Path::ancestors)
        .map(|dir| dir.join(WEIGHTS_FILE))
        .find(|p| p.exists())
    {
        return Ok(found);
    }
    load_or_train(config, &config.train.run_dir)?;
    Ok(config.train.run_dir.join(WEIGHTS_FILE))
}

/// The Siamese model of [`siamese_file_for`].
pub fn siamese_for(config: &RunConfig, checkpoint: Option<&Path>) -> Result<TargetSimilarity> {
    Ok(load_siamese(
        config,
        &siamese_file_for(config, checkpoint)?,
    )?)
}

/// The greedy policy of a learning `system` with its network loaded from `checkpoint` (a
/// checkpoint directory or a `policy.safetensors`), built as `config` says.
pub fn load_policy(config: &RunConfig, system: System, checkpoint: &Path) -> Result<Policy> {
    let geometry = config.qnet_geometry();
    let mut net = QNetwork::new(&config.model, &geometry, config.train.device.device()?)?;
    let file = policy_file(checkpoint);
    net.load(&file).with_context(|| {
        format!(
            "cannot load the policy of `{system}` from `{}`",
            file.display()
        )
    })?;
    Ok(Policy::q_network(
        net,
        system.channels(),
        system.action_mask(),
        config.descent_footprint(),
    ))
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
        load_policy(config, system, checkpoint)?
    } else {
        let footprint = match system {
            System::RandomUnmasked => None,
            _ => config.descent_footprint(),
        };
        Policy::random(config.sim.rotations.angles_deg(), footprint)
    };
    let similarity = siamese_for(config, checkpoint.or(siamese_near))?;
    let perceiver = Perceiver::new(&config.perception, &config.sim, similarity)?;
    let mut rollout = Rollout::new(
        &config.sim,
        perceiver,
        &config.reward,
        config.eval.seed,
        "eval",
    )
    .discount(config.learner.gamma)
    .avoid_repeats(config.train.avoid_repeats);
    let trained = rollout
        .perceiver_mut()
        .similarity_mut()
        .reference()
        .context("cannot read the Siamese reference")?;
    let mut results = Vec::new();
    for set in sets {
        let reference = set.target.crop(config, config.eval.seed)?;
        rollout
            .perceiver_mut()
            .similarity_mut()
            .set_reference(reference.as_deref().unwrap_or(&trained))
            .with_context(|| format!("cannot swap in the target of `{}`", set.name))?;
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

/// Evaluates `entries` with `jobs` worker threads taking the next entry as they finish;
/// the results come back in the order of `entries`. Each system's episodes depend only on
/// `eval.seed`, so the count changes the wall time, not the scenes.
pub fn evaluate_many(
    config: &RunConfig,
    entries: &[(System, Option<&Path>)],
    near: Option<&Path>,
    sets: &[EvalSet],
    jobs: usize,
) -> Result<Vec<SystemResult>> {
    if jobs <= 1 {
        return entries
            .iter()
            .map(|&(system, checkpoint)| evaluate(config, system, checkpoint, near, sets))
            .collect();
    }
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<Result<SystemResult>>>> =
        entries.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                // libtorch's intra-op thread count is per calling thread (OpenMP).
                tch::set_num_threads(1);
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(system, checkpoint)) = entries.get(i) else {
                        break;
                    };
                    let result = evaluate(config, system, checkpoint, near, sets);
                    let failed = result.is_err();
                    *slots[i].lock().unwrap_or_else(PoisonError::into_inner) = Some(result);
                    if failed {
                        // The others stop at their next entry; the first error is reported.
                        next.store(entries.len(), Ordering::Relaxed);
                        break;
                    }
                }
            });
        }
    });
    let mut results = Vec::with_capacity(entries.len());
    for (slot, &(system, _)) in slots.into_iter().zip(entries) {
        match slot.into_inner().unwrap_or_else(PoisonError::into_inner) {
            Some(result) => results.push(result?),
            None => anyhow::bail!("system `{system}` was not evaluated (an earlier system failed)"),
        }
    }
    Ok(results)
}

/// The training seed of the run a checkpoint belongs to: `train.seed` of the first
/// `config.toml` among the checkpoint's ancestors (every run writes one).
pub fn training_seed(checkpoint: &Path) -> Option<u64> {
    checkpoint
        .ancestors()
        .skip(1)
        .map(|dir| dir.join("config.toml"))
        .find(|p| p.exists())
        .and_then(|p| std::fs::read_to_string(p).ok())
        .and_then(|text| text.parse::<toml::Table>().ok())
        .and_then(|t| t.get("train")?.get("seed")?.as_integer())
        .and_then(|s| u64::try_from(s).ok())
}

/// Table I as markdown: mean ± std over trials of the grasp success per set, one row per
/// evaluated policy. A system evaluated with several checkpoints (training seeds) gets one
/// row per seed and then a row with the mean ± standard deviation over its seeds (each
/// seed's mean over its trials; the sample standard deviation, n − 1). Where two of a
/// system's policies share a training seed (or one has none), its rows are numbered and
/// the last says "over N policies", not seeds.
pub fn markdown(results: &[SystemResult]) -> String {
    let Some(first) = results.first() else {
        return String::new();
    };
    let mut out = String::from("| Model |");
    for (name, _) in &first.sets {
        let _ = write!(out, " {name} (%) |");
    }
    out.push_str(" mean steps |\n|---|");
    out.push_str(&"---|".repeat(first.sets.len() + 1));
    let rows = Rows::of(results);
    for (i, r) in results.iter().enumerate() {
        let _ = write!(out, "\n| {} |", rows.labels[i]);
        for (_, trials) in &r.sets {
            let (mean, std) = success_summary(trials);
            let _ = write!(out, " {mean:.1} ± {std:.1} |");
        }
        let _ = write!(out, " {:.1} |", first_set_steps(r));
        if let Some((title, runs)) = rows.summary_after(results, i) {
            let _ = write!(out, "\n| **{title}** |");
            for set in 0..r.sets.len() {
                let means: Vec<f64> = runs
                    .iter()
                    .filter_map(|&j| results[j].sets.get(set))
                    .map(|(_, trials)| success_summary(trials).0)
                    .collect();
                let (mean, sd) = mean_sd(&means);
                let _ = write!(out, " **{mean:.1} ± {sd:.1}** |");
            }
            let steps: Vec<f64> = runs.iter().map(|&j| first_set_steps(&results[j])).collect();
            let _ = write!(out, " {:.1} |", mean_sd(&steps).0);
        }
    }
    out.push('\n');
    out
}

/// The row labels of a table of `results`: the system's title, with its training seed
/// where it has several policies of distinct seeds, else a number.
struct Rows {
    labels: Vec<String>,
    /// Per result: whether its system's rows are seeds (else "policies").
    by_seed: Vec<bool>,
}

impl Rows {
    fn of(results: &[SystemResult]) -> Self {
        let count = |system: System| results.iter().filter(|r| r.system == system).count();
        // Each policy's training seed, read once (from its run's config.toml).
        let seeds: Vec<Option<u64>> = results
            .iter()
            .map(|r| r.checkpoint.as_deref().and_then(training_seed))
            .collect();
        // A system's rows are seeds only if every one has a seed of its own; two policies
        // of one training (two of its checkpoints, or a checkpoint and an average) are not.
        let distinct_seeds = |system: System| {
            let of_system: Vec<Option<u64>> = (0..results.len())
                .filter(|&j| results[j].system == system)
                .map(|j| seeds[j])
                .collect();
            of_system
                .iter()
                .enumerate()
                .all(|(k, s)| s.is_some() && !of_system[..k].contains(s))
        };
        let mut labels = Vec::with_capacity(results.len());
        let mut by_seed = Vec::with_capacity(results.len());
        for (i, r) in results.iter().enumerate() {
            let several = count(r.system) > 1;
            let seeded = several && distinct_seeds(r.system);
            labels.push(match (several, seeded, seeds[i]) {
                (false, _, _) => r.system.title().to_string(),
                (true, true, Some(seed)) => format!("{} (seed {seed})", r.system.title()),
                (true, false, Some(seed)) => {
                    format!("{} (seed {seed}, #{})", r.system.title(), i + 1)
                }
                (true, _, None) => format!("{} (#{})", r.system.title(), i + 1),
            });
            by_seed.push(seeded);
        }
        Self { labels, by_seed }
    }

    /// After the last row of a system with several policies: the title of its summary row
    /// ("X, mean ± SD over N seeds") and the indices of its results.
    fn summary_after(&self, results: &[SystemResult], i: usize) -> Option<(String, Vec<usize>)> {
        let system = results[i].system;
        let runs: Vec<usize> = (0..results.len())
            .filter(|&j| results[j].system == system)
            .collect();
        let last_of_system = !results[i + 1..].iter().any(|o| o.system == system);
        (runs.len() > 1 && last_of_system).then(|| {
            let title = format!(
                "{}, mean ± SD over {} {}",
                system.title(),
                runs.len(),
                if self.by_seed[i] { "seeds" } else { "policies" }
            );
            (title, runs)
        })
    }
}

/// Success per fixture layout of every set that draws more than one (Table I's known set:
/// one fixture, two, a fixture beside its decoy), one row per policy as in [`markdown`],
/// with the share of steps that pushed a decoy; empty when no set mixes layouts.
pub fn layout_markdown(results: &[SystemResult]) -> String {
    let Some(first) = results.first() else {
        return String::new();
    };
    let rows = Rows::of(results);
    let mut out = String::new();
    for (set, (name, trials)) in first.sets.iter().enumerate() {
        let mut layouts: Vec<&str> = Vec::new();
        for e in trials.iter().flat_map(|t| &t.per_episode) {
            if !layouts.contains(&e.layout.as_str()) {
                layouts.push(&e.layout);
            }
        }
        if layouts.len() < 2 {
            continue;
        }
        layouts.sort_unstable();
        let _ = write!(
            out,
            "{name}, by fixture layout (episodes pooled over trials):\n\n| Model |"
        );
        for layout in &layouts {
            let n = trials
                .iter()
                .flat_map(|t| &t.per_episode)
                .filter(|e| e.layout == *layout)
                .count();
            let _ = write!(out, " {layout} (%, n = {n}) |");
        }
        out.push_str(" decoy pushes (% of steps) |\n|---|");
        out.push_str(&"---|".repeat(layouts.len() + 1));
        // Per policy: success per layout and the decoy share, in percent.
        let cells = |r: &SystemResult| -> Vec<f64> {
            let episodes: Vec<&EpisodeResult> = r
                .sets
                .get(set)
                .map(|(_, t)| t.iter().flat_map(|t| &t.per_episode).collect())
                .unwrap_or_default();
            let mut cells: Vec<f64> = layouts
                .iter()
                .map(|layout| {
                    let of: Vec<&&EpisodeResult> =
                        episodes.iter().filter(|e| e.layout == *layout).collect();
                    let wins = of.iter().filter(|e| e.success).count();
                    100.0 * wins as f64 / of.len().max(1) as f64
                })
                .collect();
            let steps: usize = episodes.iter().map(|e| e.steps).sum();
            let decoy: usize = episodes.iter().map(|e| e.acted_on.decoy).sum();
            cells.push(100.0 * decoy as f64 / steps.max(1) as f64);
            cells
        };
        let table: Vec<Vec<f64>> = results.iter().map(cells).collect();
        for (i, row) in table.iter().enumerate() {
            let _ = write!(out, "\n| {} |", rows.labels[i]);
            for cell in row {
                let _ = write!(out, " {cell:.1} |");
            }
            if let Some((title, runs)) = rows.summary_after(results, i) {
                let _ = write!(out, "\n| **{title}** |");
                (0..row.len()).for_each(|column| {
                    let values: Vec<f64> = runs.iter().map(|&j| table[j][column]).collect();
                    let (mean, sd) = mean_sd(&values);
                    let _ = write!(out, " **{mean:.1} ± {sd:.1}** |");
                });
            }
        }
        out.push_str("\n\n");
    }
    out
}

/// Every evaluated episode with the CSV cells that open each of its rows in
/// [`episodes_csv`] and [`steps_csv`] (`system,set,trial,episode,layout`) and the one that
/// closes them (its checkpoint, empty without one), each formatted once per episode.
fn each_episode(
    results: &[SystemResult],
) -> impl Iterator<Item = (String, String, &EpisodeResult)> {
    results.iter().flat_map(|r| {
        let checkpoint = r
            .checkpoint
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        r.sets.iter().flat_map(move |(set, trials)| {
            let checkpoint = checkpoint.clone();
            trials.iter().flat_map(move |t| {
                let checkpoint = checkpoint.clone();
                t.per_episode.iter().map(move |e| {
                    let lead = format!("{},{set},{},{},{}", r.system, t.trial, e.episode, e.layout);
                    (lead, checkpoint.clone(), e)
                })
            })
        })
    })
}

/// One CSV row per episode: its trial, layout, outcome and steps by what they acted on.
pub fn episodes_csv(results: &[SystemResult]) -> String {
    let mut out = String::from(
        "system,set,trial,episode,layout,success,steps,end,on_target,on_fixture,on_decoy,on_clutter,on_nothing,refused,checkpoint\n",
    );
    for (lead, checkpoint, e) in each_episode(results) {
        let a = &e.acted_on;
        let _ = writeln!(
            out,
            "{lead},{},{},{},{},{},{},{},{},{},{checkpoint}",
            e.success,
            e.steps,
            e.end.name(),
            a.target,
            a.fixture,
            a.decoy,
            a.clutter,
            a.nothing,
            a.refused,
        );
    }
    out
}

/// One CSV row per evaluated step: what the finger acted on, then Algorithm 1's fixture
/// likelihood after the step of each segmented object by its ground-truth role (`;` between
/// objects of one role, `target_f` … `clutter_f`), the roles Algorithm 1 saw move (`moved`)
/// and those it counted in the way and still (`in_way`), and on an episode's last step how
/// it ended. What a decoy layout's twins look like to the policy, step by step.
pub fn steps_csv(results: &[SystemResult]) -> String {
    use fa_ddqn_sim::Role;
    let mut out = String::from(
        "system,set,trial,episode,layout,step,acted_on,target_f,fixture_f,decoy_f,clutter_f,moved,in_way,end,checkpoint\n",
    );
    for (lead, checkpoint, e) in each_episode(results) {
        for (i, step) in e.trace.iter().enumerate() {
            let b = &step.beliefs;
            let of = |role: Role| {
                joined(
                    b,
                    |x| x.role == Some(role),
                    |x| format!("{:.2}", x.likelihood),
                )
            };
            let last = i + 1 == e.trace.len();
            let _ = writeln!(
                out,
                "{lead},{},{},{},{},{},{},{},{},{},{checkpoint}",
                i + 1,
                fa_ddqn_actor::acted_on_name(step.acted_on, step.refused),
                of(Role::Target),
                of(Role::Fixture),
                of(Role::Decoy),
                of(Role::Clutter),
                joined(b, |x| x.moved, role_word),
                joined(b, |x| x.in_way, role_word),
                if last { e.end.name() } else { "" },
            );
        }
    }
    out
}

/// The `word`s of the `beliefs` that `keep` keeps, `;`-joined (one CSV cell).
fn joined(
    beliefs: &[Belief],
    keep: impl Fn(&Belief) -> bool,
    word: impl Fn(&Belief) -> String,
) -> String {
    beliefs
        .iter()
        .filter(|b| keep(b))
        .map(word)
        .collect::<Vec<_>>()
        .join(";")
}

/// A segmented object's true role as a CSV word.
fn role_word(belief: &Belief) -> String {
    belief
        .role
        .map_or("none", fa_ddqn_sim::Role::name)
        .to_string()
}

/// Mean steps per episode on a result's first set (the known fixtures in Table I).
fn first_set_steps(r: &SystemResult) -> f64 {
    let Some((_, trials)) = r.sets.first() else {
        return 0.0;
    };
    let n = trials.len().max(1) as f64;
    trials.iter().map(|t| t.mean_steps).sum::<f64>() / n
}

/// Mean and sample standard deviation (n − 1; 0 for a single value).
fn mean_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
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

#[cfg(test)]
mod tests {
    use super::*;
    use fa_ddqn_sim::EpisodeEnd;

    #[test]
    fn the_protocol_draws_table_i_with_the_eval_generators_whatever_training_drew() {
        use fa_ddqn_sim::{GeneratorVariety, NovelFixturePlacement};
        let mut config = RunConfig::default();
        config.sim.generators.variety = GeneratorVariety::Randomised;
        assert_eq!(
            config.sim.generators.novel_fixture,
            NovelFixturePlacement::Beside
        );
        let protocol = protocol_config(&config);
        assert_eq!(protocol.sim.generators.variety, GeneratorVariety::Standard);
        assert_eq!(
            protocol.sim.generators.novel_fixture,
            NovelFixturePlacement::Anywhere
        );
        // Nothing else changes.
        let mut back = protocol.clone();
        back.sim.generators.variety = GeneratorVariety::Randomised;
        back.sim.generators.novel_fixture = NovelFixturePlacement::Beside;
        assert_eq!(back, config);
        config.eval.generators = GeneratorVariety::Randomised;
        config.eval.novel_fixture = NovelFixturePlacement::Beside;
        let protocol = protocol_config(&config);
        assert_eq!(
            protocol.sim.generators.variety,
            GeneratorVariety::Randomised
        );
        assert_eq!(
            protocol.sim.generators.novel_fixture,
            NovelFixturePlacement::Beside
        );
    }

    fn result(system: System, checkpoint: Option<PathBuf>, known: &[usize]) -> SystemResult {
        let trials = known
            .iter()
            .enumerate()
            .map(|(trial, &successes)| TrialResult {
                trial,
                episodes: 50,
                successes,
                mean_steps: 4.0,
                per_episode: Vec::new(),
            })
            .collect();
        SystemResult {
            system,
            checkpoint,
            sets: vec![("Known Fixture".into(), trials)],
        }
    }

    #[test]
    fn a_system_with_several_seeds_gets_a_row_per_seed_and_a_mean_over_seeds() {
        let dir = tempfile::tempdir().unwrap();
        let mut checkpoints = Vec::new();
        for seed in [3, 4] {
            let run = dir.path().join(format!("run-{seed}"));
            let ckpt = run.join("checkpoints/iter-00000010");
            std::fs::create_dir_all(&ckpt).unwrap();
            std::fs::write(run.join("config.toml"), format!("[train]\nseed = {seed}\n")).unwrap();
            checkpoints.push(ckpt);
        }
        let table = markdown(&[
            result(System::Random, None, &[10, 10]),
            result(System::FaDdqn, Some(checkpoints[0].clone()), &[20, 30]),
            result(System::FaDdqn, Some(checkpoints[1].clone()), &[40, 40]),
        ]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 6, "{table}");
        assert!(lines[2].starts_with("| Random | 20.0 ± 0.0 |"), "{table}");
        assert!(
            lines[3].starts_with("| FA-DDQN (seed 3) | 50.0 ± 10.0 |"),
            "{table}"
        );
        assert!(
            lines[4].starts_with("| FA-DDQN (seed 4) | 80.0 ± 0.0 |"),
            "{table}"
        );
        // Seed means 50 and 80: mean 65, sample SD √450 = 21.2.
        assert!(
            lines[5].starts_with("| **FA-DDQN, mean ± SD over 2 seeds** | **65.0 ± 21.2** |"),
            "{table}"
        );
    }

    #[test]
    fn the_steps_csv_shows_each_steps_beliefs_by_role() {
        use fa_ddqn_actor::eval::{ActedOn, StepTrace};
        use fa_ddqn_sim::Role;
        let belief = |role, likelihood, moved, in_way| Belief {
            role: Some(role),
            likelihood,
            moved,
            in_way,
        };
        // Step 1 pushes the target into the decoy, which slides (0); step 2 pushes it into
        // the fixture, which holds (0.75); step 3 grasps.
        let step = |acted_on, refused, beliefs| StepTrace {
            acted_on,
            refused,
            beliefs,
        };
        let trace = vec![
            step(
                Some(Role::Target),
                false,
                vec![
                    belief(Role::Target, 0.0, true, false),
                    belief(Role::Fixture, 0.5, false, false),
                    belief(Role::Decoy, 0.0, true, false),
                ],
            ),
            step(
                Some(Role::Target),
                false,
                vec![
                    belief(Role::Target, 0.0, true, false),
                    belief(Role::Fixture, 0.75, false, true),
                    belief(Role::Decoy, 0.0, false, false),
                ],
            ),
            step(None, true, vec![belief(Role::Fixture, 0.75, false, false)]),
        ];
        let mut r = result(System::FaDdqn, None, &[0]);
        r.sets[0].1[0].per_episode = vec![EpisodeResult {
            episode: 2,
            layout: "1 fixture + 1 decoy".into(),
            success: true,
            steps: 3,
            end: EpisodeEnd::GraspSuccess,
            acted_on: ActedOn::default(),
            trace,
        }];
        let csv = steps_csv(&[r]);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 4, "{csv}");
        assert_eq!(
            lines[1],
            "fa-ddqn,Known Fixture,0,2,1 fixture + 1 decoy,1,target,0.00,0.50,0.00,,target;decoy,,,"
        );
        assert_eq!(
            lines[2],
            "fa-ddqn,Known Fixture,0,2,1 fixture + 1 decoy,2,target,0.00,0.75,0.00,,target,fixture,,"
        );
        assert_eq!(
            lines[3],
            "fa-ddqn,Known Fixture,0,2,1 fixture + 1 decoy,3,refused,,0.75,,,,,grasp-success,"
        );
    }

    #[test]
    fn the_layout_table_counts_successes_and_decoy_pushes_per_layout() {
        use fa_ddqn_actor::eval::ActedOn;
        let episode = |layout: &str, success: bool, decoy: usize| EpisodeResult {
            episode: 0,
            layout: layout.into(),
            success,
            steps: 4,
            end: if success {
                EpisodeEnd::GraspSuccess
            } else {
                EpisodeEnd::StepLimit
            },
            acted_on: ActedOn {
                target: 4 - decoy,
                decoy,
                ..ActedOn::default()
            },
            trace: Vec::new(),
        };
        let with = |per_episode: Vec<EpisodeResult>| {
            let mut r = result(System::FaDdqn, None, &[0]);
            r.sets[0].1[0].per_episode = per_episode;
            r
        };
        // 1 of 2 single-fixture episodes and 0 of 2 decoy ones; 2 decoy pushes of 16 steps.
        let a = with(vec![
            episode("1 fixture", true, 0),
            episode("1 fixture", false, 0),
            episode("1 fixture + 1 decoy", false, 2),
            episode("1 fixture + 1 decoy", false, 0),
        ]);
        let table = layout_markdown(std::slice::from_ref(&a));
        assert!(
            table.contains("| 1 fixture (%, n = 2) | 1 fixture + 1 decoy (%, n = 2) |"),
            "{table}"
        );
        assert!(table.contains("| FA-DDQN | 50.0 | 0.0 | 12.5 |"), "{table}");
        let csv = episodes_csv(&[a]);
        assert_eq!(csv.lines().count(), 5, "{csv}");
        assert!(
            csv.contains(
                "fa-ddqn,Known Fixture,0,0,1 fixture + 1 decoy,false,4,step-limit,2,0,2,0,0,0,"
            ),
            "{csv}"
        );
        // One layout only: no table.
        assert!(layout_markdown(&[with(vec![episode("1 fixture", true, 0)])]).is_empty());
    }

    #[test]
    fn two_policies_of_one_training_are_not_counted_as_two_seeds() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        std::fs::create_dir_all(run.join("policy")).unwrap();
        std::fs::create_dir_all(run.join("policy-average")).unwrap();
        std::fs::write(run.join("config.toml"), "[train]\nseed = 0\n").unwrap();
        let table = markdown(&[
            result(System::FaDdqn, Some(run.join("policy")), &[20, 30]),
            result(System::FaDdqn, Some(run.join("policy-average")), &[40, 40]),
        ]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 5, "{table}");
        assert!(lines[2].starts_with("| FA-DDQN (seed 0, #1) |"), "{table}");
        assert!(lines[3].starts_with("| FA-DDQN (seed 0, #2) |"), "{table}");
        assert!(
            lines[4].starts_with("| **FA-DDQN, mean ± SD over 2 policies** |"),
            "{table}"
        );
    }
}
