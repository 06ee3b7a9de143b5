//! Two nodes of one dataflow talking over Zenoh, as two machines would, in one process: an "edge"
//! session listens on a loopback TCP port, a "compute" session connects to it. The `sender` node
//! (on edge) waits until the `receiver` node (on compute) is alive, sends three masks and ends
//! its stream; the receiver prints each message with its header, then sees the end of stream.
//!
//! `cargo run -p gasflow-node --example two_nodes`

use std::time::Duration;

use anyhow::Context;
use gasflow_node::{NodeWiring, declare_node, now_ns, zenoh_config};
use gasflow_schemas::{Mask, MessageKind, keys};
use zenoh::sample::SampleKind;

const DATAFLOW: &str = "two-nodes";
const MESSAGES: u32 = 3;

/// An 8 x 6 mask with a square of side `side` pixels in its top-left corner.
fn square_mask(frame_index: u32, side: u32) -> Mask {
    let (width, height) = (8, 6);
    Mask {
        scene: "example".into(),
        frame_index,
        task: Some("square".into()),
        width,
        height,
        mask: (0..width * height)
            .map(|i| {
                if i % width < side && i / width < side {
                    255
                } else {
                    0
                }
            })
            .collect(),
        probability: None,
    }
}

/// Zenoh's errors are boxed trait objects: give them context as text.
fn failed(what: &'static str) -> impl Fn(zenoh::Error) -> anyhow::Error {
    move |e| anyhow::anyhow!("{what}: {e}")
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    // A free port for the edge session to listen on (the OS picks one, we release it).
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = vec![format!("tcp/127.0.0.1:{port}")];
    let edge_config =
        zenoh_config("peer", &endpoint, &[], false).map_err(failed("edge settings"))?;
    let edge = zenoh::open(edge_config)
        .await
        .map_err(failed("opening the edge session"))?;
    let compute_config =
        zenoh_config("peer", &[], &endpoint, false).map_err(failed("compute settings"))?;
    let compute = zenoh::open(compute_config)
        .await
        .map_err(failed("opening the compute session"))?;
    println!("edge listens on {}, compute connects to it", endpoint[0]);

    // Watch the dataflow's liveliness on the edge before anything is declared.
    let alive = edge
        .liveliness()
        .declare_subscriber(keys::liveliness_all(DATAFLOW))
        .history(true)
        .await
        .map_err(failed("watching liveliness"))?;

    // The receiver's input `masks` is wired to the sender's output `mask`.
    let receiver_wiring =
        NodeWiring::new(DATAFLOW, "receiver", &[("masks", "sender", "mask")], &[]);
    let sender_wiring = NodeWiring::new(DATAFLOW, "sender", &[], &[("mask", MessageKind::Mask)]);
    let (mut receiver, _receiver_token) = declare_node(&compute, &receiver_wiring)
        .await
        .map_err(failed("declaring the receiver"))?;
    let (sender, _sender_token) = declare_node(&edge, &sender_wiring)
        .await
        .map_err(failed("declaring the sender"))?;
    println!(
        "sender publishes on `{}`",
        keys::output(DATAFLOW, "sender", "mask")
    );

    let receiving = tokio::spawn(async move {
        let mut received = 0;
        while let Some(input) = receiver.recv().await? {
            let mask: Mask = input.decode()?;
            let area = mask.mask.iter().filter(|&&v| v == 255).count();
            println!(
                "receiver: input `{}` sequence {} from `{}` ({} bytes of Arrow IPC): {} mask of frame {}, {}x{}, {area} pixels set",
                input.port,
                input.header.sequence,
                input.header.producer,
                input.payload.len(),
                mask.task.as_deref().unwrap_or("-"),
                mask.frame_index,
                mask.width,
                mask.height
            );
            received += 1;
        }
        println!("receiver: end of stream on every input, {received} messages received");
        anyhow::Ok(received)
    });

    // A source starts only once its consumers are alive (as `gasflow run` does).
    let receiver_key = keys::liveliness(DATAFLOW, "receiver");
    tokio::time::timeout(Duration::from_secs(10), async {
        while let Ok(sample) = alive.recv_async().await {
            if sample.kind() == SampleKind::Put && sample.key_expr().as_str() == receiver_key {
                return;
            }
        }
    })
    .await
    .context("the receiver did not come up within 10 s")?;
    println!("sender: the receiver is alive, sending");

    for i in 0..MESSAGES {
        let sequence = sender
            .send("mask", &square_mask(i, i + 2), now_ns())
            .await?;
        println!("sender: sent mask {i} as sequence {sequence}");
    }
    sender.outputs_handle().close_all().await?;
    println!("sender: closed its output (end of stream)");

    let received = tokio::time::timeout(Duration::from_secs(10), receiving)
        .await
        .context("the receiver did not finish within 10 s")???;
    anyhow::ensure!(
        received == MESSAGES,
        "{received} of {MESSAGES} messages arrived"
    );
    drop(sender);
    compute
        .close()
        .await
        .map_err(failed("closing the compute session"))?;
    edge.close()
        .await
        .map_err(failed("closing the edge session"))?;
    println!("both sessions closed");
    Ok(())
}
