//! The shipped dataflows `dataflows/replay-true-grip.yaml`, `paper.yaml` and `teach.yaml`, run end to end
//! by the real `gasflow run` on a small scene the generator makes in a temporary directory.
//! Only data paths and sizes are rewritten (the scene, output directories, the listen address,
//! the checkpoint's location, the pace and the number of adaptation steps); the node graph,
//! the operators and every other param are the shipped file's, so a test fails when a shipped
//! graph breaks.

mod common;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::Duration;

use common::*;
use gasflow_datasets::graspnet::scene::read_label_png;
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::{SynthConfig, parts_path, read_parts};
use gasflow_schemas::{
    AdaptationState, AdaptationStatus, Demonstration, ExecutionResult, GraspSet, Mask,
};

/// Image size of the generated scenes. At 96x72 the planner finds no surface normals on the
/// drill (no grasp at all); at 320x180 it plans on every frame, in milliseconds.
const WIDTH: u32 = 320;
const HEIGHT: u32 = 180;
/// The task every shipped dataflow teaches or plans for.
const TASK: &str = "drill_grip";

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A shipped dataflow's text, with some params rewritten in place; the rest of the text is the
/// file's own.
struct Shipped {
    name: &'static str,
    text: String,
}

impl Shipped {
    fn read(name: &'static str) -> Self {
        let path = repo().join("dataflows").join(name);
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        Shipped { name, text }
    }

    /// The params mapping of node `id`, with positions in the text.
    fn params(&self, id: &str) -> marked_yaml::types::MarkedMappingNode {
        let root = marked_yaml::parse_yaml(0, &self.text)
            .unwrap_or_else(|e| panic!("{}: not YAML: {e}", self.name));
        let nodes = root
            .as_mapping()
            .and_then(|m| m.get_sequence("nodes"))
            .unwrap_or_else(|| panic!("{}: no `nodes` list", self.name));
        let node = nodes
            .iter()
            .filter_map(|n| n.as_mapping())
            .find(|n| n.get_scalar("id").is_some_and(|s| s.as_str() == id))
            .unwrap_or_else(|| panic!("{}: no node `{id}`", self.name));
        node.get_mapping("params")
            .unwrap_or_else(|| panic!("{}: node `{id}` has no params", self.name))
            .clone()
    }

    /// The plain value of `key` in node `id`'s params.
    fn param(&self, id: &str, key: &str) -> String {
        self.params(id)
            .get_scalar(key)
            .unwrap_or_else(|| panic!("{}: node `{id}` has no param `{key}`", self.name))
            .as_str()
            .to_string()
    }

    /// Sets `key` in node `id`'s params to `value` (YAML text): the file's value is replaced
    /// where it gives one, else the key is added to the params' flow mapping.
    fn set(mut self, id: &str, key: &str, value: &str) -> Self {
        let params = self.params(id);
        let chars: Vec<char> = self.text.chars().collect();
        let (start, end, insert) = match params.get_scalar(key) {
            Some(old) => {
                let start = old
                    .span()
                    .start()
                    .expect("scalars have a start")
                    .character();
                // Quoted values in the shipped files hold no escaped quotes (the check below
                // would see a value cut short).
                let len = match chars[start] {
                    q @ ('"' | '\'') => {
                        2 + chars[start + 1..].iter().position(|&c| c == q).unwrap()
                    }
                    _ => old.as_str().chars().count(),
                };
                (start, start + len, value.to_string())
            }
            None => {
                let close = params
                    .span()
                    .end()
                    .expect("mappings have an end")
                    .character();
                assert_eq!(
                    chars[close], '}',
                    "{}: node `{id}`'s params are not a flow mapping",
                    self.name
                );
                let at = close
                    - chars[..close]
                        .iter()
                        .rev()
                        .take_while(|c| c.is_whitespace())
                        .count();
                (at, at, format!(", {key}: {value}"))
            }
        };
        let before: String = chars[..start].iter().collect();
        let after: String = chars[end..].iter().collect();
        self.text = format!("{before}{insert}{after}");
        assert_eq!(
            self.param(id, key),
            unquoted(value),
            "{}: rewriting {id}.{key}",
            self.name
        );
        self
    }

    /// Sets a path param (quoted, so any temporary path is one YAML scalar).
    fn set_path(self, id: &str, key: &str, path: &Path) -> Self {
        let quoted = serde_json::to_string(&path.display().to_string()).unwrap();
        self.set(id, key, &quoted)
    }

    fn write(&self, dir: &Path) -> PathBuf {
        let path = dir.join(self.name);
        std::fs::write(&path, &self.text).unwrap();
        path
    }
}

fn unquoted(value: &str) -> String {
    serde_json::from_str::<String>(value).unwrap_or_else(|_| value.to_string())
}

