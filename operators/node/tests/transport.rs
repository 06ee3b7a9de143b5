//! A node's inputs over a real Zenoh session on loopback: only the upstream its wiring names is
//! heard, and an upstream that vanishes is waited for (`upstream_grace`) before the node fails.

use std::time::Duration;

use gasflow_node::{NodeError, NodeWiring, declare_node, loopback_config};
use gasflow_schemas::{ExecutionResult, Header, MessageKind, encode, keys};

const DF: &str = "transport-test";

fn result(frame_index: u32) -> ExecutionResult {
    ExecutionResult {
        scene: "scene_0000".into(),
        frame_index,
        grasp_rank: None,
        success: false,
        outcome: "no_grasp".into(),
        detail: String::new(),
    }
}

fn producer() -> NodeWiring {
    NodeWiring::new(
        DF,
        "robot",
        &[],
        &[("result", MessageKind::ExecutionResult)],
    )
}

fn consumer(grace: Duration) -> NodeWiring {
    let mut w = NodeWiring::new(DF, "record", &[("results", "robot", "result")], &[]);
    w.upstream_grace = grace;
    w
}

async fn next(node: &mut gasflow_node::Node) -> Result<Option<u32>, NodeError> {
    match tokio::time::timeout(Duration::from_secs(10), node.recv()).await {
        Ok(r) => r.map(|i| i.map(|i| i.decode::<ExecutionResult>().unwrap().frame_index)),
        Err(_) => panic!("nothing within 10 s"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_or_an_end_of_stream_from_another_producer_is_ignored() {
    let session = zenoh::open(loopback_config()).await.unwrap();
    let (mut record, _t1) = declare_node(&session, &consumer(Duration::from_secs(2)))
        .await
        .unwrap();
    let (robot, _t2) = declare_node(&session, &producer()).await.unwrap();
    let key = keys::output(DF, "robot", "result");
    // Someone else, on the robot's key: a forged result, then a forged end of stream.
    for (kind, payload) in [
        (
            Some(MessageKind::ExecutionResult),
            encode(&result(666)).as_slice().to_vec(),
        ),
        (None, Vec::new()),
    ] {
        let header = Header {
            sequence: 0,
            capture_time_ns: 1,
            producer: "intruder".into(),
            kind,
            end_of_stream: kind.is_none(),
        };
        session
            .put(&key, payload)
            .attachment(header.to_bytes())
            .await
            .unwrap();
    }
    robot.send("result", &result(1), 2).await.unwrap();
    assert_eq!(next(&mut record).await.unwrap(), Some(1));
    robot.outputs_handle().close_all().await.unwrap();
    assert_eq!(next(&mut record).await.unwrap(), None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upstream_back_within_the_grace_is_taken_back_and_counted() {
    let session = zenoh::open(loopback_config()).await.unwrap();
    let (mut record, _t1) = declare_node(&session, &consumer(Duration::from_secs(3)))
        .await
        .unwrap();
    let mut returns = record.upstream_returns();
    let (robot, token) = declare_node(&session, &producer()).await.unwrap();
    robot.send("result", &result(1), 2).await.unwrap();
    assert_eq!(next(&mut record).await.unwrap(), Some(1));

    // The robot's token goes (its link dropped) and comes back a second later.
    drop(token);
    tokio::time::sleep(Duration::from_secs(1)).await;
    let _back = session
        .liveliness()
        .declare_token(keys::liveliness(DF, "robot"))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    robot.send("result", &result(2), 3).await.unwrap();
    assert_eq!(next(&mut record).await.unwrap(), Some(2));
    assert_eq!(*returns.borrow_and_update(), 1, "the return is counted");
    // Past the grace nothing fails: the confirmation of the loss is stale.
    let quiet = tokio::time::timeout(Duration::from_secs(4), record.recv()).await;
    assert!(
        quiet.is_err(),
        "the node ended or failed: {:?}",
        quiet.map(|r| r.map(|i| i.is_some()))
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upstream_gone_longer_than_the_grace_fails_the_node_with_its_name() {
    let session = zenoh::open(loopback_config()).await.unwrap();
    let (mut record, _t1) = declare_node(&session, &consumer(Duration::from_millis(500)))
        .await
        .unwrap();
    let (robot, token) = declare_node(&session, &producer()).await.unwrap();
    robot.send("result", &result(1), 2).await.unwrap();
    assert_eq!(next(&mut record).await.unwrap(), Some(1));
    drop(token);
    match next(&mut record).await {
        Err(NodeError::UpstreamVanished { upstream, ports }) => {
            assert_eq!(
                (upstream.as_str(), ports.as_str()),
                ("robot", "input `results`")
            )
        }
        other => panic!("{other:?}"),
    }
}
