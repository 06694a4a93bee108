//! Which checkpoint of a run becomes its policy (`[train.selection]`): the final one (the
//! paper's), the candidate that grasps best on validation scenes of their own seed, never
//! Table I's, or the average of the candidates' networks. The policy is written to
//! `run_dir/policy/` (what `eval --checkpoint` and `scripts/table1.sh` take) with
//! `selected.json`; the candidates' scores go to `run_dir/selection.csv`. Another
//! directory ([`PolicyOut::Dir`]) takes both instead, leaving the run's own policy as it is.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use fa_ddqn_models::weights;
use fa_ddqn_training::config::{EvalConfig, RunConfig, SelectionKind};
use fa_ddqn_training::run_dir::checkpoints_from;
use serde::{Deserialize, Serialize};

use crate::evaluation::{EvalSet, evaluate_many, policy_file};

/// The run directory's policy: the selected checkpoint's network.
pub const POLICY_DIR: &str = "policy";
/// The selected checkpoint's record inside [`POLICY_DIR`].
pub const SELECTED_FILE: &str = "selected.json";
/// The candidates' validation scores, in the run directory.
pub const SCORES_FILE: &str = "selection.csv";

/// One candidate checkpoint and its validation score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Its iteration.
    pub iteration: u64,
    /// Its checkpoint directory.
    pub checkpoint: PathBuf,
    /// Validation episodes played (0 with `kind = "final"`).
    pub episodes: usize,
    /// Of which grasped the target.
    pub successes: usize,
}

impl Candidate {
    /// Validation success rate in percent (0 when it was not validated).
    pub fn success_percent(&self) -> f64 {
        100.0 * self.successes as f64 / self.episodes.max(1) as f64
    }
}

/// What [`select_policy`] chose and why (also `policy/selected.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// How it was chosen.
    pub kind: SelectionKind,
    /// Seed of the validation scenes (with `kind = "validation"`).
    pub seed: Option<u64>,
    /// The candidates, oldest first.
    pub candidates: Vec<Candidate>,
    /// Index of the chosen one in `candidates`.
    pub chosen: usize,
}

impl Selection {
    /// The chosen candidate.
    pub fn best(&self) -> &Candidate {
        &self.candidates[self.chosen]
    }
}

/// The validation scenes: one trial of each set of Table I with its episodes from
/// `[train.selection]`, on scenes of `train.selection.seed`.
fn validation_sets(config: &RunConfig) -> Vec<EvalSet> {
    let v = &config.train.selection;
    let protocol = EvalConfig {
        known_trials: 1,
        known_episodes: v.known_episodes,
        novel_trials: 1,
        novel_episodes: v.novel_episodes,
        ..config.eval.clone()
    };
    EvalSet::table(&protocol)
}

/// Where [`select_policy`] writes the policy and the candidates' scores.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PolicyOut {
    /// The run's own: `run_dir/policy/` and `run_dir/selection.csv`.
    Run,
    /// This directory: the network and `selected.json` in it, the scores in its
    /// `selection.csv` (e.g. `run_dir/policy-average/` beside the run's own policy).
    Dir(PathBuf),
}

impl PolicyOut {
    /// The policy directory and the scores file for the run in `run_dir`.
    pub fn paths(&self, run_dir: &Path) -> (PathBuf, PathBuf) {
        match self {
            PolicyOut::Run => (run_dir.join(POLICY_DIR), run_dir.join(SCORES_FILE)),
            PolicyOut::Dir(dir) => (dir.clone(), dir.join(SCORES_FILE)),
        }
    }
}

/// Chooses the policy of the run in `run_dir` among `candidates` (iteration, checkpoint
/// directory; none: the run's own, from `train.selection.from_iteration` on) as
/// `[train.selection]` says, `jobs` candidates at a time, and writes it where `out` says.
pub fn select_policy(
    config: &RunConfig,
    run_dir: &Path,
    candidates: Option<Vec<(u64, PathBuf)>>,
    jobs: usize,
    out: &PolicyOut,
) -> Result<Selection> {
    let v = &config.train.selection;
    let selection = match v.kind {
        SelectionKind::Final => {
            let (iteration, last) = checkpoints_from(run_dir, 0).pop().with_context(|| {
                format!(
                    "`{}` holds no complete checkpoint",
                    run_dir.join("checkpoints").display()
                )
            })?;
            Selection {
                kind: v.kind,
                seed: None,
                candidates: vec![Candidate {
                    iteration,
                    checkpoint: last,
                    episodes: 0,
                    successes: 0,
                }],
                chosen: 0,
            }
        }
        SelectionKind::Average => {
            let candidates = candidates_of(run_dir, candidates, v.from_iteration)?;
            Selection {
                kind: v.kind,
                seed: None,
                chosen: candidates.len() - 1,
                candidates: candidates
                    .into_iter()
                    .map(|(iteration, checkpoint)| Candidate {
                        iteration,
                        checkpoint,
                        episodes: 0,
                        successes: 0,
                    })
                    .collect(),
            }
        }
        SelectionKind::Validation => {
            let candidates = candidates_of(run_dir, candidates, v.from_iteration)?;
            let mut validation = config.clone();
            validation.eval.seed = v.seed;
            let sets = validation_sets(config);
            let system = config.train.system;
            let entries: Vec<_> = candidates
                .iter()
                .map(|(_, path)| (system, Some(path.as_path())))
                .collect();
            let near = candidates.first().map(|(_, p)| p.as_path());
            let results = evaluate_many(&validation, &entries, near, &sets, jobs)?;
            let scored: Vec<Candidate> = candidates
                .iter()
                .zip(&results)
                .map(|((iteration, checkpoint), result)| {
                    let trials = result.sets.iter().flat_map(|(_, t)| t);
                    let (episodes, successes) =
                        trials.fold((0, 0), |(e, s), t| (e + t.episodes, s + t.successes));
                    Candidate {
                        iteration: *iteration,
                        checkpoint: checkpoint.clone(),
                        episodes,
                        successes,
                    }
                })
                .collect();
            let chosen = choose(&scored, v.min_gain_se);
            Selection {
                kind: v.kind,
                seed: Some(v.seed),
                candidates: scored,
                chosen,
            }
        }
    };
    let (dir, scores) = out.paths(run_dir);
    write_policy(&dir, &scores, &selection)?;
    Ok(selection)
}

