//! Shared by the end-to-end tests: a tiny scene in GraspNet layout, the gasflow binary, ports.
#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use gasflow_datasets::graspnet::npy::write_f64_array;

/// Writes `scene_0000/kinect/` with `frames` RGB-D frames of `width` x `height` whose pixels
/// differ per frame, plus intrinsics and camera poses. Returns the scene directory.
pub fn write_scene(root: &Path, frames: u32, width: u32, height: u32) -> PathBuf {
    let scene = root.join("scenes").join("scene_0000");
    let cam = scene.join("kinect");
    std::fs::create_dir_all(cam.join("rgb")).unwrap();
    std::fs::create_dir_all(cam.join("depth")).unwrap();
    for f in 0..frames {
        let rgb = image::RgbImage::from_fn(width, height, |x, y| {
            image::Rgb([(x * 3 + f) as u8, (y * 5) as u8, (x ^ y ^ f) as u8])
        });
        rgb.save(cam.join("rgb").join(format!("{f:04}.png")))
            .unwrap();
        let depth =
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(width, height, |x, y| {
                image::Luma([if (x + y + f) % 17 == 0 {
                    0
                } else {
                    400 + (x * 7 + y * 11 + f * 13) as u16
                }])
            });
        depth
            .save(cam.join("depth").join(format!("{f:04}.png")))
            .unwrap();
    }
    let k = [631.55, 0.0, 638.43, 0.0, 631.21, 366.5, 0.0, 0.0, 1.0];
    write_f64_array(&cam.join("camK.npy"), &[3, 3], &k).unwrap();
    let mut poses = Vec::new();
    for f in 0..frames.max(256) {
        let mut p = [0.0; 16];
        p[0] = 1.0;
        p[5] = 1.0;
        p[10] = 1.0;
        p[15] = 1.0;
        p[3] = 0.001 * f as f64;
        poses.extend_from_slice(&p);
    }
    write_f64_array(
        &cam.join("camera_poses.npy"),
        &[frames.max(256) as u64, 4, 4],
        &poses,
    )
    .unwrap();
    let mut table = [0.0; 16];
    table[0] = 1.0;
    table[5] = -1.0;
    table[10] = -1.0;
    table[11] = 0.6;
    table[15] = 1.0;
    write_f64_array(&cam.join("cam0_wrt_table.npy"), &[4, 4], &table).unwrap();
    scene
}

/// Runs `deploy/make-certs.sh` into `dir`: the deployment's test CA and certificates, the
/// router's naming `router_names`.
pub fn make_certs(dir: &Path, router_names: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/make-certs.sh");
    let out = Command::new("sh")
        .arg(script)
        .arg(dir)
        .args(router_names)
        .output()
        .unwrap();
    assert!(out.status.success(), "make-certs.sh: {}", text(&out));
}

pub fn gasflow() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gasflow"));
    c.env("RUST_LOG", "info,zenoh=warn");
    c
}

/// Waits for `child` to exit and returns what it printed (piped), killing it and failing the
/// test after `limit`.
pub fn wait_with_limit(mut child: Child, limit: Duration) -> Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            child.kill().unwrap();
            let out = child.wait_with_output().unwrap();
            panic!("process did not exit within {limit:?}:\n{}", text(&out));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Asserts that every recorded frame in `record_dir/<port>` equals the scene's source images,
/// and that nothing else was recorded.
pub fn assert_recorded_frames_exact(scene: &Path, record_dir: &Path, port: &str, frames: u32) {
    assert_frames_exact(scene, record_dir, port, frames);
    let index = std::fs::read_to_string(record_dir.join("index.jsonl")).unwrap();
    assert_eq!(
        index.lines().count(),
        frames as usize,
        "index.jsonl: {index}"
    );
}

/// Asserts that frames `0..frames` recorded in `record_dir/<port>` (PNG renderings) equal the
/// scene's source images, RGB and depth.
pub fn assert_frames_exact(scene: &Path, record_dir: &Path, port: &str, frames: u32) {
    for f in 0..frames {
        let src_rgb = image::open(scene.join(format!("kinect/rgb/{f:04}.png")))
            .unwrap()
            .to_rgb8();
        let got_rgb = image::open(record_dir.join(format!("{port}/{f:06}_rgb.png")))
            .unwrap()
            .to_rgb8();
        assert_eq!(
            src_rgb.as_raw(),
            got_rgb.as_raw(),
            "rgb of frame {f} differs"
        );
        let src_depth = image::open(scene.join(format!("kinect/depth/{f:04}.png")))
            .unwrap()
            .into_luma16();
        let got_depth = image::open(record_dir.join(format!("{port}/{f:06}_depth.png")))
            .unwrap()
            .into_luma16();
        assert_eq!(
            src_depth.as_raw(),
            got_depth.as_raw(),
            "depth of frame {f} differs"
        );
    }
}

