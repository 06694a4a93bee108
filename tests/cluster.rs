//! `fa-ddqn train --actors N`: the replay server, the learner and an actor as real processes
//! on 127.0.0.1, over gRPC and over iceoryx2 shared memory.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::fs;
use std::path::Path;

use common::roles::{CI, PATIENCE, Roles, column, csv_rows, free_port};
use common::{fa_ddqn, sample, scrape, stderr};

/// configs/ci.toml with weights published and polled every 2 updates / steps.
fn cluster_config(dir: &Path) -> String {
    let mut text = fs::read_to_string(CI).unwrap();
    text.push_str(
        "\n[distributed]\npublish_every = 2\nweight_poll_every = 2\nreconnect_give_up_s = 60\n",
    );
    let path = dir.join("cluster.toml");
    fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// The replay's table with its rate limiter at the learner's own ratio (ci.toml: batch 2 × 1
/// update per insert) and an error buffer of `samples` samples (the actor stays within
/// `samples / 2` steps of the learner).
fn learner_paced_table(samples: f64) -> String {
    format!(
        "\n[[replay.tables]]\nname = \"transitions\"\n\
         [replay.tables.rate_limiter]\nsamples_per_insert = 2.0\nerror_buffer = {samples:.1}\n"
    )
}

/// Asserts that a `train --actors N` run exited successfully, showing its stderr and the
/// learner's, the first actor's and the replay's logs from `run/logs` when not.
fn assert_cluster_succeeded(output: &std::process::Output, run: &Path) {
    let logs = |name: &str| fs::read_to_string(run.join("logs").join(name)).unwrap_or_default();
    assert!(
        output.status.success(),
        "{} ({})\n--- learner ---\n{}\n--- actor ---\n{}\n--- replay ---\n{}",
        stderr(output),
        run.display(),
        logs("learner.log"),
        logs("actor-0.log"),
        logs("replay.log")
    );
    // The run's policy, as in the embedded mode: the learner's newest checkpoint
    // (`train.selection.kind = "final"`).
    assert!(
        run.join("policy/policy.safetensors").exists() && run.join("policy/selected.json").exists(),
        "the cluster run wrote no policy/ ({})",
        run.display()
    );
}

/// A free-running 1-actor cluster: the learner does every update, the actor starts on its
/// first weights and acts on newer ones later. The replay's rate limiter at the learner's
/// own ratio keeps the actor from finishing all its steps before the learner's first
/// publish (it did once on a loaded CI machine): over gRPC an insert waits for the learner
/// within 2 inserts; over shared memory the publisher waits only once the subscriber's
/// 16-sample buffer is full as well, hence the longer run.
fn one_actor_cluster_learns_and_broadcasts(transport: &str, iterations: u64) {
    let dir = tempfile::tempdir().unwrap();
    let config = cluster_config(dir.path());
    let mut text = fs::read_to_string(&config).unwrap();
    text.push_str(&learner_paced_table(4.0));
    fs::write(&config, text).unwrap();
    let run = dir.path().join("run");
    let output = fa_ddqn(&[
        "train",
        "--config",
        &config,
        "--run-dir",
        run.to_str().unwrap(),
        "--iterations",
        &iterations.to_string(),
        "--actors",
        "1",
        "--transport",
        transport,
    ]);
    assert_cluster_succeeded(&output, &run);

    // The learner did every update ci.toml's schedule allows (learning_starts = 2), and
    // each sent priorities that the replay server applied to stored items.
    let learner = csv_rows(&run.join("metrics.csv"));
    assert_eq!(
        learner.len() as u64,
        iterations + 1 - 2,
        "one row per update"
    );
    for row in &learner {
        assert!(column(row, "priorities_updated") >= 1, "{row:?}");
        // ci.toml's constant rate, and the norm the update clipped against.
        assert_eq!(
            row["learning_rate"].parse::<f64>().unwrap(),
            1e-4,
            "{row:?}"
        );
        assert!(row["grad_norm"].parse::<f64>().unwrap() >= 0.0, "{row:?}");
    }
    // The replay filled: the learner saw the actor's inserts grow to the run's length.
    let inserts: Vec<u64> = learner.iter().map(|r| column(r, "inserts")).collect();
    assert!(inserts.windows(2).all(|w| w[0] <= w[1]), "{inserts:?}");
    assert!(*inserts.last().unwrap() >= iterations - 1, "{inserts:?}");

    // The actor started on the learner's first weights and acted on newer ones later.
    let actor = csv_rows(&run.join("actors").join("actor-0.csv"));
    assert_eq!(actor.len() as u64, iterations, "one row per step");
    let versions: Vec<u64> = actor.iter().map(|r| column(r, "weight_version")).collect();
    assert_eq!(versions[0], 1, "{versions:?}");
    assert!(versions.windows(2).all(|w| w[0] <= w[1]), "{versions:?}");
    assert!(*versions.last().unwrap() > versions[0], "{versions:?}");

    // Same kind of run directory as embedded mode: config, checkpoints that eval accepts,
    // and the replay's final checkpoint.
    let resolved = fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(resolved.contains("[distributed]"), "{resolved}");
    // Over gRPC the learner and the actor dialled the replay's Unix socket in the run
    // directory (`distributed.cluster_unix_socket`), which the replay removed as it
    // stopped; shared memory's service is named after the replay's TCP port, so that
    // cluster dials the port.
    let socket = run.join("replay.sock");
    let dialled = if transport == "grpc" {
        format!("replay = \"unix:{}\"", socket.display())
    } else {
        "replay = \"http://127.0.0.1:".to_owned()
    };
    assert!(resolved.contains(&dialled), "{dialled} in\n{resolved}");
    assert!(!socket.exists(), "the socket outlived the replay");
    let checkpoint = run
        .join("checkpoints")
        .join(format!("iter-{:08}", iterations - 1));
    assert!(checkpoint.join("policy.safetensors").exists());
    let state: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(checkpoint.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["updates"], iterations - 1);
    assert!(state["weight_version"].as_u64().unwrap() > 1);
    assert!(
        fs::read_dir(run.join("replay")).unwrap().count() > 0,
        "the replay wrote its final checkpoint"
    );
    let eval = fa_ddqn(&[
        "eval",
        "--config",
        CI,
        "--system",
        "fa-ddqn",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--out",
        dir.path().join("eval").to_str().unwrap(),
    ]);
    assert!(eval.status.success(), "{}", stderr(&eval));
}

/// `distributed.lockstep`: a 1-actor cluster run (three processes, gRPC) is the embedded
/// run of the same seed and config, step for step: the same actions' outcomes (rewards,
/// causes, objects acted on, episode ends), the same loss at every update, and the same
/// final policy, bit for bit. Whatever the two modes learn differently is then the
/// asynchrony of the default mode, not its code.
#[test]
fn a_one_actor_cluster_in_lockstep_is_the_embedded_run_step_for_step() {
    let dir = tempfile::tempdir().unwrap();
    let mut text = fs::read_to_string(CI).unwrap();
    text.push_str("\n[distributed]\nlockstep = true\nreconnect_give_up_s = 60\n");
    let config = dir.path().join("lockstep.toml");
    fs::write(&config, text).unwrap();
    let config = config.to_str().unwrap();
    let iterations = 16u64;
    let run = |name: &str, extra: &[&str]| {
        let run = dir.path().join(name);
        let mut args = vec![
            "train",
            "--config",
            config,
            "--run-dir",
            run.to_str().unwrap(),
            "--threads",
            "1",
            "--seed",
            "3",
        ];
        args.extend_from_slice(extra);
        let output = fa_ddqn(&args);
        assert_cluster_succeeded(&output, &run);
        run
    };
    let its = iterations.to_string();
    let embedded = run("embedded", &["--iterations", &its]);
    let cluster = run("cluster", &["--iterations", &its, "--actors", "1"]);

    // Every step's outcome, as each mode records it (booleans as 0/1).
    let flag = |v: &str| match v {
        "true" | "1" => "1".to_owned(),
        "false" | "0" => "0".to_owned(),
        other => other.to_owned(),
    };
    let embedded_rows = csv_rows(&embedded.join("metrics.csv"));
    let actor_rows = csv_rows(&cluster.join("actors").join("actor-0.csv"));
    let steps = |rows: &[std::collections::HashMap<String, String>], step: &str| -> Vec<String> {
        rows.iter()
            .map(|r| {
                format!(
                    "episode {} step {} reward {} explored {} end {} grasp {} cause {} on {}",
                    r["episode"],
                    r[step],
                    r["reward"],
                    flag(&r["explored"]),
                    r["end"],
                    flag(&r["grasp_success"]),
                    r["reward_cause"],
                    r["acted_on"]
                )
            })
            .collect()
    };
    assert_eq!(embedded_rows.len() as u64, iterations);
    assert_eq!(
        steps(&embedded_rows, "step"),
        steps(&actor_rows, "episode_step"),
        "the actor's steps differ from the embedded loop's"
    );
    assert!(
        actor_rows.iter().any(|r| r["explored"] == "0"),
        "no greedy step: the weights were never used"
    );

    // The loss of every update: the embedded row of iteration i holds the last update
    // made after it (one per step from learning_starts = 2).
    let embedded_losses: Vec<&str> = embedded_rows
        .iter()
        .map(|r| r["loss"].as_str())
        .filter(|l| !l.is_empty())
        .collect();
    let learner_rows = csv_rows(&cluster.join("metrics.csv"));
    let learner_losses: Vec<&str> = learner_rows.iter().map(|r| r["loss"].as_str()).collect();
    assert_eq!(embedded_losses.len() as u64, iterations + 1 - 2);
    assert_eq!(embedded_losses, learner_losses, "the updates differ");
    assert!(
        embedded_losses
            .iter()
            .any(|l| l.parse::<f64>().unwrap() != 0.0),
        "every loss is 0: nothing was compared"
    );

    let policy = |run: &Path, iteration: u64| {
        fs::read(
            run.join("checkpoints")
                .join(format!("iter-{iteration:08}"))
                .join("policy.safetensors"),
        )
        .unwrap()
    };
    assert!(
        policy(&embedded, iterations) == policy(&cluster, iterations - 1),
        "the final policies differ"
    );
}

/// With the replay's rate limiter at the learner's own ratio (batch 2 × 1 update per
/// insert) and an insert timeout of 1 ms, every insert the learner is not ready for comes
/// back RATE_LIMITED to the actor, which offers it again: the run finishes with every
/// transition stored and every update done, the actor never more than the error buffer
/// ahead of the learner. The services require a token (`[auth] token_file`) and speak mutual
/// TLS (`--tls-dir` with certificates from `fa-ddqn tls generate`, `require_client_cert`),
/// which every role takes from the same resolved config.
#[test]
fn a_rate_limited_replay_holds_the_actor_to_the_learner_and_the_run_finishes() {
    let dir = tempfile::tempdir().unwrap();
    let mut text = fs::read_to_string(cluster_config(dir.path())).unwrap();
    let token = dir.path().join("token");
    fs::write(&token, "cluster-s3cret\n").unwrap();
    let certs = dir.path().join("tls");
    let made = fa_ddqn(&["tls", "generate", "--out", certs.to_str().unwrap()]);
    assert!(made.status.success(), "{}", stderr(&made));
    text.push_str(&format!(
        "\n[tls]\nrequire_client_cert = true\n\n[auth]\ntoken_file = \"{}\"\n\n[replay]\ninsert_timeout_ms = 1\n\
         {}",
        token.display(),
        learner_paced_table(4.0)
    ));
    let config = dir.path().join("paced.toml");
    fs::write(&config, text).unwrap();
    let run = dir.path().join("run");
    let iterations = 16u64;
    let output = fa_ddqn(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        run.to_str().unwrap(),
        "--iterations",
        &iterations.to_string(),
        "--actors",
        "1",
        "--tls-dir",
        certs.to_str().unwrap(),
    ]);
    assert_cluster_succeeded(&output, &run);
    let learner = csv_rows(&run.join("metrics.csv"));
    assert_eq!(
        learner.len() as u64,
        iterations + 1 - 2,
        "every update was done"
    );
    let actor = csv_rows(&run.join("actors").join("actor-0.csv"));
    assert_eq!(actor.len() as u64, iterations, "every step was stored");
    let logs = |name: &str| fs::read_to_string(run.join("logs").join(name)).unwrap_or_default();
    for (role, listening) in [
        ("replay.log", "replay server listening"),
        ("learner.log", "weight service listening"),
    ] {
        let line = logs(role)
            .lines()
            .find(|l| l.contains(listening) && l.contains("authenticated="))
            .map(str::to_owned)
            .unwrap_or_default();
        assert!(
            line.contains("authenticated=true") && line.contains("mutual"),
            "{role}: {line}"
        );
    }
    // diff = 2·inserts − samples stays within min_size·2 ± 4, so the replay never held
    // more than 3 transitions the learner had not yet caught up with.
    for row in &learner {
        let (inserts, update) = (column(row, "inserts"), column(row, "update"));
        assert!(inserts <= update + 2 + 3, "{row:?}");
    }
}

