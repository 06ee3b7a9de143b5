//! `execute/sim` over a real in-process Zenoh session, on a scene the generator makes in a
//! temporary directory: grasps planned inside the drill grip's true mask are simulated on the
//! scene's meshes; a stale set is refused; an empty set gives `no_grasp`; a set of a listed
//! scene that cannot be read gives `error` and the node goes on; the operator ends when its
//! input closes. Also the executor's plain logic on hand-made grasps.

mod tiny_scene;

use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_execute::safety::SafetyConfig;
use gasflow_execute::scene_geometry::{SceneGeometry, rigid_inverse};
use gasflow_execute::sim_operator::SPEC;
use gasflow_execute::{SimExecutor, SimSettings};
use gasflow_hand::PandaHand;
use gasflow_hand::grasp::pose4;
use gasflow_node::{NodeWiring, declare_node, now_ns};
use gasflow_schemas::{ExecutionResult, GraspSet, MessageKind};
use tiny_scene::{generate_tiny_scene, plan_frame};

const SIM_OUTCOMES: [&str; 5] = [
    "success",
    "collision",
    "no_contact",
    "off_target",
    "no_closure",
];

fn wire(id: &str, inputs: &[(&str, &str, &str)], outputs: &[(&str, MessageKind)]) -> NodeWiring {
    NodeWiring::new("execute-test", id, inputs, outputs)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn executes_planned_grasps_over_zenoh() {
    let t0 = std::time::Instant::now();
    let tiny = generate_tiny_scene();
    let generated = t0.elapsed();
    let mut planned = plan_frame(&tiny, 0, 5);
    if planned.grasps.is_empty() {
        planned = plan_frame(&tiny, 1, 5);
    }
    assert!(
        !planned.grasps.is_empty(),
        "the planner found no grasp on the drill grip: {:?}",
        planned.reason
    );
    eprintln!(
        "generated in {generated:?}, planned {} grasps in {:?}",
        planned.grasps.len(),
        t0.elapsed() - generated
    );

    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();
    let (feeder, _t1) = declare_node(
        &session,
        &wire("feeder", &[], &[("grasps", MessageKind::GraspSet)]),
    )
    .await
    .unwrap();
    let (exec, _t2) = declare_node(
        &session,
        &wire(
            "sim",
            &[("grasps", "feeder", "grasps")],
            &[("result", MessageKind::ExecutionResult)],
        ),
    )
    .await
    .unwrap();
    let (mut sink, _t3) =
        declare_node(&session, &wire("sink", &[("result", "sim", "result")], &[]))
            .await
            .unwrap();

    // A second scene that cannot be read: its sets fail, the node goes on.
    let elsewhere = tempfile::tempdir().unwrap();
    let broken = elsewhere.path().join("scene_0009");
    std::fs::create_dir(&broken).unwrap();
    let yaml = format!(
        "scene: [{}, {}]\nkind: drill\npart: grip\nattempts: 3\n",
        tiny.scene_dir.display(),
        broken.display()
    );
    let params = marked_yaml::parse_yaml(0, yaml.as_str()).unwrap();
    let operator = (SPEC.build)(&params).unwrap();
    let outputs = exec.outputs_handle();
    let task = tokio::spawn(async move {
        let r = operator.run(exec).await;
        outputs.close_all().await.unwrap();
        r
    });

    let empty = GraspSet {
        grasps: Vec::new(),
        tcp_in_base: Vec::new(),
        reason: Some("no valid candidate".into()),
        ..planned.clone()
    };
    feeder.send("grasps", &planned, now_ns()).await.unwrap();
    feeder
        .send("grasps", &planned, now_ns() - 10_000_000_000)
        .await
        .unwrap();
    feeder.send("grasps", &empty, now_ns()).await.unwrap();
    let unreadable = GraspSet {
        scene: "scene_0009".into(),
        ..planned.clone()
    };
    feeder.send("grasps", &unreadable, now_ns()).await.unwrap();
    feeder.send("grasps", &planned, now_ns()).await.unwrap();
    feeder.outputs_handle().close_all().await.unwrap();

    let recv = |m: Option<gasflow_node::Input>| -> ExecutionResult {
        m.expect("a result").decode().unwrap()
    };
    let first = recv(sink.recv().await.unwrap());
    eprintln!("planned set: {first:?}");
    assert_eq!(
        (first.scene.as_str(), first.frame_index),
        ("scene_0000", planned.frame_index)
    );
    assert!(SIM_OUTCOMES.contains(&first.outcome.as_str()), "{first:?}");
    assert_eq!(first.success, first.outcome == "success");
    let rank = first.grasp_rank.expect("a grasp was simulated");
    assert!(rank < planned.grasps.len() as u32 && rank < 3, "{first:?}");
    assert!(
        first.detail.contains(&format!("rank {rank}:")),
        "{}",
        first.detail
    );
    // Grasps planned on the true grip mask of a clean render land on the grip.
    assert!(
        first.success,
        "the best of {} grasps failed in simulation: {first:?}",
        planned.grasps.len()
    );

    let stale = recv(sink.recv().await.unwrap());
    assert_eq!(
        (stale.outcome.as_str(), stale.success, stale.grasp_rank),
        ("refused", false, None),
        "{stale:?}"
    );
    assert!(stale.detail.contains("time-to-live"), "{}", stale.detail);

    let none = recv(sink.recv().await.unwrap());
    assert_eq!(
        (none.outcome.as_str(), none.success, none.grasp_rank),
        ("no_grasp", false, None),
        "{none:?}"
    );
    assert!(
        none.detail.contains("no valid candidate"),
        "{}",
        none.detail
    );

    let failed = recv(sink.recv().await.unwrap());
    assert_eq!(
        (
            failed.scene.as_str(),
            failed.outcome.as_str(),
            failed.grasp_rank
        ),
        ("scene_0009", "error", None),
        "{failed:?}"
    );
    assert!(failed.detail.contains("scene_0009"), "{}", failed.detail);
    let again = recv(sink.recv().await.unwrap());
    assert_eq!(
        (again.scene.as_str(), again.success),
        ("scene_0000", true),
        "{again:?}"
    );

    assert!(
        sink.recv().await.unwrap().is_none(),
        "the executor closes its output when its input closes"
    );
    task.await.unwrap().unwrap();
    eprintln!("whole test {:?}", t0.elapsed());
}

/// A grasp with identity rotation (approach along the camera's x) at `p`, camera frame.
fn grasp_at(p: [f64; 3]) -> [f32; 17] {
    let mut a = [0.0f32; 17];
    a[0] = 0.9;
    a[1] = 0.05;
    a[2] = 0.02;
    a[3] = 0.02;
    for i in 0..3 {
        a[4 + 4 * i] = 1.0;
    }
    a[13..16].copy_from_slice(&[p[0] as f32, p[1] as f32, p[2] as f32]);
    a[16] = -1.0;
    a
}

/// A TCP inside the default workspace (the safety check only looks at `tcp_in_base`).
const SAFE_TCP: [f64; 16] = [
    1.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.2, 0.0, 0.0, 0.0, 1.0,
];

#[test]
fn hand_made_grasps_get_the_outcome_their_geometry_implies() {
    let tiny = generate_tiny_scene();
    let settings = SimSettings {
        kind: ObjectKind::Drill,
        part: 0,
        friction: 0.6,
        attempts: 1,
        safety: SafetyConfig::default(),
        hand: PandaHand::default(),
    };
    let geometry = SceneGeometry::open(&tiny.scene_dir, "kinect", true).unwrap();
    let mut ex = SimExecutor::new(geometry, settings.clone());
    let now = now_ns();
    let set = |a: [f32; 17]| GraspSet {
        scene: "scene_0000".into(),
        frame_index: 1,
        task: None,
        grasps: vec![a],
        tcp_in_base: vec![SAFE_TCP],
        reason: None,
    };

    // In the air between the camera and the table: the jaws close on nothing.
    let r = ex.execute(&set(grasp_at([0.0, 0.0, 0.1])), now, now);
    assert_eq!(
        (r.outcome.as_str(), r.grasp_rank, r.success),
        ("no_contact", Some(0), false),
        "{r:?}"
    );

    // Inside the table top, near a corner: the hand collides.
    let cam = tiny.scene.camera.pose(1).unwrap();
    let camera_from_table = rigid_inverse(&pose4(&cam));
    let p = [0.45, 0.45, -0.02];
    let q: Vec<f64> = (0..3)
        .map(|i| {
            (0..3).map(|k| camera_from_table[i][k] * p[k]).sum::<f64>() + camera_from_table[i][3]
        })
        .collect();
    let r = ex.execute(&set(grasp_at([q[0], q[1], q[2]])), now, now);
    assert_eq!(r.outcome, "collision", "{r:?}");
    assert!(r.detail.contains("collides"), "{}", r.detail);
    assert_eq!(ex.geometry.cached_models(), 2, "each model is read once");

    // Without the table the same grasp sits in free space or inside nothing.
    let mut no_table = SimExecutor::new(
        SceneGeometry::open(&tiny.scene_dir, "kinect", false).unwrap(),
        settings.clone(),
    );
    let r = no_table.execute(&set(grasp_at([q[0], q[1], q[2]])), now, now);
    assert_ne!(r.outcome, "collision", "{r:?}");

    // A set of another scene, a frame the scene does not have, a malformed grasp.
    let mut other = set(grasp_at([0.0, 0.0, 0.1]));
    other.scene = "scene_0042".into();
    assert_eq!(ex.execute(&other, now, now).outcome, "error");
    let mut missing = set(grasp_at([0.0, 0.0, 0.1]));
    missing.frame_index = 7;
    let r = ex.execute(&missing, now, now);
    assert_eq!(r.outcome, "error");
    assert!(r.detail.contains("0007.xml"), "{}", r.detail);
    let mut bad = grasp_at([0.0, 0.0, 0.1]);
    bad[4] = 3.0;
    let r = ex.execute(&set(bad), now, now);
    assert_eq!(r.outcome, "refused");
    assert!(r.detail.contains("not a rotation"), "{}", r.detail);

    // A kind the scene does not hold.
    let mut mugs = SimExecutor::new(
        SceneGeometry::open(&tiny.scene_dir, "kinect", true).unwrap(),
        SimSettings {
            kind: ObjectKind::Mug,
            part: 1,
            ..settings
        },
    );
    assert_eq!(
        mugs.execute(&set(grasp_at([0.0, 0.0, 0.1])), now, now)
            .outcome,
        "no_target"
    );
}

#[test]
fn params_are_checked_without_touching_files() {
    let build = |y: &str| {
        (SPEC.build)(&marked_yaml::parse_yaml(0, y).unwrap())
            .err()
            .map(|e| e.message)
    };
    assert_eq!(build("scene: nowhere/scene_0000\nkind: drill\n"), None);
    assert!(
        build("scene: s\nkind: drill\npart: handle\n")
            .unwrap()
            .contains("no part `handle`")
    );
    assert!(
        build("scene: s\nkind: can\n")
            .unwrap()
            .contains("no grasp part")
    );
    assert!(
        build("scene: s\nkind: drill\nattempts: 0\n")
            .unwrap()
            .contains("attempts")
    );
    assert!(
        build("scene: s\nkind: drill\nfriction: -1\n")
            .unwrap()
            .contains("friction")
    );
    assert!(
        build("scene: s\nkind: drill\nsafety: { ttl_s: 0 }\n")
            .unwrap()
            .contains("ttl_s")
    );
    assert!(
        build("scene: s\nkind: drill\nsafety: { ttl: 1 }\n")
            .unwrap()
            .contains("ttl")
    );
    assert!(
        build("scene: s\nkind: drill\nspeed: 1\n")
            .unwrap()
            .contains("speed")
    );
    assert!(build("kind: drill\n").unwrap().contains("scene"));
    // The README's example params.
    let readme = "{ scene: out/demo/graspnet/scenes/scene_0000, kind: drill, part: grip,\n  safety: { workspace_min: [-1, -1, 0], workspace_max: [1, 1, 1.5] } }";
    assert_eq!(build(readme), None);
    assert!(
        build("scene: s\nkind: drill\nsafety: { workspace_min: [1, 0, 0], workspace_max: [0, 1, 1] }\n")
            .unwrap()
            .contains("workspace_min")
    );
}

#[test]
fn planned_grasps_succeed_on_their_part_and_only_there() {
    let tiny = generate_tiny_scene();
    let planned = plan_frame(&tiny, 0, 10);
    assert!(!planned.grasps.is_empty(), "{:?}", planned.reason);
    let settings = SimSettings {
        kind: ObjectKind::Drill,
        part: 0,
        friction: 0.6,
        attempts: 1,
        safety: SafetyConfig::default(),
        hand: PandaHand::default(),
    };
    let executor = |s: SimSettings| {
        SimExecutor::new(
            SceneGeometry::open(&tiny.scene_dir, "kinect", true).unwrap(),
            s,
        )
    };
    let mut grip = executor(settings.clone());
    let mut body = executor(SimSettings {
        part: 1,
        ..settings.clone()
    });
    let mut strict = executor(SimSettings {
        friction: 0.001,
        ..settings.clone()
    });
    let now = now_ns();
    let mut successes = 0;
    for i in 0..planned.grasps.len() {
        let one = GraspSet {
            grasps: vec![planned.grasps[i]],
            tcp_in_base: vec![planned.tcp_in_base[i]],
            ..planned.clone()
        };
        let on_grip = grip.execute(&one, now, now);
        assert!(
            SIM_OUTCOMES.contains(&on_grip.outcome.as_str()),
            "{on_grip:?}"
        );
        if on_grip.success {
            successes += 1;
            // The same grasp does not hold the drill's body, nor at (almost) no friction.
            let on_body = body.execute(&one, now, now);
            assert_eq!(on_body.outcome, "off_target", "{on_body:?}");
            let r = strict.execute(&one, now, now);
            assert_eq!(r.outcome, "no_closure", "{r:?}");
        }
    }
    eprintln!(
        "{successes} of {} planned grasps succeed in simulation",
        planned.grasps.len()
    );
    assert!(
        successes * 2 >= planned.grasps.len(),
        "{successes} of {}",
        planned.grasps.len()
    );

    // What execute/ros2 would send for this set: the best grasp's TCP in the base frame.
    let cfg = gasflow_execute::Ros2Config::default();
    let sent = gasflow_execute::ros2_payloads(&planned, now, now, &cfg).unwrap();
    let pose = gasflow_execute::ros2::PoseStamped::from_cdr(&sent.payloads[0].1).unwrap();
    let t = planned.tcp_in_base[sent.rank as usize];
    assert_eq!(pose.position, [t[3], t[7], t[11]]);
}