/// A generated GraspNet-format scene of `frames` frames at `WIDTH` x `HEIGHT` with a drill and
/// a mug on the table, without grasp labels (nothing here reads them). Returns its directory.
fn drill_scene(root: &Path, frames: u32) -> PathBuf {
    let cfg = SynthConfig {
        width: WIDTH,
        height: HEIGHT,
        frames,
        models: 2,
        kinds: vec![ObjectKind::Drill, ObjectKind::Mug],
        objects_min: 2,
        objects_max: 2,
        grasp_labels: false,
        ..SynthConfig::default()
    };
    let graspnet = root.join("graspnet");
    gasflow_datasets::synth::generate(&cfg, &graspnet, &gasflow_datasets::Silent).unwrap();
    let scene = graspnet.join("scenes/scene_0000");
    for f in 0..frames {
        assert!(
            grip_truth(&scene, f).contains(&255),
            "the generated scene shows no drill grip in frame {f}"
        );
    }
    scene
}

/// The drill grip's pixels (255) in `frame` of a generated scene, from its label images and
/// its models' part files: what `camera/part-mask` must send.
fn grip_truth(scene: &Path, frame: u32) -> Vec<u8> {
    let camera = scene.join("kinect");
    let labels = read_label_png(&camera.join(format!("label/{frame:04}.png"))).unwrap();
    let parts = read_label_png(&parts_path(&camera, frame)).unwrap();
    let grip = ObjectKind::Drill.part_index(Some("grip")).unwrap() + 1;
    let models = scene.parent().unwrap().parent().unwrap().join("models");
    let is_drill = |label: u8| {
        let file = models.join(format!("{:03}/parts.json", label - 1));
        read_parts(&file).unwrap().kind == ObjectKind::Drill
    };
    labels
        .data
        .iter()
        .zip(&parts.data)
        .map(|(&l, &p)| {
            if l > 0 && p == grip && is_drill(l) {
                255
            } else {
                0
            }
        })
        .collect()
}

fn iou(a: &[u8], b: &[u8]) -> f64 {
    let both = a.iter().zip(b).filter(|(x, y)| **x > 0 && **y > 0).count();
    let either = a.iter().zip(b).filter(|(x, y)| **x > 0 || **y > 0).count();
    both as f64 / either.max(1) as f64
}

/// Runs a dataflow file with `gasflow run` in `dir` (so that nothing lands in the repository)
/// and waits for it, failing after `limit`.
fn run_to_end(file: &Path, dir: &Path, limit: Duration) -> Output {
    let child = gasflow()
        .arg("run")
        .arg(file)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_with_limit(child, limit)
}

/// Result sets and execution results line up one to one, frame by frame, and say why when
/// nothing was grasped.
fn assert_plans_executed(sets: &[GraspSet], results: &[ExecutionResult]) {
    let set_frames: Vec<u32> = sets.iter().map(|s| s.frame_index).collect();
    let result_frames: Vec<u32> = results.iter().map(|r| r.frame_index).collect();
    assert_eq!(
        set_frames, result_frames,
        "one execution result per grasp set"
    );
    for (s, r) in sets.iter().zip(results) {
        assert_eq!(
            s.grasps.len(),
            s.tcp_in_base.len(),
            "frame {}",
            s.frame_index
        );
        if s.grasps.is_empty() {
            assert!(
                s.reason.is_some(),
                "frame {}: an empty set names its reason",
                s.frame_index
            );
            assert_eq!(r.outcome, "no_grasp", "frame {}: {r:?}", s.frame_index);
        } else {
            assert!(
                r.grasp_rank.is_some() || r.outcome == "refused",
                "frame {}: {r:?}",
                s.frame_index
            );
        }
        assert_eq!(
            r.success,
            r.outcome == "success",
            "frame {}: {r:?}",
            s.frame_index
        );
    }
}

/// `replay-true-grip.yaml`: every frame is recorded byte-exact, `camera/part-mask` sends each
/// frame's ground-truth drill grip, the planner plans in it and the simulated robot executes
/// the plan; the finite camera ends the run.
#[test]
fn true_grip_replay_runs_on_a_generated_scene() {
    const FRAMES: u32 = 3;
    let dir = tempfile::tempdir().unwrap();
    let scene = drill_scene(dir.path(), FRAMES);
    let recorded = dir.path().join("recorded");
    let file = Shipped::read("replay-true-grip.yaml")
        .set_path("camera", "scene", &scene)
        .set_path("grip", "scene", &scene)
        .set_path("robot", "scene", &scene)
        .set_path("record", "dir", &recorded)
        .write(dir.path());

    let out = run_to_end(&file, dir.path(), Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));

    assert_frames_exact(&scene, &recorded, "frames", FRAMES);
    let masks: Vec<Mask> = recorded_messages(&recorded, "masks");
    assert_eq!(masks.len(), FRAMES as usize, "one mask per frame");
    for (f, m) in (0..FRAMES).zip(&masks) {
        assert_eq!((m.frame_index, m.width, m.height), (f, WIDTH, HEIGHT));
        assert_eq!(m.task.as_deref(), Some(TASK));
        assert!(
            m.mask == grip_truth(&scene, f),
            "frame {f}: the mask is not the drill grip"
        );
    }
    let sets: Vec<GraspSet> = recorded_messages(&recorded, "grasps");
    let results: Vec<ExecutionResult> = recorded_messages(&recorded, "results");
    let frames: Vec<u32> = sets.iter().map(|s| s.frame_index).collect();
    assert_eq!(
        frames,
        (0..FRAMES).collect::<Vec<_>>(),
        "one grasp set per frame"
    );
    for s in &sets {
        assert!(
            !s.grasps.is_empty(),
            "frame {}: no grasp in the grip: {:?}",
            s.frame_index,
            s.reason
        );
    }
    assert_plans_executed(&sets, &results);
    assert!(
        results.iter().any(|r| r.success),
        "no frame grasped the drill by its grip: {results:?}"
    );
}

