//! `fa-ddqn train`, `eval` and `train-siamese` end to end with `configs/ci.toml`: real
//! processes, real run directories.
//!
//! Every test works in its own temporary directory. The tests that only read a finished
//! ci run share one ([`ci_run`], trained once per test process); a test that changes a run
//! copies it first.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::{command, fa_ddqn, png_size, stderr};
use fa_ddqn_models::weights::WeightsFile;

const CI: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci.toml");
const DECOY_SCENE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/decoy-beside-wall.toml");

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stdout(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// `fa-ddqn train --config configs/ci.toml --run-dir RUN ARGS…`.
fn train(run: &Path, args: &[&str]) -> Output {
    let mut all = vec!["train", "--config", CI, "--run-dir", path(run)];
    all.extend_from_slice(args);
    fa_ddqn(&all)
}

/// `fa-ddqn train --config CONFIG --run-dir RUN`.
fn train_config(config: &Path, run: &Path) -> Output {
    fa_ddqn(&["train", "--config", path(config), "--run-dir", path(run)])
}

/// [`train_config`], which must succeed; its stdout.
fn train_config_ok(config: &Path, run: &Path) -> String {
    trained(&train_config(config, run))
}

/// [`train`], which must succeed; its stdout.
fn train_ok(run: &Path, args: &[&str]) -> String {
    trained(&train(run, args))
}

/// The stdout of a `train` that must have succeeded.
fn trained(output: &Output) -> String {
    assert!(output.status.success(), "train failed:\n{}", stderr(output));
    stdout(output)
}

/// `fa-ddqn eval --config CONFIG ARGS…` run in `cwd`, a test's own directory: were eval to
/// miss the checkpoint's Siamese model, it would train one into `cwd/runs/` (the configured
/// `train.run_dir` is relative), where [`eval_ok`] looks, not into the checkout.
fn eval_in(cwd: &Path, config: &str, args: &[&str]) -> Output {
    command()
        .current_dir(cwd)
        .args(["eval", "--config", config])
        .args(args)
        .output()
        .unwrap()
}

/// [`eval_ok_with`] configs/ci.toml.
fn eval_ok(cwd: &Path, args: &[&str]) -> String {
    eval_ok_with(cwd, CI, args)
}

/// [`eval_in`], which must succeed and find the run's Siamese model; its stdout.
fn eval_ok_with(cwd: &Path, config: &str, args: &[&str]) -> String {
    let output = eval_in(cwd, config, args);
    assert!(output.status.success(), "eval failed:\n{}", stderr(&output));
    assert!(
        !cwd.join("runs").exists(),
        "eval trained a Siamese model of its own instead of using the checkpoint's run's"
    );
    stdout(&output)
}

/// A finished ci run (default seed), shared by the tests that only read it.
struct CiRun {
    run: PathBuf,
    stdout: String,
}

fn ci_run() -> &'static CiRun {
    static RUN: OnceLock<CiRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let run = fixture_dir().join("run");
        let stdout = train_ok(&run, &[]);
        CiRun { run, stdout }
    })
}

/// A directory under Cargo's target/tmp that outlives the tests using it (statics are
/// never dropped). Its name holds this process's id: earlier processes' ones are removed.
fn fixture_dir() -> PathBuf {
    const PREFIX: &str = "fa-ddqn-train-ci-run-";
    let root = Path::new(env!("CARGO_TARGET_TMPDIR"));
    for entry in fs::read_dir(root).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix(PREFIX)
            .and_then(|rest| rest.split('-').next())
        else {
            continue;
        };
        let gone = !Path::new("/proc").join(pid).exists();
        let old = entry
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age > Duration::from_secs(24 * 3600));
        if gone || old {
            let _ = fs::remove_dir_all(entry.path());
        }
    }
    tempfile::Builder::new()
        .prefix(&format!("{PREFIX}{}-", std::process::id()))
        .tempdir_in(root)
        .unwrap()
        .keep()
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), &target).unwrap();
        }
    }
}

fn read_toml(file: &Path) -> toml::Table {
    fs::read_to_string(file)
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()))
        .parse()
        .unwrap_or_else(|e| panic!("{} is not TOML: {e}", file.display()))
}

fn int(table: &toml::Table, section: &str, key: &str) -> i64 {
    table[section][key]
        .as_integer()
        .unwrap_or_else(|| panic!("{section}.{key} is not an integer"))
}

/// The data rows of `RUN/metrics.csv` (the header checked), each split into its fields.
fn metrics(run: &Path) -> Vec<Vec<String>> {
    let text = fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header.first(), Some(&"iteration"), "{header:?}");
    assert_eq!(header.last(), Some(&"elapsed_s"), "{header:?}");
    lines
        .map(|line| {
            let row: Vec<String> = line.split(',').map(str::to_owned).collect();
            assert_eq!(row.len(), header.len(), "metrics row {line:?}");
            row
        })
        .collect()
}

/// `metrics.csv` without its last column (elapsed_s, a wall time).
fn metrics_without_time(run: &Path) -> String {
    fs::read_to_string(run.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|line| line.rsplit_once(',').unwrap().0)
        .collect::<Vec<_>>()
        .join("\n")
}

fn iterations(rows: &[Vec<String>]) -> Vec<u64> {
    rows.iter().map(|r| r[0].parse().unwrap()).collect()
}

