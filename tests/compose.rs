//! `docker compose up` with deploy/compose.yaml on this machine's Docker Engine: the image is
//! built from these tests' own `fa-ddqn` binary (`deploy/build-images.sh --binary`); a
//! cluster with one actor fills the replay, whose published port `fa-ddqn replay inspect`
//! reads, the learner's weight version rises and the actor acts on it; a second actor
//! joins with `--scale actor=2`; `docker compose restart replay` restores the replay from its
//! checkpoint volume and actors and learner go on. The project is taken down with its
//! volumes and the image removed, also when the test fails.
//!
//! It needs a Docker Engine, so plain `cargo test` skips it (ignored); `scripts/test.sh`
//! runs it where `docker info` answers (and fails without one when FA_DDQN_DOCKER_TESTS=1,
//! as CI sets).

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::{command, sample, stderr, try_scrape};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const CI: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci.toml");
/// How long one condition may take to come true.
const PATIENCE: Duration = Duration::from_secs(300);

/// The Compose tool this machine has: `docker compose` (v2) or `docker-compose` (v1).
fn compose_tool() -> Vec<String> {
    let v2 = Command::new("docker")
        .args(["compose", "version"])
        .output()
        .is_ok_and(|o| o.status.success());
    if v2 {
        vec!["docker".into(), "compose".into()]
    } else {
        vec!["docker-compose".into()]
    }
}

