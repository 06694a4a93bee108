//! Actor parts with real physics and a really trained Siamese net: the zero-shot target
//! swap, episodes of the Random baseline, and transition bookkeeping.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use fa_ddqn_actor::siamese_data::{self, target_reference};
use fa_ddqn_actor::{Perceiver, Policy, RewardConfig, Rollout, SceneSource};
use fa_ddqn_models::{SiameseConfig, SiameseNet, TargetSimilarity};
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
    let obs = env.observe();
    let mut counts = std::collections::HashMap::new();
    for &p in &mask.pixels {
        *counts.entry(obs.instance[p as usize]).or_insert(0) += 1;
    }
    let id = counts.into_iter().max_by_key(|(_, c)| *c).unwrap().0;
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
    let policy = Policy::random(sim.rotations.count());
    let scenes = SceneSource::Generator(SceneGenerator::Phase1);
    let mut previous: Option<fa_ddqn_replay::Observation> = None;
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
