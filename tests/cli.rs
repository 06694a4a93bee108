//! The `fa-ddqn` binary end to end: real processes, real files.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::path::Path;
use std::process::Command;

use common::{fa_ddqn, png_size, stderr};

#[test]
fn render_writes_images_before_and_after_an_action() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_str().unwrap();
    let output = fa_ddqn(&[
        "render",
        "--scene",
        "phase3",
        "--seed",
        "4",
        "--out",
        dir,
        "--action",
        "112,112,45",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    for prefix in ["00-before-", "01-after-"] {
        for (image, color) in [
            ("color", png::ColorType::Rgb),
            ("height", png::ColorType::Grayscale),
            ("instance", png::ColorType::Rgb),
        ] {
            let path = out.path().join(format!("{prefix}{image}.png"));
            assert_eq!(png_size(&path), (224, 224, color), "{}", path.display());
        }
    }
    let steps: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("steps.json")).unwrap())
            .unwrap();
    assert_eq!(steps[0]["step"], 1);
    // The resolved scene and config are written and read back.
    let scene = fa_ddqn_sim::SceneSpec::from_file(&out.path().join("scene.toml")).unwrap();
    assert_eq!(
        scene
            .objects
            .iter()
            .filter(|o| o.role == fa_ddqn_sim::Role::Decoy)
            .count(),
        1
    );
    let config = std::fs::read_to_string(out.path().join("config.toml")).unwrap();
    assert!(config.contains("push_distance_m = 0.07"), "{config}");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("decoy") && stdout.contains("step 1:"),
        "{stdout}"
    );
}

