//! `fa-ddqn serve-policy` in its own process on 127.0.0.1, driven by a client in this one
//! that renders the simulator, asks the service and applies the returned pushes: the closed
//! loop gets exactly `eval`'s episodes on the same scenes (successes and steps per trial);
//! camera frames are reprojected; bad requests are refused naming the field and change
//! nothing; sessions are bounded; a reference view swaps the target.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};

use common::{command, fa_ddqn, stderr};
use fa_ddqn::evaluation::{EvalSet, TargetReference, evaluate};
use fa_ddqn::policy_service::wire::{self, frame, heightmap, step_request};
use fa_ddqn_actor::SceneSource;
use fa_ddqn_actor::eval::episode_seed;
use fa_ddqn_proto::policy::v1 as pb;
use fa_ddqn_proto::policy::v1::policy_client::PolicyClient;
use fa_ddqn_sim::{Env, SceneGenerator};
use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::systems::System;
use tonic::Code;
use tonic::transport::Channel;

const CI: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci.toml");

/// A ci run (12 iterations) in `dir`; its policy directory.
fn trained(dir: &Path) -> PathBuf {
    let run = dir.join("run");
    let out = fa_ddqn(&["train", "--config", CI, "--run-dir", run.to_str().unwrap()]);
    assert!(out.status.success(), "train: {}", stderr(&out));
    run.join("policy")
}

