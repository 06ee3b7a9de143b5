//! `gasflow bench transport`: one-way latency of RGB-D frames between two processes on one
//! host, through the gasflow runtime (Arrow IPC encode, header, Zenoh, decode) and through raw
//! Zenoh pub/sub of the same number of bytes, measured in the same run: first between
//! sessions over loopback TCP, then between sessions with Zenoh's shared memory on (large
//! payloads then travel as references to a shared segment).
//!
//! This process publishes and times the round trip; a second `gasflow` process echoes every
//! message back (raw: the bytes it read; runtime: a decoded and re-sent `Frame`). One-way
//! latency is half the round trip. Raw and runtime rounds alternate so that both see the same
//! machine. Zenoh delivers a large payload in fragments; both paths read each message as one
//! contiguous byte slice at each end, as any consumer of the data must.

use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use arrow_buffer::{Buffer, ScalarBuffer};
use gasflow_node::{NodeWiring, declare_node, now_ns, zenoh_config};
use gasflow_schemas::{Compression, Frame, MessageKind, encode, encode_segments_compressed};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;

const DATAFLOW: &str = "bench";
const RAW_PING: &str = "gasflow-bench/raw/ping";
const RAW_PONG: &str = "gasflow-bench/raw/pong";

#[derive(Clone, Debug, clap::Args)]
pub struct TransportArgs {
    /// Measured round trips per path (after the warm-up).
    #[arg(long, default_value_t = 200)]
    pub rounds: usize,
    /// Warm-up round trips per path, not measured.
    #[arg(long, default_value_t = 20)]
    pub warmup: usize,
    /// Frame width in pixels (1280 x 720 RGB + 16-bit depth is about 4.6 MB).
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    /// Frame height in pixels.
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    /// A real frame instead of the generated one: a folder with `color.png` and `depth.png`
    /// (16-bit, millimetres), e.g. tests/fixtures/graspnet-example (--width/--height then
    /// come from it). Generated frames are patterns that compress unrealistically well.
    #[arg(long)]
    pub frame: Option<std::path::PathBuf>,
    /// Compression of the gasflow path's frames, as a dataflow's `compression:` would set it:
    /// none, lz4 or zstd.
    #[arg(long, default_value = "none")]
    pub compression: String,
    /// Write the figures as JSON to this file too.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    /// Internal: run as the echoing peer, connecting to this endpoint.
    #[arg(long, hide = true)]
    pub echo: Option<String>,
    /// Internal: the echoing peer's shared memory.
    #[arg(long, hide = true)]
    pub shared_memory: bool,
}

/// Latency figures of one path, milliseconds one-way.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Latency {
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub mean_ms: f64,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Report {
    pub payload_bytes: usize,
    /// The gasflow path's compression, and the bytes of one of its messages.
    pub compression: String,
    pub runtime_bytes: usize,
    pub rounds: usize,
    pub raw_zenoh: Latency,
    pub runtime: Latency,
    pub ratio_p50: f64,
    pub ratio_p99: f64,
    /// The same two paths between sessions with Zenoh's shared memory on (same host).
    pub raw_zenoh_shm: Latency,
    pub runtime_shm: Latency,
    /// runtime over shared memory / runtime over TCP, p50.
    pub shm_ratio_p50: f64,
}

fn test_frame(width: u32, height: u32) -> Frame {
    let n = (width * height) as usize;
    Frame {
        scene: "bench".into(),
        camera: "kinect".into(),
        index: 0,
        width,
        height,
        rgb: Buffer::from_vec((0..n * 3).map(|i| (i * 7 % 251) as u8).collect::<Vec<u8>>()),
        depth: ScalarBuffer::from(
            (0..n)
                .map(|i| (i % 3000) as u16 + 400)
                .collect::<Vec<u16>>(),
        ),
        depth_scale: 1000.0,
        intrinsics: [631.55, 0.0, 638.43, 0.0, 631.21, 366.5, 0.0, 0.0, 1.0],
        extrinsics: std::array::from_fn(|i| if i % 5 == 0 { 1.0 } else { 0.0 }),
    }
}

/// The frame in `dir` (`color.png`, 16-bit `depth.png`).
fn real_frame(dir: &std::path::Path) -> anyhow::Result<Frame> {
    let color = image::open(dir.join("color.png"))
        .with_context(|| format!("cannot read {}", dir.join("color.png").display()))?
        .to_rgb8();
    let depth = image::open(dir.join("depth.png"))
        .with_context(|| format!("cannot read {}", dir.join("depth.png").display()))?
        .to_luma16();
    if color.dimensions() != depth.dimensions() {
        bail!("{}: color.png and depth.png differ in size", dir.display());
    }
    let (width, height) = color.dimensions();
    let mut frame = test_frame(width, height);
    frame.rgb = Buffer::from_vec(color.into_raw());
    frame.depth = ScalarBuffer::from(depth.into_raw());
    Ok(frame)
}

