//! Scene generators and scene files: validity over many seeds, determinism, clear errors.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

mod common;

use std::io::Write;

use fa_ddqn_sim::{
    Action, Env, GeneratorVariety, Role, SceneGenerator, SceneSpec, SimConfig, SimError,
};

/// Every generated scene settles without interpenetration, inside the workspace, with the
/// roles the generator promises.
fn check_generator(generator: SceneGenerator, config: &SimConfig, seeds: u64) {
    let half = config.workspace.half_size();
    for seed in 0..seeds {
        let env = Env::generate(config, generator, seed)
            .unwrap_or_else(|e| panic!("{generator} seed {seed}: {e}"));
        let penetration = env.max_penetration();
        assert!(
            penetration < 1e-3,
            "{generator} seed {seed}: objects overlap by {penetration} m"
        );
        let objects = env.objects();
        for o in &objects {
            let [x, y, _] = o.position;
            assert!(
                o.present && x.abs() < half && y.abs() < half,
                "{generator} seed {seed}: {o:?}"
            );
        }
        let count = |role| objects.iter().filter(|o| o.role == role).count();
        let fixtures = objects
            .iter()
            .filter(|o| o.role == Role::Fixture && o.anchored)
            .count();
        assert_eq!(count(Role::Target), 1, "{generator} seed {seed}");
        assert!(
            fixtures >= 1,
            "{generator} seed {seed}: no anchored fixture"
        );
        if generator.is_training() {
            assert!(
                count(Role::Clutter) >= 1,
                "{generator} seed {seed}: no clutter"
            );
        }
        // Standard targets are wider than the opening every way; randomised ones may be up
        // to 1.5 cm narrower along one side.
        let narrowest = match config.generators.variety {
            GeneratorVariety::Standard => config.grasp.gripper_opening_m,
            GeneratorVariety::Randomised => config.grasp.gripper_opening_m - 0.015 - 1e-6,
        };
        let target = &env.scene().objects[env.target().index()];
        assert!(
            target.shape.min_width() > narrowest,
            "{generator} seed {seed}"
        );
    }
}

macro_rules! validity_test {
    ($name:ident, $generator:expr) => {
        #[test]
        fn $name() {
            check_generator($generator, &SimConfig::default(), 1000);
        }
    };
}

validity_test!(
    phase1_scenes_are_valid_for_1000_seeds,
    SceneGenerator::Phase1
);
validity_test!(
    phase2_scenes_are_valid_for_1000_seeds,
    SceneGenerator::Phase2
);
validity_test!(
    phase3_scenes_are_valid_for_1000_seeds,
    SceneGenerator::Phase3
);
validity_test!(known_scenes_are_valid_for_1000_seeds, SceneGenerator::Known);
validity_test!(
    novel_fixture_scenes_are_valid_for_1000_seeds,
    SceneGenerator::NovelFixture
);
validity_test!(
    novel_target_scenes_are_valid_for_1000_seeds,
    SceneGenerator::NovelTarget
);

#[test]
fn full_rotation_profile_scenes_are_valid() {
    let config = SimConfig {
        rotations: fa_ddqn_sim::RotationSet::Full,
        ..SimConfig::default()
    };
    for generator in SceneGenerator::ALL {
        check_generator(generator, &config, 100);
    }
}

#[test]
fn randomised_scenes_are_valid_for_every_generator() {
    let mut config = SimConfig {
        rotations: fa_ddqn_sim::RotationSet::Full,
        ..SimConfig::default()
    };
    config.generators.variety = GeneratorVariety::Randomised;
    for generator in SceneGenerator::ALL {
        check_generator(generator, &config, 150);
    }
}

#[test]
fn every_scene_file_of_the_repository_loads_and_settles() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenes");
    let mut files = Vec::new();
    for dir in [root.to_owned(), format!("{root}/validation")] {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                files.push(path);
            }
        }
    }
    assert!(files.len() >= 9, "{files:?}");
    let config = SimConfig {
        rotations: fa_ddqn_sim::RotationSet::Full,
        ..SimConfig::default()
    };
    for path in files {
        let spec = SceneSpec::from_file(&path).unwrap();
        for seed in 0..300 {
            let env = Env::new(&config, &spec, seed)
                .unwrap_or_else(|e| panic!("{} seed {seed}: {e}", path.display()));
            let penetration = env.max_penetration();
            assert!(
                penetration < 1e-3,
                "{} seed {seed}: overlap {penetration} m",
                path.display()
            );
        }
    }
}

/// A fixed sequence of actions over the workspace at several rotations.
fn scripted_actions(config: &SimConfig) -> Vec<Action> {
    (0..8)
        .map(|i| {
            let row = 40 + 20 * i;
            let col = 180 - 17 * i;
            let phi = config
                .rotations
                .angle_deg((i * 5) % config.rotations.count());
            Action::from_pixel(&config.workspace, row, col, phi).unwrap()
        })
        .collect()
}

/// One step of a recorded run: colour, height bits, instance ids, and the outcome printed.
type RecordedStep = (Vec<u8>, Vec<u32>, Vec<u16>, String);

fn run_episode(config: &SimConfig, seed: u64) -> Vec<RecordedStep> {
    let mut env = Env::generate(config, SceneGenerator::Phase3, seed).unwrap();
    let mut trace = Vec::new();
    for action in scripted_actions(config) {
        let obs = env.observe();
        let heights = obs.height.iter().map(|h| h.to_bits()).collect();
        let outcome = match env.step(action) {
            Ok(outcome) => format!("{outcome:?}"),
            Err(SimError::Action(e)) => format!("{e}"),
            Err(e) => panic!("{e}"),
        };
        trace.push((obs.rgb, heights, obs.instance, outcome));
    }
    trace
}

