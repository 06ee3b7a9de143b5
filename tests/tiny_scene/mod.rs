//! A tiny generated scene (a drill and a box, two frames) and grasps planned on it with the
//! ground-truth mask of the drill's grip, shared by the tests.

#![allow(dead_code)]

use std::path::PathBuf;

use gasflow_datasets::Silent;
use gasflow_datasets::graspnet::{GraspNetRoot, Scene, read_label_png};
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::{SynthConfig, generate, parts_path};
use gasflow_grasp::{DepthImage, Intrinsics, Mask, PlannerConfig, plan_grasps};
use gasflow_hand::Pose4;
use gasflow_schemas::GraspSet;

/// The robot base sits 0.5 m behind the table centre (along the table's -x), on its top:
/// base_from_table is a translation by (0.5, 0, 0), so the table's objects lie inside the
/// default workspace box.
pub const BASE_FROM_TABLE: Pose4 = [
    [1.0, 0.0, 0.0, 0.5],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

pub struct TinyScene {
    pub _dir: tempfile::TempDir,
    /// `<root>/scenes/scene_0000`.
    pub scene_dir: PathBuf,
    pub scene: Scene,
}

/// Model 0 is the drill, model 1 the box (the pool cycles through `kinds`).
pub fn generate_tiny_scene() -> TinyScene {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        scenes: 1,
        width: 640,
        height: 360,
        frames: 2,
        models: 2,
        kinds: vec![ObjectKind::Drill, ObjectKind::BoxDistractor],
        objects_min: 2,
        objects_max: 2,
        seed: 5,
        depth_noise_mm: 0.0,
        missing_fraction: 0.0,
        camera_distance: (0.5, 0.55),
        camera_elevation: (60.0, 70.0),
        grasp_labels: false,
        ..SynthConfig::default()
    };
    generate(&cfg, dir.path(), &Silent).unwrap();
    let scene = GraspNetRoot::new(dir.path())
        .open_scene(0, "kinect")
        .unwrap();
    TinyScene {
        scene_dir: dir.path().join("scenes").join("scene_0000"),
        _dir: dir,
        scene,
    }
}

fn mul(a: &Pose4, b: &Pose4) -> Pose4 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..4).map(|k| a[r][k] * b[k][c]).sum()))
}

/// Plans on `frame` inside the true mask of the drill's grip, as `grasp/planner` would, with
/// the robot base at [`BASE_FROM_TABLE`].
pub fn plan_frame(t: &TinyScene, frame: u32, top_k: usize) -> GraspSet {
    let s = &t.scene;
    let depth = s.camera.read_depth(frame).unwrap();
    let labels = s.read_label(frame).unwrap();
    let parts = read_label_png(&parts_path(&s.camera.dir, frame)).unwrap();
    // Drill = model 0 (label 1); grip = part 0 (part label 1).
    let mask: Vec<u8> = labels
        .data
        .iter()
        .zip(&parts.data)
        .map(|(&l, &p)| if l == 1 && p == 1 { 255 } else { 0 })
        .collect();
    let k = s.camera.intrinsics;
    let intrinsics =
        Intrinsics::from_matrix([[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]]);
    let cam = s.camera.pose(frame).unwrap();
    let table_from_camera: Pose4 = std::array::from_fn(|r| std::array::from_fn(|c| cam[r * 4 + c]));
    let cfg = PlannerConfig {
        top_k,
        base_from_camera: mul(&BASE_FROM_TABLE, &table_from_camera),
        ..PlannerConfig::default()
    };
    let mut out = GraspSet {
        scene: "scene_0000".into(),
        frame_index: frame,
        task: Some("drill_grip".into()),
        grasps: Vec::new(),
        tcp_in_base: Vec::new(),
        reason: None,
    };
    let d = DepthImage {
        width: depth.width,
        height: depth.height,
        data: depth.data,
    };
    let m = Mask {
        width: labels.width,
        height: labels.height,
        data: mask,
    };
    match plan_grasps(&d, &m, &intrinsics, &cfg) {
        Ok(set) => {
            out.grasps = set.graspnet_arrays();
            out.tcp_in_base = set
                .grasps
                .iter()
                .map(|g| std::array::from_fn(|i| g.panda_base.tcp[i / 4][i % 4]))
                .collect();
        }
        Err(e) => out.reason = Some(e.to_string()),
    }
    out
}
