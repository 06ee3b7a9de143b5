//! The `teach/web` operator over a real in-process Zenoh session: a frame and a prediction come
//! in, the teacher reviews and accepts over HTTP, the demonstration is in the task store and
//! arrives on the `demonstration` output; closing the inputs stops the HTTP server.

use std::time::{Duration, Instant};

use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_node::{NodeWiring, declare_node, now_ns};
use gasflow_schemas::{AdaptationStatus, Demonstration, Frame, Mask, MessageKind};
use gasflow_teach::web::SessionState;
use gasflow_teach::web::task_name::TaskName;
use gasflow_teach::web_operator::{Params, run_on};
use gasflow_teach::{SegmenterConfig, TaskStore};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

const TOKEN: &str = "operator-test-token-0123456789";
const DATAFLOW: &str = "teach-operator-test";

fn inside(x: u32, y: u32) -> bool {
    (30..66).contains(&x) && (16..48).contains(&y)
}

/// A red square on a grey background, 96 x 64.
fn frame(index: u32) -> Frame {
    let (w, h) = (96u32, 64u32);
    let mut rgb: Vec<u8> = Vec::new();
    for y in 0..h {
        for x in 0..w {
            rgb.extend_from_slice(if inside(x, y) {
                &[210, 30, 30]
            } else {
                &[120, 120, 120]
            });
        }
    }
    Frame {
        scene: "scene_0003".into(),
        camera: "kinect".into(),
        index,
        width: w,
        height: h,
        rgb: Buffer::from_vec(rgb),
        depth: ScalarBuffer::from(vec![700u16; (w * h) as usize]),
        depth_scale: 1000.0,
        intrinsics: [500.0, 0.0, 48.0, 0.0, 500.0, 32.0, 0.0, 0.0, 1.0],
        extrinsics: std::array::from_fn(|i| if i % 5 == 0 { 1.0 } else { 0.0 }),
    }
}

struct Reply {
    status: u16,
    body: Vec<u8>,
}

async fn request(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    body: Option<&str>,
) -> std::io::Result<Reply> {
    let mut s = tokio::net::TcpStream::connect(addr).await?;
    let body = body.unwrap_or("");
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).await?;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a header block");
    let status = String::from_utf8_lossy(&raw[..split])
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    Ok(Reply {
        status,
        body: raw[split + 4..].to_vec(),
    })
}