/// `paper.yaml`: the simulated teacher makes its 2 demonstrations of the drill grip, the
/// shipped checkpoint adapts to them, predicted masks reach the planner and the robot, and the
/// finite camera ends the run.
#[test]
fn paper_runs_on_a_generated_scene() {
    const FRAMES: u32 = 6;
    const STEPS: u32 = 3;
    let dir = tempfile::tempdir().unwrap();
    let scene = drill_scene(dir.path(), FRAMES);
    let recorded = dir.path().join("recorded");
    let shipped = Shipped::read("paper.yaml");
    let checkpoint = repo().join(shipped.param("segment", "checkpoint"));
    let file = shipped
        .set_path("camera", "scene", &scene)
        // The shipped 15 s between frames leave time for 60 adaptation steps; 1 s for 3.
        .set("camera", "rate_hz", "1")
        .set_path("truth", "scene", &scene)
        .set_path("segment", "checkpoint", &checkpoint)
        .set("segment", "steps", &STEPS.to_string())
        .set_path("robot", "scene", &scene)
        .set_path("record", "dir", &recorded)
        .write(dir.path());

    let out = run_to_end(&file, dir.path(), Duration::from_secs(180));
    assert!(out.status.success(), "{}", text(&out));

    let demos: Vec<Demonstration> = recorded_messages(&recorded, "demonstrations");
    let demo_frames: Vec<u32> = demos.iter().map(|d| d.frame_index).collect();
    assert_eq!(
        demo_frames,
        [0, 1],
        "the teacher teaches the first 2 frames"
    );
    for d in &demos {
        assert_eq!(d.task, TASK);
        assert!(
            !d.clicks.is_empty() && d.clicks.len() < 20,
            "{} clicks",
            d.clicks.len()
        );
        // The protocol stops clicking at 90 % IoU with the truth `camera/part-mask` sent.
        let score = iou(&d.mask, &grip_truth(&scene, d.frame_index));
        assert!(
            score >= 0.9,
            "frame {}: the taught mask has IoU {score:.2} with the grip",
            d.frame_index
        );
    }

    let statuses: Vec<AdaptationStatus> = recorded_messages(&recorded, "statuses");
    assert!(
        statuses.iter().any(|s| s.state == AdaptationState::Adapted
            && s.demonstrations == 2
            && s.steps == STEPS),
        "no adaptation to both demonstrations in {STEPS} steps: {statuses:?}"
    );
    assert!(
        statuses.iter().all(|s| s.state != AdaptationState::Failed),
        "{statuses:?}"
    );

    let masks: Vec<Mask> = recorded_messages(&recorded, "masks");
    assert!(!masks.is_empty(), "no mask was predicted");
    let mut seen = HashSet::new();
    for m in &masks {
        assert!(
            m.frame_index < FRAMES && seen.insert(m.frame_index),
            "{:?}",
            m.frame_index
        );
        assert_eq!(
            (m.width, m.height, m.task.as_deref()),
            (WIDTH, HEIGHT, Some(TASK))
        );
        // Predictions carry the model's probability; the oracle's masks do not.
        assert!(
            m.probability.is_some(),
            "frame {}: not a prediction",
            m.frame_index
        );
    }
    assert!(
        masks.iter().any(|m| m.mask.contains(&255)),
        "every predicted mask is empty"
    );
    let sets: Vec<GraspSet> = recorded_messages(&recorded, "grasps");
    let mask_frames: Vec<u32> = masks.iter().map(|m| m.frame_index).collect();
    let set_frames: Vec<u32> = sets.iter().map(|s| s.frame_index).collect();
    assert_eq!(set_frames, mask_frames, "one grasp set per predicted mask");
    assert_plans_executed(&sets, &recorded_messages(&recorded, "results"));
}

