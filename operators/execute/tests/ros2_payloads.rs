//! The bytes `execute/ros2` will publish: the PoseStamped CDR decodes back to the TCP pose of
//! the best safe grasp, in the robot base frame, on the key `zenoh-bridge-ros2dds` maps to the
//! topic; the gripper command carries the grasp's opening; refusals are reported.

use gasflow_execute::ros2::{GripperCommand, PoseStamped};
use gasflow_execute::ros2_payloads::{Ros2ConfigError, TopicError};
use gasflow_execute::{NotExecutable, Ros2Config, ros2_payloads, ros2_result};
use gasflow_schemas::GraspSet;

const NOW: u64 = 1_765_000_000_123_456_789;

fn array(width: f32) -> [f32; 17] {
    let mut a = [0.0f32; 17];
    a[0] = 0.9;
    a[1] = width;
    a[2] = 0.02;
    a[3] = 0.02;
    for i in 0..3 {
        a[4 + 4 * i] = 1.0;
    }
    a[15] = 0.6;
    a[16] = -1.0;
    a
}

/// A TCP rotated by `yaw` about z (and pointing down: rotated by pi about x), at `t`.
fn tcp(yaw: f64, t: [f64; 3]) -> [f64; 16] {
    let (c, s) = (yaw.cos(), yaw.sin());
    // Rz(yaw) * Rx(pi)
    [
        c, s, 0.0, t[0], s, -c, 0.0, t[1], 0.0, 0.0, -1.0, t[2], 0.0, 0.0, 0.0, 1.0,
    ]
}

fn set(grasps: Vec<[f32; 17]>, tcps: Vec<[f64; 16]>) -> GraspSet {
    GraspSet {
        scene: "scene_0003".into(),
        frame_index: 12,
        task: Some("drill_grip".into()),
        grasps,
        tcp_in_base: tcps,
        reason: None,
    }
}

/// The rotation matrix of a unit quaternion (x, y, z, w), row-major.
fn quat_matrix(q: [f64; 4]) -> [f64; 9] {
    let [x, y, z, w] = q;
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

#[test]
fn the_pose_cdr_decodes_back_to_the_tcp_pose() {
    let cfg = Ros2Config::default();
    cfg.validate().unwrap();
    let m = tcp(0.7, [0.45, -0.1, 0.12]);
    let s = set(vec![array(0.045)], vec![m]);
    let captured = NOW - 300_000_000;
    let sent = ros2_payloads(&s, captured, NOW, &cfg).unwrap();
    assert_eq!(sent.rank, 0);
    assert_eq!(sent.payloads.len(), 2);
    let (key, bytes) = &sent.payloads[0];
    assert_eq!(key, "gasflow/grasp_pose");
    let pose = PoseStamped::from_cdr(bytes).unwrap();
    assert_eq!(pose, sent.pose);
    assert_eq!(pose.frame_id, "panda_link0");
    assert_eq!(
        (pose.stamp.sec as u64, pose.stamp.nanosec as u64),
        (captured / 1_000_000_000, captured % 1_000_000_000)
    );
    for (i, want) in [0.45, -0.1, 0.12].into_iter().enumerate() {
        assert!(
            (pose.position[i] - want).abs() < 1e-12,
            "{:?}",
            pose.position
        );
    }
    let norm: f64 = pose.orientation.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-9);
    let r = quat_matrix(pose.orientation);
    for row in 0..3 {
        for col in 0..3 {
            assert!(
                (r[row * 3 + col] - m[row * 4 + col]).abs() < 1e-9,
                "rotation {r:?} vs {m:?}"
            );
        }
    }

    let (key, bytes) = &sent.payloads[1];
    assert_eq!(key, "gasflow/gripper");
    let g = GripperCommand::from_cdr(bytes).unwrap();
    assert!((g.width - 0.045).abs() < 1e-7, "{g:?}");
    assert_eq!(
        g,
        GripperCommand::for_width(g.width),
        "the default gripper settings"
    );

    let result = ros2_result(&s, &Ok(sent), &cfg);
    assert_eq!(
        (result.outcome.as_str(), result.success, result.grasp_rank),
        ("sent", true, Some(0))
    );
    assert!(
        result.detail.contains("/gasflow/grasp_pose"),
        "{}",
        result.detail
    );
}

