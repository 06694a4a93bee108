//! The classical segmenter against the simulator's ground truth.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use fa_ddqn_perception::{
    ClassicalSegmenter, ObjectMask, OracleSegmenter, PerceptionConfig, Segmenter, SegmenterKind,
    score_masks, segmentation_report,
};
use fa_ddqn_sim::{Action, Env, SceneGenerator, SceneSpec, SimConfig};

/// 30 scenes per generator; the 500-scene figures come from the `segmentation_quality`
/// example (see the crate docs, "Figures").
#[test]
fn classical_segmentation_recovers_the_objects_of_generated_scenes() {
    let sim = SimConfig::default();
    let config = PerceptionConfig::default();
    for generator in SceneGenerator::ALL {
        let report = segmentation_report(&sim, &config, generator, 30, 1000).unwrap();
        println!("{report}");
        assert_eq!(report.scenes, 30);
        assert!(report.objects >= 60, "{report}");
        assert!(report.mean_iou >= 0.85, "{report}");
    }
}

#[test]
fn segmentation_survives_depth_noise_and_colour_jitter() {
    let mut sim = SimConfig::default();
    sim.render.depth_noise_m = 0.001;
    sim.render.color_jitter = 5.0;
    let config = PerceptionConfig::default();
    let report = segmentation_report(&sim, &config, SceneGenerator::Phase3, 30, 7).unwrap();
    println!("{report}");
    assert!(report.mean_iou >= 0.85, "{report}");
}

#[test]
fn the_oracle_segmenter_scores_one() {
    let sim = SimConfig::default();
    let config = PerceptionConfig {
        segmenter: SegmenterKind::Oracle,
        ..PerceptionConfig::default()
    };
    let report = segmentation_report(&sim, &config, SceneGenerator::Known, 10, 3).unwrap();
    assert_eq!(report.mean_iou, 1.0);
    assert_eq!((report.missed, report.spurious), (0, 0));
}

#[test]
fn touching_objects_of_different_colour_and_height_are_split() {
    // The parcel 5 mm below the anchored box, and a clutter cube half a millimetre from its
    // right edge (less than a pixel: the masks touch).
    let toml = r#"
[[objects]]
name = "parcel"
role = "target"
shape = { kind = "box", size = [0.10, 0.10, 0.015] }
placement = { kind = "fixed", x = 0.0, y = 0.0 }
mass_kg = 0.15
color = [35, 35, 40]

[[objects]]
name = "box"
role = "fixture"
anchored = true
shape = { kind = "box", size = [0.08, 0.08, 0.06] }
placement = { kind = "fixed", x = 0.0, y = 0.095 }
color = [225, 225, 220]

[[objects]]
name = "cube"
role = "clutter"
shape = { kind = "box", size = [0.04, 0.04, 0.04] }
placement = { kind = "fixed", x = 0.0705, y = 0.0 }
mass_kg = 0.05
color = [220, 50, 40]
"#;
    let sim = SimConfig::default();
    let mut env = Env::new(&sim, &SceneSpec::from_toml_str(toml).unwrap(), 1).unwrap();
    // Push the parcel 5 mm up against the box; the finger meets it too late to scoop it, so
    // it stays there, touching the box and the cube.
    // The finger starts 5 cm below the parcel.
    let outcome = env
        .step(Action {
            x: 0.0,
            y: -0.05 - 0.005 - 0.05 + 0.07,
            phi: 0.0,
        })
        .unwrap();
    assert!(!outcome.grasp_success, "{outcome:#?}");
    let obs = env.observe();
    let truth = OracleSegmenter.segment(&obs).unwrap();
    assert_eq!(truth.len(), 3, "the parcel was not lifted");
    // Ground-truth masks in id order: parcel, box, cube. The parcel's touches both.
    assert!(
        touching(&truth[0], &truth[1], 224),
        "parcel and box do not touch"
    );
    assert!(
        touching(&truth[0], &truth[2], 224),
        "parcel and cube do not touch"
    );
    let predicted = ClassicalSegmenter::new(&PerceptionConfig::default(), &sim.workspace)
        .segment(&obs)
        .unwrap();
    let score = score_masks(&predicted, &truth);
    assert_eq!((score.missed, score.spurious), (0, 0), "{score:?}");
    assert!(score.mean_iou() > 0.98, "{score:?}");
}

/// Whether a pixel of `a` is a 4-neighbour of a pixel of `b`.
fn touching(a: &ObjectMask, b: &ObjectMask, n: usize) -> bool {
    a.pixels.iter().any(|&p| {
        let p = p as usize;
        let (row, col) = (p / n, p % n);
        let neighbours = [
            (row > 0).then(|| p - n),
            (row + 1 < n).then(|| p + n),
            (col > 0).then(|| p - 1),
            (col + 1 < n).then(|| p + 1),
        ];
        neighbours
            .into_iter()
            .flatten()
            .any(|q| b.pixels.binary_search(&(q as u32)).is_ok())
    })
}
