//! The `grasp/planner` operator over a real Zenoh session: a mask sent before its frame is
//! planned once the frame arrives; a bad mask is answered with its reason; the operator ends
//! when its inputs close.

use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_grasp::planner_operator::SPEC;
use gasflow_node::{NodeWiring, declare_node, now_ns};
use gasflow_schemas::{Frame, GraspSet, Mask, MessageKind};
use gasflow_sim::synthetic_scene::{SceneParams, generate_scene};

fn wire(id: &str, inputs: &[(&str, &str, &str)], outputs: &[(&str, MessageKind)]) -> NodeWiring {
    NodeWiring::new("grasp-test", id, inputs, outputs)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plans_inside_masks_received_over_zenoh() {
    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();

    let scene = generate_scene(3, &SceneParams::default()).unwrap();
    let target = scene.tasks[0];
    let label = (target.object as u32 + 1) * 16;
    let (w, h) = (scene.depth.width, scene.depth.height);
    let mask: Vec<u8> = scene
        .labels
        .iter()
        .map(|&l| {
            if target.part.map_or(l / 16 == label / 16, |p| l == label + p) {
                255
            } else {
                0
            }
        })
        .collect();
    let i = scene.intrinsics;
    let frame = Frame {
        scene: "synthetic".into(),
        camera: "kinect".into(),
        index: 4,
        width: w,
        height: h,
        rgb: Buffer::from_vec(vec![0u8; (w * h * 3) as usize]),
        depth: ScalarBuffer::from(scene.depth.data.clone()),
        depth_scale: 1000.0,
        intrinsics: [
            i.fx as f64,
            0.0,
            i.cx as f64,
            0.0,
            i.fy as f64,
            i.cy as f64,
            0.0,
            0.0,
            1.0,
        ],
        extrinsics: std::array::from_fn(|k| if k % 5 == 0 { 1.0 } else { 0.0 }),
    };
    let mask_msg = |data: Vec<u8>| Mask {
        scene: "synthetic".into(),
        frame_index: 4,
        task: Some("mug_handle".into()),
        width: w,
        height: h,
        mask: data,
        probability: None,
    };

    let (feeder, _t1) = declare_node(
        &session,
        &wire(
            "feeder",
            &[],
            &[("frame", MessageKind::Frame), ("mask", MessageKind::Mask)],
        ),
    )
    .await
    .unwrap();
    let planner_wiring = wire(
        "planner",
        &[("frame", "feeder", "frame"), ("mask", "feeder", "mask")],
        &[("grasps", MessageKind::GraspSet)],
    );
    let (planner, _t2) = declare_node(&session, &planner_wiring).await.unwrap();
    let (mut sink, _t3) = declare_node(
        &session,
        &wire("sink", &[("grasps", "planner", "grasps")], &[]),
    )
    .await
    .unwrap();

    let params = marked_yaml::parse_yaml(0, "planner:\n  top_k: 5\n").unwrap();
    let operator = (SPEC.build)(&params).unwrap();
    let outputs = planner.outputs_handle();
    let task = tokio::spawn(async move {
        let r = operator.run(planner).await;
        outputs.close_all().await.unwrap();
        r
    });

    feeder
        .send("mask", &mask_msg(mask.clone()), now_ns())
        .await
        .unwrap();
    feeder.send("frame", &frame, now_ns()).await.unwrap();
    feeder
        .send("mask", &mask_msg(vec![0; (w * h) as usize]), now_ns())
        .await
        .unwrap();
    feeder.outputs_handle().close_all().await.unwrap();

    let first: GraspSet = sink
        .recv()
        .await
        .unwrap()
        .expect("a grasp set")
        .decode()
        .unwrap();
    assert_eq!(first.reason, None);
    assert!(
        (1..=5).contains(&first.grasps.len()),
        "{} grasps",
        first.grasps.len()
    );
    assert_eq!(first.grasps.len(), first.tcp_in_base.len());
    assert_eq!(
        (
            first.scene.as_str(),
            first.frame_index,
            first.task.as_deref()
        ),
        ("synthetic", 4, Some("mug_handle"))
    );
    // Scores are in GraspNet's convention (1.1 - mu), best first.
    assert!(first.grasps.windows(2).all(|g| g[0][0] >= g[1][0]) || first.grasps.len() == 1);

    let second: GraspSet = sink
        .recv()
        .await
        .unwrap()
        .expect("a second grasp set")
        .decode()
        .unwrap();
    assert!(second.grasps.is_empty());
    assert!(
        second
            .reason
            .as_deref()
            .unwrap_or_default()
            .to_lowercase()
            .contains("empty"),
        "{:?}",
        second.reason
    );

    assert!(
        sink.recv().await.unwrap().is_none(),
        "the planner closes its output when its inputs close"
    );
    task.await.unwrap().unwrap();
}

/// A mask that does not decode is answered with its reason, and masks whose frame never comes
/// do not pile up: past `keep_frames` the oldest is answered at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_and_orphaned_masks_are_answered_not_fatal() {
    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();
    let (feeder, _t1) = declare_node(
        &session,
        &wire(
            "feeder2",
            &[],
            &[("frame", MessageKind::Frame), ("mask", MessageKind::Mask)],
        ),
    )
    .await
    .unwrap();
    let planner_wiring = wire(
        "planner2",
        &[("frame", "feeder2", "frame"), ("mask", "feeder2", "mask")],
        &[("grasps", MessageKind::GraspSet)],
    );
    let (planner, _t2) = declare_node(&session, &planner_wiring).await.unwrap();
    let (mut sink, _t3) = declare_node(
        &session,
        &wire("sink2", &[("grasps", "planner2", "grasps")], &[]),
    )
    .await
    .unwrap();
    let params = marked_yaml::parse_yaml(0, "keep_frames: 2\n").unwrap();
    let operator = (SPEC.build)(&params).unwrap();
    let outputs = planner.outputs_handle();
    let task = tokio::spawn(async move {
        let r = operator.run(planner).await;
        outputs.close_all().await.unwrap();
        r
    });

    // Bytes on the mask key that are no mask, with a valid header.
    let header = gasflow_schemas::Header {
        sequence: 0,
        capture_time_ns: now_ns(),
        producer: "feeder2".into(),
        kind: Some(MessageKind::Mask),
        end_of_stream: false,
    };
    session
        .put(
            gasflow_schemas::keys::output("grasp-test", "feeder2", "mask"),
            b"not arrow".to_vec(),
        )
        .attachment(header.to_bytes())
        .await
        .unwrap();
    let orphan = |index: u32| Mask {
        scene: "nowhere".into(),
        frame_index: index,
        task: None,
        width: 2,
        height: 2,
        mask: vec![255; 4],
        probability: None,
    };
    for index in 0..3 {
        feeder.send("mask", &orphan(index), now_ns()).await.unwrap();
    }
    let mut reasons = Vec::new();
    for _ in 0..2 {
        let set: GraspSet = sink.recv().await.unwrap().unwrap().decode().unwrap();
        reasons.push((set.frame_index, set.reason.unwrap()));
    }
    assert!(reasons[0].1.contains("does not decode"), "{reasons:?}");
    assert_eq!(reasons[1].0, 0, "{reasons:?}");
    assert!(
        reasons[1].1.contains("did not arrive before 2 newer masks"),
        "{reasons:?}"
    );
    // The rest are answered when the inputs close.
    feeder.outputs_handle().close_all().await.unwrap();
    for index in [1, 2] {
        let set: GraspSet = sink.recv().await.unwrap().unwrap().decode().unwrap();
        assert_eq!(set.frame_index, index);
        assert!(set.reason.unwrap().contains("never arrived"));
    }
    task.await.unwrap().unwrap();
}