#[test]
fn one_actor_cluster_over_grpc_learns_and_broadcasts_weights() {
    one_actor_cluster_learns_and_broadcasts("grpc", 16);
}

#[test]
fn one_actor_cluster_over_shared_memory_learns_and_broadcasts_weights() {
    one_actor_cluster_learns_and_broadcasts("shm", 26);
}

/// Roles started one by one on fixed loopback ports, for the fault tests.
#[test]
fn a_killed_actor_leaves_learner_and_replay_serving_and_a_new_actor_joins() {
    let mut roles = Roles::new(40);
    let (learner_metrics, actor_metrics) = (
        format!("127.0.0.1:{}", free_port()),
        format!("127.0.0.1:{}", free_port()),
    );
    roles.start(&["--metrics-listen", &learner_metrics]);
    roles.wait_for("actor-0's steps", PATIENCE, |r| {
        r.rows("actors/actor-0.csv").len() >= 5
    });
    assert!(!roles.signal("actor-0", "KILL").success());
    // Learner and replay go on serving without it.
    std::thread::sleep(std::time::Duration::from_millis(500));
    assert!(
        roles.running("learner") && roles.running("replay"),
        "{}",
        roles.logs()
    );
    let info = fa_ddqn(&["replay", "inspect", &roles.replay_addr.clone(), "info"]);
    assert!(info.status.success(), "{}", stderr(&info));
    let before = roles.rows("actors/actor-0.csv").len() as u64;
    roles.spawn(
        "actor-1",
        &["actor", "--id", "1", "--metrics-listen", &actor_metrics],
    );
    // Both roles export their progress while they run.
    roles.wait_for("actor-1's steps", PATIENCE, |r| {
        r.rows("actors/actor-1.csv").len() >= 3
    });
    let text = scrape(&actor_metrics);
    assert!(sample(&text, "fa_ddqn_actor_steps_total") >= 3.0, "{text}");
    assert!(
        sample(&text, "fa_ddqn_actor_weight_version") >= 1.0,
        "{text}"
    );
    let text = scrape(&learner_metrics);
    assert!(
        sample(&text, "fa_ddqn_learner_updates_total") >= 1.0,
        "{text}"
    );
    assert!(
        sample(&text, "fa_ddqn_learner_weight_version") > 1.0,
        "{text}"
    );
    assert!(
        sample(&text, "fa_ddqn_learner_sample_seconds_total") > 0.0,
        "{text}"
    );
    roles.finishes("learner");
    roles.finishes("actor-1");
    let joined = roles.rows("actors/actor-1.csv");
    assert!(!joined.is_empty());
    // The newcomer continues the cluster's step count (ε, curriculum) and the weights.
    assert!(
        column(&joined[0], "cluster_step") >= before - 1,
        "{:?}",
        joined[0]
    );
    assert!(column(&joined[0], "weight_version") > 1, "{:?}", joined[0]);
    assert!(roles.signal("replay", "TERM").success());
}

