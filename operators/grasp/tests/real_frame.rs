//! The planner on the one real GraspNet frame (Kinect, 1280 x 720). Alone in its test binary so
//! that the process CPU time it reads is its own.

use gasflow_grasp::{DepthImage, Intrinsics, Mask, PlannerConfig, plan_grasps};
use std::path::PathBuf;

fn example_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/graspnet-example")
}

#[test]
fn grasps_on_the_real_frame_are_deterministic_and_inside_the_mask() {
    let dir = example_dir();
    let depth = DepthImage::read_png(&dir.join("depth.png")).expect("the example frame is there");
    let workspace = Mask::read_png(&dir.join("workspace_mask.png")).unwrap();
    assert_eq!((depth.width, depth.height), (1280, 720));
    let k = Intrinsics::graspnet_kinect();
    let cfg = PlannerConfig::default();

    // The whole workspace, then its left half.
    let mut left = workspace.clone();
    for v in 0..left.height as usize {
        for u in 640..1280 {
            left.data[v * 1280 + u] = 0;
        }
    }
    for mask in [&workspace, &left] {
        let warm = plan_grasps(&depth, mask, &k, &cfg).expect("grasps on the real frame");
        let set = plan_grasps(&depth, mask, &k, &cfg).expect("grasps on the real frame");
        assert_eq!(
            set.grasps.len(),
            warm.grasps.len(),
            "planning is deterministic"
        );
        assert!(
            set.grasps.len() >= 10,
            "{} grasps: {}",
            set.grasps.len(),
            set.counts
        );
        for g in &set.grasps {
            for c in g.camera.contacts {
                assert!(k.projects_into(c, mask), "contact {c:?} off the mask");
            }
            assert!(g.camera.width <= 0.08 + 1e-6);
        }
        eprintln!(
            "real frame: {} grasps in {:.3} s wall",
            set.grasps.len(),
            set.timings.total
        );
        // The 0.3 s target is measured by `gasflow bench grasp`, not asserted here: a shared
        // machine's clock says little, and speed targets live in benchmarks.
    }
}
