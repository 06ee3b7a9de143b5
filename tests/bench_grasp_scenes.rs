//! `gasflow bench grasp --scenes DIR` on a generated scene (a drill and a box, two frames):
//! ground-truth masks, predicted masks from an index directory, bad index entries.

mod tiny_scene;

use gasflow::bench::grasp::scenes::{SceneBenchOptions, bench_scenes, resolve_scenes};
use gasflow::mask_index::{MaskWriter, read_mask_index};
use gasflow_datasets::graspnet::read_label_png;
use gasflow_datasets::synth::parts_path;
use gasflow_grasp::{Mask, PlannerConfig};

fn grip_mask(t: &tiny_scene::TinyScene, frame: u32) -> Mask {
    let s = &t.scene;
    let labels = s.read_label(frame).unwrap();
    let parts = read_label_png(&parts_path(&s.camera.dir, frame)).unwrap();
    // Drill = model 0 (label 1); grip = part 0 (part label 1).
    let data = labels
        .data
        .iter()
        .zip(&parts.data)
        .map(|(&l, &p)| if l == 1 && p == 1 { 255 } else { 0 })
        .collect();
    Mask {
        width: labels.width,
        height: labels.height,
        data,
    }
}

#[test]
fn ground_truth_and_predicted_masks_are_judged_on_the_true_part() {
    let t = tiny_scene::generate_tiny_scene();
    let root = t.scene_dir.parent().unwrap().parent().unwrap();
    let planner = PlannerConfig::default();
    let opts = SceneBenchOptions::default();

    // Ground truth: the drill's grip and the whole box, in both frames.
    let mut calls = Vec::new();
    let r = bench_scenes(root, None, &planner, &opts, |d, n| calls.push((d, n))).unwrap();
    assert_eq!(calls.last(), Some(&(2, 2)));
    assert_eq!(r.summary.frames, 2);
    assert!(r.skipped_frames.is_empty(), "{:?}", r.skipped_frames);
    let grips: Vec<_> = r
        .tasks
        .iter()
        .filter(|t| t.part.as_deref() == Some("grip"))
        .collect();
    assert_eq!(grips.len(), 2, "{:?}", r.tasks);
    assert!(
        grips
            .iter()
            .all(|t| t.object == Some(0) && t.mask_iou == Some(1.0))
    );
    assert!(grips.iter().any(|t| t.top1_success), "{:?}", grips);
    assert!(
        r.tasks
            .iter()
            .any(|t| t.part.is_none() && t.object == Some(1))
    );
    assert!((r.summary.in_area_rate - 1.0).abs() < 1e-6);
    // The second judge saw every returned grasp: GraspNet's rules pass the drill's grip too,
    // and a task the rules fail names why.
    assert!(grips.iter().any(|t| t.rules_top1_success), "{grips:?}");
    for t in r.tasks.iter().filter(|t| t.error.is_none()) {
        assert!((0.0..=1.0).contains(&t.rules_ap) && (0.0..=1.0).contains(&t.judges_agreement));
        assert_eq!(
            t.rules_top1_success,
            t.rules_top1_failure.is_none(),
            "{t:?}"
        );
    }
    assert!(r.summary.judges_top1_agreement > 0.0);

    // Side by side with itself: every target pairs, and both columns are equal.
    let same = gasflow::bench::grasp::scenes::side_by_side(&r, &r);
    assert_eq!(
        (same.paired, same.only_first, same.only_second),
        (r.tasks.len(), 0, 0)
    );
    let all = same.kinds.last().expect("an `all` row");
    assert_eq!((all.kind.as_str(), all.targets), ("all", r.tasks.len()));
    for c in &same.kinds {
        assert_eq!(c.top1[0], c.top1[1]);
        assert_eq!(c.rules_ap[0], c.rules_ap[1]);
    }
    assert!((all.top1[0] - r.summary.top1_success).abs() < 1e-6);
    // A rendering that lacks a frame pairs only what both have.
    let mut half = r.clone();
    half.tasks.retain(|t| t.frame == r.tasks[0].frame);
    let partial = gasflow::bench::grasp::scenes::side_by_side(&r, &half);
    assert_eq!(partial.paired, half.tasks.len());
    assert_eq!(partial.only_first, r.tasks.len() - half.tasks.len());
    assert!(r.summary.frame_planning_time_median_s.is_some());

    // One scene directory, and only whole objects.
    let only_objects = SceneBenchOptions {
        parts: Some(vec!["object".into()]),
        frames: Some(1),
        ..SceneBenchOptions::default()
    };
    let r2 = bench_scenes(&t.scene_dir, None, &planner, &only_objects, |_, _| {}).unwrap();
    assert_eq!(r2.summary.frames, 1);
    assert!(r2.tasks.iter().all(|t| t.part.is_none()), "{:?}", r2.tasks);

    // Predicted masks: the true grip mask of frame 0 gives the ground truth's result; bad
    // entries give reasons, not panics.
    let dir = tempfile::tempdir().unwrap();
    let mut w = MaskWriter::create(dir.path()).unwrap();
    let m0 = grip_mask(&t, 0);
    w.add(0, 0, 0, Some("grip"), &m0).unwrap();
    w.add(0, 0, 0, Some("blade"), &m0).unwrap();
    w.add(0, 0, 7, None, &m0).unwrap();
    let small = Mask {
        width: 8,
        height: 8,
        data: vec![255; 64],
    };
    w.add(0, 1, 0, Some("grip"), &small).unwrap();
    let empty = Mask {
        width: m0.width,
        height: m0.height,
        data: vec![0; m0.data.len()],
    };
    w.add(0, 1, 1, None, &empty).unwrap();
    w.finish().unwrap();
    let index = read_mask_index(dir.path()).unwrap();
    let p = bench_scenes(root, Some(&index), &planner, &opts, |_, _| {}).unwrap();
    assert_eq!(p.tasks.len(), 5, "{:?}", p.tasks);
    let find = |frame: u32, object: u32, part: Option<&str>| {
        p.tasks
            .iter()
            .find(|t| {
                t.frame == Some(frame) && t.object == Some(object) && t.part.as_deref() == part
            })
            .unwrap_or_else(|| panic!("no task {frame} {object} {part:?}: {:?}", p.tasks))
    };
    let good = find(0, 0, Some("grip"));
    let truth = grips.iter().find(|t| t.frame == Some(0)).unwrap();
    assert_eq!(good.top1_success, truth.top1_success);
    assert_eq!(good.grasps, truth.grasps);
    let blade = find(0, 0, Some("blade")).error.clone().unwrap();
    assert!(blade.contains("not `blade`"), "{blade}");
    let absent = find(0, 7, None).error.clone().unwrap();
    assert!(absent.contains("object 7 is not in"), "{absent}");
    let size = find(1, 0, Some("grip")).error.clone().unwrap();
    assert!(size.contains("the mask is 8x8"), "{size}");
    let none = find(1, 1, None).error.clone().unwrap();
    assert!(none.contains("empty"), "{none}");
    assert!(p.summary.mask_iou.is_some());
}

#[test]
fn a_directory_without_scenes_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let e = resolve_scenes(dir.path()).unwrap_err().to_string();
    assert!(e.contains("not a GraspNet-format dataset"), "{e}");
}