/// Names of the checkpoint directories of `run`, oldest first.
fn checkpoints(run: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    names
}

fn state(checkpoint: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(checkpoint.join("state.json")).unwrap()).unwrap()
}

/// The command failed with an error message (exit status 1, or 2 for clap's usage errors),
/// not a panic, and its stderr names each of `needles`.
fn assert_refused(output: &Output, needles: &[&str]) {
    let err = stderr(output);
    assert!(
        matches!(output.status.code(), Some(1 | 2)),
        "expected a clean failure, got {:?}:\n{err}",
        output.status
    );
    assert!(!err.contains("panicked"), "{err}");
    for needle in needles {
        assert!(err.contains(needle), "`{needle}` missing from:\n{err}");
    }
}

#[test]
fn train_writes_the_run_directory_with_pruned_checkpoints() {
    let CiRun { run, stdout } = ci_run();
    let config = read_toml(&run.join("config.toml"));
    assert_eq!(config["train"]["system"].as_str(), Some("fa-ddqn"));
    assert_eq!(config["train"]["run_dir"].as_str(), Some(path(run)));
    let ci = read_toml(Path::new(CI));
    assert_eq!(
        int(&config, "train", "iterations"),
        int(&ci, "train", "iterations")
    );
    // What the expected checkpoints below follow from.
    assert_eq!(
        (
            int(&config, "train", "iterations"),
            int(&config, "train", "checkpoint_every"),
            int(&config, "train", "keep_checkpoints")
        ),
        (12, 5, 3),
        "configs/ci.toml changed: update this test"
    );
    assert!(stdout.contains("finished after 12 iterations"), "{stdout}");
    assert!(fs::metadata(run.join("siamese.safetensors")).unwrap().len() > 0);

    let rows = metrics(run);
    assert_eq!(iterations(&rows), (0..12).collect::<Vec<_>>());
    // The diagnostics columns: why each step was rewarded and what the finger acted on.
    let header = fs::read_to_string(run.join("metrics.csv")).unwrap();
    let header: Vec<&str> = header.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for row in &rows {
        assert!(
            ["grasp", "likelihood", "target-lost", "none"]
                .contains(&row[col("reward_cause")].as_str()),
            "{row:?}"
        );
        assert!(
            ["target", "fixture", "decoy", "clutter", "refused", "none"]
                .contains(&row[col("acted_on")].as_str()),
            "{row:?}"
        );
    }
    let curves = fs::read(run.join("learning-curves.png")).unwrap();
    assert_eq!(
        &curves[..8],
        b"\x89PNG\r\n\x1a\n",
        "learning-curves.png is not a PNG"
    );

    assert_eq!(
        checkpoints(run),
        ["iter-00000005", "iter-00000010", "iter-00000012"]
    );
    for (name, iteration) in [
        ("iter-00000005", 5),
        ("iter-00000010", 10),
        ("iter-00000012", 12),
    ] {
        let dir = run.join("checkpoints").join(name);
        for file in ["policy.safetensors", "learner.safetensors"] {
            let len = fs::metadata(dir.join(file)).map(|m| m.len()).unwrap_or(0);
            assert!(len > 0, "{name}/{file} missing or empty");
        }
        let state = state(&dir);
        assert_eq!(state["iteration"], iteration, "{name}/state.json");
        assert_eq!(state["system"], "fa-ddqn", "{name}/state.json");
        let replay = fs::read_dir(dir.join("replay"))
            .unwrap_or_else(|e| panic!("{name}/replay: {e}"))
            .count();
        assert!(replay > 0, "{name}/replay is empty");
    }
    // `[train.selection]` defaults to the paper's choice: the final network is the policy.
    let selected: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("policy/selected.json")).unwrap())
            .unwrap();
    assert_eq!(selected["kind"], "final", "{selected}");
    assert_eq!(
        selected["candidates"][selected["chosen"].as_u64().unwrap() as usize]["iteration"],
        12
    );
    assert_eq!(
        fs::read(run.join("policy/policy.safetensors")).unwrap(),
        fs::read(run.join("checkpoints/iter-00000012/policy.safetensors")).unwrap()
    );
    assert!(stdout.contains("policy: iteration 12"), "{stdout}");
}

/// configs/ci.toml followed by `extra` (TOML sections), written to `dir/name`.
fn ci_config_with(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let file = dir.join(name);
    let text = fs::read_to_string(CI).unwrap();
    fs::write(&file, format!("{text}\n{extra}\n")).unwrap();
    file
}

/// configs/ci.toml with `[train.selection]` set to `selection` (TOML keys), in `dir`.
fn ci_config_with_selection(dir: &Path, selection: &str) -> PathBuf {
    ci_config_with(
        dir,
        "selection.toml",
        &format!("[train.selection]\n{selection}"),
    )
}

