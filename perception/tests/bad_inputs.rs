//! Inputs perception must refuse, or handle, without panicking.

#![allow(clippy::unwrap_used)] // Test code: a panic is the failure report.

use fa_ddqn_perception::{
    ClassicalSegmenter, FixtureTracker, ObjectMask, PerceptionConfig, PerceptionError, Segmenter,
    SegmenterKind, crop_side, object_crop, paint_channels, segmenter,
};
use fa_ddqn_sim::{Action, Heightmap, SimConfig, WorkspaceConfig};

fn empty_table(resolution: usize) -> Heightmap {
    Heightmap {
        resolution,
        rgb: vec![150; 3 * resolution * resolution],
        height: vec![0.0; resolution * resolution],
        instance: vec![0; resolution * resolution],
    }
}

#[test]
fn an_image_of_the_wrong_size_is_an_error_naming_both_sizes() {
    let ws = WorkspaceConfig::default();
    let config = PerceptionConfig::default();
    let err = ClassicalSegmenter::new(&config, &ws)
        .segment(&empty_table(100))
        .unwrap_err();
    assert!(matches!(
        err,
        PerceptionError::ImageSize {
            got: 100,
            expected: 224
        }
    ));
    assert!(
        err.to_string()
            .starts_with("image is 100×100 but the perception config expects 224×224"),
        "{err}"
    );
}

#[test]
fn buffers_that_disagree_with_the_side_are_errors() {
    let ws = WorkspaceConfig::default();
    for kind in [SegmenterKind::Classical, SegmenterKind::Oracle] {
        let config = PerceptionConfig {
            segmenter: kind,
            ..PerceptionConfig::default()
        };
        let mut obs = empty_table(224);
        obs.rgb.truncate(100);
        let err = segmenter(&config, &ws).segment(&obs).unwrap_err();
        assert_eq!(
            err.to_string(),
            "observation `rgb` has 100 values, expected 150528 for a 224×224 image"
        );
    }
}

#[test]
fn an_empty_scene_has_no_masks_all_zero_channels_and_a_quiet_tracker() {
    let sim = SimConfig::default();
    let config = PerceptionConfig::default();
    let masks = segmenter(&config, &sim.workspace)
        .segment(&empty_table(224))
        .unwrap();
    assert!(masks.is_empty());

    let channels = paint_channels(224, &masks, &[], &[]).unwrap();
    assert_eq!(channels.similarity.len(), 224 * 224);
    assert!(channels.similarity.iter().all(|&v| v == 0.0));
    assert!(channels.fixture.iter().all(|&v| v == 0.0));
    assert!(channels.occupancy.iter().all(|&o| !o));

    let mut tracker = FixtureTracker::from_sim(&config, &sim);
    tracker.reset(masks);
    let action = Action::from_pixel(&sim.workspace, 112, 112, 0.0).unwrap();
    assert_eq!(tracker.acted_on(&action), None);
    let update = tracker.update(&action, Vec::new());
    assert_eq!(update.acted_on_before, None);
    assert!(!update.likelihood_changed_by_more_than(0.2));
    assert!(tracker.likelihoods().is_empty());
}

#[test]
fn per_object_lists_must_match_the_objects() {
    let objects = vec![
        ObjectMask::from_pixels(vec![0, 1], 4).unwrap(),
        ObjectMask::from_pixels(vec![10], 4).unwrap(),
    ];
    let err = paint_channels(4, &objects, &[0.5], &[0.5, 0.5]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "similarities has 1 values but there are 2 objects"
    );
    let err = paint_channels(4, &objects, &[0.5, 0.5], &[0.5, 0.5, 0.5]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "likelihoods has 3 values but there are 2 objects"
    );
    let err = paint_channels(4, &objects, &[0.5, -0.1], &[0.5, 0.5]).unwrap_err();
    assert_eq!(err.to_string(), "similarities[1] is -0.1, outside [0, 1]");
    let err = paint_channels(3, &objects, &[0.5, 0.5], &[0.5, 0.5]).unwrap_err();
    assert!(
        matches!(err, PerceptionError::MaskOutsideImage { object: 1, .. }),
        "{err}"
    );
}

#[test]
fn a_crop_of_a_mask_from_another_image_size_stays_in_bounds() {
    let config = PerceptionConfig::default();
    let big = ObjectMask::from_pixels((0..5000).collect(), 224).unwrap();
    let crop = object_crop(&empty_table(32), &big, &config);
    let side = crop_side(&config);
    assert_eq!(crop.len(), 4 * side * side);
}

#[test]
fn config_errors_name_the_key_and_unknown_keys_are_refused() {
    let config: PerceptionConfig =
        toml::from_str("segmenter = \"oracle\"\nmotion_threshold_m = 0.02\n").unwrap();
    assert_eq!(config.segmenter, SegmenterKind::Oracle);
    assert_eq!(config.motion_threshold_m, 0.02);
    assert_eq!(config.crop_px, PerceptionConfig::default().crop_px);
    let err = toml::from_str::<PerceptionConfig>("motion_treshold_m = 0.02\n").unwrap_err();
    assert!(err.to_string().contains("motion_treshold_m"), "{err}");
    let err = toml::from_str::<PerceptionConfig>("segmenter = \"ucn\"\n").unwrap_err();
    assert!(err.to_string().contains("classical"), "{err}");
    let bad: PerceptionConfig = toml::from_str("motion_threshold_m = -1\n").unwrap();
    assert_eq!(
        bad.validate().unwrap_err().to_string(),
        "invalid perception config: `perception.motion_threshold_m`: must be a positive number, \
         got -1"
    );
}