/// `fa-ddqn serve-policy` on a free port; killed when dropped.
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(policy: &Path, extra: &[&str]) -> Self {
        let mut child = command()
            .args(["serve-policy", "--checkpoint", policy.to_str().unwrap()])
            .args(["--listen", "127.0.0.1:0"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .trim()
            .strip_prefix("policy service listening on ")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        Self { child, addr }
    }

    async fn client(&self) -> PolicyClient<Channel> {
        PolicyClient::connect(format!("http://{}", self.addr))
            .await
            .unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One episode through the service: (grasped, steps).
async fn episode(client: &mut PolicyClient<Channel>, mut env: Env) -> (bool, usize) {
    let session = client
        .start_session(pb::StartSessionRequest { target: None })
        .await
        .unwrap()
        .into_inner()
        .session_id;
    let mut previous = pb::PreviousAction::Unspecified;
    let mut steps = 0;
    loop {
        let reply = client
            .step(step_request(&session, heightmap(&env.observe()), previous))
            .await
            .unwrap()
            .into_inner();
        let outcome = env
            .step(wire::action(&reply.action.unwrap()).unwrap())
            .unwrap();
        steps += 1;
        if outcome.end.is_some() {
            client
                .end_session(pb::EndSessionRequest {
                    session_id: session,
                })
                .await
                .unwrap();
            return (outcome.grasp_success, steps);
        }
        previous = if outcome.refused.is_some() {
            pb::PreviousAction::NotExecuted
        } else {
            pb::PreviousAction::Executed
        };
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_driving_the_simulator_through_the_service_gets_evals_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let policy = trained(dir.path());
    let config = RunConfig::load(Some(&dir.path().join("run/config.toml"))).unwrap();
    let sets = [
        EvalSet {
            name: "known".into(),
            scenes: SceneSource::Generator(SceneGenerator::Known),
            trials: 2,
            episodes: 4,
            target: TargetReference::Trained,
        },
        EvalSet {
            name: "novel".into(),
            scenes: SceneSource::Generator(SceneGenerator::NovelFixture),
            trials: 1,
            episodes: 3,
            target: TargetReference::Trained,
        },
    ];
    let expected = evaluate(&config, System::FaDdqn, Some(&policy), None, &sets).unwrap();
    let steps: Vec<f64> = expected
        .sets
        .iter()
        .flat_map(|(_, trials)| trials.iter().map(|t| t.mean_steps))
        .collect();
    eprintln!("eval: {:?}", expected.sets);
    assert!(
        steps.iter().any(|&s| s > 1.5),
        "episodes of several steps exercise the session's memory: {steps:?}"
    );

    let server = Server::start(&policy, &[]);
    let mut client = server.client().await;
    for ((set, (_, trials)), generator) in sets
        .iter()
        .zip(&expected.sets)
        .zip([SceneGenerator::Known, SceneGenerator::NovelFixture])
    {
        for trial in trials {
            let (mut successes, mut steps) = (0, 0);
            for e in 0..set.episodes {
                let seed = episode_seed(config.eval.seed, trial.trial, e);
                let env = Env::generate(&config.sim, generator, seed).unwrap();
                let (grasped, n) = episode(&mut client, env).await;
                successes += usize::from(grasped);
                steps += n;
            }
            assert_eq!(
                (successes, steps as f64 / set.episodes as f64),
                (trial.successes, trial.mean_steps),
                "{} trial {}: the service's episodes differ from eval's",
                set.name,
                trial.trial
            );
        }
    }
    let info = client.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!(info.open_sessions, 0, "every episode ended its session");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_frames_bad_requests_bounds_and_a_swapped_target() {
    let dir = tempfile::tempdir().unwrap();
    let policy = trained(dir.path());
    let config = RunConfig::load(Some(&dir.path().join("run/config.toml"))).unwrap();
    let server = Server::start(&policy, &["--max-sessions", "2", "--max-alternatives", "4"]);
    let health = fa_ddqn(&[
        "health",
        &server.addr,
        "--service",
        "fa_ddqn.policy.v1.Policy",
    ]);
    assert!(health.status.success(), "health: {}", stderr(&health));
    let mut client = server.client().await;

    let info = client.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!(info.side as usize, config.sim.workspace.resolution_px);
    assert_eq!(
        info.rotations_rad.len(),
        config.sim.rotations.angles_deg().len()
    );
    assert_eq!(info.system, "fa-ddqn");

    let mut env = Env::generate(&config.sim, SceneGenerator::Phase3, 5).unwrap();
    let open = |target| pb::StartSessionRequest { target };
    let a = client
        .start_session(open(None))
        .await
        .unwrap()
        .into_inner()
        .session_id;
    let b = client
        .start_session(open(None))
        .await
        .unwrap()
        .into_inner()
        .session_id;
    let full = client.start_session(open(None)).await.unwrap_err();
    assert_eq!(full.code(), Code::ResourceExhausted, "{full:?}");

    // A camera frame: reprojected, perceived, answered with a push in the workspace.
    let mut request = step_request(
        &a,
        frame(&env.observe_camera()),
        pb::PreviousAction::Unspecified,
    );
    request.alternatives = 3;
    request.include_maps = true;
    let reply = client.step(request).await.unwrap().into_inner();
    assert_eq!(reply.step, 1);
    let push = reply.action.unwrap();
    let (start, end) = (push.start.unwrap(), push.end.unwrap());
    let half = f64::from(config.sim.workspace.half_size());
    assert!(end.x.abs() <= half && end.y.abs() <= half, "{end:?}");
    let travel = ((end.x - start.x).powi(2) + (end.y - start.y).powi(2)).sqrt();
    assert!((travel - f64::from(config.sim.grasp.push_distance_m)).abs() < 1e-5);
    assert!(push.q.is_finite());
    assert_eq!(reply.alternatives.len(), 3);
    assert!(
        reply.alternatives.iter().all(|alt| alt.q <= push.q),
        "best first"
    );
    assert!(
        !reply.objects.is_empty() && reply.target >= 0,
        "{:?}",
        reply.objects
    );
    assert_eq!(reply.maps.len(), info.rotations_rad.len() + 2);
    assert!(reply.maps.iter().all(|m| m.png.starts_with(b"\x89PNG")));
    let outcome = env.step(wire::action(&push).unwrap()).unwrap();
    let previous = if outcome.refused.is_some() {
        pb::PreviousAction::NotExecuted
    } else {
        pb::PreviousAction::Executed
    };

    // Refused, naming the field, and the session unchanged.
    let mut wrong = env.observe();
    wrong.resolution -= 1;
    let status = client
        .step(step_request(&a, heightmap(&wrong), previous))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().contains("observation.heightmap.side"),
        "{status:?}"
    );
    let status = client
        .step(step_request(
            &a,
            heightmap(&env.observe()),
            pb::PreviousAction::Unspecified,
        ))
        .await
        .unwrap_err();
    assert!(status.message().contains("`previous`"), "{status:?}");
    let mut too_many = step_request(&a, heightmap(&env.observe()), previous);
    too_many.alternatives = 5;
    let status = client.step(too_many).await.unwrap_err();
    assert!(status.message().contains("`alternatives`"), "{status:?}");
    let reply = client
        .step(step_request(&a, heightmap(&env.observe()), previous))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.step, 2, "the refused requests did not count");
    let status = client
        .step(step_request("nope", heightmap(&env.observe()), previous))
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::NotFound);

    // Ending one session makes room; a reference view swaps the target.
    let ended = client
        .end_session(pb::EndSessionRequest { session_id: a })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ended.steps, 2);
    let fresh = Env::generate(&config.sim, SceneGenerator::Phase3, 5).unwrap();
    let view = fresh.observe();
    let first =
        |session: &str| step_request(session, heightmap(&view), pb::PreviousAction::Unspecified);
    let plain = client.step(first(&b)).await.unwrap().into_inner();
    // The reference: the object under the centre of the least target-like object.
    let (least, _) = plain
        .objects
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.similarity.total_cmp(&y.1.similarity))
        .unwrap();
    let centre = plain.objects[least].centre.unwrap();
    let (row, col) = config
        .sim
        .workspace
        .world_to_pixel(centre.x as f32, centre.y as f32)
        .unwrap();
    let bare = client
        .start_session(open(Some(pb::TargetReference {
            view: Some(heightmap(&view)),
            row: 0,
            col: 0,
        })))
        .await
        .unwrap_err();
    assert!(
        bare.message().contains("no object lies under pixel (0, 0)"),
        "{bare:?}"
    );
    let swapped = client
        .start_session(open(Some(pb::TargetReference {
            view: Some(heightmap(&view)),
            row: row as u32,
            col: col as u32,
        })))
        .await
        .unwrap()
        .into_inner()
        .session_id;
    let reply = client.step(first(&swapped)).await.unwrap().into_inner();
    // Its crop is the reference itself (an identical-looking twin may tie with it).
    let s = |objects: &[pb::ObjectBelief], i: usize| objects[i].similarity;
    let best = reply
        .objects
        .iter()
        .map(|o| o.similarity)
        .fold(0.0, f32::max);
    assert!(
        s(&reply.objects, least) >= best - 1e-5
            && s(&reply.objects, least) > s(&plain.objects, least),
        "the referenced object is now the most similar: {:?} (before: {:?})",
        reply.objects,
        plain.objects
    );
}