#[test]
fn validation_selection_keeps_the_candidates_and_copies_the_best_as_the_policy() {
    let dir = tempfile::tempdir().unwrap();
    let config = ci_config_with_selection(
        dir.path(),
        "kind = \"validation\"\nfrom_iteration = 5\nknown_episodes = 2\nnovel_episodes = 1\nmin_gain_se = 0.0",
    );
    let run = dir.path().join("run");
    let printed = train_config_ok(&config, &run);
    assert!(printed.contains("validation episodes"), "{printed}");

    let scores = fs::read_to_string(run.join("selection.csv")).unwrap();
    let rows: Vec<Vec<&str>> = scores
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let iterations: Vec<&str> = rows.iter().map(|r| r[0]).collect();
    assert_eq!(iterations, ["5", "10", "12"], "{scores}");
    for row in &rows {
        assert_eq!(row[2], "3", "each candidate plays 2 + 1 episodes: {scores}");
    }
    let chosen: Vec<&Vec<&str>> = rows.iter().filter(|r| r[5] == "true").collect();
    assert_eq!(chosen.len(), 1, "{scores}");
    let best_successes: u64 = chosen[0][3].parse().unwrap();
    assert!(
        rows.iter()
            .all(|r| r[3].parse::<u64>().unwrap() <= best_successes),
        "the chosen candidate is not the best: {scores}"
    );
    assert_eq!(
        fs::read(run.join("policy/policy.safetensors")).unwrap(),
        fs::read(PathBuf::from(chosen[0][1]).join("policy.safetensors")).unwrap(),
        "policy/ is not the chosen checkpoint's network"
    );
    let selected = fs::read_to_string(run.join("policy/selected.json")).unwrap();
    assert!(selected.contains("\"seed\": 7000"), "{selected}");

    // Selecting again from the same checkpoints gives the same scores.
    let again = fa_ddqn(&["select", "--run-dir", path(&run), "--jobs", "2"]);
    assert!(again.status.success(), "select failed:\n{}", stderr(&again));
    assert_eq!(
        fs::read_to_string(run.join("selection.csv")).unwrap(),
        scores
    );
    // `--set` changes the run's config for this selection only: from iteration 10, two
    // candidates, written elsewhere.
    // `select --run-dir RUN FLAGS… --out OUT`, which must succeed; its stdout.
    let select_into = |flags: &[&str], out: &Path| {
        let args = [
            &["select", "--run-dir", path(&run)],
            flags,
            &["--out", path(out)],
        ]
        .concat();
        let output = fa_ddqn(&args);
        assert!(
            output.status.success(),
            "select {flags:?} failed:\n{}",
            stderr(&output)
        );
        stdout(&output)
    };
    let later = dir.path().join("from-10");
    select_into(&["--set", "train.selection.from_iteration=10"], &later);
    let later_scores = fs::read_to_string(later.join("selection.csv")).unwrap();
    // The same scores of the same candidates (which is chosen may differ).
    let scored = |csv: &str| -> Vec<String> {
        csv.lines()
            .skip(1)
            .map(|r| r.split(',').take(5).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(
        scored(&later_scores),
        scored(&scores)[1..],
        "{later_scores}"
    );
    // The policy is what `eval --checkpoint` takes.
    let policy_evaluates = |policy: &Path| {
        let table = eval_ok(
            dir.path(),
            &["--system", "fa-ddqn", "--checkpoint", path(policy)],
        );
        assert!(table.contains("FA-DDQN"), "{table}");
    };
    policy_evaluates(&run.join("policy"));

    // `--average --out`: the mean of the same candidates' networks, written beside the
    // selected policy, which stays as it is.
    let selected_before = fs::read(run.join("policy/policy.safetensors")).unwrap();
    let averaged_dir = run.join("policy-average");
    let averaged = select_into(&["--average"], &averaged_dir);
    assert!(averaged.contains("the mean of 3 networks"), "{averaged}");
    assert_eq!(
        fs::read(run.join("policy/policy.safetensors")).unwrap(),
        selected_before,
        "--out overwrote the run's own policy"
    );
    assert_eq!(
        fs::read_to_string(run.join("selection.csv")).unwrap(),
        scores,
        "--out overwrote the run's own scores"
    );
    let averaged_scores = fs::read_to_string(averaged_dir.join("selection.csv")).unwrap();
    assert_eq!(averaged_scores.lines().count(), 4, "{averaged_scores}");
    let selected = fs::read_to_string(averaged_dir.join("selected.json")).unwrap();
    assert!(selected.contains("\"kind\": \"average\""), "{selected}");
    let read = |p: &Path| WeightsFile::read(p).unwrap();
    let policy = read(&averaged_dir.join("policy.safetensors"));
    let candidates: Vec<WeightsFile> = rows
        .iter()
        .map(|r| read(&PathBuf::from(r[1]).join("policy.safetensors")))
        .collect();
    let mut differs = vec![false; candidates.len()];
    for (name, mean) in &policy.tensors {
        let sum = candidates
            .iter()
            .map(|c| c.tensors[name].shallow_clone())
            .reduce(|a, b| a + b)
            .unwrap();
        let gap = (mean - sum / candidates.len() as f64)
            .abs()
            .max()
            .double_value(&[]);
        assert!(
            gap < 1e-6,
            "`{name}` is not the candidates' mean (off by {gap})"
        );
        for (d, c) in differs.iter_mut().zip(&candidates) {
            *d |= (mean - &c.tensors[name]).abs().max().double_value(&[]) > 1e-7;
        }
    }
    assert!(
        differs.iter().all(|&d| d),
        "the mean equals a candidate: {differs:?}"
    );
    policy_evaluates(&averaged_dir);
}

#[test]
fn validation_on_the_evaluation_seed_is_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let config = ci_config_with_selection(
        dir.path(),
        "kind = \"validation\"\nfrom_iteration = 5\nseed = 1000",
    );
    let out = fa_ddqn(&[
        "train",
        "--config",
        path(&config),
        "--run-dir",
        path(&dir.path().join("run")),
    ]);
    assert_refused(&out, &["train.selection.seed", "eval.seed"]);
    assert!(
        !dir.path().join("run").exists(),
        "a refused config started a run"
    );
}

#[test]
fn the_same_seed_reproduces_a_run_and_another_seed_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("again");
    let other = dir.path().join("other");
    // The independent runs first, so that another test can train the shared run meanwhile.
    train_ok(&again, &[]);
    train_ok(&other, &["--seed", "1"]);
    let first = &ci_run().run;

    assert!(
        metrics_without_time(first) == metrics_without_time(&again),
        "the same seed gave different metrics:\n{}\n---\n{}",
        metrics_without_time(first),
        metrics_without_time(&again)
    );
    for name in checkpoints(first) {
        let file = |run: &Path| {
            fs::read(
                run.join("checkpoints")
                    .join(&name)
                    .join("policy.safetensors"),
            )
            .unwrap()
        };
        assert!(
            file(first) == file(&again),
            "{name}/policy.safetensors differs"
        );
    }
    assert_eq!(checkpoints(first), checkpoints(&again));

    assert_eq!(
        int(&read_toml(&other.join("config.toml")), "train", "seed"),
        1
    );
    assert_ne!(
        metrics_without_time(first),
        metrics_without_time(&other),
        "--seed 1 changed nothing"
    );
}

