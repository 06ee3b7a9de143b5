//! What `execute/sim` does with a grasp set, without the network: a tiny scene is generated (a
//! drill and a box, 1 frame at 640 x 360, in a temporary directory), a top-down grasp across
//! the box is made by hand from the box's true size and pose, and the executor judges three sets
//! on the scene's ground truth: a fresh one whose best grasp opens too wide (refused, then the
//! safe one simulated), the same set 10 s old (stale, refused), and an empty one.
//!
//! `cargo run -p gasflow-execute --example execute_hand_made`

use gasflow_datasets::Silent;
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::{SynthConfig, generate};
use gasflow_execute::safety::SafetyConfig;
use gasflow_execute::scene_geometry::SceneGeometry;
use gasflow_execute::{SimExecutor, SimSettings};
use gasflow_hand::PandaHand;
use gasflow_hand::grasp::{Grasp, Pose4, graspnet_rotation, pose4};
use gasflow_node::now_ns;
use gasflow_schemas::GraspSet;
use gasflow_sim::synthetic_scene::compose;

const FRAME: u32 = 0;

/// The robot base sits 0.5 m behind the table centre, on its top: the default workspace box
/// (x 0.2..0.8 m in front of the base) then holds the table's objects.
const BASE_FROM_TABLE: Pose4 = [
    [1.0, 0.0, 0.0, 0.5],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// A top-down grasp across the box's narrower side, in the box's model frame (resting on
/// z = 0, centred on the z axis), with an opening of `width` metres.
fn across_the_box(half: [f32; 3], width: f32) -> Grasp {
    let narrow = if half[0] < half[1] { 0 } else { 1 };
    let rotation = (0..12)
        .map(|k| graspnet_rotation([0.0, 0.0, -1.0], k as f32 * std::f32::consts::PI / 12.0))
        .find(|r| r[narrow][1].abs() > 0.99)
        .expect("one of GraspNet's angles closes along x and one along y");
    let top = 2.0 * half[2];
    let mut a = [0.0f32; 17];
    // score, width, height, depth (fingertips 3 cm down the sides, 1 cm above the table at most)
    a[..4].copy_from_slice(&[0.9, width, 0.02, 0.03f32.min(top - 0.01)]);
    a[4..13].copy_from_slice(rotation.as_flattened());
    a[13..16].copy_from_slice(&[0.0, 0.0, top]);
    a[16] = -1.0;
    Grasp::from_graspnet_array(&a).expect("a rotation and positive sizes")
}

fn main() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    // One frame is all the executor needs; no grasp labels (those are for GAS).
    let synth = SynthConfig {
        width: 640,
        height: 360,
        frames: 1,
        models: 2,
        kinds: vec![ObjectKind::Drill, ObjectKind::BoxDistractor],
        objects_min: 2,
        objects_max: 2,
        // A scene whose box stands clear of the drill.
        seed: 6,
        grasp_labels: false,
        ..SynthConfig::default()
    };
    generate(&synth, dir.path(), &Silent)?;
    let scene_dir = dir.path().join("scenes").join("scene_0000");
    let mut geometry = SceneGeometry::open(&scene_dir, "kinect", true)?;

    // The box's true size (from its mesh) and pose in the frame's camera frame.
    let annotations = geometry.scene.read_annotations(FRAME)?;
    let (box_model, camera_from_box) = annotations
        .iter()
        .find_map(|a| {
            let model = geometry.model(a.obj_id).ok()?;
            (model.kind == ObjectKind::BoxDistractor).then(|| (model, pose4(&a.pose())))
        })
        .ok_or_else(|| anyhow::anyhow!("the generated scene holds no box"))?;
    let half: [f32; 3] = std::array::from_fn(|i| {
        let (lo, hi) = box_model
            .vertices
            .iter()
            .fold((f32::MAX, f32::MIN), |(lo, hi), v| {
                (lo.min(v[i]), hi.max(v[i]))
            });
        0.5 * (hi - lo)
    });
    println!(
        "scene_0000 frame {FRAME}: box {:03} of {:.1} x {:.1} x {:.1} cm, {:.2} m from the camera",
        box_model.id,
        200.0 * half[0],
        200.0 * half[1],
        200.0 * half[2],
        (0..3)
            .map(|i| camera_from_box[i][3].powi(2))
            .sum::<f64>()
            .sqrt()
    );

    let hand = PandaHand::default();
    let base_from_camera = compose(
        &BASE_FROM_TABLE,
        &pose4(&geometry.scene.camera.pose(FRAME)?),
    );
    let narrow = 2.0 * half[0].min(half[1]);
    // Best first: the wide grasp ranks above the safe one, so the executor must skip it.
    let grasps: Vec<Grasp> = [0.10, narrow + 0.02]
        .iter()
        .map(|&width| across_the_box(half, width).transformed(&camera_from_box))
        .collect();
    let tcp_in_base: Vec<[f64; 16]> = grasps
        .iter()
        .map(|g| {
            let tcp = compose(&base_from_camera, &g.panda_pose(&hand).tcp);
            std::array::from_fn(|i| tcp[i / 4][i % 4])
        })
        .collect();
    for (rank, (g, t)) in grasps.iter().zip(&tcp_in_base).enumerate() {
        println!(
            "  grasp rank {rank}: opening {:.3} m, TCP at ({:.3}, {:.3}, {:.3}) m in the robot base frame",
            g.width, t[3], t[7], t[11]
        );
    }
    let set = GraspSet {
        scene: "scene_0000".into(),
        frame_index: FRAME,
        task: Some("box".into()),
        grasps: grasps.iter().map(Grasp::to_graspnet_array).collect(),
        tcp_in_base,
        reason: None,
    };
    let empty = GraspSet {
        grasps: Vec::new(),
        tcp_in_base: Vec::new(),
        reason: Some("the planner found no candidate in the mask".into()),
        ..set.clone()
    };

    let settings = SimSettings {
        kind: ObjectKind::BoxDistractor,
        part: 0,
        friction: 0.6,
        attempts: 1,
        safety: SafetyConfig::default(),
        hand,
    };
    let safety = &settings.safety;
    println!(
        "\nexecutor: target the box's body, force closure at mu {}; refuses grasps older than {} s, \
         TCP outside {:?}..{:?} m (base frame), openings over {} m",
        settings.friction,
        safety.ttl_s,
        safety.workspace_min,
        safety.workspace_max,
        safety.max_width
    );
    let mut executor = SimExecutor::new(geometry, settings);
    let now = now_ns();
    for (what, set, captured) in [
        ("a fresh set (too wide, then safe)", &set, now),
        (
            "the same set, captured 10 s ago",
            &set,
            now - 10_000_000_000,
        ),
        ("an empty set", &empty, now),
    ] {
        let r = executor.execute(set, captured, now);
        println!(
            "\n{what}:\n  outcome {}, success {}, simulated rank {:?}\n  why: {}",
            r.outcome, r.success, r.grasp_rank, r.detail
        );
    }
    Ok(())
}
