//! `fa-ddqn bench`: the time of one training iteration's network work (action selection =
//! all rotations of one state; learning = one Double-DQN step on a batch) for several
//! trunks, measured side by side in one run on real rendered observations.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use fa_ddqn_actor::Perceived;
use fa_ddqn_actor::{Perceiver, Policy};
use fa_ddqn_experience::{GridAction, ItemInfo, Observation, SampledItem, Transition};
use fa_ddqn_learner::Learner;
use fa_ddqn_models::{QNetConfig, QNetwork, SiameseNet, TargetSimilarity, TrunkKind};
use fa_ddqn_perception::crop_side;
use fa_ddqn_sim::{Action, Env, SceneGenerator};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::Device;

use fa_ddqn_training::config::RunConfig;
use fa_ddqn_training::systems::System;

/// One measured configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationTiming {
    /// The trunk.
    pub trunk: TrunkKind,
    /// Input down-sampling factor.
    pub input_downsample: usize,
    /// Q-map cell size.
    pub qmap_downsample: usize,
    /// Median milliseconds of one greedy action choice (all rotations).
    pub select_ms: f64,
    /// Median milliseconds of one learning step.
    pub learn_ms: f64,
}

/// Median milliseconds of one whole perception step (segmentation, matching, Algorithm 1,
/// Siamese similarities of every object, S/F/𝒢 painting, encoding) after an action on a
/// phase-3 scene, on one libtorch thread.
pub fn perception_step_ms(config: &RunConfig, reps: usize) -> Result<f64> {
    let sim = &config.sim;
    let threads = tch::get_num_threads();
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let net = SiameseNet::new(
        &config.siamese.net,
        crop_side(&config.perception),
        Device::Cpu,
    )?;
    let reference = vec![0.5; 4 * crop_side(&config.perception).pow(2)];
    let mut perceiver = Perceiver::new(
        &config.perception,
        sim,
        TargetSimilarity::new(net, &reference)?,
    )?;
    let mut env = Env::generate(sim, SceneGenerator::Phase3, 0)?;
    perceiver.reset(&env.observe())?;
    let action = Action::from_pixel(&sim.workspace, 112, 112, 45.0)?;
    env.step(action)?;
    let obs = env.observe();
    let mut times = Vec::new();
    for rep in 0..=reps {
        let t = Instant::now();
        perceiver.after_action(&action, &obs)?;
        if rep > 0 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    tch::set_num_threads(threads);
    Ok(median(times))
}

fn stored(env: &Env) -> Result<Observation> {
    let obs = env.observe();
    let n = obs.resolution;
    let occupied: Vec<bool> = obs.height.iter().map(|&h| h > 0.004).collect();
    let s: Vec<f32> = occupied
        .iter()
        .map(|&o| if o { 0.5 } else { 0.0 })
        .collect();
    Ok(Observation::encode(
        n as u32,
        n as u32,
        &obs.rgb,
        &obs.height,
        &s,
        &s,
        &occupied,
    )?)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Times `models` with the learner settings of `config` on `device`, `reps` repetitions
/// each after one warm-up.
pub fn iteration_times(
    config: &RunConfig,
    models: &[QNetConfig],
    reps: usize,
    device: Device,
) -> Result<Vec<IterationTiming>> {
    let sim = &config.sim;
    let geometry = config.qnet_geometry();
    let env = Env::generate(sim, SceneGenerator::Phase3, 0)?;
    let state = stored(&env)?;
    let perceived = Perceived {
        stored: state.clone(),
        objects: Vec::new(),
        similarities: Vec::new(),
        likelihoods: Vec::new(),
    };
    let item = |key| SampledItem {
        info: ItemInfo {
            key,
            priority: 1.0,
            times_sampled: 0,
            inserted_at_ms: 0,
            bytes: 0,
        },
        transition: Arc::new(Transition {
            state: state.clone(),
            action: GridAction {
                row: 100,
                col: 100,
                rotation: 3,
            },
            reward: 0.25,
            next_state: state.clone(),
            terminal: false,
            actor: "bench".into(),
            episode: 1,
            step: 1,
        }),
        probability: 1.0,
        weight: 1.0,
    };
    let batch: Vec<SampledItem> = (0..config.learner.batch_size as u64).map(item).collect();
    let system = System::FaDdqn;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut out = Vec::new();
    for model in models {
        tch::manual_seed(0);
        let mut learner = Learner::new(
            &config.learner,
            model,
            &geometry,
            system.channels(),
            system.action_mask(),
            config.descent_footprint(),
            device,
        )?;
        let policy = Policy::q_network(
            QNetwork::new(model, &geometry, device)?,
            system.channels(),
            system.action_mask(),
            config.descent_footprint(),
        );
        let mut select = Vec::new();
        let mut learn = Vec::new();
        for rep in 0..=reps {
            let t = Instant::now();
            policy.choose(&perceived, 0.0, &mut rng)?;
            let s = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            learner.learn(&batch)?;
            let l = t.elapsed().as_secs_f64() * 1e3;
            if rep > 0 {
                select.push(s);
                learn.push(l);
            }
        }
        out.push(IterationTiming {
            trunk: model.trunk,
            input_downsample: model.input_downsample,
            qmap_downsample: model.qmap_downsample,
            select_ms: median(select),
            learn_ms: median(learn),
        });
    }
    Ok(out)
}

/// Latencies of the policy service's `Step`, milliseconds, one entry per step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PolicyServiceSteps {
    /// `Step` called on the service object in this process: no transport, no encoding
    /// (perception, the network's decision and the reply).
    pub in_process_ms: Vec<f64>,
    /// `Step` over gRPC on loopback with the orthographic heightmap.
    pub heightmap_ms: Vec<f64>,
    /// `Step` over gRPC on loopback with the perspective camera's RGB-D frame (the
    /// service reprojects it).
    pub frame_ms: Vec<f64>,
    /// Encoded size of one heightmap request, bytes.
    pub heightmap_bytes: usize,
    /// Encoded size of one frame request, bytes.
    pub frame_bytes: usize,
}

/// How a [`policy_service_steps`] episode reaches the service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StepPath {
    InProcess,
    Heightmap,
    Frame,
}