#[test]
fn resume_continues_from_the_newest_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let original = &ci_run().run;
    copy_dir(original, &run);
    // A process stopped after its checkpoint at 12 has written rows 12 and 13 (and half of
    // 14): the resumed run writes them again, so they go.
    let csv = run.join("metrics.csv");
    let text = fs::read_to_string(&csv).unwrap();
    let last = text.lines().last().unwrap();
    let after = last.split_once(',').unwrap().1;
    fs::write(&csv, format!("{text}12,{after}\n13,{after}\n14,0.")).unwrap();

    let stdout = train_ok(&run, &["--resume", "--iterations", "20"]);
    assert!(stdout.contains("finished after 20 iterations"), "{stdout}");

    let rows = metrics(&run);
    assert_eq!(iterations(&rows), (0..20).collect::<Vec<_>>());
    // The first run's rows are kept as they were.
    assert_eq!(rows[..12], metrics(original)[..]);
    // Episode numbers go on from the checkpoint's.
    let episodes: Vec<u64> = rows.iter().map(|r| r[3].parse().unwrap()).collect();
    assert!(
        episodes.is_sorted(),
        "episode numbers went back: {episodes:?}"
    );

    assert_eq!(
        checkpoints(&run),
        ["iter-00000012", "iter-00000015", "iter-00000020"]
    );
    assert_eq!(
        state(&run.join("checkpoints/iter-00000020"))["iteration"],
        20
    );
    assert_eq!(
        int(&read_toml(&run.join("config.toml")), "train", "iterations"),
        20
    );
}

/// `[learner.lr_schedule] kind = "linear"` spans the run's planned updates (11 here: 12
/// iterations, learning from the second): the run is the constant-rate ci run until the
/// decay starts, differs after it, and its resolved config says which schedule it ran.
#[test]
fn a_linear_learning_rate_schedule_changes_the_run_only_after_its_decay_starts() {
    let dir = tempfile::tempdir().unwrap();
    let config = ci_config_with(
        dir.path(),
        "linear.toml",
        "[learner.lr_schedule]\nkind = \"linear\"\ndecay_from = 0.5\nfinal_factor = 0.1",
    );
    let run = dir.path().join("run");
    train_config_ok(&config, &run);
    let constant = metrics(&ci_run().run);
    let linear = metrics(&run);
    assert_eq!(linear.len(), constant.len());
    let without_time = |rows: &[Vec<String>]| -> Vec<Vec<String>> {
        rows.iter().map(|r| r[..r.len() - 1].to_vec()).collect()
    };
    // Updates 0–5 (of 11) at the configured rate: the first five rows are the same run.
    assert_eq!(without_time(&linear[..5]), without_time(&constant[..5]));
    // The last loss follows four updates at a lowered rate.
    let loss = |rows: &[Vec<String>]| rows.last().unwrap()[12].clone();
    assert_ne!(
        loss(&linear),
        loss(&constant),
        "the schedule changed nothing"
    );
    // metrics.csv says the rate of each row's last update: ci.toml's 1e-4 throughout the
    // constant run (empty before learning starts), falling to 0.1 × that in the linear one.
    let header = fs::read_to_string(run.join("metrics.csv")).unwrap();
    let at = header
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "learning_rate")
        .expect("a learning_rate column");
    let rates = |rows: &[Vec<String>]| -> Vec<f64> {
        rows.iter()
            .filter(|r| !r[at].is_empty())
            .map(|r| r[at].parse().unwrap())
            .collect()
    };
    let (constant_rates, linear_rates) = (rates(&constant), rates(&linear));
    assert_eq!(constant_rates.len(), 11, "{constant_rates:?}");
    assert!(
        constant_rates.iter().all(|&r| r == 1e-4),
        "{constant_rates:?}"
    );
    assert_eq!(linear_rates[..5], constant_rates[..5]);
    assert!(
        linear_rates.windows(2).all(|w| w[1] <= w[0])
            && *linear_rates.last().unwrap() < 1e-4
            && *linear_rates.last().unwrap() >= 1e-5 - 1e-12,
        "{linear_rates:?}"
    );
    let resolved = read_toml(&run.join("config.toml"));
    let schedule = resolved["learner"]["lr_schedule"].as_table().unwrap();
    assert_eq!(schedule["kind"].as_str(), Some("linear"));
    assert_eq!(schedule["final_factor"].as_float(), Some(0.1));
}

