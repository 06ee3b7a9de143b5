//! `record/files`: writes every message it receives to a directory a person can open:
//! `<dir>/<port>/<sequence>.arrows` (the Arrow IPC stream exactly as received, readable with
//! `pyarrow.ipc.open_stream`), a PNG rendering of images (`_rgb.png`, 16-bit `_depth.png`,
//! `_mask.png`), and one JSON line per message in `<dir>/index.jsonl`.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use gasflow_node::{
    Input, Node, Operator, OperatorFuture, OperatorSpec, ParamDoc, ParamsError, Ports, now_ns,
    param_defaults, parse_params,
};
use gasflow_schemas::{Frame, Mask, Message, MessageKind, decode_batch, kind_of};
use serde::{Deserialize, Serialize};

pub const SPEC: OperatorSpec = OperatorSpec {
    name: "record/files",
    summary: "Records every message of any input port to a directory (Arrow IPC, PNG, index.jsonl).",
    inputs: Ports::Any,
    outputs: &[],
    params: &[
        ParamDoc::required(
            "dir",
            "path",
            "out/frames",
            "where to write; created if missing; a directory that already holds a recording (index.jsonl) is refused unless `replace`",
        ),
        ParamDoc::optional(
            "replace",
            "bool",
            "overwrite an earlier recording in `dir`: its index, summary and port folders are removed first (other files are kept)",
        ),
        ParamDoc::optional(
            "images",
            "bool",
            "also write PNG renderings of frames and masks",
        ),
    ],
    param_defaults: param_defaults::<Params>,
    source: false,
    build,
};

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    pub dir: PathBuf,
    #[serde(default = "yes")]
    pub images: bool,
    /// Default false: an earlier recording in `dir` is refused, never overwritten silently.
    #[serde(default)]
    pub replace: bool,
}

fn yes() -> bool {
    true
}

fn build(params: &marked_yaml::Node) -> Result<Box<dyn Operator>, ParamsError> {
    Ok(Box::new(RecordFiles {
        params: parse_params(params)?,
    }))
}

pub struct RecordFiles {
    pub params: Params,
}

impl Operator for RecordFiles {
    fn run(self: Box<Self>, node: Node) -> OperatorFuture {
        Box::pin(record(self.params, node))
    }
}

async fn record(p: Params, mut node: Node) -> anyhow::Result<()> {
    let index_path = p.dir.join("index.jsonl");
    if index_path.exists() {
        clear_earlier(&p.dir, p.replace)?;
    }
    std::fs::create_dir_all(&p.dir)
        .with_context(|| format!("record/files: cannot create {}", p.dir.display()))?;
    let mut index = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&index_path)
        .with_context(|| format!("record/files: cannot open {}", index_path.display()))?;
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    while let Some(input) = node.recv().await? {
        let (dir, images) = (p.dir.clone(), p.images);
        let entry =
            tokio::task::spawn_blocking(move || write_message(&dir, &input, images)).await??;
        *counts
            .entry(entry["port"].as_str().unwrap_or_default().to_string())
            .or_default() += 1;
        writeln!(index, "{entry}")
            .with_context(|| format!("record/files: cannot append to {}", index_path.display()))?;
    }
    let summary =
        serde_json::json!({ "node": node.id(), "messages": counts, "finished_ns": now_ns() });
    let summary_path = p.dir.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("record/files: cannot write {}", summary_path.display()))?;
    Ok(())
}