/// `fa-ddqn bench --policy-service`'s measurement: every path steps whole episodes, a camera
/// frame is the larger request, and the command prints one row per path.
#[test]
fn the_policy_service_bench_times_every_path() {
    let dir = tempfile::tempdir().unwrap();
    let policy = trained(dir.path());
    let config = RunConfig::load(Some(&dir.path().join("run/config.toml"))).unwrap();
    let steps = fa_ddqn::bench::policy_service_steps(&config, System::FaDdqn, &policy, 2).unwrap();
    for (path, ms) in [
        ("in process", &steps.in_process_ms),
        ("heightmap", &steps.heightmap_ms),
        ("frame", &steps.frame_ms),
    ] {
        assert!(ms.len() >= 2, "{path}: {ms:?}");
        assert!(
            ms.iter().all(|&t| t > 0.0 && t.is_finite()),
            "{path}: {ms:?}"
        );
    }
    assert!(
        steps.frame_bytes > steps.heightmap_bytes && steps.heightmap_bytes > 0,
        "{steps:?}"
    );
    let out = fa_ddqn(&[
        "bench",
        "--config",
        CI,
        "--policy-service",
        policy.to_str().unwrap(),
        "--policy-episodes",
        "1",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    for row in ["| in process", "| gRPC, heightmap", "| gRPC, camera frame"] {
        assert!(text.contains(row), "{text}");
    }
}