#[test]
fn resume_without_a_checkpoint_fails_naming_the_directory() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("empty");
    let output = train(&run, &["--resume"]);
    assert_refused(
        &output,
        &[
            "holds no complete checkpoint",
            path(&run.join("checkpoints")),
        ],
    );
}

#[test]
fn sigint_stops_a_long_run_with_a_final_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let log = dir.path().join("stderr.log");
    let mut child = command()
        .args(["train", "--config", CI, "--run-dir", path(&run)])
        .args(["--iterations", "100000"])
        .stdout(Stdio::piped())
        .stderr(fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let log = || fs::read_to_string(&log).unwrap_or_default();

    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        let rows = fs::read_to_string(run.join("metrics.csv"))
            .map(|text| text.lines().count().saturating_sub(1))
            .unwrap_or(0);
        if rows >= 3 {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("train exited early ({status}):\n{}", log());
        }
        if Instant::now() > deadline {
            child.kill().unwrap();
            panic!("no metrics rows within 180 s:\n{}", log());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());

    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            child.kill().unwrap();
            panic!("train did not stop within 60 s of SIGINT:\n{}", log());
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let output = child.wait_with_output().unwrap();
    assert!(status.success(), "{status}:\n{}", log());

    let rows = metrics(&run).len();
    assert!((3..100_000).contains(&rows), "{rows} rows");
    let stdout = stdout(&output);
    assert!(
        stdout.contains(&format!("stopped after {rows} iterations")),
        "{rows} metrics rows; stdout:\n{stdout}"
    );
    let newest = checkpoints(&run).pop().unwrap();
    assert_eq!(newest, format!("iter-{rows:08}"));
    assert_eq!(
        state(&run.join("checkpoints").join(&newest))["iteration"],
        rows
    );
}

