//! The paper model's weights (31 M parameters, 124 MB as f32) cross Zenoh intact both ways
//! the protocol sends them: a weight version fetched by a worker, and a task whose payload and
//! reply are that large (the `carried` mode's Adam state, a result). Two sessions over
//! loopback TCP; nothing may be dropped.

use std::time::Duration;

use arrow_buffer::Buffer;
use gasflow_metatrain::coordinator_operator::ask;
use gasflow_metatrain::worker_operator::fetch_weights;
use gasflow_schemas::{MetaTask, MetaTaskResult, MetaWeights};

/// f32 bytes of the paper's U-Net (REFERENCE §1: 31,037,633 parameters).
const PAPER_BYTES: usize = 31_037_633 * 4;

fn pattern(n: usize, salt: u8) -> Vec<u8> {
    (0..n).map(|i| (i % 251) as u8 ^ salt).collect()
}

async fn sessions() -> (zenoh::Session, zenoh::Session) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let a =
        zenoh::open(gasflow_node::zenoh_config("peer", &[endpoint.clone()], &[], false).unwrap())
            .await
            .unwrap();
    let b = zenoh::open(gasflow_node::zenoh_config("peer", &[], &[endpoint], false).unwrap())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    (a, b)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paper_sized_weights_and_results_arrive_whole() {
    let (coordinator, worker) = sessions().await;
    let timeout = Duration::from_secs(120);

    // A weight version served by the coordinator, fetched by the worker.
    let weights = MetaWeights {
        run: "r".into(),
        version: 3,
        config: "{}".into(),
        shards: "d".into(),
        wire: "f32".into(),
        tensors: Buffer::from_vec(pattern(PAPER_BYTES, 1)),
    };
    let encoded = gasflow_schemas::encode(&weights);
    let served = coordinator
        .declare_queryable("t/rpc/weights")
        .await
        .unwrap();
    let tasks = worker
        .declare_queryable("t/workers/w/rpc/task")
        .await
        .unwrap();
    // Let both declarations reach the other session.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let server = tokio::spawn(async move {
        let query = served.recv_async().await.unwrap();
        query
            .reply(query.key_expr().clone(), encoded)
            .await
            .unwrap();
    });
    let got = fetch_weights(&worker, "t/rpc/weights", 3, timeout)
        .await
        .unwrap();
    server.await.unwrap();
    assert_eq!(got, weights);

    // A task with a paper-sized payload, answered with a paper-sized result.
    let result = MetaTaskResult {
        run: "r".into(),
        version: 3,
        slot: 1,
        task: 9,
        loss: 0.5,
        compute_s: 1.0,
        worker: "w".into(),
        tensors: Buffer::from_vec(pattern(PAPER_BYTES, 2)),
    };
    let reply = gasflow_schemas::encode(&result);
    let answering = tokio::spawn(async move {
        let query = tasks.recv_async().await.unwrap();
        let payload = query.payload().unwrap().to_bytes().into_owned();
        let task: MetaTask = gasflow_schemas::decode(Buffer::from_vec(payload)).unwrap();
        query.reply(query.key_expr().clone(), reply).await.unwrap();
        task
    });
    let task = MetaTask {
        run: "r".into(),
        version: 3,
        slot: 1,
        task: 9,
        seed: 4,
        adam: Some(Buffer::from_vec(pattern(PAPER_BYTES, 3))),
    };
    let (back, bytes) = ask(&coordinator, "t/workers/w/rpc/task", &task, timeout)
        .await
        .unwrap();
    assert!(bytes > 2 * PAPER_BYTES as u64);
    assert_eq!(answering.await.unwrap(), task);
    assert_eq!(back, result);
}
