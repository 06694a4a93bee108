//! [`Roles`]: a cluster's roles started one by one as processes on 127.0.0.1 (for
//! `tests/cluster.rs` and `tests/chaos.rs`), and the CSV readers their checks use.

use std::fs;
use std::path::Path;

/// The CI configuration every cluster test starts from.
pub const CI: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci.toml");

/// Rows of a CSV file as maps from column name to value.
pub fn csv_rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    lines
        .map(|line| {
            header
                .iter()
                .cloned()
                .zip(line.split(',').map(str::to_owned))
                .collect()
        })
        .collect()
}

pub fn column(row: &std::collections::HashMap<String, String>, name: &str) -> u64 {
    row[name]
        .parse()
        .unwrap_or_else(|_| panic!("{name} = {}", row[name]))
}

/// The roles of a cluster started one by one, as an operator (or Compose) would: the replay
/// server, the learner and actors, each a process of the binary under test with its log in
/// the test's directory; every one still running is killed when this is dropped.
pub struct Roles {
    pub dir: tempfile::TempDir,
    pub config: String,
    pub replay_addr: String,
    pub children: Vec<(String, std::process::Child)>,
}

impl Roles {
    /// configs/ci.toml run for `iterations` steps, with its own ports and run directory.
    pub fn new(iterations: u64) -> Self {
        Self::edited(iterations, &[])
    }

