//! Actor parts with real physics and a really trained Siamese net: the zero-shot target
//! swap, episodes of the Random baseline, transition bookkeeping, and the network values a
//! rollout reports for locally computed priorities.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use fa_ddqn_actor::siamese_data::{self, target_reference};
use fa_ddqn_actor::{Perceiver, Policy, RewardConfig, Rollout, SceneSource};
use fa_ddqn_models::{ActionMask, InputChannels};
use fa_ddqn_models::{
    QNetConfig, QNetGeometry, QNetwork, SiameseConfig, SiameseNet, TargetSimilarity,
};
use fa_ddqn_perception::{PerceptionConfig, crop_side};
use fa_ddqn_sim::{Env, Role, SceneGenerator, SimConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::Device;

fn trained_similarity(sim: &SimConfig, perception: &PerceptionConfig) -> TargetSimilarity {
    tch::manual_seed(0);
    let set = siamese_data::generate(
        sim,
        perception,
        &[
            SceneGenerator::Phase1,
            SceneGenerator::Phase2,
            SceneGenerator::Phase3,
        ],
        20,
        0,
    )
    .unwrap();
    let config = SiameseConfig {
        steps: 120,
        batch: 16,
        ..SiameseConfig::default()
    };
    let mut net = SiameseNet::new(&config, crop_side(perception), Device::Cpu).unwrap();
    let data = net.crops_tensor(&set.crops).unwrap();
    net.train(&data, &set.labels, &mut ChaCha8Rng::seed_from_u64(0))
        .unwrap();
    let reference = target_reference(sim, perception, SceneGenerator::Phase1, 0).unwrap();
    TargetSimilarity::new(net, &reference).unwrap()
}

/// The ground-truth role of the object that covers most of `mask`'s pixels.
fn role_of(env: &Env, mask: &fa_ddqn_perception::ObjectMask) -> Role {
    let id = majority_instance(&env.observe(), mask);
    env.objects()[usize::from(id) - 1].role
}

#[test]
fn swapping_the_reference_to_the_plate_makes_the_plate_most_similar() {
    let sim = SimConfig::default();
    let perception = PerceptionConfig::default();
    let similarity = trained_similarity(&sim, &perception);
    let mut perceiver = Perceiver::new(&perception, &sim, similarity).unwrap();
    let plate = target_reference(&sim, &perception, SceneGenerator::NovelTarget, 5).unwrap();
    perceiver.similarity_mut().set_reference(&plate).unwrap();
    for seed in 0..10 {
        let env = Env::generate(&sim, SceneGenerator::NovelTarget, 100 + seed).unwrap();
        let perceived = perceiver.reset(&env.observe()).unwrap();
        let best = perceived.target_object().unwrap();
        assert_eq!(
            role_of(&env, &perceived.objects[best]),
            Role::Target,
            "seed {seed}: similarities {:?}",
            perceived.similarities
        );
    }
}

#[test]
fn random_baseline_episodes_act_on_the_target_and_chain_their_transitions() {
    let sim = SimConfig::default();
    let perception = PerceptionConfig::default();
    let perceiver =
        Perceiver::new(&perception, &sim, trained_similarity(&sim, &perception)).unwrap();
    let mut rollout = Rollout::new(&sim, perceiver, &RewardConfig::default(), 3, "actor-test");
    let policy = Policy::random(sim.rotations.angles_deg(), None);
    let scenes = SceneSource::Generator(SceneGenerator::Phase1);
    let mut previous: Option<fa_ddqn_experience::Observation> = None;
    let mut ended = 0;
    for _ in 0..24 {
        let before = rollout.current().map(|(env, perceived)| {
            let target = perceived.target_object().unwrap();
            (
                role_of(env, &perceived.objects[target]),
                perceived.objects[target].clone(),
            )
        });
        let record = rollout.step(&policy, 1.0, &scenes).unwrap();
        let t = &record.transition;
        if let Some((role, mask)) = before {
            assert_eq!(role, Role::Target, "the most similar object is the parcel");
            let pixel = t.action.row * 224 + t.action.col;
            assert!(
                mask.pixels.binary_search(&pixel).is_ok(),
                "Random acts on the target mask"
            );
        }
        assert!([0.0, 0.25, 1.0].contains(&t.reward), "reward {}", t.reward);
        assert_eq!(
            t.terminal,
            record
                .end
                .is_some_and(|e| e != fa_ddqn_sim::EpisodeEnd::StepLimit)
        );
        assert_eq!(t.reward == 1.0, record.grasp_success);
        if let Some(prev) = previous.take() {
            assert_eq!(prev, t.state, "s_t+1 of one step is s_t of the next");
        }
        if record.end.is_some() {
            ended += 1;
        } else {
            previous = Some(t.next_state.clone());
        }
        assert!(t.step as usize <= sim.episode.max_steps as usize);
    }
    assert!(
        ended >= 2,
        "24 steps of at most 8 per episode end at least two episodes"
    );
}

#[test]
fn a_terminal_step_limit_ends_every_episode_and_moving_nothing_costs_its_penalty() {
    let sim = SimConfig::default();
    let perception = PerceptionConfig::default();
    let perceiver =
        Perceiver::new(&perception, &sim, trained_similarity(&sim, &perception)).unwrap();
    let reward = RewardConfig {
        shaping: fa_ddqn_actor::Shaping::None,
        no_effect: -0.1,
        ..RewardConfig::default()
    };
    let mut rollout = Rollout::new(&sim, perceiver, &reward, 4, "actor-test")
        .step_limit(fa_ddqn_actor::StepLimit::Terminal);
    // Random pushes anywhere (not only on the target): some of them move nothing.
    let policy = Policy::random(sim.rotations.angles_deg(), None);
    let scenes = SceneSource::Generator(SceneGenerator::Phase1);
    let (mut ended, mut idle) = (0, 0);
    for _ in 0..24 {
        let record = rollout.step(&policy, 1.0, &scenes).unwrap();
        let t = &record.transition;
        assert_eq!(t.terminal, record.end.is_some(), "every end is terminal");
        let cause = record.reward_cause;
        match cause {
            fa_ddqn_actor::RewardCause::Grasp => assert_eq!(t.reward, 1.0),
            fa_ddqn_actor::RewardCause::NoEffect => {
                assert!((t.reward + 0.1).abs() < 1e-6);
                // Nothing moved: the next heightmap is the same (to the threshold).
                let same = t
                    .state
                    .depth_m()
                    .iter()
                    .zip(&t.next_state.depth_m())
                    .all(|(a, b)| (a - b).abs() < 0.003);
                assert!(same || record.refused, "a no-effect step moved something");
                idle += 1;
            }
            _ => assert_eq!(t.reward, 0.0, "{cause:?}"),
        }
        ended += usize::from(record.end.is_some());
    }
    assert!(ended >= 2);
    assert!(
        idle >= 1,
        "24 random pushes of Random include one that moves nothing"
    );
}

/// A freshly initialised small Q-network policy over the simulator's rotations.
/// A perceiver with an untrained Siamese net (for tests where S's quality does not matter).
fn untrained_perceiver(sim: &SimConfig, perception: &PerceptionConfig) -> Perceiver {
    let siamese = SiameseNet::new(
        &SiameseConfig::default(),
        crop_side(perception),
        Device::Cpu,
    )
    .unwrap();
    let reference = target_reference(sim, perception, SceneGenerator::Phase1, 0).unwrap();
    Perceiver::new(
        perception,
        sim,
        TargetSimilarity::new(siamese, &reference).unwrap(),
    )
    .unwrap()
}

fn network_policy(sim: &SimConfig, seed: i64) -> Policy {
    tch::manual_seed(seed);
    let config = QNetConfig {
        qmap_downsample: 8,
        input_downsample: 4,
        ..QNetConfig::default()
    };
    let geometry = QNetGeometry {
        heightmap: sim.workspace.resolution_px,
        angles_deg: sim.rotations.angles_deg(),
    };
    let net = QNetwork::new(&config, &geometry, Device::Cpu).unwrap();
    Policy::q_network(net, InputChannels::Full, ActionMask::Occupancy, None)
}

#[test]
fn step_values_reuse_the_next_states_maps_and_follow_new_weights() {
    let sim = SimConfig::default();
    let perception = PerceptionConfig::default();
    // The values' bookkeeping does not depend on how good S is: an untrained Siamese net.
    let perceiver = untrained_perceiver(&sim, &perception);
    let mut rollout = Rollout::new(&sim, perceiver, &RewardConfig::default(), 5, "actor-test")
        .estimate_values(true);
    let mut policy = network_policy(&sim, 1);
    let scenes = SceneSource::Generator(SceneGenerator::Phase1);
    let mut expected_next: Option<f32> = None;
    let (mut greedy_checked, mut bootstrapped) = (0, 0);
    for step in 0..12 {
        // Alternate exploring and greedy steps: both report values.
        let epsilon = if step % 3 == 2 { 1.0 } else { 0.0 };
        let record = rollout.step(&policy, epsilon, &scenes).unwrap();
        let values = record.values.expect("a network policy reports values");
        if let (Some(q), Some(expected)) = (record.choice.q, expected_next.take()) {
            assert_eq!(q, expected, "the greedy choice uses the cached maps of s'");
            greedy_checked += 1;
        }
        if let Some(q) = record.choice.q {
            assert_eq!(values.taken, q, "Q(s, a) is the chosen cell's value");
        }
        if record.transition.terminal {
            assert_eq!(values.next, None, "no bootstrap from a terminal state");
        } else {
            assert!(
                values.next.is_some(),
                "an occupied next state has valid actions"
            );
            bootstrapped += 1;
        }
        let y = values.td_error(record.transition.reward, 0.9);
        let bootstrap = values.next.map_or(0.0, |v| 0.9 * f64::from(v));
        let want = f64::from(record.transition.reward) + bootstrap - f64::from(values.taken);
        assert!((y - want).abs() < 1e-9);
        if let Some((_, perceived)) = rollout.current() {
            // A fresh evaluation of the new state agrees with the cached one.
            let maps = policy.q_maps(perceived).unwrap().unwrap();
            let fresh = policy.best_value(perceived, &maps).unwrap();
            assert!((fresh - values.next.unwrap()).abs() < 1e-5);
            expected_next = values.next;
        }
    }
    assert!(
        greedy_checked >= 2,
        "greedy steps checked: {greedy_checked}"
    );
    assert!(bootstrapped >= 2);

    // New weights: the cached maps are dropped and the next choice uses the new network.
    while rollout.current().is_none() {
        rollout.step(&policy, 1.0, &scenes).unwrap();
    }
    policy = network_policy(&sim, 2);
    rollout.weights_changed();
    let (_, perceived) = rollout.current().unwrap();
    let maps = policy.q_maps(perceived).unwrap().unwrap();
    let want = policy.best_value(perceived, &maps).unwrap();
    let record = rollout.step(&policy, 0.0, &scenes).unwrap();
    assert!((record.choice.q.unwrap() - want).abs() < 1e-5);
}

#[test]
fn a_fresh_networks_flat_maps_give_one_action_first_and_many_at_random() {
    let sim = SimConfig::default();
    let perception = PerceptionConfig::default();
    let mut perceiver = untrained_perceiver(&sim, &perception);
    let env = Env::generate(&sim, SceneGenerator::Phase1, 3).unwrap();
    let perceived = perceiver.reset(&env.observe()).unwrap();
    let first = network_policy(&sim, 1);
    let maps = first.q_maps(&perceived).unwrap().unwrap();
    assert_eq!(
        maps.abs().max().double_value(&[]),
        0.0,
        "the zero-initialised output layer gives flat maps"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let greedy = |policy: &Policy, rng: &mut ChaCha8Rng| {
        policy
            .choose_with_maps(&perceived, Some(&maps), 0.0, rng, &[])
            .unwrap()
    };
    let taken: std::collections::HashSet<_> =
        (0..20).map(|_| greedy(&first, &mut rng).action).collect();
    assert_eq!(taken.len(), 1, "first tie: one degenerate action");

    let random = network_policy(&sim, 1).with_ties(fa_ddqn_actor::GreedyTies::Random);
    let choices: Vec<_> = (0..20).map(|_| greedy(&random, &mut rng)).collect();
    let distinct: std::collections::HashSet<_> = choices.iter().map(|c| c.action).collect();
    assert!(
        distinct.len() >= 15,
        "random ties: {} distinct",
        distinct.len()
    );
    for c in &choices {
        assert!(!c.explored, "still a greedy choice");
        assert_eq!(c.q, Some(0.0));
    }
    let rotations: std::collections::HashSet<_> =
        choices.iter().map(|c| c.action.rotation).collect();
    assert!(rotations.len() > 1, "ties span rotations: {rotations:?}");
}

#[test]
fn the_oracle_f_channel_shows_the_anchored_box_and_not_its_twin() {
    let sim = SimConfig::default();
    let perception = PerceptionConfig {
        fixture_likelihood: fa_ddqn_perception::FixtureSource::Oracle,
        ..PerceptionConfig::default()
    };
    let mut perceiver =
        Perceiver::new(&perception, &sim, trained_similarity(&sim, &perception)).unwrap();
    assert!(perceiver.needs_ground_truth());
    let env = Env::generate(&sim, SceneGenerator::Phase3, 3).unwrap();
    let obs = env.observe();
    let message = perceiver.reset(&obs).unwrap_err().to_string();
    assert!(message.contains("no ground truth"), "{message}");

    perceiver.set_ground_truth(&env);
    let perceived = perceiver.reset(&obs).unwrap();
    let truth = env.objects();
    let f = &perceived.stored.fixture;
    let (mut fixtures, mut others) = (0, 0);
    for mask in &perceived.objects {
        let anchored = truth[usize::from(majority_instance(&obs, mask)) - 1].anchored;
        let shown: Vec<u8> = mask.pixels.iter().map(|&p| f[p as usize]).collect();
        let expected = if anchored { 255 } else { 0 };
        assert!(
            shown.iter().all(|&v| v == expected),
            "anchored {anchored}: F under the mask {:?}",
            &shown[..shown.len().min(8)]
        );
        if anchored { fixtures += 1 } else { others += 1 }
    }
    assert_eq!(fixtures, 1, "phase 3 has one anchored box");
    assert!(others >= 2, "the decoy twin and the parcel show 0");
    // Algorithm 1's likelihoods stay what the rewards read: the prior, before any push.
    assert!(perceived.likelihoods.iter().all(|&l| l == 0.5));

    // The camera frame carries no instance ids: the config refuses the pair.
    let camera = PerceptionConfig {
        observation: fa_ddqn_perception::ObservationSource::Camera,
        ..perception
    };
    let message = camera.validate().unwrap_err().to_string();
    assert!(
        message.contains("perception.fixture_likelihood"),
        "{message}"
    );
}

/// The object id that covers most of `mask`'s pixels.
fn majority_instance(obs: &fa_ddqn_sim::Heightmap, mask: &fa_ddqn_perception::ObjectMask) -> u16 {
    let mut counts = std::collections::HashMap::new();
    for &p in &mask.pixels {
        *counts.entry(obs.instance[p as usize]).or_insert(0) += 1;
    }
    counts.into_iter().max_by_key(|(_, c)| *c).unwrap().0
}
