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