#[test]
fn eval_prints_and_writes_table_one_for_random_and_fa_ddqn() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = ci_run().run.join("checkpoints/iter-00000012");
    let eval_args = |out: &Path, extra: &[&str]| -> Vec<String> {
        [
            "--system",
            "random",
            "--system",
            "fa-ddqn",
            "--checkpoint",
            path(&checkpoint),
            "--out",
            path(out),
        ]
        .iter()
        .chain(extra)
        .map(|a| a.to_string())
        .collect()
    };
    let run_eval_with = |name: &str, config: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let cwd = dir.path().join(format!("{name}-cwd"));
        fs::create_dir_all(&cwd).unwrap();
        let args = eval_args(&out, extra);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let stdout = eval_ok_with(&cwd, config, &args);
        (out, stdout)
    };
    let run_eval = |name: &str, config: &str| run_eval_with(name, config, &[]);
    let (out, stdout) = run_eval("first", CI);

    let table = fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        stdout.starts_with(&table),
        "stdout:\n{stdout}\ntable.md:\n{table}"
    );
    // Table I, then (after a blank line) success by fixture layout.
    let lines: Vec<&str> = table.lines().take_while(|l| !l.is_empty()).collect();
    assert_eq!(lines.len(), 4, "{table}");
    assert!(
        lines[0].starts_with("| Model |")
            && lines[0].contains("Known Fixture")
            && lines[0].contains("Novel Fixture"),
        "{table}"
    );
    for (line, model) in lines[2..].iter().zip(["Random", "FA-DDQN"]) {
        assert!(line.starts_with(&format!("| {model} |")), "{table}");
        assert_eq!(line.matches('±').count(), 2, "{table}");
    }

    let config = read_toml(&out.join("config.toml"));
    let (known, novel) = (
        int(&config, "eval", "known_trials"),
        int(&config, "eval", "novel_trials"),
    );
    let csv = fs::read_to_string(out.join("trials.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len() as i64, 2 * (known + novel), "{csv}");
    for row in &rows {
        let expected = match row[0] {
            "random" => "",
            "fa-ddqn" => path(&checkpoint),
            other => panic!("system {other} in\n{csv}"),
        };
        assert_eq!(row[7], expected, "{csv}");
    }

    // One row per episode, adding up to each trial's successes and steps.
    let episodes = fs::read_to_string(out.join("episodes.csv")).unwrap();
    let per_episode: Vec<Vec<&str>> = episodes
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let mut layouts: Vec<&str> = Vec::new();
    for trial in &rows {
        let of_trial: Vec<&Vec<&str>> = per_episode
            .iter()
            .filter(|e| e[0] == trial[0] && e[1] == trial[1] && e[2] == trial[2])
            .collect();
        assert_eq!(of_trial.len().to_string(), trial[3], "{episodes}");
        let wins = of_trial.iter().filter(|e| e[5] == "true").count();
        assert_eq!(wins.to_string(), trial[4], "{episodes}\n{csv}");
        let steps: usize = of_trial
            .iter()
            .map(|e| e[6].parse::<usize>().unwrap())
            .sum();
        let mean: f64 = trial[6].parse().unwrap();
        assert!(
            (steps as f64 / of_trial.len() as f64 - mean).abs() < 1e-3,
            "{episodes}"
        );
        for e in &of_trial {
            let acted: usize = e[8..14].iter().map(|c| c.parse::<usize>().unwrap()).sum();
            assert_eq!(
                acted.to_string(),
                e[6],
                "steps by role do not add up: {episodes}"
            );
            if !layouts.contains(&e[4]) {
                layouts.push(e[4]);
            }
        }
    }
    assert!(layouts.iter().all(|l| l.contains("fixture")), "{layouts:?}");
    if layouts.len() > 1 {
        assert!(table.contains("by fixture layout"), "{table}");
    }

    // Deterministic: the same scenes and greedy choices again.
    let (again, _) = run_eval("again", CI);
    assert_eq!(
        fs::read_to_string(again.join("table.md")).unwrap(),
        table,
        "a second eval gave another table"
    );
    assert_eq!(fs::read_to_string(again.join("trials.csv")).unwrap(), csv);

    // A config that trains on randomised scenes is scored on the same sets: Table I's scenes
    // are drawn with `eval.generators` (standard), and the resolved config says so.
    let randomised = ci_config_with(
        dir.path(),
        "randomised.toml",
        "[sim.generators]\nvariety = \"randomised\"",
    );
    let (out, _) = run_eval("randomised", path(&randomised));
    let resolved = read_toml(&out.join("config.toml"));
    assert_eq!(
        resolved["sim"]["generators"]["variety"].as_str(),
        Some("standard"),
        "{resolved}"
    );
    // The novel set's cylinder stands where `eval.novel_fixture` says (the paper's
    // "anywhere" by default), whatever `sim.generators.novel_fixture` (beside) says.
    assert_eq!(
        resolved["sim"]["generators"]["novel_fixture"].as_str(),
        Some("anywhere"),
        "{resolved}"
    );
    assert_eq!(fs::read_to_string(out.join("trials.csv")).unwrap(), csv);

    // A set of no trials is left out of the table, and the other's episodes are the ones it
    // has beside it.
    let (out, stdout) = run_eval_with("novel-only", CI, &["--set", "eval.known_trials=0"]);
    assert!(
        !stdout.contains("Known Fixture") && stdout.contains("Novel Fixture"),
        "{stdout}"
    );
    let novel_rows: String = csv
        .lines()
        .enumerate()
        .filter(|(i, l)| *i == 0 || l.split(',').nth(1) == Some("Novel Fixture"))
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    assert_eq!(
        fs::read_to_string(out.join("trials.csv")).unwrap(),
        novel_rows
    );
    // The novel cylinder beside the target (the set of every Table I before round 36) is a
    // setting away, and the resolved config records it.
    let (out, _) = run_eval_with(
        "novel-beside",
        CI,
        &[
            "--set",
            "eval.known_trials=0",
            "--set",
            "eval.novel_fixture=beside",
        ],
    );
    let resolved = read_toml(&out.join("config.toml"));
    assert_eq!(
        resolved["sim"]["generators"]["novel_fixture"].as_str(),
        Some("beside"),
        "{resolved}"
    );
    // With both sets empty there is nothing to evaluate: refused, naming the keys.
    let cwd = dir.path().join("empty-cwd");
    fs::create_dir_all(&cwd).unwrap();
    let args = eval_args(
        &dir.path().join("empty"),
        &[
            "--set",
            "eval.known_trials=0",
            "--set",
            "eval.novel_episodes=0",
        ],
    );
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let output = eval_in(&cwd, CI, &args);
    assert!(!output.status.success());
    assert!(
        stderr(&output).contains("nothing to evaluate")
            && stderr(&output).contains("eval.known_trials"),
        "{}",
        stderr(&output)
    );
}

#[test]
fn eval_runs_trials_on_a_scene_file() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = ci_run().run.join("checkpoints/iter-00000012");
    let out = dir.path().join("out");
    let stdout = eval_ok(
        dir.path(),
        &[
            "--system",
            "random",
            "--system",
            "fa-ddqn",
            "--checkpoint",
            path(&checkpoint),
            "--scene",
            DECOY_SCENE,
            "--trials",
            "2",
            "--episodes",
            "1",
            "--out",
            path(&out),
        ],
    );
    let table = fs::read_to_string(out.join("table.md")).unwrap();
    assert!(stdout.starts_with(&table), "{stdout}");
    assert!(
        table.starts_with("| Model | decoy-beside-wall (%) |"),
        "{table}"
    );
    assert!(
        table.contains("| Random |") && table.contains("| FA-DDQN |"),
        "{table}"
    );
    let csv = fs::read_to_string(out.join("trials.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 2, "{csv}");
    assert!(
        csv.lines()
            .skip(1)
            .all(|l| l.contains(",decoy-beside-wall,")),
        "{csv}"
    );
}

#[test]
fn an_unknown_system_is_refused_listing_the_systems() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let output = train(&run, &["--system", "fa-dddqn"]);
    assert_refused(&output, &["unknown system `fa-dddqn`", "fa-ddqn-zero"]);
    assert!(!run.exists());
    let output = eval_in(dir.path(), CI, &["--system", "fa-dddqn"]);
    assert_refused(&output, &["unknown system `fa-dddqn`"]);
}

#[test]
fn a_config_value_out_of_range_is_refused_naming_the_field() {
    assert_config_refused(
        "gamma.toml",
        "[learner]\ngamma = 1.5\n",
        &["gamma.toml", "learner.gamma", "1.5"],
    );
}

#[test]
fn an_unknown_config_key_is_refused_naming_it() {
    assert_config_refused(
        "typo.toml",
        "[train]\ncheckpoint_evry = 5\n",
        &["typo.toml", "checkpoint_evry"],
    );
}

/// `train` with a config file `name` holding `text` fails naming `expected` and creates no
/// run directory.
fn assert_config_refused(name: &str, text: &str, expected: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join(name);
    fs::write(&config, text).unwrap();
    let run = dir.path().join("run");
    let output = train_config(&config, &run);
    assert_refused(&output, expected);
    assert!(!run.exists(), "a refused config created the run directory");
}

#[test]
fn eval_refuses_a_corrupt_checkpoint_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let original = &ci_run().run;
    // The layout of a run: the copied checkpoint finds the run's Siamese model.
    let run = dir.path().join("run");
    let checkpoint = run.join("checkpoints/iter-00000012");
    copy_dir(&original.join("checkpoints/iter-00000012"), &checkpoint);
    fs::copy(
        original.join("siamese.safetensors"),
        run.join("siamese.safetensors"),
    )
    .unwrap();
    let policy = checkpoint.join("policy.safetensors");
    let intact = fs::read(&policy).unwrap();

    for (what, bytes) in [
        ("garbage", b"not safetensors at all".to_vec()),
        ("truncated", intact[..intact.len() / 2].to_vec()),
    ] {
        fs::write(&policy, bytes).unwrap();
        let output = eval_in(
            dir.path(),
            CI,
            &["--system", "fa-ddqn", "--checkpoint", path(&checkpoint)],
        );
        assert_refused(&output, &[path(&policy), "not a readable safetensors"]);
        assert!(output.stdout.is_empty(), "{what}: {}", stdout(&output));
    }
}

