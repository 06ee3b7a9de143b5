//! The cloud-edge deployment's router, as shipped (`deploy/cloud-edge/router.json5`, run by
//! `gasflow router`), with the certificates `deploy/make-certs.sh` makes, on loopback: who may
//! connect, and who is heard. The sessions are the machines' shipped client configurations
//! (`deploy/cloud-edge/*.json5`) with only the certificate paths and the router's port
//! rewritten. The dataflow across network namespaces, with a link cut, is in
//! `shipped_dataflows.rs`.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::*;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A shipped file of `deploy/cloud-edge/`, with the certificates in `pki` and every endpoint
/// on `port` of 127.0.0.1.
fn shipped_config(name: &str, pki: &Path, port: u16) -> String {
    let text = std::fs::read_to_string(repo().join("deploy/cloud-edge").join(name)).unwrap();
    text.replace("secrets/pki/", &format!("{}/", pki.display()))
        .replace("tls/0.0.0.0:7447", &format!("tls/127.0.0.1:{port}"))
        .replace("tls/localhost:7447", &format!("tls/127.0.0.1:{port}"))
}

/// The router, up and listening.
struct Router {
    child: Child,
    log: PathBuf,
}

impl Router {
    fn start(dir: &Path, pki: &Path, port: u16) -> Router {
        let config = dir.join("router.json5");
        std::fs::write(&config, shipped_config("router.json5", pki, port)).unwrap();
        let log = dir.join("router.log");
        let mut child = gasflow()
            .args(["router", "--config"])
            .arg(&config)
            .stderr(std::fs::File::create(&log).unwrap())
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let start = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            if let Some(status) = child.try_wait().unwrap() {
                panic!(
                    "the router ended ({status}): {}",
                    std::fs::read_to_string(&log).unwrap()
                );
            }
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "the router does not listen"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Router { child, log }
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A machine's shipped client configuration, as identity `who` (its certificate in `pki`),
/// giving up after 3 s instead of waiting for the router forever.
fn client(who: &str, pki: &Path, port: u16) -> zenoh::Config {
    let text = shipped_config("edge.json5", pki, port).replace(
        &format!("{}/edge.", pki.display()),
        &format!("{}/{who}.", pki.display()),
    );
    let mut config = zenoh::Config::from_json5(&text).unwrap();
    config.insert_json5("connect/timeout_ms", "3000").unwrap();
    config
        .insert_json5("connect/exit_on_failure", "true")
        .unwrap();
    config
}

async fn open(config: zenoh::Config) -> zenoh::Result<zenoh::Session> {
    zenoh::open(config).await
}

/// The payload of the messages that only show a route is up.
const PROBE: &str = "probe";

/// Puts `PROBE` (with `put`) until `sub` hears it, within 30 s, then drains what else came.
async fn routed<F: std::future::IntoFuture<Output = zenoh::Result<()>>>(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    put: impl Fn() -> F,
) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    loop {
        put().await.unwrap();
        if received(sub, Duration::from_millis(300))
            .await
            .iter()
            .any(|m| m == PROBE)
        {
            return;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "no route through the router within 30 s"
        );
    }
}

/// What a subscriber got within `wait`, as text, probes left out.
async fn heard(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    wait: Duration,
) -> Vec<String> {
    let mut got = received(sub, wait).await;
    // A probe may still arrive after its route was seen to carry one.
    got.retain(|m| m != PROBE);
    got
}

/// Every payload `sub` received within `wait`, as text.
async fn received(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    wait: Duration,
) -> Vec<String> {
    let mut got = Vec::new();
    let deadline = tokio::time::Instant::now() + wait;
    while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        got.push(s.payload().try_to_string().unwrap().into_owned());
    }
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_router_hears_each_key_only_from_the_identity_allowed_to_publish_it() {
    let dir = tempfile::tempdir().unwrap();
    let pki = dir.path().join("pki");
    make_certs(&pki, &["127.0.0.1"]);
    let port = free_port();
    let router = Router::start(dir.path(), &pki, port);

    let teach = open(client("teach", &pki, port)).await.unwrap();
    let edge = open(client("edge", &pki, port)).await.unwrap();
    let edge_bridge = open(client("edge", &pki, port)).await.unwrap();
    let compute = open(client("compute", &pki, port)).await.unwrap();

    // Frames: the teaching page hears the edge's, not a frame forged by a compute node.
    let frames = teach
        .declare_subscriber("gasflow/teach-ce/camera/frame")
        .await
        .unwrap();
    // The robot's command keys: the edge's bridge hears them, a compute node cannot subscribe.
    let at_edge = edge_bridge
        .declare_subscriber("gasflow/grasp_pose")
        .await
        .unwrap();
    let at_compute = compute
        .declare_subscriber("gasflow/grasp_pose")
        .await
        .unwrap();
    // Demonstrations: only the teaching page's reach segment.
    let demos = compute
        .declare_subscriber("gasflow/teach-ce/teach/demonstration")
        .await
        .unwrap();
    // The declarations reach the router and the other sessions in their own time (longer on a
    // loaded machine): each allowed route is probed until it carries a message.
    routed(&frames, || edge.put("gasflow/teach-ce/camera/frame", PROBE)).await;
    routed(&at_edge, || edge.put("gasflow/grasp_pose", PROBE)).await;
    routed(&demos, || {
        teach.put("gasflow/teach-ce/teach/demonstration", PROBE)
    })
    .await;

    // Each round puts the forged messages and the allowed ones, until every allowed one has been
    // heard (a put can still be lost on a loaded machine): the forged ones must never be.
    let (mut at_page, mut at_bridge, mut at_node, mut at_segment) =
        (vec![], vec![], vec![], vec![]);
    for _round in 0..5 {
        compute
            .put("gasflow/teach-ce/camera/frame", "forged by compute")
            .await
            .unwrap();
        edge.put("gasflow/teach-ce/camera/frame", "from the edge")
            .await
            .unwrap();
        edge.put("gasflow/grasp_pose", "pose from the edge")
            .await
            .unwrap();
        edge.put("gasflow/teach-ce/teach/demonstration", "forged by the edge")
            .await
            .unwrap();
        teach
            .put("gasflow/teach-ce/teach/demonstration", "from the page")
            .await
            .unwrap();
        let wait = Duration::from_secs(1);
        at_page.extend(heard(&frames, wait).await);
        at_bridge.extend(heard(&at_edge, wait).await);
        at_node.extend(heard(&at_compute, wait).await);
        at_segment.extend(heard(&demos, wait).await);
        if [&at_page, &at_bridge, &at_segment]
            .iter()
            .all(|h| !h.is_empty())
        {
            break;
        }
    }
    let only = |got: &[String], want: &str| !got.is_empty() && got.iter().all(|m| m == want);
    assert!(only(&at_page, "from the edge"), "{at_page:?}");
    assert!(only(&at_bridge, "pose from the edge"), "{at_bridge:?}");
    assert_eq!(at_node, Vec::<String>::new());
    assert!(only(&at_segment, "from the page"), "{at_segment:?}");

    // Nobody may query segment's endpoint through the router.
    let _endpoint = compute
        .declare_queryable("gasflow/teach-ce/segment/rpc/predict")
        .callback(|q| {
            tokio::spawn(async move {
                let _ = q.reply(q.key_expr().clone(), "a prediction").await;
            });
        })
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let replies = teach
        .get("gasflow/teach-ce/segment/rpc/predict")
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let mut answered = 0;
    while let Ok(reply) = replies.recv_async().await {
        answered += usize::from(reply.result().is_ok());
    }
    assert_eq!(answered, 0, "the page got a prediction through the router");

    for s in [teach, edge, edge_bridge, compute] {
        s.close().await.unwrap();
    }
    drop(router);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_without_a_certificate_of_the_deployment_cannot_connect() {
    let dir = tempfile::tempdir().unwrap();
    let pki = dir.path().join("pki");
    let rogue = dir.path().join("rogue");
    make_certs(&pki, &["127.0.0.1"]);
    make_certs(&rogue, &["127.0.0.1"]);
    let port = free_port();
    let router = Router::start(dir.path(), &pki, port);

    // A certificate named `edge`, from another CA (it trusts the real router).
    let mut forged = client("edge", &pki, port);
    for (key, file) in [
        ("connect_certificate", "edge.pem"),
        ("connect_private_key", "edge.key"),
    ] {
        let path = format!("{:?}", rogue.join(file).display().to_string());
        forged
            .insert_json5(&format!("transport/link/tls/{key}"), &path)
            .unwrap();
    }
    assert!(
        open(forged).await.is_err(),
        "a rogue CA's certificate got in"
    );

    // TLS without a client certificate.
    let mut anonymous = client("edge", &pki, port);
    for key in ["connect_certificate", "connect_private_key"] {
        anonymous
            .insert_json5(&format!("transport/link/tls/{key}"), "null")
            .unwrap();
    }
    anonymous
        .insert_json5("transport/link/tls/enable_mtls", "false")
        .unwrap();
    assert!(
        open(anonymous).await.is_err(),
        "a session without a certificate got in"
    );

    // Plain TCP on the router's port.
    let mut plain = client("edge", &pki, port);
    plain
        .insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    assert!(open(plain).await.is_err(), "a plain TCP session got in");

    // The router is still there for the machines of the deployment.
    let edge = open(client("edge", &pki, port))
        .await
        .unwrap_or_else(|e| panic!("{e}: {}", std::fs::read_to_string(&router.log).unwrap()));
    edge.close().await.unwrap();
}

#[test]
fn the_router_refuses_to_start_without_its_certificates_and_says_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("router.json5");
    std::fs::write(
        &config,
        shipped_config("router.json5", &dir.path().join("no-pki"), free_port()),
    )
    .unwrap();
    let out = gasflow()
        .args(["router", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let said = text(&out);
    assert!(
        said.contains("transport.link.tls.listen_certificate")
            && said.contains("no-pki/router.pem")
            && said.contains("deploy/make-certs.sh"),
        "{said}"
    );
}