#[test]
fn render_with_the_camera_writes_the_frame_in_millimetres_and_its_reprojection() {
    let out = tempfile::tempdir().unwrap();
    let output = fa_ddqn(&[
        "render",
        "--scene",
        "phase1",
        "--seed",
        "2",
        "--camera",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let path = |name: &str| out.path().join(format!("00-before-{name}.png"));
    assert_eq!(
        png_size(&path("camera-color")),
        (640, 480, png::ColorType::Rgb)
    );
    let file = std::fs::File::open(path("camera-depth")).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(
        (info.width, info.height, info.bit_depth),
        (640, 480, png::BitDepth::Sixteen)
    );
    // The image centre looks along the optical axis at the workspace's centre, 0.632 m away
    // (0.6 m up, 0.2 m in front), or at an object in front of it.
    let centre = 2 * (240 * 640 + 320);
    let mm = u16::from_be_bytes([buf[centre], buf[centre + 1]]);
    assert!((500..=640).contains(&mm), "{mm} mm at the centre");
    for name in ["reprojected-color", "reprojected-height"] {
        assert_eq!(png_size(&path(name)).0, 224, "{name}");
    }
}

#[test]
fn rendering_a_written_scene_file_reproduces_the_images() {
    let first = tempfile::tempdir().unwrap();
    let output = fa_ddqn(&[
        "render",
        "--scene",
        "known",
        "--seed",
        "8",
        "--out",
        first.path().to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let second = tempfile::tempdir().unwrap();
    let scene = first.path().join("scene.toml");
    let output = fa_ddqn(&[
        "render",
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        second.path().to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    for image in ["color", "height", "instance"] {
        let name = format!("00-before-{image}.png");
        let a = std::fs::read(first.path().join(&name)).unwrap();
        let b = std::fs::read(second.path().join(&name)).unwrap();
        assert!(a == b, "{name} differs");
    }
}

#[test]
fn a_bad_scene_file_fails_with_a_message_naming_file_object_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("bad.toml");
    std::fs::write(
        &scene,
        "[[objects]]\nname = \"parcel\"\nrole = \"target\"\nshape = { kind = \"box\", size = [0.1, 0.1, -0.01] }\nplacement = { kind = \"fixed\", x = 0.0, y = 0.0 }\n",
    )
    .unwrap();
    let output = fa_ddqn(&[
        "render",
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!output.status.success());
    let err = stderr(&output);
    assert!(
        err.contains("bad.toml") && err.contains("parcel") && err.contains("shape.size[2]"),
        "{err}"
    );
}

#[test]
fn an_unknown_scene_name_lists_the_generators() {
    let dir = tempfile::tempdir().unwrap();
    let output = fa_ddqn(&[
        "render",
        "--scene",
        "phase7",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!output.status.success());
    let err = stderr(&output);
    assert!(
        err.contains("phase1") && err.contains("novel-fixture"),
        "{err}"
    );
}

#[test]
fn a_malformed_action_is_rejected_by_the_parser() {
    let dir = tempfile::tempdir().unwrap();
    let output = fa_ddqn(&[
        "render",
        "--out",
        dir.path().to_str().unwrap(),
        "--action",
        "1,2",
    ]);
    assert!(!output.status.success());
    assert!(
        stderr(&output).contains("expected `x,y,phi`"),
        "{}",
        stderr(&output)
    );
    let output = fa_ddqn(&[
        "render",
        "--out",
        dir.path().to_str().unwrap(),
        "--action",
        "500,2,0",
    ]);
    assert!(!output.status.success());
    assert!(
        stderr(&output).contains("outside the 224×224 heightmap"),
        "{}",
        stderr(&output)
    );
}

#[test]
fn a_config_with_an_unknown_key_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("run.toml");
    std::fs::write(&config, "[sim.grasp]\npush_distanse_m = 0.05\n").unwrap();
    let output = fa_ddqn(&[
        "render",
        "--config",
        config.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!output.status.success());
    let err = stderr(&output);
    assert!(
        err.contains("run.toml") && err.contains("push_distanse_m"),
        "{err}"
    );
}

#[test]
fn set_changes_one_key_of_the_resolved_config_and_a_bad_one_is_named() {
    let cpu = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/cpu.toml");
    let output = fa_ddqn(&[
        "config",
        "--config",
        cpu,
        "--set",
        "learner.optimiser.learning_rate=2e-4",
        "--set",
        "train.system=fa-dqn",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let set: toml::Table = String::from_utf8_lossy(&output.stdout).parse().unwrap();
    let output = fa_ddqn(&["config", "--config", cpu]);
    let plain: toml::Table = String::from_utf8_lossy(&output.stdout).parse().unwrap();
    assert_eq!(
        set["learner"]["optimiser"]["learning_rate"].as_float(),
        Some(2e-4)
    );
    assert_eq!(set["train"]["system"].as_str(), Some("fa-dqn"));
    // Nothing else moved: the optimiser keeps its kind and momentum, the file its keys.
    let mut expected = plain.clone();
    expected["learner"]["optimiser"]["learning_rate"] = 2e-4.into();
    expected["train"]["system"] = "fa-dqn".into();
    assert_eq!(set, expected);
    assert_ne!(set, plain);

    // A run's resolved config.toml holds what was set.
    let out = tempfile::tempdir().unwrap();
    let output = fa_ddqn(&[
        "render",
        "--set",
        "sim.grasp.push_distance_m=0.05",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let resolved = std::fs::read_to_string(out.path().join("config.toml")).unwrap();
    assert!(resolved.contains("push_distance_m = 0.05"), "{resolved}");

    // Malformed at the parser; an unknown key and a value out of range name the setting.
    for (args, expected) in [
        (
            &["config", "--set", "train.iterations"][..],
            "is not KEY=VALUE",
        ),
        (
            &["config", "--set", "train.iteratons=7"][..],
            "invalid `--set train.iteratons=7`",
        ),
        (
            &["config", "--config", cpu, "--set", "learner.gamma=1.5"][..],
            "with `--set learner.gamma=1.5`",
        ),
    ] {
        let output = fa_ddqn(args);
        assert!(!output.status.success(), "{args:?}");
        assert!(stderr(&output).contains(expected), "{}", stderr(&output));
    }
}

#[test]
fn info_loads_libtorch_and_computes() {
    let output = fa_ddqn(&["info"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("sum([1, 2, 3]) = 6"), "{stdout}");
}

#[test]
fn the_shipped_default_config_is_the_built_in_default() {
    let with = tempfile::tempdir().unwrap();
    let without = tempfile::tempdir().unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/default.toml");
    let output = fa_ddqn(&[
        "render",
        "--config",
        config,
        "--out",
        with.path().to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let output = fa_ddqn(&["render", "--out", without.path().to_str().unwrap()]);
    assert!(output.status.success(), "{}", stderr(&output));
    let read = |dir: &Path| std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert_eq!(
        read(with.path()),
        read(without.path()),
        "configs/default.toml drifted from the defaults"
    );
}

#[test]
fn the_shipped_example_scene_behaves_as_its_comment_says() {
    let scene = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/decoy-beside-wall.toml");
    let run = |action: &str| {
        let out = tempfile::tempdir().unwrap();
        let output = fa_ddqn(&[
            "render",
            "--scene",
            scene,
            "--out",
            out.path().to_str().unwrap(),
            "--action",
            action,
        ]);
        assert!(output.status.success(), "{}", stderr(&output));
        let steps: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.path().join("steps.json")).unwrap())
                .unwrap();
        steps[0]["grasp_success"].as_bool().unwrap()
    };
    assert!(
        run("112,119,0"),
        "pushing into the anchored box grasps the parcel"
    );
    assert!(!run("119,112,90"), "pushing into the decoy does not");
}

/// A `fa-ddqn replay serve` process on an ephemeral port, stopped with SIGTERM.
struct ReplayProcess {
    child: std::process::Child,
    addr: String,
}

impl ReplayProcess {
    fn start(args: &[&str]) -> Self {
        use std::io::BufRead;
        let mut child = common::command()
            .args(["replay", "serve", "--listen", "127.0.0.1:0"])
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // The "listening" line comes last, after any other listener's line.
        let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        while !line.starts_with("replay server listening on ") {
            line.clear();
            assert!(
                stdout.read_line(&mut line).unwrap() > 0,
                "the server exited"
            );
        }
        let addr = line
            .trim()
            .strip_prefix("replay server listening on ")
            .unwrap_or_else(|| panic!("{line:?}"));
        Self {
            addr: addr.to_owned(),
            child,
        }
    }

    /// Sends SIGTERM and returns whether the server exited successfully.
    fn terminate(mut self) -> bool {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        self.child.wait().unwrap().success()
    }
}

/// `fa-ddqn replay serve` on an ephemeral port with `args`, which it must refuse: its stderr.
fn replay_serve_refusal(args: &[&str]) -> String {
    let output = common::command()
        .args(["replay", "serve", "--listen", "127.0.0.1:0"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        !output.status.success(),
        "replay serve {args:?} was not refused"
    );
    stderr(&output)
}

#[test]
fn replay_serve_and_inspect_round_trip_with_checkpoint_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoints = dir.path().join("checkpoints");
    let server = ReplayProcess::start(&["--checkpoint-dir", checkpoints.to_str().unwrap()]);
    let output = fa_ddqn(&["replay", "inspect", &server.addr, "info"]);
    assert!(output.status.success(), "{}", stderr(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("table transitions") && stdout.contains("rate limiter"),
        "{stdout}"
    );
    let output = fa_ddqn(&["replay", "inspect", &server.addr, "item", "999"]);
    assert!(!output.status.success());
    assert!(
        stderr(&output).contains("no item with key 999"),
        "{}",
        stderr(&output)
    );
    let output = fa_ddqn(&[
        "replay",
        "inspect",
        &server.addr,
        "--table",
        "nope",
        "top",
        "3",
    ]);
    assert!(
        stderr(&output).contains("InvalidArgument"),
        "{}",
        stderr(&output)
    );
    assert!(server.terminate(), "SIGTERM exits 0");
    assert!(
        checkpoints.join("replay-config.toml").exists(),
        "the resolved config is written"
    );
    let written: Vec<_> = std::fs::read_dir(&checkpoints)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(
        written
            .iter()
            .any(|n| n.to_string_lossy().starts_with("ckpt-")),
        "{written:?}"
    );

    // Restart from the checkpoint directory.
    let server = ReplayProcess::start(&["--restore", checkpoints.to_str().unwrap()]);
    let output = fa_ddqn(&["replay", "inspect", &server.addr]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(server.terminate());
}

#[test]
fn replay_serve_answers_on_its_unix_socket_and_removes_it_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("replay.sock");
    let unix = format!("unix:{}", socket.display());
    let server = ReplayProcess::start(&["--unix-socket", socket.to_str().unwrap()]);
    let output = fa_ddqn(&["replay", "inspect", &unix, "info"]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(
        String::from_utf8_lossy(&output.stdout).contains("table transitions"),
        "{}",
        String::from_utf8_lossy(&output.stdout)
    );
    let output = fa_ddqn(&["health", &unix]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(
        String::from_utf8_lossy(&output.stdout).contains(&unix),
        "the answer names the socket: {}",
        String::from_utf8_lossy(&output.stdout)
    );
    // A second server on the same socket is refused while the first one answers.
    let err = replay_serve_refusal(&["--unix-socket", socket.to_str().unwrap()]);
    assert!(err.contains("another server is listening"), "{err}");
    assert!(server.terminate(), "SIGTERM exits 0");
    assert!(!socket.exists(), "the socket's file goes with the server");
    // With TLS configured, a client refuses to send to a socket in the clear.
    let tls = dir.path().join("tls");
    let output = fa_ddqn(&["tls", "generate", "--out", tls.to_str().unwrap()]);
    assert!(output.status.success(), "{}", stderr(&output));
    let output = fa_ddqn(&["health", &unix, "--tls-dir", tls.to_str().unwrap()]);
    assert!(!output.status.success());
    let err = stderr(&output);
    assert!(err.contains("plaintext") && err.contains(&unix), "{err}");
}

#[test]
fn replay_serve_refuses_a_corrupt_restore_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt-0000000001");
    std::fs::create_dir_all(&ckpt).unwrap();
    std::fs::write(ckpt.join("MANIFEST.json"), "{ not json").unwrap();
    let err = replay_serve_refusal(&["--restore", dir.path().to_str().unwrap()]);
    assert!(
        err.contains("MANIFEST.json") && err.contains("corrupt"),
        "{err}"
    );
}

#[test]
fn replay_bench_prints_every_path_side_by_side() {
    let output = fa_ddqn(&[
        "replay",
        "bench",
        "--transitions",
        "20",
        "--tree-ops",
        "1000",
        "--side",
        "32",
        "--priority-updates",
        "512",
    ]);
    assert!(output.status.success(), "{}", stderr(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    for row in [
        "sum tree",
        "gRPC insert (stream, in-process)",
        "gRPC sample (batches of 8, in-process)",
        "gRPC sample (stream, batches of 8, 2 ahead, in-process)",
        "gRPC priority updates (64 per call, in-process)",
        "gRPC priority updates (256 per call, in-process)",
        "gRPC priority updates (stream, 64 per message, in-process)",
        "gRPC priority updates (stream, 256 per message, in-process)",
        "gRPC insert (stream, separate process)",
        "gRPC sample (batches of 8, separate process)",
        "gRPC sample (stream, batches of 8, 2 ahead, separate process)",
        "gRPC sample (stream, batches of 8, 2 ahead, tonic's Streaming, separate process)",
        "gRPC priority updates (64 per call, separate process)",
        "gRPC priority updates (256 per call, separate process)",
        "gRPC priority updates (stream, 64 per message, separate process)",
        "gRPC priority updates (stream, 256 per message, separate process)",
        "gRPC sample (on demand, batches of 8, 1 credit ahead, separate process)",
        "gRPC sample (on demand, batches of 8, 2 credits ahead, separate process)",
        "learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process)",
        "learner sampling path (batches of 8, 2 batches ahead, into tensors, separate process)",
        "learner sampling path + float input (batches of 8, 1 batch ahead, separate process)",
        // The same server through its Unix socket.
        "gRPC insert (stream, separate process, Unix socket)",
        "gRPC sample (stream, batches of 8, 2 ahead, separate process, Unix socket)",
        "gRPC sample (on demand, batches of 8, 1 credit ahead, separate process, Unix socket)",
        "gRPC sample (on demand, batches of 8, 2 credits ahead, separate process, Unix socket)",
        "gRPC priority updates (stream, 64 per message, separate process, Unix socket)",
        "learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process, Unix socket)",
        "iceoryx2 insert",
        "memcpy",
    ] {
        assert!(stdout.contains(row), "{row} missing from\n{stdout}");
    }
}

#[test]
fn replay_bench_refuses_a_zero_latency_budget_naming_the_flag() {
    let output = fa_ddqn(&["replay", "bench", "--latency", "--latency-budget", "0"]);
    assert!(!output.status.success());
    let err = stderr(&output);
    assert!(
        err.contains("--latency-budget") && err.contains("'0'"),
        "{err}"
    );
}

#[test]
fn the_replay_shape_follows_the_simulator_and_cannot_be_set_apart() {
    let dir = tempfile::tempdir().unwrap();
    // The full rotation profile: the tables take its count, nothing else to set.
    let config = dir.path().join("run.toml");
    std::fs::write(&config, "[sim.rotations]\nprofile = \"full\"\n").unwrap();
    let output = fa_ddqn(&["config", "--config", config.to_str().unwrap()]);
    assert!(output.status.success(), "{}", stderr(&output));
    // A shape that agrees (the resolved config.toml of earlier versions wrote one) loads;
    // one that disagrees is refused, naming the key.
    let agreeing = dir.path().join("agreeing.toml");
    std::fs::write(
        &agreeing,
        "[[replay.tables]]\nname = \"transitions\"\nshape = { height = 224, width = 224, rotations = 19 }\n",
    )
    .unwrap();
    let output = fa_ddqn(&["config", "--config", agreeing.to_str().unwrap()]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(
        !String::from_utf8_lossy(&output.stdout).contains("shape"),
        "never written back"
    );
    let stale = dir.path().join("stale.toml");
    std::fs::write(
        &stale,
        "[[replay.tables]]\nname = \"transitions\"\nshape = { height = 224, width = 224, rotations = 16 }\n",
    )
    .unwrap();
    let output = fa_ddqn(&["config", "--config", stale.to_str().unwrap()]);
    assert!(!output.status.success());
    assert!(
        stderr(&output).contains("`replay.tables[0].shape`: is 224x224 with 16 rotations"),
        "{}",
        stderr(&output)
    );
    assert!(
        stderr(&output).contains("16 rotations"),
        "{}",
        stderr(&output)
    );
}

#[test]
fn a_scene_file_whose_objects_cannot_be_placed_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("crowded.toml");
    std::fs::write(
        &scene,
        "[[objects]]\nname = \"parcel\"\nrole = \"target\"\nshape = { kind = \"box\", size = [0.1, 0.1, 0.01] }\nplacement = { kind = \"fixed\", x = 0.0, y = 0.0 }\n\n[[objects]]\nname = \"wall\"\nrole = \"fixture\"\nanchored = true\nshape = { kind = \"box\", size = [0.3, 0.04, 0.06] }\nplacement = { kind = \"random\", x = [0.3, 0.4], y = [0.0, 0.1] }\n",
    )
    .unwrap();
    let output = fa_ddqn(&[
        "render",
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(!output.status.success());
    let err = stderr(&output);
    assert!(
        err.contains("crowded.toml")
            && err.contains("object `wall`")
            && err.contains("field `placement`"),
        "{err}"
    );
}

#[test]
fn replay_serve_exports_prometheus_metrics() {
    use std::io::{Read, Write};
    // Pick a free port for the metrics listener.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let metrics_addr = format!("127.0.0.1:{port}");
    let server = ReplayProcess::start(&["--metrics-listen", &metrics_addr]);
    let mut stream = std::net::TcpStream::connect(&metrics_addr).unwrap();
    stream
        .write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
        .unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    assert!(response.starts_with("HTTP/1.1 200 OK"), "{response}");
    for line in [
        "fa_ddqn_replay_items{table=\"transitions\"} 0",
        "fa_ddqn_replay_inserts_total{table=\"transitions\"} 0",
        "fa_ddqn_replay_rate_limiter_wait_seconds_total{table=\"transitions\",operation=\"sample\"} 0",
    ] {
        assert!(response.contains(line), "{line} missing from\n{response}");
    }
    assert!(server.terminate());
}
