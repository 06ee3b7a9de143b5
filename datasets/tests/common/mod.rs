//! Shared by the dataset tests: a small generated dataset of three simple kinds.

use gasflow_datasets::synth::SynthConfig;
use gasflow_datasets::synth::objects::ObjectKind;

/// Boxes, cans and balls, 2-3 a scene, close to the camera, labelled with `points` points.
pub fn simple_kinds(
    scenes: u32,
    width: u32,
    height: u32,
    frames: u32,
    points: usize,
) -> SynthConfig {
    let mut cfg = SynthConfig {
        scenes,
        width,
        height,
        frames,
        models: 3,
        kinds: vec![ObjectKind::BoxDistractor, ObjectKind::Can, ObjectKind::Ball],
        objects_min: 2,
        objects_max: 3,
        seed: 5,
        camera_distance: (0.4, 0.45),
        ..SynthConfig::default()
    };
    cfg.labels.points = points;
    cfg.labels.collision_samples = 800;
    cfg
}