#[test]
fn a_restarted_replay_is_restored_and_actor_and_learner_reconnect() {
    let mut roles = Roles::new(24);
    roles.start(&[]);
    roles.wait_for("learning", PATIENCE, |r| r.rows("metrics.csv").len() >= 3);
    assert!(roles.signal("replay", "TERM").success(), "{}", roles.logs());
    let stored_at_stop = roles.rows("metrics.csv").len();
    std::thread::sleep(std::time::Duration::from_millis(800));
    roles.replay(true);
    roles.finishes("learner");
    roles.finishes("actor-0");
    let learner = roles.rows("metrics.csv");
    assert_eq!(learner.len(), 24 + 1 - 2, "every update done");
    assert!(learner.len() > stored_at_stop);
    // The restored replay kept the items and counters from before the restart.
    let inserts: Vec<u64> = learner.iter().map(|r| column(r, "inserts")).collect();
    assert!(inserts.windows(2).all(|w| w[0] <= w[1]), "{inserts:?}");
    let actor_log = fs::read_to_string(roles.log("actor-0")).unwrap();
    assert!(actor_log.contains("reconnecting"), "{actor_log}");
    assert!(roles.signal("replay", "TERM").success());
}

/// The learner is killed after its checkpoint at update 10 and resumed from it. The replay's
/// rate limiter holds the actor within 12 steps of the learner (and lets the learner redo up to
/// 12 updates the killed one had sampled for): without it the actor, free to run on while the
/// learner restarts, once finished all its steps before the resumed learner published a
/// version (a CI run).
#[test]
fn a_learner_restarted_with_resume_continues_from_its_checkpoint_version() {
    let mut roles = Roles::new(60);
    roles.append_config(&learner_paced_table(24.0));
    roles.start(&[]);
    let checkpoint = roles.run_dir().join("checkpoints").join("iter-00000010");
    roles.wait_for("the learner's checkpoint at update 10", PATIENCE, |_| {
        checkpoint.join("state.json").exists()
    });
    assert!(!roles.signal("learner", "KILL").success());
    let state: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(checkpoint.join("state.json")).unwrap()).unwrap();
    let version = state["weight_version"].as_u64().unwrap();
    assert_eq!(state["updates"], 10);
    roles.spawn("learner", &["learner", "--resume"]);
    roles.finishes("learner");
    roles.finishes("actor-0");
    let log = fs::read_to_string(roles.log("learner")).unwrap();
    assert!(log.contains("learner resumed"), "{log}");
    let learner = roles.rows("metrics.csv");
    // One row per update: what the killed learner wrote after its checkpoint was dropped.
    let updates: Vec<_> = learner.iter().map(|r| column(r, "update")).collect();
    assert!(
        updates.windows(2).all(|w| w[1] == w[0] + 1),
        "updates repeated or missing: {updates:?}"
    );
    let resumed = learner
        .iter()
        .find(|r| column(r, "update") == 11)
        .expect("update 11 after the resume");
    assert!(
        column(resumed, "weight_version") == version + 1,
        "{resumed:?} after version {version}"
    );
    assert_eq!(column(learner.last().unwrap(), "update"), 60 + 1 - 2);
    // The actor picked up the resumed learner's versions.
    let actor = roles.rows("actors/actor-0.csv");
    assert!(column(actor.last().unwrap(), "weight_version") > version);
    assert!(roles.signal("replay", "TERM").success());
}