/// The access token as `teach.yaml`'s header says to make one, run in `dir` by `sh`; returns
/// the tokens file it wrote.
fn token_file_as_the_header_says(shipped: &Shipped, dir: &Path) -> PathBuf {
    let command = shipped
        .text
        .lines()
        .filter_map(|l| l.strip_prefix('#').map(str::trim))
        .find(|l| l.contains("secrets/teach-tokens") && l.contains("urandom"))
        .unwrap_or_else(|| {
            panic!(
                "{}'s header no longer says how to make a token",
                shipped.name
            )
        });
    let status = std::process::Command::new("sh")
        .args(["-c", command])
        .current_dir(dir)
        .status()
        .unwrap();
    assert!(status.success(), "`{command}` failed");
    let file = dir.join(shipped.param("teach", "tokens_file"));
    assert!(file.is_file(), "`{command}` made no {}", file.display());
    file
}

/// One demonstration through the page, as a person gives it: the frame on
/// `GET /api/frame.png` (which of the scene's `frames` it is), a click in the middle of its
/// grip, accept; returns the frame's number. It must be stored and published.
fn teach_one(
    child: &mut std::process::Child,
    port: u16,
    token: &str,
    scene: &Path,
    frames: u32,
) -> u32 {
    let (f, accepted) = give_one(child, loopback(port), token, scene, frames);
    assert_eq!(
        (&accepted["stored"], &accepted["published"]),
        (&true.into(), &true.into()),
        "{accepted}"
    );
    f
}

