//! Config files that extend another: a file whose top level has `extends = "PATH"` is the
//! file at PATH (relative to the extending file's directory) with this file's keys laid
//! over it. Tables merge key by key, at any depth; every other value, arrays (of tables, as
//! `[[replay.tables]]`) included, replaces the base's whole. A base may extend another, up
//! to [`MAX_DEPTH`] files in all; a cycle is refused.
//!
//! So an experiment states only what it changes (`extends = "../configs/cpu.toml"` and
//! `[train] updates_per_step = 2`), and the run directory's resolved `config.toml` still
//! holds every value.

use std::path::{Path, PathBuf};

use super::RunConfig;
use crate::error::{Result, TrainingError};

/// The top-level key that names the file a config extends.
pub const EXTENDS: &str = "extends";

/// The most files one chain of `extends` may hold (the loaded file included).
pub const MAX_DEPTH: usize = 8;

/// Reads the config file at `path` and the files it extends. Returns the config and the
/// chain of files read, `path` first, then its base, the base's base, and so on.
pub(super) fn read(path: &Path) -> Result<(RunConfig, Vec<PathBuf>)> {
    let mut chain = Vec::new();
    let (table, alone) = layered(path, &mut chain)?;
    let config =
        match alone {
            // A file that extends nothing is read as it always was (TOML's messages keep the
            // line and column).
            Some(config) => config,
            None => toml::Value::Table(table).try_into().map_err(|source| {
                TrainingError::ConfigFile {
                    path: path.to_owned(),
                    source,
                }
            })?,
        };
    Ok((config, chain))
}

/// The merged table of `path` and its bases, and the file read on its own when it extends
/// nothing. Each file is checked alone first, so that an unknown key or a wrong type is
/// reported with the file that holds it.
fn layered(path: &Path, chain: &mut Vec<PathBuf>) -> Result<(toml::Table, Option<RunConfig>)> {
    let text = std::fs::read_to_string(path).map_err(|source| TrainingError::Io {
        action: "read config file",
        path: path.to_owned(),
        source,
    })?;
    let file_error = |source| TrainingError::ConfigFile {
        path: path.to_owned(),
        source,
    };
    let mut table: toml::Table = text.parse().map_err(file_error)?;
    chain.push(path.to_owned());
    let Some(base) = table.remove(EXTENDS) else {
        let alone: RunConfig = toml::from_str(&text).map_err(file_error)?;
        return Ok((table, Some(alone)));
    };
    toml::Value::Table(table.clone())
        .try_into::<RunConfig>()
        .map_err(file_error)?;
    let refused = |reason: String| TrainingError::ConfigExtends {
        path: path.to_owned(),
        reason,
    };
    let toml::Value::String(name) = base else {
        return Err(refused(format!(
            "is the {} `{base}`; expected a string, the path of the file this one extends \
             (relative to this file's directory)",
            base.type_str()
        )));
    };
    let base_path = path.parent().unwrap_or(Path::new("")).join(&name);
    let base_id = std::fs::canonicalize(&base_path).map_err(|e| {
        let resolved = if base_path == Path::new(&name) {
            String::new()
        } else {
            format!(" (`{}`)", base_path.display())
        };
        refused(format!("`{name}`{resolved} cannot be read: {e}"))
    })?;
    if let Some(first) = chain
        .iter()
        .position(|p| std::fs::canonicalize(p).is_ok_and(|p| p == base_id))
    {
        let cycle: Vec<String> = chain[first..]
            .iter()
            .chain(std::iter::once(&base_path))
            .map(|p| format!("`{}`", p.display()))
            .collect();
        return Err(refused(format!(
            "`{name}` closes a cycle: {}",
            cycle.join(" extends ")
        )));
    }
    if chain.len() >= MAX_DEPTH {
        return Err(refused(format!(
            "`{name}` would make the chain longer than {MAX_DEPTH} files"
        )));
    }
    let (mut merged, _) = layered(&base_path, chain)?;
    lay_over(&mut merged, table);
    Ok((merged, None))
}