#[test]
fn eval_refuses_a_checkpoint_of_another_architecture() {
    let dir = tempfile::tempdir().unwrap();
    let ci = fs::read_to_string(CI).unwrap();
    let resnet = ci.replace("trunk = \"small\"", "trunk = \"resnet18\"");
    assert_ne!(
        ci, resnet,
        "configs/ci.toml no longer sets `trunk = \"small\"`"
    );
    let config = dir.path().join("resnet18.toml");
    fs::write(&config, resnet).unwrap();
    let checkpoint = ci_run().run.join("checkpoints/iter-00000012");
    let output = eval_in(
        dir.path(),
        path(&config),
        &["--system", "fa-ddqn", "--checkpoint", path(&checkpoint)],
    );
    assert_refused(
        &output,
        &[
            path(&checkpoint.join("policy.safetensors")),
            "architecture",
            "resnet18",
        ],
    );
}

#[test]
fn eval_of_a_learning_system_needs_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let output = eval_in(
        dir.path(),
        CI,
        &["--system", "random", "--system", "fa-ddqn"],
    );
    assert_refused(&output, &["--checkpoint"]);
    assert!(!dir.path().join("runs").exists());
}

#[test]
fn train_of_random_has_nothing_to_train() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let output = train(&run, &["--system", "random"]);
    assert_refused(&output, &["`random`", "nothing to train", "fa-ddqn eval"]);
    assert!(!run.exists());
}

#[test]
fn train_siamese_writes_weights_and_the_similarity_matrix() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("siamese");
    let output = fa_ddqn(&["train-siamese", "--config", CI, "--out", path(&out)]);
    assert!(output.status.success(), "{}", stderr(&output));
    let stdout = stdout(&output);
    assert!(stdout.contains("same-class mean"), "{stdout}");

    assert!(fs::metadata(out.join("siamese.safetensors")).unwrap().len() > 0);
    // Three classes, one 64-pixel square per cell.
    assert_eq!(
        png_size(&out.join("similarity.png")),
        (192, 192, png::ColorType::Grayscale)
    );
    let matrix = fs::read_to_string(out.join("similarity.md")).unwrap();
    assert!(matrix.starts_with("| similarity |"), "{matrix}");
    assert_eq!(matrix.lines().count(), 2 + 3, "{matrix}");
    assert!(
        stdout.contains(&matrix),
        "stdout lacks the matrix:\n{stdout}"
    );
    let config = read_toml(&out.join("config.toml"));
    assert_eq!(
        int(&config, "siamese", "train_per_class"),
        int(&read_toml(Path::new(CI)), "siamese", "train_per_class")
    );
}

/// (priority, reward) of every item of the newest checkpoint's replay, oldest first.
fn replay_priorities(run: &Path) -> Vec<(f64, f32)> {
    let newest = checkpoints(run).pop().unwrap();
    let store = fa_ddqn_replay::ReplayStore::new(&Default::default()).unwrap();
    fa_ddqn_replay::Checkpointer::restore(
        &store,
        &run.join("checkpoints").join(newest).join("replay"),
    )
    .unwrap();
    let table = store.tables().next().unwrap();
    table
        .list(fa_ddqn_replay::ItemOrder::Insertion, 1000)
        .into_iter()
        .map(|item| {
            assert_eq!(item.times_sampled, 0, "nothing learns in this run");
            let (_, transition) = table.get(item.key).unwrap();
            (item.priority, transition.reward)
        })
        .collect()
}