#[test]
fn same_seed_and_actions_give_bit_identical_observations_and_outcomes() {
    let mut config = SimConfig::default();
    config.render.depth_noise_m = 0.001;
    config.render.color_jitter = 3.0;
    let first = run_episode(&config, 42);
    let second = run_episode(&config, 42);
    assert_eq!(first.len(), second.len());
    for (step, (a, b)) in first.iter().zip(&second).enumerate() {
        assert!(a == b, "step {step} differs between two identical runs");
    }
    let other = run_episode(&config, 43);
    assert_ne!(
        first[0].0, other[0].0,
        "a different seed gives a different scene"
    );
}

#[test]
fn identical_looking_objects_render_identically() {
    // A decoy and a fixture of the same look at the same pose, in two scenes.
    let config = SimConfig::default();
    let mut anchored = common::box_above_target(true);
    anchored.name = "box".into();
    let mut free = common::box_above_target(false);
    free.name = "box".into();
    let a = Env::new(&config, &common::scene(vec![common::target(), anchored]), 1).unwrap();
    let b = Env::new(&config, &common::scene(vec![common::target(), free]), 1).unwrap();
    let (oa, ob) = (a.observe(), b.observe());
    assert_eq!(oa.rgb, ob.rgb);
    assert_eq!(oa.instance, ob.instance);
    let max_dh = oa
        .height
        .iter()
        .zip(&ob.height)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max);
    assert!(max_dh < 1e-4, "heights differ by {max_dh} m");
}

#[test]
fn generated_scene_renders_every_object_at_its_height() {
    let config = SimConfig::default();
    let env = Env::generate(&config, SceneGenerator::Phase2, 9).unwrap();
    let obs = env.observe();
    for (index, spec) in env.scene().objects.iter().enumerate() {
        let id = (index + 1) as u16;
        assert!(obs.pixel_count(id) > 50, "{} is barely visible", spec.name);
        let top = (0..obs.height.len())
            .filter(|&i| obs.instance[i] == id)
            .map(|i| obs.height[i])
            .fold(0.0, f32::max);
        assert!(
            (top - spec.shape.height()).abs() < 2e-3,
            "{}: top {top} vs {}",
            spec.name,
            spec.shape.height()
        );
    }
}

fn write_scene(text: &str) -> tempfile::NamedTempFile {
    let mut file = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    file.write_all(text.as_bytes()).unwrap();
    file
}

fn load_error(text: &str) -> String {
    let file = write_scene(text);
    let err = SceneSpec::from_file(file.path()).unwrap_err().to_string();
    let name = file.path().display().to_string();
    assert!(err.contains(&name), "error does not name the file: {err}");
    err
}

const WALL: &str = r#"
[[objects]]
name = "wall"
role = "fixture"
anchored = true
shape = { kind = "box", size = [0.25, 0.04, 0.06] }
placement = { kind = "fixed", x = 0.0, y = 0.12 }
"#;

const TARGET: &str = r#"
[[objects]]
name = "parcel"
role = "target"
shape = { kind = "box", size = [0.10, 0.10, 0.015] }
placement = { kind = "fixed", x = 0.0, y = 0.0 }
"#;

#[test]
fn bad_scene_files_name_the_file_object_and_field() {
    let err = load_error(&format!(
        "{TARGET}{}",
        WALL.replace("0.25, 0.04", "0.25, -0.04")
    ));
    assert!(
        err.contains("object `wall`") && err.contains("field `shape.size[1]`"),
        "{err}"
    );

    let err = load_error(&format!(
        "{TARGET}{}",
        WALL.replace("\"box\"", "\"pyramid\"")
    ));
    assert!(
        err.contains("object `wall`") && err.contains("field `shape.kind`"),
        "{err}"
    );
    assert!(err.contains("pyramid"), "{err}");

    let err = load_error(WALL);
    assert!(err.contains("no object with role"), "{err}");

    let err = load_error("objects = 3");
    assert!(err.contains("field `objects`"), "{err}");
}

#[test]
fn a_scene_whose_objects_cannot_be_placed_fails_naming_the_object() {
    let file = write_scene(&format!("{TARGET}{}", WALL.replace("y = 0.12", "y = 0.03")));
    let scene = SceneSpec::from_file(file.path()).unwrap();
    let err = Env::new(&SimConfig::default(), &scene, 0)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("object `wall`") && err.contains("overlaps object `parcel`"),
        "{err}"
    );

    let random = WALL.replace(
        "{ kind = \"fixed\", x = 0.0, y = 0.12 }",
        "{ kind = \"random\", x = [0.3, 0.4], y = [0.0, 0.1] }",
    );
    let scene = SceneSpec::from_toml_str(&format!("{TARGET}{random}")).unwrap();
    let err = Env::new(&SimConfig::default(), &scene, 0)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("object `wall`") && err.contains("cannot be placed"),
        "{err}"
    );
}

#[test]
fn a_missing_scene_file_is_an_io_error_naming_it() {
    let err = SceneSpec::from_file(std::path::Path::new("/nonexistent/scene.toml")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/scene.toml"), "{err}");
}