/// Drives `episodes` episodes of Table I's known set (`eval.seed`'s scenes, after one
/// untimed warm-up episode) through the policy service three ways — the service object
/// called in this process, and a server on 127.0.0.1 (its own runtime threads, as
/// `fa-ddqn serve-policy` runs) with heightmaps and with camera frames — timing every
/// `Step` from request to reply. Rendering and encoding
/// the observation are the client's and not timed.
pub fn policy_service_steps(
    config: &RunConfig,
    system: System,
    checkpoint: &std::path::Path,
    episodes: usize,
) -> Result<PolicyServiceSteps> {
    use crate::policy_service::{PolicyEngine, PolicyService, ServeSettings, serve, wire};
    use anyhow::Context;
    use fa_ddqn_proto::policy::v1 as pb;
    use fa_ddqn_proto::policy::v1::policy_client::PolicyClient;
    use fa_ddqn_proto::policy::v1::policy_server::Policy as _;
    use prost::Message;

    let service = || -> Result<PolicyService> {
        let engine = PolicyEngine::load(config.clone(), system, checkpoint)?;
        Ok(PolicyService::new(
            engine,
            ServeSettings::default(),
            fa_ddqn_replay::Tokens::new(None, None)?,
        ))
    };
    let direct = service()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve(service()?, listener, None, async {
            let _ = stopped.await;
        }));
        let channel = fa_ddqn_replay::endpoint(&format!("http://{addr}"), None)?
            .connect()
            .await
            .context("connecting to the benchmark's policy service")?;
        let mut client = PolicyClient::new(channel).max_encoding_message_size(64 << 20);
        let mut out = PolicyServiceSteps::default();
        for path in [StepPath::InProcess, StepPath::Heightmap, StepPath::Frame] {
            // Episode 0 warms up (first allocations, connections) and is not timed.
            for episode in 0..=episodes {
                let timed = episode > 0;
                let seed = fa_ddqn_actor::eval::episode_seed(config.eval.seed, 0, episode);
                let mut env = Env::generate(&config.sim, SceneGenerator::Known, seed)?;
                let start = pb::StartSessionRequest { target: None };
                let session = match path {
                    StepPath::InProcess => direct.start_session(tonic::Request::new(start)).await,
                    _ => client.start_session(start).await,
                }?
                .into_inner()
                .session_id;
                let mut previous = pb::PreviousAction::Unspecified;
                loop {
                    let obs = match path {
                        StepPath::Frame => wire::frame(&env.observe_camera()),
                        _ => wire::heightmap(&env.observe()),
                    };
                    let request = wire::step_request(&session, obs, previous);
                    let bytes = request.encoded_len();
                    let began = Instant::now();
                    let reply = match path {
                        StepPath::InProcess => direct.step(tonic::Request::new(request)).await,
                        _ => client.step(request).await,
                    }?
                    .into_inner();
                    let ms = began.elapsed().as_secs_f64() * 1e3;
                    match path {
                        _ if !timed => {}
                        StepPath::InProcess => out.in_process_ms.push(ms),
                        StepPath::Heightmap => {
                            out.heightmap_ms.push(ms);
                            out.heightmap_bytes = bytes;
                        }
                        StepPath::Frame => {
                            out.frame_ms.push(ms);
                            out.frame_bytes = bytes;
                        }
                    }
                    let action = reply
                        .action
                        .as_ref()
                        .and_then(wire::action)
                        .context("a Step reply without a push")?;
                    let outcome = env.step(action)?;
                    if outcome.end.is_some() {
                        break;
                    }
                    previous = if outcome.refused.is_some() {
                        pb::PreviousAction::NotExecuted
                    } else {
                        pb::PreviousAction::Executed
                    };
                }
                let end = pb::EndSessionRequest {
                    session_id: session,
                };
                match path {
                    StepPath::InProcess => {
                        direct.end_session(tonic::Request::new(end)).await?;
                    }
                    _ => {
                        client.end_session(end).await?;
                    }
                }
            }
        }
        let _ = stop.send(());
        server.await??;
        Ok(out)
    })
}