fn codec(name: &str) -> anyhow::Result<Compression> {
    Compression::from_name(name).with_context(|| {
        format!(
            "--compression {name}: expected one of {}",
            Compression::names()
        )
    })
}

fn latency(mut rtts: Vec<Duration>) -> Latency {
    rtts.sort_unstable();
    let ms = |d: Duration| d.as_secs_f64() * 1e3 / 2.0;
    let at = |q: f64| ms(rtts[((rtts.len() - 1) as f64 * q).round() as usize]);
    Latency {
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        mean_ms: rtts.iter().copied().map(ms).sum::<f64>() / rtts.len() as f64,
    }
}

fn z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Runs the benchmark (spawning the echoing peer) and prints the figures.
pub async fn run(args: &TransportArgs) -> anyhow::Result<Report> {
    let compression = codec(&args.compression)?;
    if let Some(endpoint) = &args.echo {
        echo(endpoint, compression, args.shared_memory).await?;
        bail!("echo peer finished");
    }
    let frame = match &args.frame {
        Some(dir) => real_frame(dir)?,
        None => test_frame(args.width, args.height),
    };
    let (raw, runtime, payload_bytes, runtime_bytes) =
        measure(args, &frame, compression, false).await?;
    let (raw_shm, runtime_shm, ..) = measure(args, &frame, compression, true).await?;
    let (raw, runtime) = (latency(raw), latency(runtime));
    let (raw_shm, runtime_shm) = (latency(raw_shm), latency(runtime_shm));
    Ok(Report {
        payload_bytes,
        compression: compression.name().into(),
        runtime_bytes,
        rounds: args.rounds,
        ratio_p50: runtime.p50_ms / raw.p50_ms,
        ratio_p99: runtime.p99_ms / raw.p99_ms,
        shm_ratio_p50: runtime_shm.p50_ms / runtime.p50_ms,
        raw_zenoh: raw,
        runtime,
        raw_zenoh_shm: raw_shm,
        runtime_shm,
    })
}

