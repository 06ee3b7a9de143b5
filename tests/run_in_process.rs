//! `gasflow run` with every node in one process: frames move byte-exact from the
//! `camera/graspnet` source to the `record/files` sink, the finite source ends the dataflow,
//! and Ctrl-C stops a looping one cleanly.

mod common;

use std::time::{Duration, Instant};

use common::*;

fn dataflow(dir: &std::path::Path, scene: &std::path::Path, extra: &str) -> std::path::PathBuf {
    let yaml = format!(
        "name: replay\nnodes:\n  - id: camera\n    operator: camera/graspnet\n    params: {{ scene: {}{extra} }}\n  - id: record\n    operator: record/files\n    inputs: {{ frames: camera/frame }}\n    params: {{ dir: {} }}\n",
        scene.display(),
        dir.join("recorded").display()
    );
    let path = dir.join("replay.yaml");
    std::fs::write(&path, yaml).unwrap();
    path
}

#[test]
fn frames_reach_the_sink_byte_exact_and_the_run_ends() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_scene(dir.path(), 5, 64, 48);
    let file = dataflow(dir.path(), &scene, "");
    let out = gasflow().arg("run").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert_recorded_frames_exact(&scene, &dir.path().join("recorded"), "frames", 5);
    // The recorded Arrow stream is the message exactly as sent.
    let bytes = std::fs::read(dir.path().join("recorded/frames/000002.arrows")).unwrap();
    let frame: gasflow_schemas::Frame =
        gasflow_schemas::decode(arrow_buffer::Buffer::from_vec(bytes)).unwrap();
    assert_eq!(
        (
            frame.index,
            frame.width,
            frame.height,
            frame.camera.as_str()
        ),
        (2, 64, 48, "kinect")
    );
    assert!((frame.intrinsics[0] - 631.55).abs() < 1e-9);
    // Camera pose in the table frame = cam0_wrt_table * camera_poses[2].
    assert!(
        (frame.extrinsics[3] - 0.002).abs() < 1e-12 && (frame.extrinsics[11] - 0.6).abs() < 1e-12
    );
    let summary = std::fs::read_to_string(dir.path().join("recorded/summary.json")).unwrap();
    assert!(summary.contains("\"frames\": 5"), "{summary}");
}

/// `compression: { frame: zstd }` on the camera: the recorder gets the same frames, byte-exact
/// once decoded, in fewer bytes on the wire (its files are the messages as received).
#[test]
fn compressed_frames_reach_the_sink_exact_in_fewer_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_scene(dir.path(), 3, 64, 48);
    let plain = dataflow(dir.path(), &scene, "");
    let yaml = std::fs::read_to_string(&plain).unwrap().replacen(
        "    operator: camera/graspnet\n",
        "    operator: camera/graspnet\n    compression: { frame: zstd }\n",
        1,
    );
    let file = dir.path().join("compressed.yaml");
    std::fs::write(&file, yaml).unwrap();
    let out = gasflow().arg("run").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let recorded = dir.path().join("recorded");
    assert_recorded_frames_exact(&scene, &recorded, "frames", 3);
    let wire = std::fs::metadata(recorded.join("frames/000001.arrows"))
        .unwrap()
        .len();
    let frame: gasflow_schemas::Frame = recorded_messages(&recorded, "frames").remove(1);
    let uncompressed = gasflow_schemas::encode(&frame).len() as u64;
    assert!(
        wire < uncompressed,
        "{wire} bytes compressed, {uncompressed} not"
    );
}