#[test]
fn the_best_safe_grasp_is_sent_and_refusals_are_reported() {
    let cfg = Ros2Config {
        topic: "/robot/target".into(),
        frame_id: "world".into(),
        ..Ros2Config::default()
    };
    cfg.validate().unwrap();
    // Rank 0 is outside the workspace, rank 1 too wide, rank 2 is fine.
    let s = set(
        vec![array(0.04), array(0.09), array(0.03)],
        vec![
            tcp(0.0, [1.5, 0.0, 0.1]),
            tcp(0.0, [0.5, 0.0, 0.1]),
            tcp(0.3, [0.5, 0.1, 0.1]),
        ],
    );
    let sent = ros2_payloads(&s, NOW, NOW, &cfg).unwrap();
    assert_eq!(sent.rank, 2);
    assert_eq!(sent.payloads[0].0, "robot/target");
    let pose = PoseStamped::from_cdr(&sent.payloads[0].1).unwrap();
    assert_eq!(
        (pose.frame_id.as_str(), pose.position),
        ("world", [0.5, 0.1, 0.1])
    );
    let result = ros2_result(&s, &Ok(sent), &cfg);
    assert_eq!(
        (result.outcome.as_str(), result.grasp_rank),
        ("sent", Some(2))
    );
    assert!(
        result.detail.contains("rank 0: TCP position") && result.detail.contains("rank 1: opening"),
        "{}",
        result.detail
    );

    // A stale set: nothing is sent.
    let stale = ros2_payloads(&s, NOW - 3_000_000_000, NOW, &cfg);
    assert!(
        matches!(stale, Err(NotExecutable::Refused { .. })),
        "{stale:?}"
    );
    let result = ros2_result(&s, &stale, &cfg);
    assert_eq!(
        (result.outcome.as_str(), result.success, result.grasp_rank),
        ("refused", false, None)
    );
    assert!(result.detail.contains("time-to-live"), "{}", result.detail);

    // An empty set.
    let empty = GraspSet {
        grasps: vec![],
        tcp_in_base: vec![],
        reason: Some("the mask is empty".into()),
        ..s.clone()
    };
    let result = ros2_result(&empty, &ros2_payloads(&empty, NOW, NOW, &cfg), &cfg);
    assert_eq!(result.outcome, "no_grasp");
}

#[test]
fn bad_topics_and_settings_are_rejected() {
    for topic in ["", "/", "/a//b", "/gasflow/*", "/a/b/", "/ünï"] {
        let cfg = Ros2Config {
            topic: topic.into(),
            ..Ros2Config::default()
        };
        assert_eq!(
            cfg.validate(),
            Err(Ros2ConfigError::Topic(TopicError {
                field: "topic".into(),
                topic: topic.into()
            })),
            "{topic:?}"
        );
    }
    let same = Ros2Config {
        gripper_topic: "gasflow/grasp_pose".into(),
        ..Ros2Config::default()
    };
    assert_eq!(
        same.validate().unwrap_err().to_string(),
        "topic and gripper_topic must differ, both are `/gasflow/grasp_pose`"
    );
    let slow = Ros2Config {
        gripper_speed: 0.0,
        ..Ros2Config::default()
    };
    assert_eq!(
        slow.validate().unwrap_err().to_string(),
        "gripper_speed must be positive, got 0"
    );
}

/// The `execute/ros2` operator over a real Zenoh session: a grasp set in, the pose CDR on the
/// bridge's key and a `sent` result out; a stale set is refused and nothing is sent.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_publishes_the_pose_on_the_bridge_key() {
    use gasflow_node::{NodeWiring, declare_node};
    use gasflow_schemas::{ExecutionResult, MessageKind};

    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();
    let bridge = session
        .declare_subscriber("gasflow/grasp_pose")
        .await
        .unwrap();
    let wire = |id: &str, inputs: &[(&str, &str, &str)], outputs: &[(&str, MessageKind)]| {
        NodeWiring::new("ros2-test", id, inputs, outputs)
    };
    let (feeder, _t1) = declare_node(
        &session,
        &wire("planner", &[], &[("grasps", MessageKind::GraspSet)]),
    )
    .await
    .unwrap();
    let (node, _t2) = declare_node(
        &session,
        &wire(
            "robot",
            &[("grasps", "planner", "grasps")],
            &[("result", MessageKind::ExecutionResult)],
        ),
    )
    .await
    .unwrap();
    let (mut sink, _t3) = declare_node(
        &session,
        &wire("sink", &[("result", "robot", "result")], &[]),
    )
    .await
    .unwrap();
    let params = marked_yaml::parse_yaml(0, "frame_id: panda_link0\n").unwrap();
    let operator = (gasflow_execute::ros2_operator::SPEC.build)(&params).unwrap();
    let outputs = node.outputs_handle();
    let task = tokio::spawn(async move {
        let r = operator.run(node).await;
        outputs.close_all().await.unwrap();
        r
    });

    let s = set(vec![array(0.045)], vec![tcp(0.3, [0.5, 0.05, 0.2])]);
    feeder
        .send("grasps", &s, gasflow_node::now_ns())
        .await
        .unwrap();
    feeder
        .output("grasps")
        .unwrap()
        .send(&s, gasflow_node::now_ns() - 60_000_000_000)
        .await
        .unwrap();
    feeder.outputs_handle().close_all().await.unwrap();

    let pose_bytes = bridge
        .recv_async()
        .await
        .unwrap()
        .payload()
        .to_bytes()
        .into_owned();
    let pose = PoseStamped::from_cdr(&pose_bytes).unwrap();
    assert!(
        (pose.position[0] - 0.5).abs() < 1e-12 && (pose.position[2] - 0.2).abs() < 1e-12,
        "{pose:?}"
    );

    let first: ExecutionResult = sink.recv().await.unwrap().unwrap().decode().unwrap();
    assert_eq!(
        (first.outcome.as_str(), first.success, first.grasp_rank),
        ("sent", true, Some(0)),
        "{}",
        first.detail
    );
    let stale: ExecutionResult = sink.recv().await.unwrap().unwrap().decode().unwrap();
    assert_eq!(
        (stale.outcome.as_str(), stale.success),
        ("refused", false),
        "{}",
        stale.detail
    );
    assert!(sink.recv().await.unwrap().is_none());
    task.await.unwrap().unwrap();
    // The stale set sent nothing to the bridge.
    assert!(bridge.try_recv().unwrap().is_none());
}