/// [`teach_one`] on the page at `at`; returns the frame's number and the accept's answer.
fn give_one(
    child: &mut std::process::Child,
    at: std::net::SocketAddr,
    token: &str,
    scene: &Path,
    frames: u32,
) -> (u32, serde_json::Value) {
    let token = token.to_string();
    poll(
        child,
        "frame on GET /api/frame.png",
        Duration::from_secs(30),
        || {
            http_at(at, "GET", "/api/frame.png", Some(&token), None)
                .ok()
                .filter(|r| r.0 == 200)
        },
    );
    // A fresh session on the newest frame (after an accept, too).
    api_at(at, "POST", "/api/session", &token, None);
    let (_, png) = http_at(at, "GET", "/api/frame.png", Some(&token), None).unwrap();
    let frame = image::load_from_memory(&png).unwrap().to_rgb8();
    let f = (0..frames)
        .find(|f| {
            let source = image::open(scene.join(format!("kinect/rgb/{f:04}.png"))).unwrap();
            source.to_rgb8() == frame
        })
        .expect("GET /api/frame.png is none of the scene's frames");

    let truth = grip_truth(scene, f);
    let (x, y) = middle_of(&truth, WIDTH as usize);
    let click = format!(r#"{{"x":{x},"y":{y},"positive":true}}"#);
    let state = api_at(at, "POST", "/api/click", &token, Some(&click));
    assert!(
        state["area"].as_u64().unwrap() > 0,
        "a click on the grip selects nothing: {state}"
    );
    let accepted = api_at(
        at,
        "POST",
        "/api/accept",
        &token,
        Some(&format!(r#"{{"task":"{TASK}"}}"#)),
    );
    (f, accepted)
}

/// The set pixel of `mask` nearest its centroid: a click that lands on the part.
fn middle_of(mask: &[u8], width: usize) -> (usize, usize) {
    let set: Vec<(usize, usize)> = (0..mask.len())
        .filter(|&i| mask[i] > 0)
        .map(|i| (i % width, i / width))
        .collect();
    let n = set.len().max(1) as f64;
    let cx = set.iter().map(|p| p.0 as f64).sum::<f64>() / n;
    let cy = set.iter().map(|p| p.1 as f64).sum::<f64>() / n;
    let distance = |p: &&(usize, usize)| (p.0 as f64 - cx).powi(2) + (p.1 as f64 - cy).powi(2);
    *set.iter()
        .min_by(|a, b| distance(a).total_cmp(&distance(b)))
        .expect("the part is visible")
}

/// `teach.yaml` killed (SIGKILL) mid-teaching and started again on the same task store: the
/// model re-adapts to every stored demonstration, and the page says so, with no new accept.
#[test]
fn teach_killed_and_restarted_adapts_to_every_stored_demonstration() {
    const FRAMES: u32 = 2;
    let dir = tempfile::tempdir().unwrap();
    let scene = drill_scene(dir.path(), FRAMES);
    let tokens = token_file_as_the_header_says(&Shipped::read("teach.yaml"), dir.path());
    let token = std::fs::read_to_string(&tokens).unwrap().trim().to_string();
    let store = dir.path().join("tasks");
    let start = |port: u16, recorded: &str| {
        let shipped = Shipped::read("teach.yaml");
        let checkpoint = repo().join(shipped.param("segment", "checkpoint"));
        let file = shipped
            .set_path("camera", "scene", &scene)
            .set("teach", "listen", &format!("\"127.0.0.1:{port}\""))
            .set_path("teach", "store", &store)
            .set_path("teach", "tokens_file", &tokens)
            .set_path("segment", "checkpoint", &checkpoint)
            .set("segment", "steps", "3")
            .set_path("record", "dir", &dir.path().join(recorded))
            .write(dir.path());
        gasflow()
            .arg("run")
            .arg(&file)
            .current_dir(dir.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let adapted_on = |child: &mut std::process::Child, port: u16, n: u64| {
        poll(
            child,
            &format!("adapted on {n} demonstrations"),
            Duration::from_secs(120),
            || {
                let task = task_summary(port, &token, TASK)?;
                (task["adaptation"]["state"] == "adapted"
                    && task["adaptation"]["demonstrations"] == n)
                    .then_some(())
            },
        )
    };
    let page = |child: &mut std::process::Child, port: u16| {
        poll(child, "the page", Duration::from_secs(60), || {
            http(port, "GET", "/api/tasks", Some(&token), None)
                .ok()
                .filter(|r| r.0 == 200)
        })
    };

    let port = free_port();
    let mut first = start(port, "recorded-1");
    page(&mut first, port);
    for _ in 0..2 {
        teach_one(&mut first, port, &token, &scene, FRAMES);
    }
    adapted_on(&mut first, port, 2);
    first.kill().unwrap();
    first.wait().unwrap();

    let port = free_port();
    let mut second = start(port, "recorded-2");
    page(&mut second, port);
    adapted_on(&mut second, port, 2);
    let status = std::process::Command::new("kill")
        .args(["-INT", &second.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = wait_with_limit(second, Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(130));
    let sent: Vec<Demonstration> =
        recorded_messages(&dir.path().join("recorded-2"), "demonstrations");
    assert_eq!(
        sent.len(),
        2,
        "the stored demonstrations are sent once each at start"
    );
}

/// `teach.yaml` with a camera that does not loop ends by itself once its frames are done: the
/// teach <-> segment cycle (demonstrations one way, predictions the other) does not keep it
/// running, and every node ends cleanly.
#[test]
fn teach_with_a_finite_camera_ends_by_itself() {
    let dir = tempfile::tempdir().unwrap();
    let scene = drill_scene(dir.path(), 2);
    let shipped = Shipped::read("teach.yaml");
    let tokens = token_file_as_the_header_says(&shipped, dir.path());
    let checkpoint = repo().join(shipped.param("segment", "checkpoint"));
    let recorded = dir.path().join("recorded");
    let file = shipped
        .set_path("camera", "scene", &scene)
        .set("camera", "loop", "false")
        .set("teach", "listen", &format!("\"127.0.0.1:{}\"", free_port()))
        .set_path("teach", "store", &dir.path().join("tasks"))
        .set_path("teach", "tokens_file", &tokens)
        .set_path("segment", "checkpoint", &checkpoint)
        .set_path("record", "dir", &recorded)
        .write(dir.path());
    let child = gasflow()
        .arg("run")
        .arg(&file)
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_with_limit(child, Duration::from_secs(180));
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        recorded.join("summary.json").is_file(),
        "the recorder did not end cleanly: {}",
        text(&out)
    );
}

/// `teach.yaml`: the teaching page and its API answer on the listen address with a token made
/// as the file's header says; a click on the camera's frame and an accept make a demonstration
/// that is stored, recorded and adapted to; the page hears the adaptation status and gets the
/// model's predictions for review, the planner plans in them; Ctrl-C stops the looping
/// dataflow cleanly.
#[test]
fn teach_serves_the_page_and_stops_on_ctrl_c() {
    const FRAMES: u32 = 2;
    let dir = tempfile::tempdir().unwrap();
    let scene = drill_scene(dir.path(), FRAMES);
    let shipped = Shipped::read("teach.yaml");
    let tokens = token_file_as_the_header_says(&shipped, dir.path());
    let token = std::fs::read_to_string(&tokens).unwrap().trim().to_string();
    let checkpoint = repo().join(shipped.param("segment", "checkpoint"));
    let (store, recorded) = (dir.path().join("tasks"), dir.path().join("recorded"));
    let port = free_port();
    let file = shipped
        .set_path("camera", "scene", &scene)
        .set("teach", "listen", &format!("\"127.0.0.1:{port}\""))
        .set_path("teach", "store", &store)
        .set_path("teach", "tokens_file", &tokens)
        .set_path("segment", "checkpoint", &checkpoint)
        .set("segment", "steps", "3")
        .set_path("record", "dir", &recorded)
        .write(dir.path());
    let mut child = gasflow()
        .arg("run")
        .arg(&file)
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    let page = poll(
        &mut child,
        "GET / answering",
        Duration::from_secs(60),
        || {
            http(port, "GET", "/", None, None)
                .ok()
                .filter(|r| r.0 == 200)
        },
    );
    assert!(
        String::from_utf8_lossy(&page.1).contains("<html"),
        "GET / is not the page"
    );
    let (code, _) = http(port, "GET", "/api/frame.png", None, None).unwrap();
    assert_eq!(code, 401, "the API answers without a token");
    let f = teach_one(&mut child, port, &token, &scene, FRAMES);
    let adapted = poll(
        &mut child,
        "adaptation shown on the page",
        Duration::from_secs(60),
        || {
            let task = task_summary(port, &token, TASK)?;
            (task["adaptation"]["state"] == "adapted").then_some(task)
        },
    );
    assert_eq!(adapted["demonstrations"], 1, "{adapted}");
    // The adapted model's predictions reach the page (review mode) and the planner.
    poll(
        &mut child,
        "prediction offered for review",
        Duration::from_secs(30),
        || {
            let state = api(port, "GET", "/api/state", &token, None);
            state["review_frame_id"].as_u64()
        },
    );
    poll(
        &mut child,
        "grasp set recorded",
        Duration::from_secs(30),
        || {
            let sets = std::fs::read_dir(recorded.join("grasps")).ok()?.count();
            (sets > 0).then_some(())
        },
    );

    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = wait_with_limit(child, Duration::from_secs(15));
    assert_eq!(
        out.status.code(),
        Some(130),
        "exit after Ctrl-C:\n{}",
        text(&out)
    );
    assert!(
        http(port, "GET", "/", None, None).is_err(),
        "the page is still served after the run"
    );
    let demos: Vec<Demonstration> = recorded_messages(&recorded, "demonstrations");
    assert_eq!(
        demos.len(),
        1,
        "the accepted demonstration is recorded once"
    );
    assert_eq!((demos[0].task.as_str(), demos[0].frame_index), (TASK, f));
    let stored = std::fs::read_dir(store.join(TASK)).unwrap().count();
    assert_eq!(stored, 1, "the accepted demonstration is in the task store");
}

/// Three network namespaces joined by veth pairs, as a router, an edge and a compute host
/// would be: edge 10.77.1.2 - 10.77.1.1 router 10.77.2.1 - 10.77.2.2 compute, and a link
/// from this test's namespace to the edge (10.77.9.1 - 10.77.9.2) to reach the teaching page.
/// Edge and compute reach each other only through the router. Removed on drop.
struct Hosts {
    tag: u32,
}

impl Hosts {
    const ROUTER_FOR_EDGE: &str = "10.77.1.1";
    const ROUTER_FOR_COMPUTE: &str = "10.77.2.1";
    const EDGE_FOR_TESTS: &str = "10.77.9.2";

    fn ns(&self, host: &str) -> String {
        format!("gf-{host}-{}", self.tag)
    }

    /// The router's end of the edge link.
    fn edge_link(&self) -> String {
        format!("gfre{}", self.tag)
    }

    fn set_edge_link(&self, state: &str) {
        ip(&[
            "-n",
            &self.ns("router"),
            "link",
            "set",
            &self.edge_link(),
            state,
        ])
        .unwrap();
    }

    fn edge_link_down(&self) {
        self.set_edge_link("down");
    }

    fn edge_link_up(&self) {
        self.set_edge_link("up");
    }

    fn create() -> Result<Hosts, String> {
        let hosts = Hosts {
            tag: std::process::id(),
        };
        for host in ["router", "edge", "compute"] {
            ip(&["netns", "add", &hosts.ns(host)])?;
            ip(&["-n", &hosts.ns(host), "link", "set", "lo", "up"])?;
        }
        let t = hosts.tag;
        let (r, e, c) = (hosts.ns("router"), hosts.ns("edge"), hosts.ns("compute"));
        hosts.pair(
            (Some(&r), &hosts.edge_link(), "10.77.1.1/24"),
            (&e, &format!("gfer{t}"), "10.77.1.2/24"),
        )?;
        hosts.pair(
            (Some(&r), &format!("gfrc{t}"), "10.77.2.1/24"),
            (&c, &format!("gfcr{t}"), "10.77.2.2/24"),
        )?;
        hosts.pair(
            (None, &format!("gfhe{t}"), "10.77.9.1/24"),
            (&e, &format!("gfeh{t}"), "10.77.9.2/24"),
        )?;
        Ok(hosts)
    }

    /// A veth pair: one end in namespace `a.0` (this one when `None`), the other in `b.0`.
    fn pair(&self, a: (Option<&str>, &str, &str), b: (&str, &str, &str)) -> Result<(), String> {
        ip(&["link", "add", a.1, "type", "veth", "peer", "name", b.1])?;
        ip(&["link", "set", b.1, "netns", b.0])?;
        ip(&["-n", b.0, "addr", "add", b.2, "dev", b.1])?;
        ip(&["-n", b.0, "link", "set", b.1, "up"])?;
        match a.0 {
            Some(ns) => {
                ip(&["link", "set", a.1, "netns", ns])?;
                ip(&["-n", ns, "addr", "add", a.2, "dev", a.1])?;
                ip(&["-n", ns, "link", "set", a.1, "up"])
            }
            None => {
                ip(&["addr", "add", a.2, "dev", a.1])?;
                ip(&["link", "set", a.1, "up"])
            }
        }
    }

    /// `gasflow ARGS` in `host`'s namespace, in `dir`, its log in `dir/<host>.log`.
    fn gasflow(&self, host: &str, log: &str, dir: &Path, args: &[&str]) -> std::process::Child {
        std::process::Command::new("ip")
            .args([
                "netns",
                "exec",
                &self.ns(host),
                env!("CARGO_BIN_EXE_gasflow"),
            ])
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .current_dir(dir)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join(format!("{log}.log"))).unwrap())
            .spawn()
            .unwrap()
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for host in ["router", "edge", "compute"] {
            let _ = ip(&["netns", "del", &self.ns(host)]);
        }
        let _ = ip(&["link", "del", &format!("gfhe{}", self.tag)]);
    }
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = std::process::Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip` (iproute2): {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("`ip {}`: {}", args.join(" "), text(&out).trim()))
    }
}

/// `teach-cloud-edge.yaml` as deployed: a router, the edge (camera, executor, recorder), the
/// teaching page and a compute node (segment, planner) in network namespaces of their own,
/// over mutual TLS with `make-certs.sh`'s certificates and the shipped router's access
/// control. Frames go edge -> compute, masks and grasp sets come back, demonstrations come
/// from the page. The edge's link is cut for 10 s while a demonstration is accepted: after it
/// comes back the dataflow goes on without a restart, the model adapts to both demonstrations,
/// the robot executes again, and no grasp set older than its time-to-live is executed.
#[test]
fn teach_across_network_namespaces_survives_a_cut_edge_link() {
    const FRAMES: u32 = 2;
    let hosts = Hosts::create().unwrap_or_else(|e| {
        panic!("this test runs the deployment in network namespaces, which needs root and `ip netns` (iproute2): {e}")
    });
    let dir = tempfile::tempdir().unwrap();
    let scene = drill_scene(dir.path(), FRAMES);
    make_certs(
        &dir.path().join("secrets/pki"),
        &[Hosts::ROUTER_FOR_EDGE, Hosts::ROUTER_FOR_COMPUTE],
    );
    // The shipped Zenoh files, each machine connecting to the router's address on its link.
    let deploy = dir.path().join("deploy/cloud-edge");
    std::fs::create_dir_all(&deploy).unwrap();
    for (file, router) in [
        ("router.json5", None),
        ("edge.json5", Some(Hosts::ROUTER_FOR_EDGE)),
        ("teach.json5", Some(Hosts::ROUTER_FOR_EDGE)),
        ("compute.json5", Some(Hosts::ROUTER_FOR_COMPUTE)),
    ] {
        let text = std::fs::read_to_string(repo().join("deploy/cloud-edge").join(file)).unwrap();
        let text = match router {
            Some(a) => text.replace("tls/localhost:7447", &format!("tls/{a}:7447")),
            None => text,
        };
        std::fs::write(deploy.join(file), text).unwrap();
    }
    let shipped = Shipped::read("teach-cloud-edge.yaml");
    let tokens = token_file_as_the_header_says(&shipped, dir.path());
    let token = std::fs::read_to_string(&tokens).unwrap().trim().to_string();
    let checkpoint = repo().join(shipped.param("segment", "checkpoint"));
    let recorded = dir.path().join("recorded");
    let page: std::net::SocketAddr = format!("{}:8080", Hosts::EDGE_FOR_TESTS).parse().unwrap();
    let file = shipped
        .set_path("camera", "scene", &scene)
        .set("teach", "listen", &format!("\"{page}\""))
        .set_path("teach", "store", &dir.path().join("tasks"))
        .set_path("teach", "tokens_file", &tokens)
        .set_path("segment", "checkpoint", &checkpoint)
        .set("segment", "steps", "3")
        .set_path("robot", "scene", &scene)
        .set_path("record", "dir", &recorded)
        .write(dir.path());
    let file = file.to_str().unwrap();

    let check = gasflow()
        .arg("check")
        .arg(file)
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", text(&check));
    let mut router = hosts.gasflow(
        "router",
        "router",
        dir.path(),
        &["router", "--config", "deploy/cloud-edge/router.json5"],
    );
    let mut machines: Vec<(&str, std::process::Child)> =
        [("compute", "compute"), ("edge", "teach"), ("edge", "edge")]
            .into_iter()
            .map(|(host, machine)| {
                (
                    machine,
                    hosts.gasflow(
                        host,
                        machine,
                        dir.path(),
                        &["run", file, "--machine", machine],
                    ),
                )
            })
            .collect();
    let logs = |dir: &Path| {
        ["router", "compute", "teach", "edge"]
            .iter()
            .map(|m| {
                format!(
                    "--- {m}:\n{}",
                    std::fs::read_to_string(dir.join(format!("{m}.log"))).unwrap_or_default()
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let steps = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let teach = &mut machines[1].1;
        let adapted_on = |child: &mut std::process::Child, n: u64, limit: u64| {
            poll(
                child,
                &format!("adapted on {n} demonstrations"),
                Duration::from_secs(limit),
                || {
                    let task = task_summary_at(page, &token, TASK)?;
                    (task["adaptation"]["state"] == "adapted"
                        && task["adaptation"]["demonstrations"] == n)
                        .then_some(())
                },
            )
        };
        poll(teach, "the page", Duration::from_secs(120), || {
            http_at(page, "GET", "/api/tasks", Some(&token), None)
                .ok()
                .filter(|r| r.0 == 200)
        });
        let (_, accepted) = give_one(teach, page, &token, &scene, FRAMES);
        assert_eq!(accepted["published"], true, "{accepted}");
        adapted_on(teach, 1, 120);
        executed_after(&recorded, 0, Duration::from_secs(60));

        // The edge's link goes down for 10 s; a demonstration is accepted meanwhile.
        let cut = std::time::Instant::now();
        hosts.edge_link_down();
        let (_, accepted) = give_one(teach, page, &token, &scene, FRAMES);
        assert_eq!(accepted["stored"], true, "{accepted}");
        std::thread::sleep(Duration::from_secs(10).saturating_sub(cut.elapsed()));
        hosts.edge_link_up();
        let back = gasflow_node::now_ns();

        let up = std::time::Instant::now();
        adapted_on(teach, 2, 180);
        let adapted = up.elapsed();
        executed_after(&recorded, back, Duration::from_secs(120));
        eprintln!(
            "link back: the demonstration of the cut adapted to after {:.2} s, a new frame executed after {:.2} s",
            adapted.as_secs_f64(),
            up.elapsed().as_secs_f64()
        );
    }));
    for (_, child) in &machines {
        interrupt(child);
    }
    // A machine that has not stopped 20 s after Ctrl-C gets a second one, and says so: once in a
    // few CI runs the edge logged nothing of the first (cause not found; see issue 17's notes).
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while std::time::Instant::now() < deadline
        && machines
            .iter_mut()
            .any(|(_, c)| c.try_wait().unwrap().is_none())
    {
        std::thread::sleep(Duration::from_millis(100));
    }
    for (m, child) in &mut machines {
        if child.try_wait().unwrap().is_none() {
            eprintln!("machine `{m}` still running 20 s after Ctrl-C: a second Ctrl-C");
            interrupt(child);
        }
    }
    let statuses: Vec<_> = machines
        .iter_mut()
        .map(|(m, c)| (*m, wait_child(c, Duration::from_secs(30))))
        .collect();
    interrupt(&router);
    let router_status = wait_child(&mut router, Duration::from_secs(10));
    if let Err(e) = steps {
        eprintln!("{}", logs(dir.path()));
        std::panic::resume_unwind(e);
    }
    for (m, status) in &statuses {
        assert_eq!(
            status.code(),
            Some(130),
            "machine `{m}` did not run until Ctrl-C:\n{}",
            logs(dir.path())
        );
    }
    assert!(router_status.success(), "{}", logs(dir.path()));

    // No grasp set older than its time-to-live was executed (the executor's records).
    let ttl_ns = 10_000_000_000u64;
    let results: Vec<ExecutionResult> = recorded_messages(&recorded, "results");
    let times = recorded_times(&recorded, "results");
    assert_eq!(results.len(), times.len());
    for (r, (captured, received)) in results.iter().zip(&times) {
        if r.grasp_rank.is_some() {
            assert!(
                received.saturating_sub(*captured) <= ttl_ns + 1_000_000_000,
                "a grasp set {:.1} s old was executed: {r:?}",
                (received - captured) as f64 / 1e9
            );
        }
    }
}

/// Ctrl-C to `child` (SIGINT).
fn interrupt(child: &std::process::Child) {
    let _ = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
}

/// The (capture, receive) times of `port`'s messages in a recording's index, in sequence order.
fn recorded_times(recorded: &Path, port: &str) -> Vec<(u64, u64)> {
    let index = std::fs::read_to_string(recorded.join("index.jsonl")).unwrap_or_default();
    let mut times: Vec<(u64, u64, u64)> = index
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|e| e["port"] == port)
        .map(|e| {
            let n = |k: &str| e[k].as_u64().unwrap();
            (n("sequence"), n("capture_time_ns"), n("received_ns"))
        })
        .collect();
    times.sort_unstable();
    times.into_iter().map(|(_, c, r)| (c, r)).collect()
}

/// Waits until the recorder got an execution result for a frame captured after `since_ns`.
fn executed_after(recorded: &Path, since_ns: u64, limit: Duration) {
    let start = std::time::Instant::now();
    while !recorded_times(recorded, "results")
        .iter()
        .any(|(c, _)| *c > since_ns)
    {
        assert!(
            start.elapsed() < limit,
            "no execution result for a frame captured after {since_ns} within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn wait_child(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let start = std::time::Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            return child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}
