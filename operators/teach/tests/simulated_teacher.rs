//! `teach/simulated` over a real in-process Zenoh session: frames and ground-truth masks come
//! in either order; the first two matched pairs become demonstrations (clicked with the click
//! protocol), later ones are ignored, and the operator ends when its inputs close.

use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_node::{NodeWiring, declare_node, now_ns};
use gasflow_schemas::{Demonstration, Frame, Mask, MessageKind};

const W: u32 = 64;
const H: u32 = 48;

fn inside(x: u32, y: u32) -> bool {
    (20..44).contains(&x) && (16..32).contains(&y)
}

fn frame(index: u32) -> Frame {
    let mut rgb: Vec<u8> = Vec::new();
    for y in 0..H {
        for x in 0..W {
            rgb.extend_from_slice(if inside(x, y) {
                &[200, 30, 30]
            } else {
                &[90, 90, 90]
            });
        }
    }
    Frame {
        scene: "scene_0001".into(),
        camera: "kinect".into(),
        index,
        width: W,
        height: H,
        rgb: Buffer::from_vec(rgb),
        depth: ScalarBuffer::from(vec![700u16; (W * H) as usize]),
        depth_scale: 1000.0,
        intrinsics: [300.0, 0.0, 32.0, 0.0, 300.0, 24.0, 0.0, 0.0, 1.0],
        extrinsics: std::array::from_fn(|i| if i % 5 == 0 { 1.0 } else { 0.0 }),
    }
}

fn truth(index: u32) -> Mask {
    Mask {
        scene: "scene_0001".into(),
        frame_index: index,
        task: Some("grip".into()),
        width: W,
        height: H,
        mask: (0..H)
            .flat_map(|y| (0..W).map(move |x| if inside(x, y) { 255 } else { 0 }))
            .collect(),
        probability: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teaches_the_first_matched_frames() {
    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();
    let w = |id: &str, i: &[(&str, &str, &str)], o: &[(&str, MessageKind)]| {
        NodeWiring::new("simulated-teacher-test", id, i, o)
    };
    let (feeder, _t1) = declare_node(
        &session,
        &w(
            "feeder",
            &[],
            &[("frame", MessageKind::Frame), ("truth", MessageKind::Mask)],
        ),
    )
    .await
    .unwrap();
    let (node, _t2) = declare_node(
        &session,
        &w(
            "teacher",
            &[("frame", "feeder", "frame"), ("truth", "feeder", "truth")],
            &[("demonstration", MessageKind::Demonstration)],
        ),
    )
    .await
    .unwrap();
    let (mut sink, _t3) = declare_node(
        &session,
        &w("sink", &[("demo", "teacher", "demonstration")], &[]),
    )
    .await
    .unwrap();
    let operator = (gasflow_teach::simulated_operator::SPEC.build)(
        &marked_yaml::parse_yaml(0, "task: grip\ndemonstrations: 2\n").unwrap(),
    )
    .unwrap();
    let outputs = node.outputs_handle();
    let running = tokio::spawn(async move {
        let r = operator.run(node).await;
        outputs.close_all().await.unwrap();
        r
    });
    // Frame first, then its mask; mask first, then its frame; a third pair is one too many.
    feeder.send("frame", &frame(0), now_ns()).await.unwrap();
    feeder.send("truth", &truth(0), now_ns()).await.unwrap();
    feeder.send("truth", &truth(1), now_ns()).await.unwrap();
    feeder.send("frame", &frame(1), now_ns()).await.unwrap();
    feeder.send("frame", &frame(2), now_ns()).await.unwrap();
    feeder.send("truth", &truth(2), now_ns()).await.unwrap();
    feeder.outputs_handle().close_all().await.unwrap();

    let mut taught = Vec::new();
    while let Some(input) = sink.recv().await.unwrap() {
        let d: Demonstration = input.decode().unwrap();
        assert_eq!((d.task.as_str(), d.width, d.height), ("grip", W, H));
        assert!(!d.clicks.is_empty() && d.clicks[0].positive);
        let truth = truth(d.frame_index).mask;
        let inter = d
            .mask
            .iter()
            .zip(&truth)
            .filter(|(a, b)| **a != 0 && **b != 0)
            .count();
        let union = d
            .mask
            .iter()
            .zip(&truth)
            .filter(|(a, b)| **a != 0 || **b != 0)
            .count();
        assert!(inter as f64 >= 0.9 * union as f64, "IoU {inter}/{union}");
        taught.push(d.frame_index);
    }
    running.await.unwrap().expect("the operator ends cleanly");
    taught.sort_unstable();
    assert_eq!(taught, vec![0, 1]);
}
