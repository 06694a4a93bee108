//! The supervised ceiling check (`fa-ddqn ceiling`): can the Q-network *represent* a good
//! policy at all, apart from whether reinforcement learning finds it?
//!
//! 1. **Labels from the simulator.** For scenes of each curriculum phase, the first
//!    observation is perceived as in training (segmentation, S, F = 0.5) and valid actions
//!    (occupied pixels, refusals masked) are drawn uniformly. Each is simulated from the
//!    scene's own seed (a scene and its settling are a function of the seed, so the state is
//!    rebuilt exactly): label 1 when it grasps the target. An action that pushed the target
//!    without grasping it gets a two-step label: γ when one of `followups` random pushes from
//!    the target's pixels (ground truth, labelling only) then grasps it, else 0.
//! 2. **Supervised training.** The Q-network of each trunk regresses the labels at the
//!    executed cell with the loss of eq. 4 (background cells towards 0), batches balanced
//!    between positive and zero labels, Adam.
//! 3. **Held-out greedy success.** On scenes of other seeds: the greedy action's one-step
//!    success, and whole greedy episodes of K steps (as Table I runs them).
//!
//! The report also gives the fraction of valid actions that succeed in one step and in two,
//! per phase: how rare a success is for uniform exploration.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, ensure};
use fa_ddqn_actor::{Perceiver, Policy, Rollout, SceneSource};
use fa_ddqn_experience::{GridAction, Observation};
use fa_ddqn_learner::masked_loss;
use fa_ddqn_learner::{Optimiser, OptimiserConfig};
use fa_ddqn_models::TrunkKind;
use fa_ddqn_models::{
    ActionMask, InputChannels, action_mask, mask_to_grid, state_tensor, valid_actions,
};
use fa_ddqn_models::{QNetConfig, QNetwork, TargetSimilarity};
use fa_ddqn_sim::{Action, Env, SceneGenerator};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Device, Kind, Tensor};

use fa_ddqn_training::config::RunConfig;

/// What `fa-ddqn ceiling` does.
#[derive(Debug, Clone)]
pub struct CeilingSettings {
    /// Labelled scenes per phase.
    pub states_per_phase: usize,
    /// Held-out scenes per phase.
    pub heldout_per_phase: usize,
    /// Valid actions simulated per labelled scene.
    pub actions_per_state: usize,
    /// Follow-up pushes tried for the two-step label.
    pub followups: usize,
    /// Passes over the labels.
    pub epochs: usize,
    /// Labels per gradient step.
    pub batch: usize,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// Seed of scenes, sampling and initial weights.
    pub seed: u64,
    /// The trunks to train.
    pub trunks: Vec<TrunkKind>,
}

/// Label statistics of one phase.
#[derive(Debug, Clone, Serialize)]
pub struct PhaseLabels {
    /// The phase's generator.
    pub phase: String,
    /// Scenes labelled.
    pub states: usize,
    /// Actions simulated.
    pub actions: usize,
    /// Fraction of the sampled valid actions that grasp in one step.
    pub one_step_fraction: f64,
    /// Fraction whose two-step label is positive (a grasp in one step or two).
    pub two_step_fraction: f64,
    /// Fraction of scenes where some sampled action grasps in one step.
    pub states_with_a_grasp: f64,
    /// Fraction of the sampled actions (valid under the policy's refusal mask) that the
    /// simulator refused all the same.
    pub refused_fraction: f64,
    /// Of those, the fraction whose push starts outside the heightmap.
    pub refused_outside_fraction: f64,
}

/// Held-out results of one trunk on one phase.
#[derive(Debug, Clone, Serialize)]
pub struct PhaseHeldout {
    /// The phase's generator.
    pub phase: String,
    /// The greedy first action grasps (% of held-out scenes).
    pub one_step_percent: f64,
    /// A greedy episode of K steps grasps (% of held-out scenes).
    pub episode_percent: f64,
}