fn text(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// Polls `probe` every second until it gives a value; panics after [`PATIENCE`] with
/// `what` and the probe's last complaint.
fn wait_for<T>(what: &str, mut probe: impl FnMut() -> Result<T, String>) -> T {
    let began = Instant::now();
    loop {
        match probe() {
            Ok(value) => return value,
            Err(why) if began.elapsed() > PATIENCE => {
                panic!("{what}: not after {PATIENCE:?}; last: {why}")
            }
            Err(_) => std::thread::sleep(Duration::from_secs(1)),
        }
    }
}

/// A compose project of deploy/compose.yaml (and `overrides`) under a name of its own, with
/// an image of its own built from these tests' binary; taken down (with its volumes, and
/// its image removed) when dropped.
struct Project {
    tool: Vec<String>,
    name: String,
    files: Vec<String>,
    image: String,
    env: Vec<(String, String)>,
    _dir: tempfile::TempDir,
}

impl Project {
    /// Builds the image and writes the cluster config; starts nothing.
    fn new(suffix: &str, overrides: &[&str]) -> Self {
        let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
        let name = format!("fa-ddqn-test-{}-{suffix}", std::process::id());
        let image = format!("fa-ddqn:{name}");
        let build = Command::new(format!("{ROOT}/deploy/build-images.sh"))
            .args(["--binary", env!("CARGO_BIN_EXE_fa-ddqn"), "--tag", &image])
            .output()
            .unwrap();
        assert!(build.status.success(), "image build: {}", stderr(&build));
        assert!(stderr(&build).contains("MB"), "{}", stderr(&build));
        let mut env = vec![
            ("FA_DDQN_IMAGE".to_string(), image.clone()),
            (
                "FA_DDQN_CLUSTER_CONFIG".to_string(),
                cluster_config(dir.path()),
            ),
        ];
        // Free host ports: several projects (or a user's cluster) may run on this machine.
        for port in [
            "FA_DDQN_REPLAY_PORT",
            "FA_DDQN_REPLAY_METRICS_PORT",
            "FA_DDQN_LEARNER_PORT",
            "FA_DDQN_LEARNER_METRICS_PORT",
        ] {
            env.push((port.to_string(), String::new()));
        }
        let files = std::iter::once("compose.yaml")
            .chain(overrides.iter().copied())
            .map(|f| format!("{ROOT}/deploy/{f}"))
            .collect();
        Self {
            tool: compose_tool(),
            name,
            files,
            image,
            env,
            _dir: dir,
        }
    }

    fn compose(&self, args: &[&str]) -> Output {
        let mut command = Command::new(&self.tool[0]);
        command.args(&self.tool[1..]);
        for file in &self.files {
            command.args(["-f", file]);
        }
        command
            .args(["-p", &self.name])
            .args(args)
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .output()
            .unwrap()
    }

    /// Runs `compose ARGS…`, which must succeed; its stdout.
    fn compose_ok(&self, args: &[&str]) -> String {
        let output = self.compose(args);
        assert!(
            output.status.success(),
            "compose {args:?} failed:\n{}",
            stderr(&output)
        );
        text(&output)
    }

    /// The host address of replica `index` (from 1) of `service`'s container `port`.
    fn address(&self, service: &str, port: u16, index: usize) -> Result<String, String> {
        let output = self.compose(&[
            "port",
            &format!("--index={index}"),
            service,
            &port.to_string(),
        ]);
        let address = text(&output).trim().to_string();
        if output.status.success() && address.contains(':') && !address.ends_with(":0") {
            Ok(address)
        } else {
            Err(format!("no port yet: {address} {}", stderr(&output)))
        }
    }

    /// How many times Docker restarted each of `service`'s containers (its restart
    /// policy, after the process exited with an error).
    fn restarts(&self, service: &str) -> Vec<u64> {
        let ids = self.compose_ok(&["ps", "-q", service]);
        ids.lines()
            .map(|id| {
                let output = Command::new("docker")
                    .args(["inspect", "-f", "{{.RestartCount}}", id])
                    .output()
                    .unwrap();
                text(&output).trim().parse().unwrap()
            })
            .collect()
    }

    /// Asserts that no container of `service` was restarted: its process kept running
    /// (a restart would hide an exit behind the restart policy).
    fn assert_never_restarted(&self, service: &str) {
        let restarts = self.restarts(service);
        assert!(
            restarts.iter().all(|&n| n == 0),
            "{service} exited and was restarted {restarts:?} times; its log:\n{}",
            self.compose_ok(&["logs", "--no-color", "--tail=80", service])
        );
    }

    /// Waits until `service`'s container reports itself healthy.
    fn wait_healthy(&self, service: &str) {
        wait_for(&format!("{service} healthy"), || {
            let id = self.compose_ok(&["ps", "-q", service]);
            let id = id.lines().next().ok_or("no container")?.to_string();
            let output = Command::new("docker")
                .args(["inspect", "-f", "{{.State.Health.Status}}", &id])
                .output()
                .map_err(|e| e.to_string())?;
            let status = text(&output).trim().to_string();
            if status == "healthy" {
                Ok(())
            } else {
                Err(status)
            }
        });
    }
}

impl Drop for Project {
    fn drop(&mut self) {
        if std::thread::panicking() {
            let logs = self.compose(&["logs", "--no-color", "--tail=40"]);
            eprintln!("--- compose logs ---\n{}", text(&logs));
        }
        let down = self.compose(&["down", "-v", "--remove-orphans", "-t", "20"]);
        if !down.status.success() {
            eprintln!("compose down failed: {}", stderr(&down));
        }
        let _ = Command::new("docker")
            .args(["image", "rm", "-f", &self.image])
            .output();
    }
}

/// `fa-ddqn replay inspect ADDR`'s counter `name` (`size`, `inserts`, `samples`…).
fn replay_counter(address: &str, name: &str) -> Result<u64, String> {
    replay_counter_with(address, name, None, None)
}

/// [`replay_counter`] sending `token` (as `FA_DDQN_TOKEN`) where the replay requires one,
/// over TLS with the certificates in `tls` (`--tls-dir`) where it speaks TLS.
fn replay_counter_with(
    address: &str,
    name: &str,
    token: Option<&str>,
    tls: Option<&Path>,
) -> Result<u64, String> {
    let mut inspect = command();
    inspect.args(["replay", "inspect", address]);
    if let Some(token) = token {
        inspect.env("FA_DDQN_TOKEN", token);
    }
    if let Some(dir) = tls {
        inspect.arg("--tls-dir").arg(dir);
    }
    let output = inspect.output().unwrap();
    if !output.status.success() {
        return Err(stderr(&output));
    }
    let out = text(&output);
    out.lines()
        .find_map(|l| l.trim_start().strip_prefix(name))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| format!("no `{name}` in:\n{out}"))
}