/// Retries `path` until it answers 200 (the inputs travel through Zenoh first).
async fn until_ok(addr: std::net::SocketAddr, method: &str, path: &str) -> SessionState {
    let start = Instant::now();
    loop {
        let r = request(addr, method, path, None).await.unwrap();
        if r.status == 200 {
            return serde_json::from_slice(&r.body).unwrap();
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "{path}: {} {}",
            r.status,
            String::from_utf8_lossy(&r.body)
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn wiring(id: &str, inputs: &[(&str, &str, &str)], outputs: &[(&str, MessageKind)]) -> NodeWiring {
    NodeWiring::new(DATAFLOW, id, inputs, outputs)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stores_then_publishes_and_stops_when_the_inputs_close() {
    let session = zenoh::open(gasflow_node::loopback_config()).await.unwrap();

    let (camera, _t1) = declare_node(
        &session,
        &wiring("camera", &[], &[("frame", MessageKind::Frame)]),
    )
    .await
    .unwrap();
    let (segment, _t2) = declare_node(
        &session,
        &wiring("segment", &[], &[("mask", MessageKind::Mask)]),
    )
    .await
    .unwrap();
    let (fewshot, _t5) = declare_node(
        &session,
        &wiring("fewshot", &[], &[("status", MessageKind::AdaptationStatus)]),
    )
    .await
    .unwrap();
    let teach_wiring = wiring(
        "teach",
        &[
            ("frame", "camera", "frame"),
            ("prediction", "segment", "mask"),
            ("status", "fewshot", "status"),
        ],
        &[("demonstration", MessageKind::Demonstration)],
    );
    let (teach, _t3) = declare_node(&session, &teach_wiring).await.unwrap();
    let (mut sink, _t4) = declare_node(
        &session,
        &wiring("sink", &[("demonstration", "teach", "demonstration")], &[]),
    )
    .await
    .unwrap();

    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("tasks");
    let params = Params {
        listen: "127.0.0.1:0".parse().unwrap(),
        store: store_dir.clone(),
        tokens_file: None,
        tokens: vec![TOKEN.into()],
        max_body_bytes: 16 * 1024,
        segmenter: SegmenterConfig::default(),
        tls: None,
        sessions: Default::default(),
        http: Default::default(),
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let operator = tokio::spawn(run_on(params, teach, listener));

    camera.send("frame", &frame(5), now_ns()).await.unwrap();
    until_ok(addr, "GET", "/api/state").await;
    // The model's prediction on that frame: the square, as a probability.
    let probability: Vec<u8> = (0..96 * 64)
        .map(|i| if inside(i % 96, i / 96) { 220 } else { 20 })
        .collect();
    let prediction = Mask {
        scene: "scene_0003".into(),
        frame_index: 5,
        task: Some("cup_handle".into()),
        width: 96,
        height: 64,
        mask: probability
            .iter()
            .map(|&p| if p > 127 { 255 } else { 0 })
            .collect(),
        probability: Some(probability),
    };
    segment.send("mask", &prediction, now_ns()).await.unwrap();
    let review = until_ok(addr, "POST", "/api/review").await;
    assert!(review.reviewing);
    assert_eq!(review.prediction_task.as_deref(), Some("cup_handle"));
    assert!((1000..1300).contains(&review.area), "area {}", review.area);

    // A fix with a click, then accept: stored, then published, then acknowledged.
    let r = request(
        addr,
        "POST",
        "/api/click",
        Some(r#"{"x":5,"y":5,"positive":false}"#),
    )
    .await
    .unwrap();
    assert_eq!(r.status, 200);
    let r = request(
        addr,
        "POST",
        "/api/accept",
        Some(r#"{"task":"cup_handle"}"#),
    )
    .await
    .unwrap();
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let accepted: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    assert_eq!(
        (
            accepted["stored"].as_bool(),
            accepted["published"].as_bool()
        ),
        (Some(true), Some(true))
    );
    let id = accepted["id"].as_str().unwrap().to_string();

    let store = TaskStore::open(&store_dir).unwrap();
    let stored = store
        .read(&TaskName::parse("cup_handle").unwrap(), &id)
        .unwrap();
    let input = tokio::time::timeout(Duration::from_secs(10), sink.recv())
        .await
        .expect("a demonstration")
        .unwrap()
        .unwrap();
    let published: Demonstration = input.decode().unwrap();
    assert_eq!(published, stored);
    assert_eq!(
        (published.scene.as_str(), published.frame_index),
        ("scene_0003", 5)
    );
    assert_eq!(published.rgb, frame(5).rgb.as_slice());
    assert_eq!(published.clicks.len(), 1);

    let tasks = request(addr, "GET", "/api/tasks", None).await.unwrap();
    let tasks: serde_json::Value = serde_json::from_slice(&tasks.body).unwrap();
    assert_eq!(tasks["tasks"][0]["demonstrations"], 1);
    assert_eq!(tasks["tasks"][0]["adaptation"]["state"], "not_adapted");

    // The few-shot side reports its adaptation: the task list shows it.
    let status = AdaptationStatus::failed("cup_handle", 1, "out of memory", now_ns());
    fewshot.send("status", &status, now_ns()).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let tasks = request(addr, "GET", "/api/tasks", None).await.unwrap();
        let tasks: serde_json::Value = serde_json::from_slice(&tasks.body).unwrap();
        let adaptation = &tasks["tasks"][0]["adaptation"];
        if adaptation["state"] == "failed" {
            assert_eq!(adaptation["reason"], "out of memory");
            assert_eq!(adaptation["demonstrations"], 1);
            break;
        }
        assert!(Instant::now() < deadline, "no adaptation status: {tasks}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    // End of both input streams: the operator stops its server and returns.
    camera.outputs_handle().close_all().await.unwrap();
    segment.outputs_handle().close_all().await.unwrap();
    fewshot.outputs_handle().close_all().await.unwrap();
    tokio::time::timeout(Duration::from_secs(15), operator)
        .await
        .expect("the operator returned")
        .unwrap()
        .unwrap();
    assert!(
        request(addr, "GET", "/api/state", None).await.is_err(),
        "the HTTP server is down"
    );
    drop(sink);
    session.close().await.unwrap();
}