/// A list of scenes is replayed one after another, with frames picked per scene by name; a
/// selection naming a scene the list lacks, and two scenes of the same name, are refused.
#[test]
fn a_list_of_scenes_replays_the_frames_picked_per_scene() {
    let dir = tempfile::tempdir().unwrap();
    let first = write_scene(&dir.path().join("a"), 4, 32, 24);
    let second = write_scene(&dir.path().join("b"), 2, 32, 24);
    let renamed = second.with_file_name("scene_0001");
    std::fs::rename(&second, &renamed).unwrap();
    let list = format!("[{}, {}]", first.display(), renamed.display());
    let frames = ", frames: { scene_0000: [3, 1], scene_0001: [0] }";
    let file = dataflow(dir.path(), std::path::Path::new(&list), frames);
    let out = gasflow().arg("run").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let recorded: Vec<gasflow_schemas::Frame> =
        recorded_messages(&dir.path().join("recorded"), "frames");
    let order: Vec<(&str, u32)> = recorded
        .iter()
        .map(|f| (f.scene.as_str(), f.index))
        .collect();
    assert_eq!(
        order,
        [("scene_0000", 3), ("scene_0000", 1), ("scene_0001", 0)]
    );

    let unknown = dataflow(
        dir.path(),
        std::path::Path::new(&list),
        ", frames: { scene_0007: [0] }",
    );
    let out = gasflow().arg("check").arg(&unknown).output().unwrap();
    assert!(!out.status.success());
    assert!(
        text(&out).contains("params.frames names scene `scene_0007`, which `scene` does not list"),
        "{}",
        text(&out)
    );
    let twice = format!("[{}, {}]", first.display(), first.display());
    let file = dataflow(dir.path(), std::path::Path::new(&twice), "");
    let out = gasflow().arg("check").arg(&file).output().unwrap();
    assert!(
        text(&out).contains("two directories are named `scene_0000`"),
        "{}",
        text(&out)
    );
}

#[test]
fn ctrl_c_stops_a_looping_dataflow() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_scene(dir.path(), 2, 32, 24);
    let file = dataflow(dir.path(), &scene, ", loop: true, rate_hz: 20");
    let mut child = gasflow().arg("run").arg(&file).spawn().unwrap();
    // Wait until frames are flowing.
    let index = dir.path().join("recorded/index.jsonl");
    let start = Instant::now();
    while std::fs::read_to_string(&index)
        .map(|s| s.lines().count())
        .unwrap_or(0)
        < 5
    {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "no frames recorded"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert_eq!(status.code(), Some(130), "exit status after Ctrl-C");
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "gasflow run did not stop after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_missing_scene_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dataflow(dir.path(), &dir.path().join("no_such_scene"), "");
    let out = gasflow().arg("run").arg(&file).output().unwrap();
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("node `camera` failed") && t.contains("no_such_scene"),
        "{t}"
    );
}

/// A node that fails mid-run (the camera, on a corrupt image): the recorder still writes every
/// frame that reached it, with a whole index and its summary; a second run into the same
/// directory is refused, naming it, and `replace: true` overwrites it.
#[test]
fn a_failing_node_leaves_a_whole_recording_that_a_second_run_does_not_overwrite() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_scene(dir.path(), 5, 64, 48);
    std::fs::write(scene.join("kinect/rgb/0003.png"), b"not a png").unwrap();
    let file = dataflow(dir.path(), &scene, "");
    let out = gasflow().arg("run").arg(&file).output().unwrap();
    let said = text(&out);
    assert!(!out.status.success(), "{said}");
    assert!(said.contains("0003.png"), "{said}");
    let recorded = dir.path().join("recorded");
    let index = std::fs::read_to_string(recorded.join("index.jsonl")).unwrap();
    let entries: Vec<serde_json::Value> = index
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let sequences: Vec<u64> = entries
        .iter()
        .map(|e| e["sequence"].as_u64().unwrap())
        .collect();
    assert_eq!(sequences, [0, 1, 2], "{index}");
    let summary = std::fs::read_to_string(recorded.join("summary.json")).unwrap();
    assert!(summary.contains("\"frames\": 3"), "{summary}");

    // The same dataflow again: refused, the first recording untouched.
    let again = gasflow().arg("run").arg(&file).output().unwrap();
    let said = text(&again);
    assert!(!again.status.success(), "{said}");
    assert!(
        said.contains("already holds a recording") && said.contains("replace: true"),
        "{said}"
    );
    assert_eq!(
        std::fs::read_to_string(recorded.join("index.jsonl")).unwrap(),
        index
    );

    // With `replace`, a run of the good frames only overwrites it.
    let file = dataflow(dir.path(), &scene, ", frames: [0, 1]");
    let yaml = std::fs::read_to_string(&file).unwrap().replace(
        &format!("dir: {} }}", recorded.display()),
        &format!("dir: {}, replace: true }}", recorded.display()),
    );
    std::fs::write(&file, yaml).unwrap();
    let replaced = gasflow().arg("run").arg(&file).output().unwrap();
    assert!(replaced.status.success(), "{}", text(&replaced));
    let index = std::fs::read_to_string(recorded.join("index.jsonl")).unwrap();
    assert_eq!(index.lines().count(), 2, "{index}");
    assert!(!recorded.join("frames/000002.arrows").exists());
}
