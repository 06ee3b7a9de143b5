//! `fewshot/segment` over a real Zenoh session: demonstrations adapt a meta-checkpoint, then
//! every frame gets a predicted mask with its probability; it ends when its inputs close.

use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_fewshot::synthetic::{SyntheticTasks, generate_tasks};
use gasflow_fewshot::{Device, MetaLearner, TrainConfig, UNetConfig, checkpoint};
use gasflow_node::{NodeWiring, declare_node, now_ns};
use gasflow_schemas::{AdaptationState, AdaptationStatus, Demonstration, Frame, Mask, MessageKind};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn adapts_on_demonstrations_and_predicts_frames() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = TrainConfig::default();
    config.model = UNetConfig::new().with_base_width(4).with_depth(2);
    config.reptile.image_size = 32;
    config.reptile.test_image_size = 32;
    let learner = MetaLearner::new(config, &Device::flex()).unwrap();
    checkpoint::save(&learner, dir.path()).unwrap();

    let task = &generate_tasks(
        &SyntheticTasks {
            tasks: 1,
            images_per_task: 4,
            size: 32,
        },
        3,
    )[0];
    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();
    let w = |id: &str, i: &[(&str, &str, &str)], o: &[(&str, MessageKind)]| {
        NodeWiring::new("fewshot-test", id, i, o)
    };
    let (feeder, _t1) = declare_node(
        &session,
        &w(
            "feeder",
            &[],
            &[
                ("frame", MessageKind::Frame),
                ("demo", MessageKind::Demonstration),
            ],
        ),
    )
    .await
    .unwrap();
    let (node, _t2) = declare_node(
        &session,
        &w(
            "segment",
            &[
                ("frame", "feeder", "frame"),
                ("demonstration", "feeder", "demo"),
            ],
            &[
                ("mask", MessageKind::Mask),
                ("status", MessageKind::AdaptationStatus),
            ],
        ),
    )
    .await
    .unwrap();
    let (mut sink, _t3) = declare_node(&session, &w("sink", &[("mask", "segment", "mask")], &[]))
        .await
        .unwrap();
    let (mut statuses, _t4) = declare_node(
        &session,
        &w("status-sink", &[("status", "segment", "status")], &[]),
    )
    .await
    .unwrap();
    let yaml = format!("checkpoint: {}\nsteps: 3\n", dir.path().display());
    let operator = (gasflow_segment::segment_operator::SPEC.build)(
        &marked_yaml::parse_yaml(0, &yaml).unwrap(),
    )
    .unwrap();
    let outputs = node.outputs_handle();
    let running = tokio::spawn(async move {
        let r = operator.run(node).await;
        outputs.close_all().await.unwrap();
        r
    });

    let frame = |index: u32| Frame {
        scene: "synthetic".into(),
        camera: "kinect".into(),
        index,
        width: 32,
        height: 32,
        rgb: Buffer::from_vec(task.images[index as usize].as_raw().clone()),
        depth: ScalarBuffer::from(vec![0u16; 32 * 32]),
        depth_scale: 1000.0,
        intrinsics: [30.0, 0.0, 16.0, 0.0, 30.0, 16.0, 0.0, 0.0, 1.0],
        extrinsics: std::array::from_fn(|k| if k % 5 == 0 { 1.0 } else { 0.0 }),
    };
    // A frame before any demonstration: nothing to predict with yet, and frame 2 (newer)
    // replaces it as the one that waits for the first model.
    feeder.send("frame", &frame(3), now_ns()).await.unwrap();
    // A demonstration with an empty mask is refused with a status, not learned from.
    let empty = Demonstration {
        task: "grip".into(),
        id: "empty".into(),
        scene: "synthetic".into(),
        frame_index: 0,
        width: 32,
        height: 32,
        rgb: task.images[0].as_raw().clone(),
        mask: vec![0; 32 * 32],
        clicks: Vec::new(),
        accepted_ns: now_ns(),
    };
    feeder.send("demo", &empty, now_ns()).await.unwrap();
    for i in 0..2 {
        let demo = Demonstration {
            task: "grip".into(),
            id: format!("d{i}"),
            scene: "synthetic".into(),
            frame_index: i,
            width: 32,
            height: 32,
            rgb: task.images[i as usize].as_raw().clone(),
            mask: task.masks[i as usize].as_raw().clone(),
            clicks: Vec::new(),
            accepted_ns: now_ns(),
        };
        feeder.send("demo", &demo, now_ns()).await.unwrap();
    }
    // Arrives before or during the first adaptation (frames and demonstrations travel on
    // different keys): it waits for the model, then is predicted.
    feeder.send("frame", &frame(2), now_ns()).await.unwrap();

    let mask: Mask = sink
        .recv()
        .await
        .unwrap()
        .expect("a predicted mask")
        .decode()
        .unwrap();
    assert_eq!(
        (
            mask.frame_index,
            mask.width,
            mask.height,
            mask.task.as_deref()
        ),
        (2, 32, 32, Some("grip"))
    );
    assert_eq!(mask.probability.as_ref().map(Vec::len), Some(32 * 32));
    assert!(mask.mask.iter().all(|&v| v == 0 || v == 255));

    // On demand, over `rpc/predict`: a frame in, a mask out; an unknown task is an error.
    let key = gasflow_schemas::keys::rpc("fewshot-test", "segment", "predict");
    let ask = |selector: String| {
        let session = session.clone();
        let payload = gasflow_schemas::encode(&frame(1));
        async move {
            let replies = session.get(selector).payload(payload).await.unwrap();
            let reply = replies.recv_async().await.expect("one reply");
            reply
                .into_result()
                .map(|s| s.payload().to_bytes().into_owned())
        }
    };
    let answered: Mask =
        gasflow_schemas::decode(Buffer::from_vec(ask(key.clone()).await.expect("a mask"))).unwrap();
    assert_eq!(
        (answered.frame_index, answered.task.as_deref()),
        (1, Some("grip"))
    );
    let refused = ask(format!("{key}?task=racket"))
        .await
        .expect_err("not adapted");
    let text = String::from_utf8(refused.payload().to_bytes().into_owned()).unwrap();
    assert!(text.contains("task `racket` is not adapted"), "{text}");

    feeder.outputs_handle().close_all().await.unwrap();
    // Statuses: the refusal, then adapting on 1 demonstration; the second demonstration came
    // during that adaptation, so once it ends (adapted on 1) it adapts again on 2.
    let mut seen = Vec::new();
    while let Some(input) = statuses.recv().await.unwrap() {
        let s: AdaptationStatus = input.decode().unwrap();
        assert_eq!(s.task, "grip");
        seen.push((s.state, s.demonstrations));
        if s.state == AdaptationState::Adapted {
            assert_eq!(s.steps, 3);
            assert!(s.loss.is_some_and(f32::is_finite) && s.seconds.is_some());
        }
    }
    use AdaptationState::*;
    assert_eq!(
        seen,
        vec![
            (Failed, 0),
            (Adapting, 1),
            (Adapted, 1),
            (Adapting, 2),
            (Adapted, 2)
        ]
    );
    assert!(
        sink.recv().await.unwrap().is_none(),
        "one mask: only the newest frame waits for the first model"
    );
    running.await.unwrap().unwrap();
}