    /// [`new`](Self::new) with each `(from, to)` text replacement made in configs/ci.toml
    /// (each `from` must be there).
    pub fn edited(iterations: u64, edits: &[(&str, &str)]) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let (replay, learner) = (free_port(), free_port());
        let mut text = fs::read_to_string(CI).unwrap();
        for (from, to) in edits {
            assert!(text.contains(from), "configs/ci.toml has no `{from}`");
            text = text.replace(from, to);
        }
        text = text.replace(
            "iterations = 12",
            &format!("iterations = {iterations}\nthreads = 1"),
        );
        text = text.replace(
            "run_dir = \"runs/ci\"",
            &format!(
                "run_dir = {:?}",
                dir.path().join("run").display().to_string()
            ),
        );
        text.push_str(&format!(
            "\n[distributed]\nreplay = \"http://127.0.0.1:{replay}\"\nlearner = \"http://127.0.0.1:{learner}\"\n\
             learner_listen = \"127.0.0.1:{learner}\"\npublish_every = 2\nweight_poll_every = 2\n\
             reconnect_max_ms = 500\nreconnect_give_up_s = 60\n"
        ));
        let config = dir.path().join("roles.toml");
        fs::write(&config, text).unwrap();
        Self {
            config: config.display().to_string(),
            replay_addr: format!("127.0.0.1:{replay}"),
            dir,
            children: Vec::new(),
        }
    }

    /// Appends `text` (TOML tables) to the roles' config; before any role starts.
    pub fn append_config(&self, text: &str) {
        let mut config = fs::read_to_string(&self.config).unwrap();
        config.push_str(text);
        fs::write(&self.config, config).unwrap();
    }

    pub fn run_dir(&self) -> std::path::PathBuf {
        self.dir.path().join("run")
    }

    pub fn log(&self, name: &str) -> std::path::PathBuf {
        self.dir.path().join(format!("{name}.log"))
    }

    /// Starts `fa-ddqn ARGS… --config C` as role `name`, its output in `name.log`.
    pub fn spawn(&mut self, name: &str, args: &[&str]) {
        let log = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.log(name))
            .unwrap();
        let child = super::command()
            .args(args)
            .args(["--config", &self.config])
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        self.children.push((name.to_owned(), child));
    }

    /// Starts the replay server with its checkpoints in the test's `replay` directory,
    /// restoring the newest of them when `restore`.
    pub fn replay(&mut self, restore: bool) {
        let checkpoints = self.checkpoint_dir().display().to_string();
        if restore {
            self.replay_with(&["--restore", &checkpoints]);
        } else {
            self.replay_with(&[]);
        }
    }

    /// Where the replay server writes its checkpoints.
    pub fn checkpoint_dir(&self) -> std::path::PathBuf {
        self.dir.path().join("replay")
    }

    /// Starts the replay server (checkpoints as in [`replay`](Self::replay)) with `extra`
    /// flags.
    pub fn replay_with(&mut self, extra: &[&str]) {
        let checkpoints = self.checkpoint_dir().display().to_string();
        let addr = self.replay_addr.clone();
        let mut args = vec![
            "replay",
            "serve",
            "--listen",
            &addr,
            "--checkpoint-dir",
            &checkpoints,
        ];
        args.extend_from_slice(extra);
        self.spawn("replay", &args);
    }

    pub fn child(&mut self, name: &str) -> &mut std::process::Child {
        self.children
            .iter_mut()
            .rev()
            .find(|(n, _)| n == name)
            .map(|(_, c)| c)
            .unwrap_or_else(|| panic!("no role {name}"))
    }

    /// Sends `signal` (`TERM` or `KILL`) to the newest `name` and waits for it; its status.
    pub fn signal(&mut self, name: &str, signal: &str) -> std::process::ExitStatus {
        let child = self.child(name);
        let sent = std::process::Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap();
        assert!(sent.success());
        child.wait().unwrap()
    }

    /// Whether the newest `name` is still running.
    pub fn running(&mut self, name: &str) -> bool {
        self.child(name).try_wait().unwrap().is_none()
    }

    /// Waits for the newest `name` to exit by itself.
    pub fn wait(&mut self, name: &str, timeout: std::time::Duration) -> std::process::ExitStatus {
        let began = std::time::Instant::now();
        loop {
            if let Some(status) = self.child(name).try_wait().unwrap() {
                return status;
            }
            assert!(
                began.elapsed() < timeout,
                "{name} did not finish\n{}",
                self.logs()
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }

    /// Waits for the newest `name` to exit by itself, successfully.
    pub fn finishes(&mut self, name: &str) {
        let status = self.wait(name, PATIENCE);
        assert!(status.success(), "{name} exited {status}\n{}", self.logs());
    }

    /// Starts the replay server, the learner (with `learner_flags`) and actor 0.
    pub fn start(&mut self, learner_flags: &[&str]) {
        self.replay(false);
        let mut learner = vec!["learner"];
        learner.extend_from_slice(learner_flags);
        self.spawn("learner", &learner);
        self.spawn("actor-0", &["actor", "--id", "0"]);
    }

    /// Polls `done` until it holds, failing with every log after `timeout`.
    pub fn wait_for(&self, what: &str, timeout: std::time::Duration, done: impl Fn(&Self) -> bool) {
        let began = std::time::Instant::now();
        while !done(self) {
            assert!(
                began.elapsed() < timeout,
                "timed out waiting for {what}\n{}",
                self.logs()
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }

    pub fn rows(&self, file: &str) -> Vec<std::collections::HashMap<String, String>> {
        let path = self.run_dir().join(file);
        if path.exists() {
            csv_rows(&path)
        } else {
            Vec::new()
        }
    }

    pub fn logs(&self) -> String {
        let mut all = String::new();
        for (name, _) in &self.children {
            all.push_str(&format!(
                "--- {name} ---\n{}\n",
                fs::read_to_string(self.log(name)).unwrap_or_default()
            ));
        }
        all
    }
}

impl Drop for Roles {
    fn drop(&mut self) {
        for (_, child) in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

pub const PATIENCE: std::time::Duration = std::time::Duration::from_secs(120);

/// A free port on loopback, never one this test process was given before: a port is
/// free again as soon as its probe closes, so two picks before either is bound could get the
/// same one (a CI run did: the learner's weight service and a later actor's metrics both got
/// 41605, and the actor could not listen).
pub fn free_port() -> u16 {
    static GIVEN: std::sync::Mutex<Vec<u16>> = std::sync::Mutex::new(Vec::new());
    let mut given = GIVEN
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    loop {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        if !given.contains(&port) {
            given.push(port);
            return port;
        }
    }
}
