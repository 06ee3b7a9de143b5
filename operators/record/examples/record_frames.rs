//! `record/files` as the sink of a small dataflow over a real Zenoh session on loopback: a
//! `camera` node sends three generated RGB-D frames (64 x 48, a colour gradient and a tilted
//! depth plane) and ends its stream; the recorder writes them to a directory, which is then
//! listed file by file, with the index line of the first message and the summary.
//!
//! `cargo run -p gasflow-record --example record_frames [-- DIR]`
//!
//! Without `DIR` the files go to a temporary directory, removed at the end; with it they stay,
//! to be opened: PNGs in an image viewer, `.arrows` with `pyarrow.ipc.open_stream`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use gasflow_node::{NodeWiring, declare_node, loopback_config, now_ns};
use gasflow_record::files_operator::SPEC;
use gasflow_schemas::{Frame, MessageKind};

const FRAMES: u32 = 3;

/// Frame `index`: a gradient whose blue grows with the index, depth 500 mm at the top rising
/// 2 mm a row (a tilted table).
fn generated_frame(index: u32) -> Frame {
    let (width, height) = (64u32, 48u32);
    let rgb: Vec<u8> = (0..width * height)
        .flat_map(|i| {
            let (x, y) = (i % width, i / width);
            [(4 * x) as u8, (5 * y) as u8, (80 * index) as u8]
        })
        .collect();
    let depth: Vec<u16> = (0..width * height)
        .map(|i| 500 + 2 * (i / width) as u16)
        .collect();
    Frame {
        scene: "generated".into(),
        camera: "kinect".into(),
        index,
        width,
        height,
        rgb: rgb.into(),
        depth: depth.into(),
        depth_scale: 1000.0,
        intrinsics: [60.0, 0.0, 32.0, 0.0, 60.0, 24.0, 0.0, 0.0, 1.0],
        extrinsics: std::array::from_fn(|k| if k % 5 == 0 { 1.0 } else { 0.0 }),
    }
}

/// Every file under `dir`, sorted, relative to it.
fn files_under(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).with_context(|| format!("listing {}", d.display()))? {
            let path = entry?.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.push(path.strip_prefix(dir)?.to_path_buf());
            }
        }
    }
    out.sort();
    Ok(out)
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let temporary = tempfile::tempdir()?;
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| temporary.path().join("recorded"));

    let session = zenoh::open(loopback_config())
        .await
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    // The recorder's input port is named `frames`: its files go to `DIR/frames/`.
    let (recorder, _t1) = declare_node(
        &session,
        &NodeWiring::new("record", "record", &[("frames", "camera", "frame")], &[]),
    )
    .await
    .map_err(|e| anyhow::anyhow!("declaring the recorder: {e}"))?;
    let (camera, _t2) = declare_node(
        &session,
        &NodeWiring::new("record", "camera", &[], &[("frame", MessageKind::Frame)]),
    )
    .await
    .map_err(|e| anyhow::anyhow!("declaring the camera: {e}"))?;

    let params = marked_yaml::parse_yaml(0, format!("dir: {:?}\n", dir.display().to_string()))?;
    let operator = (SPEC.build)(&params).map_err(|e| anyhow::anyhow!("record/files: {e}"))?;
    let recording = tokio::spawn(operator.run(recorder));

    for index in 0..FRAMES {
        let frame = generated_frame(index);
        camera.send("frame", &frame, now_ns()).await?;
        println!(
            "camera: sent frame {index} ({}x{}, {} bytes of pixels)",
            frame.width,
            frame.height,
            frame.rgb.len() + 2 * frame.depth.len()
        );
    }
    camera.outputs_handle().close_all().await?;
    println!("camera: end of stream\n");
    recording.await??;

    println!("record/files wrote, under {}:", dir.display());
    for file in files_under(&dir)? {
        let bytes = std::fs::metadata(dir.join(&file))?.len();
        println!("  {:<26} {bytes:>6} bytes", file.display());
    }
    let index = std::fs::read_to_string(dir.join("index.jsonl"))?;
    let first: serde_json::Value = serde_json::from_str(index.lines().next().unwrap_or("{}"))?;
    println!(
        "\nindex.jsonl, one line per message; the first: port {}, producer {}, sequence {}, kind {}, files {}",
        first["port"], first["producer"], first["sequence"], first["kind"], first["files"]
    );
    println!(
        "summary.json: {}",
        std::fs::read_to_string(dir.join("summary.json"))?
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
    );
    anyhow::ensure!(
        index.lines().count() == FRAMES as usize,
        "{} index lines for {FRAMES} frames",
        index.lines().count()
    );
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the Zenoh session: {e}"))?;
    Ok(())
}
