//! Two `gasflow run --machine ...` processes, edge and compute, connected over loopback TCP
//! with explicit endpoints: frames cross byte-exact and both exit cleanly. A node that never
//! shows up, and a producer killed mid-run, end in errors that name the node.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::*;

fn dataflow(dir: &Path, scene: &Path, port: u16, camera_extra: &str) -> PathBuf {
    let yaml = format!(
        "name: replay2
startup_timeout_s: 20
machines:
  edge:
    zenoh: {{ mode: peer, listen: [tcp/127.0.0.1:{port}] }}
  compute:
    zenoh: {{ mode: peer, connect: [tcp/127.0.0.1:{port}] }}
nodes:
  - id: camera
    operator: camera/graspnet
    machine: edge
    params: {{ scene: {scene}{camera_extra} }}
  - id: record
    operator: record/files
    machine: compute
    inputs: {{ frames: camera/frame }}
    params: {{ dir: {out} }}
",
        scene = scene.display(),
        out = dir.join("recorded").display()
    );
    let path = dir.join("replay2.yaml");
    std::fs::write(&path, yaml).unwrap();
    path
}

fn start(file: &Path, machine: &str, extra: &[&str]) -> Child {
    gasflow()
        .arg("run")
        .arg(file)
        .args(["--machine", machine])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn wait(child: Child, limit: Duration) -> std::process::Output {
    let start = Instant::now();
    let mut child = child;
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            child.kill().unwrap();
            let out = child.wait_with_output().unwrap();
            panic!("process did not exit within {limit:?}: {}", text(&out));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn edge_and_compute_exchange_frames_and_exit() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_scene(dir.path(), 4, 80, 60);
    let file = dataflow(dir.path(), &scene, free_port(), "");
    // The consumer starts first and waits for the edge; then the edge comes up.
    let compute = start(&file, "compute", &[]);
    std::thread::sleep(Duration::from_millis(300));
    let edge = start(&file, "edge", &[]);
    let edge_out = wait(edge, Duration::from_secs(60));
    let compute_out = wait(compute, Duration::from_secs(60));
    assert!(edge_out.status.success(), "edge: {}", text(&edge_out));
    assert!(
        compute_out.status.success(),
        "compute: {}",
        text(&compute_out)
    );
    assert_recorded_frames_exact(&scene, &dir.path().join("recorded"), "frames", 4);
}

#[test]
fn a_node_that_never_comes_up_is_named_after_the_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_scene(dir.path(), 1, 16, 12);
    let file = dataflow(dir.path(), &scene, free_port(), "");
    let started = Instant::now();
    let edge = start(&file, "edge", &["--startup-timeout", "1.5"]);
    let out = wait(edge, Duration::from_secs(30));
    assert!(!out.status.success());
    assert!(started.elapsed() >= Duration::from_millis(1500));
    let t = text(&out);
    assert!(
        t.contains("timed out after 1.5 s waiting for node(s) `record` (machine `compute`)"),
        "{t}"
    );
    assert!(t.contains("--machine compute"), "{t}");
}

#[test]
fn a_killed_producer_is_reported_by_its_consumer() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_scene(dir.path(), 2, 16, 12);
    let file = dataflow(dir.path(), &scene, free_port(), ", loop: true, rate_hz: 20");
    let compute = start(&file, "compute", &[]);
    let mut edge = start(&file, "edge", &[]);
    let index = dir.path().join("recorded/index.jsonl");
    let start_t = Instant::now();
    while std::fs::read_to_string(&index)
        .map(|s| s.lines().count())
        .unwrap_or(0)
        < 3
    {
        assert!(
            start_t.elapsed() < Duration::from_secs(30),
            "no frames crossed"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    edge.kill().unwrap(); // SIGKILL: no end-of-stream, no goodbye.
    edge.wait().unwrap();
    let out = wait(compute, Duration::from_secs(30));
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("node `record` failed") && t.contains("upstream node `camera` disappeared"),
        "{t}"
    );
}