/// Every message of type `M` that `record/files` wrote for `port` under `record_dir`, in
/// sequence order (none when the port recorded nothing).
pub fn recorded_messages<M: gasflow_schemas::Message>(record_dir: &Path, port: &str) -> Vec<M> {
    let Ok(entries) = std::fs::read_dir(record_dir.join(port)) else {
        return Vec::new();
    };
    let mut paths: Vec<PathBuf> = entries
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "arrows"))
        .collect();
    paths.sort();
    paths
        .iter()
        .map(|p| {
            let bytes = std::fs::read(p).unwrap();
            gasflow_schemas::decode(arrow_buffer::Buffer::from_vec(bytes))
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        })
        .collect()
}

/// Writes a GAS shard directory of generated tasks (`gasflow_fewshot::synthetic::write_shards`).
pub fn write_gas_shards(dir: &Path, size: u32, tasks: [usize; 3]) {
    gasflow_fewshot::synthetic::write_shards(dir, size, tasks).unwrap();
}

/// One HTTP/1.1 request on loopback (`body`: JSON): the status code and the body.
pub fn http(
    port: u16,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> std::io::Result<(u16, Vec<u8>)> {
    http_at(loopback(port), method, path, token, body)
}

/// [`http`] to any address.
pub fn http_at(
    address: std::net::SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> std::io::Result<(u16, Vec<u8>)> {
    let mut stream = TcpStream::connect_timeout(&address, Duration::from_secs(5))?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut head = format!("{method} {path} HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n");
    if let Some(t) = token {
        head += &format!("Authorization: Bearer {t}\r\n");
    }
    let body = body.unwrap_or_default();
    if !body.is_empty() {
        head += &format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            body.len()
        );
    }
    write!(stream, "{head}\r\n{body}")?;
    let mut response = Vec::new();
    stream.read_to_end(&mut response)?;
    let split = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| std::io::Error::other("no end of the response head"))?;
    let head = String::from_utf8_lossy(&response[..split]);
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("no status in {head:?}")))?;
    Ok((code, response[split + 4..].to_vec()))
}

/// A JSON API call that must answer 200.
pub fn api(
    port: u16,
    method: &str,
    path: &str,
    token: &str,
    body: Option<&str>,
) -> serde_json::Value {
    api_at(loopback(port), method, path, token, body)
}

/// [`api`] to any address.
pub fn api_at(
    address: std::net::SocketAddr,
    method: &str,
    path: &str,
    token: &str,
    body: Option<&str>,
) -> serde_json::Value {
    let (code, reply) = http_at(address, method, path, Some(token), body).unwrap();
    let reply = String::from_utf8_lossy(&reply);
    assert_eq!(code, 200, "{method} {path}: {reply}");
    serde_json::from_str(&reply).unwrap_or_else(|e| panic!("{method} {path}: {e}: {reply}"))
}

/// Task `name`'s entry in the page's `GET /api/tasks` (its demonstrations and adaptation).
pub fn task_summary(port: u16, token: &str, name: &str) -> Option<serde_json::Value> {
    task_summary_at(loopback(port), token, name)
}

/// [`task_summary`] of the page at `address`.
pub fn task_summary_at(
    address: std::net::SocketAddr,
    token: &str,
    name: &str,
) -> Option<serde_json::Value> {
    let tasks = api_at(address, "GET", "/api/tasks", token, None);
    tasks["tasks"]
        .as_array()?
        .iter()
        .find(|t| t["name"] == name)
        .cloned()
}

pub fn loopback(port: u16) -> std::net::SocketAddr {
    ([127, 0, 0, 1], port).into()
}

/// Polls `check` every 100 ms until it gives a value, failing after `limit` or when the run
/// ends first.
pub fn poll<T>(
    child: &mut Child,
    what: &str,
    limit: Duration,
    mut check: impl FnMut() -> Option<T>,
) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = check() {
            return v;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("gasflow ended ({status}) before {what}");
        }
        assert!(start.elapsed() < limit, "no {what} within {limit:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The integer field `key` of every line of a JSON-lines log (`train-log.jsonl`'s
/// `iteration`, `pretrain-log.jsonl`'s `step`).
pub fn log_field(path: &Path, key: &str) -> Vec<u64> {
    let log = std::fs::read_to_string(path).unwrap();
    log.lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()[key]
                .as_u64()
                .unwrap_or_else(|| panic!("{}: a line without `{key}`: {l}", path.display()))
        })
        .collect()
}