/// `candidates`, or the checkpoints of `run_dir` from `from_iteration` on; at least one.
fn candidates_of(
    run_dir: &Path,
    candidates: Option<Vec<(u64, PathBuf)>>,
    from_iteration: u64,
) -> Result<Vec<(u64, PathBuf)>> {
    let candidates = candidates.unwrap_or_else(|| checkpoints_from(run_dir, from_iteration));
    ensure!(
        !candidates.is_empty(),
        "no checkpoint of `{}` from iteration {} on (train.selection.from_iteration) to select from",
        run_dir.display(),
        from_iteration
    );
    Ok(candidates)
}

/// The index of the policy among `scored` (oldest first, the final one last): the most
/// successful candidate (the later one on a tie) if its success rate beats the final's by
/// more than `min_gain_se` standard errors of the difference of two binomial proportions,
/// else the final.
pub fn choose(scored: &[Candidate], min_gain_se: f64) -> usize {
    let Some(last) = scored.len().checked_sub(1) else {
        return 0;
    };
    let best = (0..scored.len())
        .max_by_key(|&i| (scored[i].successes, scored[i].iteration))
        .unwrap_or(last);
    let rate = |c: &Candidate| c.successes as f64 / c.episodes.max(1) as f64;
    let (p_best, p_final) = (rate(&scored[best]), rate(&scored[last]));
    let variance = |p: f64, c: &Candidate| p * (1.0 - p) / c.episodes.max(1) as f64;
    let se = (variance(p_best, &scored[best]) + variance(p_final, &scored[last])).sqrt();
    if p_best - p_final > min_gain_se * se {
        best
    } else {
        last
    }
}

/// Writes the chosen network (with `average`, the mean of the candidates') to `dir`
/// (atomically: a temporary directory beside it renamed into place) with `selected.json`,
/// then the scores to `scores`.
fn write_policy(dir: &Path, scores: &Path, selection: &Selection) -> Result<()> {
    let name = dir
        .file_name()
        .with_context(|| format!("`{}` names no directory for the policy", dir.display()))?;
    let mut tmp_name = name.to_os_string();
    tmp_name.push(".tmp");
    let tmp = dir.with_file_name(tmp_name);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)
            .with_context(|| format!("cannot clear `{}`", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create `{}`", tmp.display()))?;
    let to = policy_file(&tmp);
    if selection.kind == SelectionKind::Average {
        let files: Vec<PathBuf> = selection
            .candidates
            .iter()
            .map(|c| policy_file(&c.checkpoint))
            .collect();
        let paths: Vec<&Path> = files.iter().map(PathBuf::as_path).collect();
        weights::average(&paths)
            .and_then(|mean| mean.write(&to))
            .with_context(|| format!("cannot average the networks into `{}`", to.display()))?;
    } else {
        let from = policy_file(&selection.best().checkpoint);
        std::fs::copy(&from, &to)
            .with_context(|| format!("cannot copy `{}` to `{}`", from.display(), to.display()))?;
    }
    let json = serde_json::to_string_pretty(selection)?;
    std::fs::write(tmp.join(SELECTED_FILE), json)?;
    if dir.exists() {
        std::fs::remove_dir_all(dir)
            .with_context(|| format!("cannot replace `{}`", dir.display()))?;
    }
    std::fs::rename(&tmp, dir).with_context(|| format!("cannot rename `{}`", tmp.display()))?;
    let mut csv = String::from("iteration,checkpoint,episodes,successes,success_percent,chosen\n");
    for (i, c) in selection.candidates.iter().enumerate() {
        let _ = writeln!(
            csv,
            "{},{},{},{},{:.1},{}",
            c.iteration,
            c.checkpoint.display(),
            c.episodes,
            c.successes,
            c.success_percent(),
            i == selection.chosen || selection.kind == SelectionKind::Average
        );
    }
    std::fs::write(scores, csv).with_context(|| format!("cannot write `{}`", scores.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scored(successes: &[usize]) -> Vec<Candidate> {
        successes
            .iter()
            .enumerate()
            .map(|(i, &successes)| Candidate {
                iteration: 1000 * (i as u64 + 1),
                checkpoint: PathBuf::from(format!("iter-{i}")),
                episodes: 60,
                successes,
            })
            .collect()
    }

    #[test]
    fn the_final_stays_unless_a_candidate_beats_it_clearly() {
        // 57 against 56 of 60 is a tie: the final stays (with no margin the best wins).
        assert_eq!(choose(&scored(&[57, 53, 56]), 2.0), 2);
        assert_eq!(choose(&scored(&[57, 53, 56]), 0.0), 0);
        // 46 against 24 of 60 (77 % against 40 %, about 4 standard errors): switch.
        assert_eq!(choose(&scored(&[46, 30, 24]), 2.0), 0);
        // Equal counts: the later one.
        assert_eq!(choose(&scored(&[50, 50, 40]), 0.0), 1);
        assert_eq!(choose(&scored(&[]), 2.0), 0);
        assert_eq!(choose(&scored(&[12]), 2.0), 0);
    }
}