/// Lays `over`'s keys over `base`: tables merge, every other value replaces.
fn lay_over(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(below)), toml::Value::Table(above)) => lay_over(below, above),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).unwrap();
        }
        std::fs::write(&path, text).unwrap();
        path
    }

    fn error_of(path: &Path) -> String {
        crate::report(&RunConfig::load(Some(path)).unwrap_err())
    }

    #[test]
    fn an_extending_file_is_its_base_with_its_own_keys_laid_over() {
        let dir = tempfile::tempdir().unwrap();
        let base = "[learner]\nbatch_size = 2\nmax_grad_norm = 10.0\n\
                    [train]\niterations = 40\nseed = 3\n[train.curriculum]\nphase2_at = 10\n";
        write(dir.path(), "configs/base.toml", base);
        // The path is relative to the extending file, which lives elsewhere.
        let child = write(
            dir.path(),
            "experiments/child.toml",
            "extends = \"../configs/base.toml\"\n[train]\niterations = 80\n\
             [train.curriculum]\nphase3_at = 30\n",
        );
        let full = write(
            dir.path(),
            "full.toml",
            &format!("{base}phase3_at = 30\n").replace("iterations = 40", "iterations = 80"),
        );
        let (extended, chain) = read(&child).unwrap();
        assert_eq!(extended, RunConfig::load(Some(&full)).unwrap());
        assert_eq!(
            chain,
            [
                child.clone(),
                dir.path().join("experiments/../configs/base.toml")
            ]
        );
        // What the child did not set is the base's, at every depth; what it set is its own.
        assert_eq!(extended.learner.batch_size, 2);
        assert_eq!(extended.train.seed, 3);
        assert_eq!(extended.train.iterations, 80);
        assert_eq!(extended.train.curriculum.phase2_at, 10);
        assert_eq!(extended.train.curriculum.phase3_at, 30);
        assert_ne!(
            extended,
            RunConfig::load(Some(&dir.path().join("configs/base.toml"))).unwrap()
        );
        // The validation of the whole names the chain.
        let bad = write(
            dir.path(),
            "experiments/bad.toml",
            "extends = \"../configs/base.toml\"\n[train.curriculum]\nphase3_at = 5\n",
        );
        let err = error_of(&bad);
        assert!(err.contains("extends `"), "{err}");
        assert!(err.contains("base.toml"), "{err}");
    }

    #[test]
    fn arrays_replace_the_bases_whole_and_chains_go_deeper() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "a.toml",
            "[[replay.tables]]\nname = \"one\"\n[[replay.tables]]\nname = \"two\"\n\
             [train]\nseed = 1\n",
        );
        write(
            dir.path(),
            "b.toml",
            "extends = \"a.toml\"\n[[replay.tables]]\nname = \"three\"\n",
        );
        let c = write(
            dir.path(),
            "c.toml",
            "extends = \"b.toml\"\n[train]\nseed = 9\n",
        );
        let (config, chain) = read(&c).unwrap();
        let names: Vec<&str> = config
            .replay
            .tables
            .iter()
            .map(|t| t.name.as_str())
            .collect();
        assert_eq!(names, ["three"]);
        assert_eq!(config.train.seed, 9);
        assert_eq!(chain.len(), 3);
    }

    #[test]
    fn a_bad_extends_is_refused_naming_the_file_and_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let not_a_string = write(dir.path(), "n.toml", "extends = 3\n");
        let err = error_of(&not_a_string);
        assert!(
            err.contains("n.toml") && err.contains("expected a string"),
            "{err}"
        );

        let missing = write(dir.path(), "m.toml", "extends = \"nowhere.toml\"\n");
        let err = error_of(&missing);
        assert!(
            err.contains("m.toml")
                && err.contains("`nowhere.toml` (`")
                && err.contains("cannot be read"),
            "{err}"
        );

        write(dir.path(), "x.toml", "extends = \"y.toml\"\n");
        let y = write(dir.path(), "y.toml", "extends = \"./x.toml\"\n");
        let err = error_of(&y);
        assert!(err.contains("closes a cycle"), "{err}");
        assert!(
            err.contains("y.toml` extends `") && err.contains("x.toml"),
            "{err}"
        );

        let own = write(dir.path(), "self.toml", "extends = \"self.toml\"\n");
        assert!(error_of(&own).contains("closes a cycle"));

        // A chain longer than the bound.
        write(dir.path(), "d0.toml", "");
        for i in 1..=MAX_DEPTH {
            write(
                dir.path(),
                &format!("d{i}.toml"),
                &format!("extends = \"d{}.toml\"\n", i - 1),
            );
        }
        read(&dir.path().join(format!("d{}.toml", MAX_DEPTH - 1))).unwrap();
        let err = error_of(&dir.path().join(format!("d{MAX_DEPTH}.toml")));
        assert!(
            err.contains(&format!("longer than {MAX_DEPTH} files")),
            "{err}"
        );
    }

    #[test]
    fn an_unknown_key_is_reported_with_the_file_that_holds_it() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "base.toml", "[train]\nseeed = 1\n");
        let child = write(dir.path(), "child.toml", "extends = \"base.toml\"\n");
        let err = error_of(&child);
        assert!(err.contains("base.toml") && err.contains("seeed"), "{err}");
        let typo = write(
            dir.path(),
            "typo.toml",
            "extends = \"child.toml\"\n[trian]\nseed = 1\n",
        );
        let err = error_of(&typo);
        assert!(err.contains("typo.toml") && err.contains("trian"), "{err}");
    }

    fn settings(texts: &[&str]) -> Vec<super::super::Setting> {
        texts.iter().map(|t| t.parse().unwrap()).collect()
    }

    fn layered_error(path: Option<&Path>, texts: &[&str]) -> String {
        crate::report(&RunConfig::load_layered(path, &settings(texts), |_| {}).unwrap_err())
    }

    #[test]
    fn settings_lay_over_the_files_in_order_and_the_flags_win_over_them() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "base.toml",
            "[train]\niterations = 40\nseed = 3\n[train.curriculum]\nphase2_at = 10\n",
        );
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[train.curriculum]\nphase3_at = 30\n",
        );
        let set = settings(&[
            "train.iterations=90",
            "train.curriculum.phase2_at=12",
            "train.iterations=91",
            "learner.optimiser.learning_rate=2e-4",
        ]);
        let config = RunConfig::load_layered(Some(&child), &set, |_| {}).unwrap();
        // The later of two settings of one key wins; a setting inside a table keeps the
        // table's other keys, the file's and its base's.
        assert_eq!(config.train.iterations, 91);
        assert_eq!(config.train.curriculum.phase2_at, 12);
        assert_eq!(config.train.curriculum.phase3_at, 30);
        assert_eq!(config.train.seed, 3);
        assert_eq!(config.learner.optimiser.learning_rate(), 2e-4);
        // The command's own flags come last.
        let flagged =
            RunConfig::load_layered(Some(&child), &set, |c| c.train.iterations = 7).unwrap();
        assert_eq!(flagged.train.iterations, 7);
        // Over the defaults, and over a file that extends nothing, a setting is the key.
        let plain = write(dir.path(), "plain.toml", "[train]\niterations = 40\n");
        let keyed = write(
            dir.path(),
            "keyed.toml",
            "[train]\niterations = 40\nseed = 5\n",
        );
        assert_eq!(
            RunConfig::load_layered(Some(&plain), &settings(&["train.seed=5"]), |_| {}).unwrap(),
            RunConfig::load(Some(&keyed)).unwrap()
        );
        let mut expected = RunConfig::load(None).unwrap();
        expected.train.seed = 5;
        assert_eq!(
            RunConfig::load_layered(None, &settings(&["train.seed=5"]), |_| {}).unwrap(),
            expected
        );
    }

    #[test]
    fn a_setting_that_does_not_fit_is_reported_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let file = write(dir.path(), "file.toml", "[train]\niterations = 40\n");
        // An unknown key, a wrong type: the setting that holds it is named, not the file.
        let err = layered_error(Some(&file), &["train.seed=1", "train.iteratons=7"]);
        assert!(
            err.contains("--set train.iteratons=7") && err.contains("unknown field"),
            "{err}"
        );
        assert!(!err.contains("--set train.seed=1"), "{err}");
        let err = layered_error(None, &["train.iterations=many"]);
        assert!(
            err.contains("--set train.iterations=many") && err.contains("string"),
            "{err}"
        );
        // A kind without the keys it needs.
        let err = layered_error(Some(&file), &["learner.lr_schedule.kind=linear"]);
        assert!(
            err.contains("--set learner.lr_schedule.kind=linear") && err.contains("decay_from"),
            "{err}"
        );
        // ... which the file may hold: then the setting fits.
        let linear = write(
            dir.path(),
            "linear.toml",
            "[learner.lr_schedule]\nkind = \"linear\"\ndecay_from = 0.5\nfinal_factor = 0.1\n",
        );
        let constant = RunConfig::load_layered(
            Some(&write(
                dir.path(),
                "c.toml",
                "[learner.lr_schedule]\nkind = \"constant\"\n",
            )),
            &settings(&[
                "learner.lr_schedule.kind=linear",
                "learner.lr_schedule.decay_from=0.5",
                "learner.lr_schedule.final_factor=0.1",
            ]),
            |_| {},
        )
        .unwrap();
        assert_eq!(constant, RunConfig::load(Some(&linear)).unwrap());
        // Two settings that each fit the file but not together: every layer is named.
        let err = layered_error(
            None,
            &[
                "learner.optimiser={ kind = \"adam\", learning_rate = 5e-4, weight_decay = 0.0 }",
                "learner.optimiser.momentum=0.5",
            ],
        );
        assert!(
            err.contains("the defaults, `--set learner.optimiser={")
                && err.contains("`--set learner.optimiser.momentum=0.5` do not fit together")
                && err.contains("momentum"),
            "{err}"
        );
        // A value out of range is the validation's, which names the settings among the
        // config's origins.
        let err = layered_error(Some(&file), &["learner.gamma=1.5"]);
        assert!(
            err.contains("learner.gamma") && err.contains("with `--set learner.gamma=1.5`"),
            "{err}"
        );
    }

    /// Every config the repository ships loads, the experiments that extend another included.
    #[test]
    fn the_shipped_config_files_load() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut extending = 0;
        for dir in ["configs", "experiments", "deploy/config"] {
            for entry in std::fs::read_dir(root.join(dir)).unwrap() {
                let path = entry.unwrap().path();
                if path.extension().is_some_and(|e| e == "toml") {
                    let (_, chain) = read(&path)
                        .unwrap_or_else(|e| panic!("{}: {}", path.display(), crate::report(&e)));
                    RunConfig::load(Some(&path))
                        .unwrap_or_else(|e| panic!("{}: {}", path.display(), crate::report(&e)));
                    extending += usize::from(chain.len() > 1);
                }
            }
        }
        assert!(extending > 0, "no shipped file uses `extends`");
    }
}
