//! The simulator as a judge: a synthetic scene (a table, a mug and two other objects, seen by a
//! camera at an angle) is generated, hand-made grasps on the mug are tried against its true
//! meshes with the Panda hand, and each outcome is printed: collision, where each jaw touches,
//! the friction the contacts need, whether both are on the target part.
//!
//! `cargo run -p gasflow-sim --example grasp_trial`

use gasflow_hand::grasp::graspnet_rotation;
use gasflow_hand::{Grasp, PandaHand};
use gasflow_sim::mesh::{MUG_BODY, MUG_HANDLE};
use gasflow_sim::synthetic_scene::{SceneParams, generate_scene};
use gasflow_sim::{SimOutcome, TargetPart};

const SEED: u64 = 0;
/// The friction coefficient a grasp must hold at: the middle of GraspNet's ladder.
const MU: f32 = 0.6;

/// A grasp in the mug's own frame (z up, handle on +x): approaching along -x at height `z`,
/// the jaws closing along y, fingertips `depth` beyond the grasp point at `x`.
fn sideways(x: f32, z: f32, width: f32, depth: f32) -> Grasp {
    // Of GraspNet's in-plane angles, the one whose closing axis is y.
    let rotation = (0..12)
        .map(|k| graspnet_rotation([-1.0, 0.0, 0.0], k as f32 * std::f32::consts::PI / 12.0))
        .find(|r| r[1][1].abs() > 0.99)
        .expect("one of the angles closes along y");
    // graspnetAPI's 17 floats: score, width, height, depth, R (row-major), t, object id.
    let mut array = [0.0f32; 17];
    array[1..4].copy_from_slice(&[width, 0.02, depth]);
    array[4..13].copy_from_slice(rotation.as_flattened());
    array[13..16].copy_from_slice(&[x, 0.0, z]);
    array[16] = -1.0;
    Grasp::from_graspnet_array(&array).expect("a rotation and positive sizes")
}

fn describe(o: &SimOutcome, names: &dyn Fn(usize, u32) -> String) -> String {
    if let Some(c) = &o.collision {
        return format!("collision ({c})");
    }
    let Some([l, r]) = &o.contacts else {
        return "no contact: a jaw closes on nothing".into();
    };
    format!(
        "jaws touch {} at {:.3?} and {} at {:.3?} m; need mu {:.2}; on target: {}; success at mu {MU}: {}",
        names(l.object, l.part),
        l.point,
        names(r.object, r.part),
        r.point,
        o.required_friction,
        o.on_target,
        o.success_at(MU)
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let t0 = std::time::Instant::now();
    let scene = generate_scene(SEED, &SceneParams::default())?;
    println!(
        "scene {SEED}: {} objects besides the table, depth image {}x{} rendered in {:.2} s",
        scene.objects.len() - 1,
        scene.depth.width,
        scene.depth.height,
        t0.elapsed().as_secs_f64()
    );
    for task in &scene.tasks {
        let pixels = scene.mask(task).data.iter().filter(|&&v| v > 0).count();
        println!(
            "  task `{}`: {pixels} pixels in the image",
            scene.task_name(task)
        );
    }
    let handle = *scene
        .tasks
        .iter()
        .find(|t| t.part == Some(MUG_HANDLE))
        .ok_or("the scene has no mug")?;
    let body = TargetPart {
        part: Some(MUG_BODY),
        ..handle
    };
    let mug = &scene.objects[handle.object];
    let names = |object: usize, part: u32| {
        let name = &scene.objects[object].name;
        if name.starts_with("mug") {
            let part = if part == MUG_HANDLE { "handle" } else { "body" };
            format!("the {name} {part}")
        } else {
            format!("the {name}")
        }
    };

    // The mug of the scenes: body radius 4 cm, 9.5 cm high; its handle's outer bar is a tube of
    // 8 mm radius centred 6.45 cm out on +x, 4.94 cm up. Grasps are made in the mug's frame and
    // moved into the camera frame (the simulator's) by the mug's pose.
    let (bar_x, bar_z) = (0.0645, 0.0494);
    let hand = PandaHand::default();
    let trials = [
        (
            "pinch the handle's outer bar, opening 3 cm",
            sideways(bar_x + 0.01, bar_z, 0.03, 0.015),
            handle,
        ),
        (
            "the same grasp, judged for the mug's body",
            sideways(bar_x + 0.01, bar_z, 0.03, 0.015),
            body,
        ),
        (
            "the same, opening 1.2 cm (narrower than the bar)",
            sideways(bar_x + 0.01, bar_z, 0.012, 0.015),
            handle,
        ),
        (
            "the same, 8 cm higher (above the mug)",
            sideways(bar_x + 0.01, bar_z + 0.08, 0.03, 0.015),
            handle,
        ),
    ];
    println!(
        "\nGrasps on {}, standing {:.2} m from the camera (friction must hold at mu {MU}):",
        mug.name,
        (0..3).map(|i| mug.pose[i][3].powi(2)).sum::<f64>().sqrt()
    );
    for (what, grasp_in_mug, target) in trials {
        let grasp = grasp_in_mug.transformed(&mug.pose);
        let outcome = scene.sim.simulate(&grasp, &target, &hand);
        println!("- {what}:\n    {}", describe(&outcome, &names));
    }
    Ok(())
}