#[test]
fn local_td_priorities_are_the_actors_td_errors_where_replay_max_gives_the_max() {
    let dir = tempfile::tempdir().unwrap();
    let mut priorities = Vec::new();
    for rule in ["replay-max", "local-td"] {
        let mut config = read_toml(Path::new(CI));
        let train_section = config["train"].as_table_mut().unwrap();
        train_section.insert("initial_priority".into(), rule.into());
        train_section.insert("iterations".into(), 6.into());
        // No learning: the replay keeps exactly the priorities the actor gave.
        train_section.insert("learning_starts".into(), 1000.into());
        let file = dir.path().join(format!("{rule}.toml"));
        fs::write(&file, toml::to_string(&config).unwrap()).unwrap();
        let run = dir.path().join(rule);
        let output = train_config(&file, &run);
        assert!(output.status.success(), "{rule}: {}", stderr(&output));
        let written = read_toml(&run.join("config.toml"));
        assert_eq!(written["train"]["initial_priority"].as_str(), Some(rule));
        priorities.push(replay_priorities(&run));
    }
    let (max_rule, local) = (&priorities[0], &priorities[1]);
    assert_eq!(max_rule.len(), 6);
    assert!(
        max_rule.iter().all(|&(p, _)| p == 1.0),
        "replay-max with no updates gives every item the initial maximum 1: {max_rule:?}"
    );
    // A fresh network's Q-head is initialised to zero, so Q(s, a) = max Q(s', ·) = 0 and
    // |δ| + ε = |r| + learner.priority_epsilon, per transition.
    assert_eq!(local.len(), 6);
    for &(p, r) in local {
        assert!(
            (p - (f64::from(r.abs()) + 1e-3)).abs() < 1e-6,
            "priority {p} for reward {r}: {local:?}"
        );
    }
}

#[test]
fn ceiling_labels_actions_fits_a_trunk_and_reports_every_phase() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ceiling");
    let output = command()
        .args(["ceiling", "--config", CI, "--states", "2", "--heldout", "2"])
        .args([
            "--actions",
            "4",
            "--followups",
            "1",
            "--epochs",
            "1",
            "--batch",
            "2",
        ])
        .args(["--trunks", "small", "--out", path(&out)])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "ceiling failed:\n{}",
        stderr(&output)
    );
    let report = fs::read_to_string(out.join("ceiling.md")).unwrap();
    assert!(stdout(&output).starts_with(&report), "{report}");
    for phase in ["phase1", "phase2", "phase3"] {
        assert!(report.contains(&format!("| {phase} | 2 | 8 |")), "{report}");
        assert!(report.contains(&format!("| small | {phase} |")), "{report}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("ceiling.json")).unwrap()).unwrap();
    assert_eq!(json["labels"].as_array().unwrap().len(), 3);
    // A trunk that does not exist is refused by name.
    let bad = command()
        .args([
            "ceiling",
            "--config",
            CI,
            "--trunks",
            "huge",
            "--out",
            path(&out),
        ])
        .output()
        .unwrap();
    assert_refused(&bad, &["unknown trunk `huge`"]);
}

#[test]
fn curves_redraws_a_runs_learning_curves_and_names_a_missing_metrics_file() {
    let CiRun { run, .. } = ci_run();
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("run");
    fs::create_dir_all(&copy).unwrap();
    for file in ["metrics.csv", "config.toml"] {
        fs::copy(run.join(file), copy.join(file)).unwrap();
    }
    let output = command()
        .args(["curves", "--run-dir", path(&copy), "--window", "4"])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "curves failed:\n{}",
        stderr(&output)
    );
    let png = fs::read(copy.join("learning-curves.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let empty = dir.path().join("empty");
    fs::create_dir_all(&empty).unwrap();
    let bad = command()
        .args(["curves", "--run-dir", path(&empty)])
        .output()
        .unwrap();
    assert_refused(&bad, &["metrics.csv"]);
}

#[test]
fn training_and_evaluation_run_from_the_camera_path() {
    let dir = tempfile::tempdir().unwrap();
    let config = ci_config_with(
        dir.path(),
        "camera.toml",
        "[perception]\nobservation = \"camera\"",
    );
    let run = dir.path().join("run");
    train_config_ok(&config, &run);
    let resolved = fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(resolved.contains("observation = \"camera\""), "{resolved}");
    let out = fa_ddqn(&[
        "eval",
        "--config",
        path(&config),
        "--system",
        "fa-ddqn",
        "--checkpoint",
        path(&run.join("policy")),
    ]);
    assert!(out.status.success(), "eval failed:\n{}", stderr(&out));
    assert!(stdout(&out).contains("| FA-DDQN |"), "{}", stdout(&out));
    // The oracle segmenter needs the simulator's instance ids, which a camera lacks.
    let config = ci_config_with(
        dir.path(),
        "camera.toml",
        "[perception]\nobservation = \"camera\"\nsegmenter = \"oracle\"",
    );
    let out = train_config(&config, &run);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("perception.observation"),
        "{}",
        stderr(&out)
    );
}