/// A metric of the service whose metrics are at `address`, once it answers.
fn metric(address: &Result<String, String>, name: &str) -> Result<f64, String> {
    let text = try_scrape(address.as_ref().map_err(Clone::clone)?)?;
    if text.lines().any(|l| l.starts_with(&format!("{name}{{"))) {
        Ok(sample(&text, name))
    } else {
        Err(format!("no {name} yet"))
    }
}

/// At least `floor`, or why not.
fn at_least(value: Result<f64, String>, floor: f64) -> Result<f64, String> {
    value.and_then(|v| {
        if v >= floor {
            Ok(v)
        } else {
            Err(format!("{v} < {floor}"))
        }
    })
}

/// configs/ci.toml sized for the cluster: runs until the test stops it, publishes and polls
/// weights every 2 updates / steps, one libtorch thread per container.
fn cluster_config(dir: &Path) -> String {
    let mut config: toml::Table = toml::from_str(&std::fs::read_to_string(CI).unwrap()).unwrap();
    let train = config["train"].as_table_mut().unwrap();
    for (key, value) in [
        ("iterations", toml::Value::from(1_000_000)),
        ("run_dir", "/runs/cluster".into()),
        ("threads", 1.into()),
        ("checkpoint_every", 20.into()),
    ] {
        train.insert(key.into(), value);
    }
    let distributed: toml::Table = toml::from_str(
        r#"
        replay = "http://replay:50051"
        learner = "http://learner:50052"
        learner_listen = "0.0.0.0:50052"
        publish_every = 2
        weight_poll_every = 2
        reconnect_give_up_s = 120
        "#,
    )
    .unwrap();
    config.insert("distributed".into(), distributed.into());
    let path = dir.join("cluster.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    path.display().to_string()
}

/// Starts `project` with one actor and waits until the replay holds `at_least` transitions;
/// the replay's host address and its insert count.
fn start_one_actor(project: &Project, at_least: u64) -> (String, u64) {
    project.compose_ok(&["up", "-d", "--scale", "actor=1"]);
    project.wait_healthy("replay");
    project.wait_healthy("learner");
    let replay = project.address("replay", 50051, 1).unwrap();
    let inserts = wait_for("transitions in the replay", || {
        replay_counter(&replay, "inserts").and_then(|n| {
            if n >= at_least {
                Ok(n)
            } else {
                Err(format!("{n} inserts"))
            }
        })
    });
    (replay, inserts)
}

#[test]
#[ignore = "needs a Docker Engine: scripts/test.sh runs it with --ignored where one answers"]
fn compose_cluster_trains_scales_and_heals_a_replay_restart() {
    let project = Project::new("grpc", &[]);

    // One actor: the replay fills, the learner publishes newer weights, the actor uses them.
    let (replay, inserts) = start_one_actor(&project, 3);
    assert!(replay_counter(&replay, "size").unwrap() >= 1);
    let learner_metrics = project.address("learner", 9101, 1);
    wait_for("the learner's weight version rising", || {
        at_least(
            metric(&learner_metrics, "fa_ddqn_learner_weight_version"),
            3.0,
        )
    });
    let first_actor = wait_for("actor 1's metrics", || project.address("actor", 9102, 1));
    let first_actor = Ok(first_actor);
    let started_with = wait_for("actor 1 acting", || {
        at_least(metric(&first_actor, "fa_ddqn_actor_weight_version"), 1.0)
    });
    wait_for("actor 1 on a newer weight version", || {
        at_least(
            metric(&first_actor, "fa_ddqn_actor_weight_version"),
            started_with + 1.0,
        )
    });

    // A second actor joins the running cluster.
    project.compose_ok(&["up", "-d", "--no-recreate", "--scale", "actor=2"]);
    let second_actor = Ok(wait_for("actor 2's metrics", || {
        project.address("actor", 9102, 2)
    }));
    wait_for("actor 2 stepping", || {
        at_least(metric(&second_actor, "fa_ddqn_actor_steps_total"), 2.0)
    });
    let label = |address: &Result<String, String>| {
        let text = try_scrape(address.as_ref().unwrap()).unwrap();
        let line = text
            .lines()
            .find(|l| l.starts_with("fa_ddqn_actor_steps_total{"))
            .unwrap()
            .to_string();
        line.split("actor=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap()
            .to_string()
    };
    assert_ne!(
        label(&first_actor),
        label(&second_actor),
        "--id auto gives each replica its own id"
    );
    let grown = replay_counter(&replay, "inserts").unwrap();
    assert!(grown > inserts, "inserts {inserts} → {grown}");

    // The replay restarts: it restores its checkpoint volume; actors and learner reconnect.
    let updates_before = at_least(
        metric(&learner_metrics, "fa_ddqn_learner_updates_total"),
        1.0,
    )
    .unwrap();
    let size_before = replay_counter(&replay, "size").unwrap();
    project.compose_ok(&["restart", "-t", "30", "replay"]);
    project.wait_healthy("replay");
    let replay = project.address("replay", 50051, 1).unwrap();
    let restored = wait_for("the restarted replay answering", || {
        replay_counter(&replay, "size")
    });
    assert!(
        restored >= size_before,
        "restored {restored} items of the {size_before} before the restart"
    );
    let logs = project.compose_ok(&["logs", "--no-color", "replay"]);
    assert!(logs.contains("restored"), "{logs}");
    wait_for("inserts after the restart", || {
        replay_counter(&replay, "size").and_then(|n| {
            if n >= restored + 3 {
                Ok(n)
            } else {
                Err(format!("{n} items"))
            }
        })
    });
    // Actors and learner went on in the same processes: reconnected, not restarted.
    project.assert_never_restarted("learner");
    project.assert_never_restarted("actor");
    wait_for("learner updates after the restart", || {
        at_least(
            metric(&learner_metrics, "fa_ddqn_learner_updates_total"),
            updates_before + 3.0,
        )
    });
    project.assert_never_restarted("learner");
}

#[test]
#[ignore = "needs a Docker Engine: scripts/test.sh runs it with --ignored where one answers"]
fn compose_cluster_over_shared_memory_fills_the_replay() {
    // With compose.auth.yaml and compose.tls.yaml too: every role reads the token and its
    // TLS certificates from Compose secrets.
    let mut project = Project::new(
        "shm",
        &["compose.shm.yaml", "compose.auth.yaml", "compose.tls.yaml"],
    );
    let token = "compose-test-s3cret";
    let secret = project._dir.path().join("token");
    std::fs::write(&secret, format!("{token}\n")).unwrap();
    project.env.push((
        "FA_DDQN_TOKEN_SECRET".to_string(),
        secret.display().to_string(),
    ));
    let certs = project._dir.path().join("tls");
    let made = command()
        .args(["tls", "generate", "--out"])
        .arg(&certs)
        .output()
        .unwrap();
    assert!(made.status.success(), "{}", stderr(&made));
    project.env.push((
        "FA_DDQN_TLS_SECRETS".to_string(),
        certs.display().to_string(),
    ));
    let tls = Some(certs.as_path());
    project.compose_ok(&["up", "-d", "--scale", "actor=1"]);
    project.wait_healthy("replay");
    project.wait_healthy("learner");
    let replay = project.address("replay", 50051, 1).unwrap();
    wait_for("transitions in the replay", || {
        replay_counter_with(&replay, "inserts", Some(token), tls).and_then(|n| {
            if n >= 5 {
                Ok(n)
            } else {
                Err(format!("{n} inserts"))
            }
        })
    });
    let refused = replay_counter_with(&replay, "inserts", None, tls).unwrap_err();
    assert!(refused.contains("Unauthenticated"), "{refused}");
    // A plaintext client gets nothing from the TLS port.
    replay_counter_with(&replay, "inserts", Some(token), None).unwrap_err();
    let logs = project.compose_ok(&["logs", "--no-color", "replay"]);
    assert!(logs.contains("shared-memory ingest ready"), "{logs}");
    assert!(logs.contains("authenticated=true"), "{logs}");
    assert!(
        logs.contains("tls=\"on\"") || logs.contains("tls=on"),
        "{logs}"
    );
    let samples = wait_for("the learner sampling", || {
        replay_counter_with(&replay, "samples", Some(token), tls).and_then(|n| {
            if n >= 2 {
                Ok(n)
            } else {
                Err(format!("{n} samples"))
            }
        })
    });
    assert!(samples >= 2);
}