/// Round trips through one pair of sessions (Zenoh's shared memory on or off in both, the
/// echoing peer a process of its own): raw and runtime round-trip times, the raw payload's
/// bytes and the runtime message's bytes.
async fn measure(
    args: &TransportArgs,
    frame: &Frame,
    compression: Compression,
    shared_memory: bool,
) -> anyhow::Result<(Vec<Duration>, Vec<Duration>, usize, usize)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = zenoh::open(config("peer", &[endpoint.clone()], &[], shared_memory)?)
        .await
        .map_err(z)?;

    let raw_pub = session
        .declare_publisher(RAW_PING)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(z)?;
    let raw_sub = session
        .declare_subscriber(RAW_PONG)
        .with(FifoChannel::new(16))
        .await
        .map_err(z)?;
    let mut wiring = NodeWiring::new(
        DATAFLOW,
        "ping",
        &[("frame", "echo", "frame")],
        &[("frame", MessageKind::Frame)],
    );
    wiring.compression.insert("frame".into(), compression);
    let (mut node, _token) = declare_node(&session, &wiring).await.map_err(z)?;
    let echo_alive = session
        .liveliness()
        .declare_subscriber(gasflow_schemas::keys::liveliness(DATAFLOW, "echo"))
        .history(true)
        .await
        .map_err(z)?;

    let exe = std::env::current_exe().context("cannot find the gasflow executable")?;
    let mut child = tokio::process::Command::new(exe)
        .args(["bench", "transport", "--echo", &endpoint])
        .args(["--compression", compression.name()])
        .args(shared_memory.then_some("--shared-memory"))
        .stdin(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .context("cannot start the echoing peer process")?;
    tokio::time::timeout(Duration::from_secs(20), echo_alive.recv_async())
        .await
        .context("the echoing peer did not come up within 20 s")?
        .map_err(z)?;

    let raw_payload = ZBytes::from(encode(frame));
    let payload_bytes = raw_payload.len();
    let runtime_bytes = encode_segments_compressed(frame, compression)
        .iter()
        .map(|b| b.len())
        .sum();
    let (mut raw, mut runtime) = (Vec::new(), Vec::new());
    let pb = indicatif::ProgressBar::new((args.warmup + args.rounds) as u64).with_message(
        if shared_memory {
            "round trips, shared memory"
        } else {
            "round trips, TCP"
        },
    );
    for round in 0..args.warmup + args.rounds {
        let t = Instant::now();
        raw_pub.put(raw_payload.clone()).await.map_err(z)?;
        let pong = raw_sub.recv_async().await.map_err(z)?;
        let raw_len = pong.payload().to_bytes().len();
        let raw_rtt = t.elapsed();
        if raw_len != payload_bytes {
            bail!("the echoed raw payload differs in size");
        }

        let t = Instant::now();
        node.send("frame", frame, now_ns()).await?;
        let input = node
            .recv()
            .await?
            .context("the echoing peer closed its output early")?;
        let back: Frame = input.decode()?;
        let runtime_rtt = t.elapsed();
        if back.rgb.len() != frame.rgb.len() || (round == 0 && back != *frame) {
            bail!("the echoed frame differs from the one sent");
        }
        if round >= args.warmup {
            raw.push(raw_rtt);
            runtime.push(runtime_rtt);
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    raw_pub.put(ZBytes::new()).await.map_err(z)?;
    node.outputs_handle().close_all().await?;
    let status = tokio::time::timeout(Duration::from_secs(10), child.wait())
        .await
        .context("the echoing peer did not exit")??;
    if !status.success() {
        bail!("the echoing peer failed: {status}");
    }
    session.close().wait().map_err(z)?;

    Ok((raw, runtime, payload_bytes, runtime_bytes))
}

/// A peer's Zenoh configuration, with shared memory on or off.
fn config(
    mode: &str,
    listen: &[String],
    connect: &[String],
    shared_memory: bool,
) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh_config(mode, listen, connect, false).map_err(z)?;
    c.insert_json5(
        "transport/shared_memory/enabled",
        &shared_memory.to_string(),
    )
    .map_err(z)?;
    Ok(c)
}

/// The echoing peer: sends every raw message and every frame straight back.
async fn echo(endpoint: &str, compression: Compression, shared_memory: bool) -> anyhow::Result<()> {
    let session = zenoh::open(config("peer", &[], &[endpoint.to_string()], shared_memory)?)
        .await
        .map_err(z)?;
    let raw_sub = session
        .declare_subscriber(RAW_PING)
        .with(FifoChannel::new(16))
        .await
        .map_err(z)?;
    let raw_pub = session
        .declare_publisher(RAW_PONG)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(z)?;
    let mut wiring = NodeWiring::new(
        DATAFLOW,
        "echo",
        &[("frame", "ping", "frame")],
        &[("frame", MessageKind::Frame)],
    );
    wiring.compression.insert("frame".into(), compression);
    let (mut node, _token) = declare_node(&session, &wiring).await.map_err(z)?;
    let raw = async {
        while let Ok(sample) = raw_sub.recv_async().await {
            if sample.payload().is_empty() {
                break;
            }
            // Like any consumer, read the message as one byte slice (Zenoh delivers a large
            // payload in fragments), then send those bytes back.
            let bytes = sample.payload().to_bytes().into_owned();
            raw_pub.put(bytes).await.map_err(z)?;
        }
        anyhow::Ok(())
    };
    let runtime = async {
        while let Some(input) = node.recv().await? {
            let frame: Frame = input.decode()?;
            node.send("frame", &frame, input.header.capture_time_ns)
                .await?;
        }
        node.outputs_handle().close_all().await?;
        anyhow::Ok(())
    };
    let (a, b) = tokio::join!(raw, runtime);
    a?;
    b?;
    session.close().await.map_err(z)?;
    std::process::exit(0);
}

pub fn print(report: &Report) {
    println!(
        "frames of {:.2} MB, {} round trips per path, two processes on one host (one-way = RTT / 2)",
        report.payload_bytes as f64 / 1e6,
        report.rounds
    );
    println!(
        "{:<26} {:>10} {:>10} {:>10}",
        "path", "p50 ms", "p99 ms", "mean ms"
    );
    for (name, l) in [
        ("raw zenoh, TCP loopback", &report.raw_zenoh),
        ("gasflow, TCP loopback", &report.runtime),
        ("raw zenoh, shared memory", &report.raw_zenoh_shm),
        ("gasflow, shared memory", &report.runtime_shm),
    ] {
        println!(
            "{:<26} {:>10.3} {:>10.3} {:>10.3}",
            name, l.p50_ms, l.p99_ms, l.mean_ms
        );
    }
    println!(
        "gasflow over shared memory / over TCP loopback: p50 {:.3}x (target: at most 0.5 ms one-way)",
        report.shm_ratio_p50
    );
    println!(
        "ratio gasflow / raw zenoh over TCP: p50 {:.3}x, p99 {:.3}x (target: within 1.1x uncompressed)",
        report.ratio_p50, report.ratio_p99
    );
    let mbit = |bytes: usize, rate: f64| bytes as f64 * 8.0 / rate * 1e3;
    println!(
        "gasflow path compression {}: {:.2} MB a frame ({:.0} % of {:.2} MB)",
        report.compression,
        report.runtime_bytes as f64 / 1e6,
        100.0 * report.runtime_bytes as f64 / report.payload_bytes as f64,
        report.payload_bytes as f64 / 1e6,
    );
    // No link emulation here: the link's share is the bytes at its rate, added to the
    // loopback figure (which holds the encoding and decoding).
    for rate in [1e8, 1e9] {
        println!(
            "  over a {} link, about {:.0} ms one-way (TCP loopback p50 + the bytes at that rate; uncompressed bytes alone: {:.0} ms)",
            if rate < 5e8 { "100 Mbit/s" } else { "1 Gbit/s" },
            report.runtime.p50_ms + mbit(report.runtime_bytes, rate),
            mbit(report.payload_bytes, rate),
        );
    }
}