/// An earlier recording in `dir`: removed with `replace` (its index, summary and the port
/// folders its index names), else refused with what to do.
fn clear_earlier(dir: &Path, replace: bool) -> anyhow::Result<()> {
    let index_path = dir.join("index.jsonl");
    let text = std::fs::read_to_string(&index_path)
        .with_context(|| format!("record/files: cannot read {}", index_path.display()))?;
    if !replace {
        anyhow::bail!(
            "record/files: {} already holds a recording ({} messages in index.jsonl): give another `dir`, move it away, or set `replace: true` to overwrite it",
            dir.display(),
            text.lines().count()
        );
    }
    let ports: std::collections::BTreeSet<String> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|e| e["port"].as_str().map(str::to_string))
        // A port name is one path component; anything else is not ours to remove.
        .filter(|p| !p.is_empty() && Path::new(p).components().count() == 1 && p != "..")
        .collect();
    for port in ports {
        let port_dir = dir.join(&port);
        if port_dir.is_dir() {
            std::fs::remove_dir_all(&port_dir)
                .with_context(|| format!("record/files: cannot remove {}", port_dir.display()))?;
        }
    }
    for file in ["index.jsonl", "summary.json"] {
        let path = dir.join(file);
        if path.exists() {
            std::fs::remove_file(&path)
                .with_context(|| format!("record/files: cannot remove {}", path.display()))?;
        }
    }
    Ok(())
}

/// Writes one message; returns its index entry.
fn write_message(dir: &Path, input: &Input, images: bool) -> anyhow::Result<serde_json::Value> {
    let port_dir = dir.join(&input.port);
    std::fs::create_dir_all(&port_dir)
        .with_context(|| format!("cannot create {}", port_dir.display()))?;
    let stem = format!("{:06}", input.header.sequence);
    let arrow_path = port_dir.join(format!("{stem}.arrows"));
    std::fs::write(&arrow_path, input.payload.as_slice())
        .with_context(|| format!("cannot write {}", arrow_path.display()))?;
    let mut files = vec![rel(dir, &arrow_path)];
    // Decoded once: the kind from the schema, then the message from the same batch.
    let batch = decode_batch(input.payload.clone());
    let kind = match &batch {
        Ok(b) => kind_of(b).map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    };
    let mut problem = None;
    if let (true, Ok(batch)) = (images, &batch) {
        let rendered = match kind {
            Ok(MessageKind::Frame) => Frame::from_batch(batch)
                .map_err(anyhow::Error::from)
                .and_then(|f| write_frame(&port_dir, &stem, &f)),
            Ok(MessageKind::Mask) => Mask::from_batch(batch)
                .map_err(anyhow::Error::from)
                .and_then(|m| write_mask(&port_dir, &stem, &m)),
            _ => Ok(Vec::new()),
        };
        match rendered {
            Ok(paths) => files.extend(paths.iter().map(|p| rel(dir, p))),
            Err(e) => problem = Some(format!("{e:#}")),
        }
    }
    Ok(serde_json::json!({
        "port": input.port,
        "producer": input.header.producer,
        "sequence": input.header.sequence,
        "kind": kind.as_ref().map(|k| k.name()).unwrap_or("undecodable"),
        "capture_time_ns": input.header.capture_time_ns,
        "received_ns": now_ns(),
        "bytes": input.payload.len(),
        "files": files,
        "problem": problem.or(kind.err()),
    }))
}

fn rel(dir: &Path, path: &Path) -> String {
    path.strip_prefix(dir)
        .unwrap_or(path)
        .to_string_lossy()
        .into_owned()
}

fn write_frame(dir: &Path, stem: &str, f: &Frame) -> anyhow::Result<Vec<PathBuf>> {
    let rgb_path = dir.join(format!("{stem}_rgb.png"));
    image::save_buffer(
        &rgb_path,
        &f.rgb,
        f.width,
        f.height,
        image::ExtendedColorType::Rgb8,
    )
    .with_context(|| format!("cannot write {}", rgb_path.display()))?;
    let depth_path = dir.join(format!("{stem}_depth.png"));
    let depth =
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(f.width, f.height, f.depth.to_vec())
            .context("depth does not match the frame size")?;
    depth
        .save(&depth_path)
        .with_context(|| format!("cannot write {}", depth_path.display()))?;
    Ok(vec![rgb_path, depth_path])
}

fn write_mask(dir: &Path, stem: &str, m: &Mask) -> anyhow::Result<Vec<PathBuf>> {
    let path = dir.join(format!("{stem}_mask.png"));
    image::save_buffer(
        &path,
        &m.mask,
        m.width,
        m.height,
        image::ExtendedColorType::L8,
    )
    .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(vec![path])
}