/// One trunk's result.
#[derive(Debug, Clone, Serialize)]
pub struct TrunkResult {
    /// The trunk.
    pub trunk: String,
    /// Final training loss (mean of the last epoch).
    pub final_loss: f64,
    /// Per phase.
    pub phases: Vec<PhaseHeldout>,
    /// Seconds spent training.
    pub train_seconds: f64,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct CeilingReport {
    /// Label statistics per phase.
    pub labels: Vec<PhaseLabels>,
    /// Per trunk.
    pub trunks: Vec<TrunkResult>,
}

struct Sample {
    state: usize,
    action: GridAction,
    label: f32,
}

const PHASES: [SceneGenerator; 3] = [
    SceneGenerator::Phase1,
    SceneGenerator::Phase2,
    SceneGenerator::Phase3,
];

/// Seeds of held-out scenes start here (labelled scenes use `seed + i`).
const HELDOUT_OFFSET: u64 = 1_000_000;

/// Runs the check and writes `ceiling.md` and `ceiling.json` into `out`.
pub fn run_ceiling(
    config: &RunConfig,
    settings: &CeilingSettings,
    similarity: TargetSimilarity,
    out: &Path,
) -> Result<CeilingReport> {
    ensure!(settings.batch >= 2, "--batch must be at least 2");
    ensure!(
        settings.epochs >= 1 || settings.trunks.is_empty(),
        "--epochs 0 labels only: give no trunk"
    );
    ensure!(
        settings.states_per_phase >= 1,
        "--states must be at least 1"
    );
    ensure!(
        settings.actions_per_state >= 1,
        "--actions must be at least 1"
    );
    std::fs::create_dir_all(out).with_context(|| format!("cannot create `{}`", out.display()))?;
    tch::manual_seed(settings.seed as i64);
    let perceiver = Perceiver::new(&config.perception, &config.sim, similarity)?;
    let mut rollout = Rollout::new(
        &config.sim,
        perceiver,
        &config.reward,
        settings.seed,
        "ceiling",
    )
    .discount(config.learner.gamma);
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    let mut states: Vec<Observation> = Vec::new();
    let mut samples: Vec<Sample> = Vec::new();
    let mut labels = Vec::new();
    for phase in PHASES {
        let (stats, phase_states, phase_samples) =
            label_phase(config, settings, &mut rollout, phase, &mut rng)?;
        let base = states.len();
        states.extend(phase_states);
        samples.extend(phase_samples.into_iter().map(|s| Sample {
            state: s.state + base,
            ..s
        }));
        tracing::info!(phase = %phase, one_step = stats.one_step_fraction, two_step = stats.two_step_fraction, "labelled");
        labels.push(stats);
    }
    let mut trunks = Vec::new();
    for &trunk in &settings.trunks {
        let began = std::time::Instant::now();
        let (net, final_loss) = fit(config, settings, trunk, &states, &samples, &mut rng)?;
        let train_seconds = began.elapsed().as_secs_f64();
        let policy = Policy::q_network(
            net,
            InputChannels::Full,
            ActionMask::Occupancy,
            config.descent_footprint(),
        );
        let mut phases = Vec::new();
        for phase in PHASES {
            phases.push(heldout(config, settings, &mut rollout, &policy, phase)?);
        }
        tracing::info!(trunk = trunk.name(), final_loss, "trunk done");
        trunks.push(TrunkResult {
            trunk: trunk.name().to_string(),
            final_loss,
            phases,
            train_seconds,
        });
    }
    let report = CeilingReport { labels, trunks };
    std::fs::write(out.join("ceiling.md"), report.markdown())?;
    std::fs::write(
        out.join("ceiling.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    Ok(report)
}

fn label_phase(
    config: &RunConfig,
    settings: &CeilingSettings,
    rollout: &mut Rollout,
    phase: SceneGenerator,
    rng: &mut ChaCha8Rng,
) -> Result<(PhaseLabels, Vec<Observation>, Vec<Sample>)> {
    let sim = &config.sim;
    let angles = sim.rotations.angles_deg();
    let footprint = config.descent_footprint();
    let side = sim.workspace.resolution_px;
    let pixels = side * side;
    let gamma = config.learner.gamma as f32;
    let (mut one, mut two, mut with_grasp, mut actions) = (0usize, 0usize, 0usize, 0usize);
    let (mut refused, mut refused_outside) = (0usize, 0usize);
    let push_px = sim.grasp.push_distance_m / sim.workspace.pixel_size();
    let mut states = Vec::new();
    let mut samples = Vec::new();
    for i in 0..settings.states_per_phase {
        let seed = settings.seed + i as u64;
        let perceived = rollout
            .start_episode(&SceneSource::Generator(phase), seed)?
            .clone();
        rollout.abandon_episode();
        let valid = valid_actions(
            &perceived.stored,
            ActionMask::Occupancy,
            &angles,
            footprint.as_ref(),
        );
        let choices: Vec<usize> = (0..valid.len()).filter(|&k| valid[k]).collect();
        if choices.is_empty() {
            continue;
        }
        let state = states.len();
        states.push(perceived.stored.clone());
        let mut any = false;
        for _ in 0..settings.actions_per_state {
            let k = choices[rng.random_range(0..choices.len())];
            let (rotation, pixel) = (k / pixels, k % pixels);
            let action = GridAction {
                row: (pixel / side) as u32,
                col: (pixel % side) as u32,
                rotation: rotation as u32,
            };
            let first =
                Action::from_pixel(&sim.workspace, pixel / side, pixel % side, angles[rotation])
                    .map_err(fa_ddqn_sim::SimError::from)?;
            let mut env = Env::generate(sim, phase, seed)?;
            let target = env.target();
            let outcome = env.step(first)?;
            actions += 1;
            if outcome.refused.is_some() {
                refused += 1;
                let (s, c) = angles[rotation].to_radians().sin_cos();
                let (sr, sc) = (
                    (pixel / side) as f32 + push_px * c,
                    (pixel % side) as f32 + push_px * s,
                );
                let inside = (0.0..side as f32).contains(&sr) && (0.0..side as f32).contains(&sc);
                refused_outside += usize::from(!inside);
                tracing::debug!(seed, row = pixel / side, col = pixel % side, phi = angles[rotation], start_row = sr, start_col = sc, blocking = ?outcome.refused, "refused although valid");
            }
            let label = if outcome.grasp_success {
                one += 1;
                any = true;
                1.0
            } else if outcome.end.is_none() && outcome.acted_on == Some(target) {
                let followed = two_step(sim, phase, seed, first, &env, settings.followups, rng)?;
                if followed { gamma } else { 0.0 }
            } else {
                0.0
            };
            if label > 0.0 {
                two += 1;
            }
            samples.push(Sample {
                state,
                action,
                label,
            });
        }
        with_grasp += usize::from(any);
    }
    let n = actions.max(1) as f64;
    Ok((
        PhaseLabels {
            phase: phase.name().to_string(),
            states: states.len(),
            actions,
            one_step_fraction: one as f64 / n,
            two_step_fraction: two as f64 / n,
            states_with_a_grasp: with_grasp as f64 / states.len().max(1) as f64,
            refused_fraction: refused as f64 / n,
            refused_outside_fraction: refused_outside as f64 / refused.max(1) as f64,
        },
        states,
        samples,
    ))
}

/// Whether one of `followups` random pushes from the target's pixels grasps it after `first`
/// (`after` is the scene after `first`, for the target's pixels).
fn two_step(
    sim: &fa_ddqn_sim::SimConfig,
    phase: SceneGenerator,
    seed: u64,
    first: Action,
    after: &Env,
    followups: usize,
    rng: &mut ChaCha8Rng,
) -> Result<bool> {
    let obs = after.observe();
    let id = after.target().index() as u16 + 1;
    let target: Vec<usize> = (0..obs.instance.len())
        .filter(|&p| obs.instance[p] == id)
        .collect();
    if target.is_empty() {
        return Ok(false);
    }
    let angles = sim.rotations.angles_deg();
    let side = sim.workspace.resolution_px;
    for _ in 0..followups {
        let p = target[rng.random_range(0..target.len())];
        let phi = angles[rng.random_range(0..angles.len())];
        let second = Action::from_pixel(&sim.workspace, p / side, p % side, phi)
            .map_err(fa_ddqn_sim::SimError::from)?;
        let mut env = Env::generate(sim, phase, seed)?;
        env.step(first)?;
        if env.step(second)?.grasp_success {
            return Ok(true);
        }
    }
    Ok(false)
}

fn fit(
    config: &RunConfig,
    settings: &CeilingSettings,
    trunk: TrunkKind,
    states: &[Observation],
    samples: &[Sample],
    rng: &mut ChaCha8Rng,
) -> Result<(QNetwork, f64)> {
    let device = Device::Cpu;
    let model = QNetConfig {
        trunk,
        ..config.model.clone()
    };
    let net = QNetwork::new(&model, &config.qnet_geometry(), device)?;
    let mut optimiser = Optimiser::new(
        &OptimiserConfig::Adam {
            learning_rate: settings.learning_rate,
            weight_decay: 0.0,
        },
        net.var_store(),
    )?;
    let side = config.sim.workspace.resolution_px;
    let cell = model.qmap_downsample;
    let grid = side / cell;
    let inputs: Vec<Tensor> = states
        .iter()
        .map(|s| state_tensor(s, InputChannels::Full, device))
        .collect();
    let occupied: Vec<Vec<bool>> = states
        .iter()
        .map(|s| mask_to_grid(&action_mask(s, ActionMask::Occupancy), side, cell))
        .collect();
    let positives: Vec<usize> = (0..samples.len())
        .filter(|&i| samples[i].label > 0.0)
        .collect();
    let zeros: Vec<usize> = (0..samples.len())
        .filter(|&i| samples[i].label <= 0.0)
        .collect();
    let steps_per_epoch = samples.len().div_ceil(settings.batch);
    let mut final_loss = 0.0;
    for epoch in 0..settings.epochs {
        let mut order: Vec<usize> = zeros.clone();
        order.shuffle(rng);
        let mut total = 0.0;
        for step in 0..steps_per_epoch {
            // Half of each batch from the positive labels (when there are any).
            let mut batch: Vec<usize> = Vec::with_capacity(settings.batch);
            let half = if positives.is_empty() {
                0
            } else {
                settings.batch / 2
            };
            for _ in 0..half {
                batch.push(positives[rng.random_range(0..positives.len())]);
            }
            while batch.len() < settings.batch {
                if order.is_empty() {
                    break;
                }
                let k = (step * settings.batch + batch.len()) % order.len();
                batch.push(order[k]);
            }
            let b = batch.len() as i64;
            let xs = Tensor::stack(
                &batch
                    .iter()
                    .map(|&i| inputs[samples[i].state].shallow_clone())
                    .collect::<Vec<_>>(),
                0,
            );
            let rots: Vec<usize> = batch
                .iter()
                .map(|&i| samples[i].action.rotation as usize)
                .collect();
            let cells: Vec<usize> = batch
                .iter()
                .map(|&i| {
                    let a = samples[i].action;
                    (a.row as usize / cell) * grid + a.col as usize / cell
                })
                .collect();
            let targets =
                Tensor::from_slice(&batch.iter().map(|&i| samples[i].label).collect::<Vec<_>>());
            let occ: Vec<u8> = batch
                .iter()
                .flat_map(|&i| occupied[samples[i].state].iter().map(|&o| u8::from(o)))
                .collect();
            let occ = Tensor::from_slice(&occ)
                .reshape([b, grid as i64, grid as i64])
                .to_kind(Kind::Bool);
            let ones = Tensor::ones([b], (Kind::Float, device));
            optimiser.zero_grad();
            let q = net.forward_pairs(&xs, &rots)?;
            let (loss, _) = masked_loss(
                &q,
                &cells,
                &targets,
                &occ,
                &ones,
                config.learner.background_weight,
                config.learner.huber_delta,
            );
            loss.backward();
            optimiser.step(1.0);
            total += loss.double_value(&[]);
        }
        final_loss = total / steps_per_epoch.max(1) as f64;
        tracing::info!(
            trunk = trunk.name(),
            epoch,
            loss = final_loss,
            "ceiling epoch"
        );
    }
    Ok((net, final_loss))
}

fn heldout(
    config: &RunConfig,
    settings: &CeilingSettings,
    rollout: &mut Rollout,
    policy: &Policy,
    phase: SceneGenerator,
) -> Result<PhaseHeldout> {
    let sim = &config.sim;
    let angles = sim.rotations.angles_deg();
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed ^ 0x5eed);
    let (mut one, mut episodes) = (0usize, 0usize);
    let n = settings.heldout_per_phase;
    let scenes = SceneSource::Generator(phase);
    for i in 0..n {
        let seed = settings.seed + HELDOUT_OFFSET + i as u64;
        let perceived = rollout.start_episode(&scenes, seed)?.clone();
        rollout.abandon_episode();
        let choice = policy.choose(&perceived, 0.0, &mut rng)?;
        let a = choice.action;
        let action = Action::from_pixel(
            &sim.workspace,
            a.row as usize,
            a.col as usize,
            angles[a.rotation as usize],
        )
        .map_err(fa_ddqn_sim::SimError::from)?;
        let mut env = Env::generate(sim, phase, seed)?;
        one += usize::from(env.step(action)?.grasp_success);
    }
    for i in 0..n {
        let seed = settings.seed + HELDOUT_OFFSET + i as u64;
        rollout.start_episode(&scenes, seed)?;
        loop {
            let record = rollout.step(policy, 0.0, &scenes)?;
            if record.end.is_some() {
                episodes += usize::from(record.grasp_success);
                break;
            }
        }
    }
    let pct = |k: usize| 100.0 * k as f64 / n.max(1) as f64;
    Ok(PhaseHeldout {
        phase: phase.name().to_string(),
        one_step_percent: pct(one),
        episode_percent: pct(episodes),
    })
}

impl CeilingReport {
    /// The report as markdown tables.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "| phase | scenes | actions | grasp in one step | in one or two | scenes with a one-step grasp | refused (valid by the mask) |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|");
        for l in &self.labels {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.1} % | {:.1} % | {:.0} % | {:.1} % ({:.0} % of them start outside the image) |",
                l.phase,
                l.states,
                l.actions,
                100.0 * l.one_step_fraction,
                100.0 * l.two_step_fraction,
                100.0 * l.states_with_a_grasp,
                100.0 * l.refused_fraction,
                100.0 * l.refused_outside_fraction
            );
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "| trunk | phase | greedy first action grasps | greedy episode grasps | final loss | train s |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|");
        for t in &self.trunks {
            for p in &t.phases {
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.0} % | {:.0} % | {:.4} | {:.0} |",
                    t.trunk,
                    p.phase,
                    p.one_step_percent,
                    p.episode_percent,
                    t.final_loss,
                    t.train_seconds
                );
            }
        }
        s
    }
}
