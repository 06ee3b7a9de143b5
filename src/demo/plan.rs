//! What the demo runs: per task, the custom set's frames the simulated teacher demonstrates on
//! and the held-out frames it predicts on (read from the set's shard), and the dataflow YAML
//! that runs them (one group of nodes per task).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use gasflow_datasets::DatasetError;
use gasflow_datasets::custom::{CUSTOM_SUPPORT, task_kind};
use gasflow_datasets::gas::shards::{Manifest, for_each_task};
use gasflow_datasets::graspnet::GraspNetRoot;
use gasflow_datasets::synth::objects::ObjectKind;

/// One frame of a generated scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SceneFrame {
    pub scene: u32,
    pub frame: u32,
}

impl SceneFrame {
    /// The scene name frames carry (`scene_0007`).
    pub fn scene_name(&self) -> String {
        format!("scene_{:04}", self.scene)
    }
}

/// One task of the demo.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskPlan {
    pub name: String,
    pub kind: ObjectKind,
    /// The frames the simulated teacher demonstrates on (the custom set's best support views).
    pub taught: Vec<SceneFrame>,
    /// One frame of each held-out scene (other arrangements, other instances).
    pub held_out: Vec<SceneFrame>,
}

impl TaskPlan {
    /// Every frame the camera replays, taught ones first.
    pub fn frames(&self) -> impl Iterator<Item = &SceneFrame> {
        self.taught.iter().chain(&self.held_out)
    }
}

/// The demo's tasks from the custom set in `set` (its shard and manifest), with `shots` taught
/// frames and at most `held_out` held-out frames each, in the order of `tasks`.
pub fn plan_tasks(
    set: &Path,
    manifest: &Manifest,
    tasks: &[String],
    shots: usize,
    held_out: usize,
) -> Result<Vec<TaskPlan>, DatasetError> {
    let mut plans: Vec<TaskPlan> = Vec::new();
    for shard in &manifest.shards {
        for_each_task(&set.join(&shard.name), |task| {
            if !tasks.contains(&task.task_name) {
                return Ok(());
            }
            let kind = task_kind(&task.task_name).map_err(|e| DatasetError::invalid(set, e))?;
            let frames: Vec<SceneFrame> = task
                .images
                .iter()
                .map(|i| SceneFrame {
                    scene: i.scene,
                    frame: i.frame,
                })
                .collect();
            let (support, query) = frames.split_at(CUSTOM_SUPPORT.min(frames.len()));
            plans.push(TaskPlan {
                name: task.task_name.clone(),
                kind,
                taught: support.iter().take(shots).copied().collect(),
                held_out: query.iter().take(held_out).copied().collect(),
            });
            Ok(())
        })?;
    }
    let mut ordered = Vec::new();
    for name in tasks {
        let plan = plans.iter().find(|p| &p.name == name).ok_or_else(|| {
            DatasetError::invalid(set, format!("the custom set has no task `{name}`"))
        })?;
        if plan.taught.len() < shots || plan.held_out.is_empty() {
            return Err(DatasetError::invalid(
                set,
                format!(
                    "task `{name}` has {} support and {} query images; the demo needs {shots} and at least 1",
                    plan.taught.len(),
                    plan.held_out.len()
                ),
            ));
        }
        ordered.push(plan.clone());
    }
    Ok(ordered)
}

/// Settings of the generated dataflow that are not per task.
#[derive(Clone, Debug)]
pub struct FlowSettings {
    /// The custom set's GraspNet root (`<set>/graspnet`).
    pub graspnet: PathBuf,
    pub checkpoint: PathBuf,
    pub shots: usize,
    /// Where each task's recorder writes (`<recorded>/<task>`).
    pub recorded: PathBuf,
}

/// A task's scenes and frames as the camera, ground-truth and robot nodes name them.
struct Replay {
    /// `[dir, dir, ...]`: each scene once, in the order its first frame comes.
    dirs: String,
    /// `scene_0000: [3, 1], scene_0004: [0]`.
    selection: String,
    frames: usize,
}

impl Replay {
    fn of(p: &TaskPlan, root: &GraspNetRoot) -> Self {
        let mut scenes: Vec<u32> = Vec::new();
        for f in p.frames() {
            if !scenes.contains(&f.scene) {
                scenes.push(f.scene);
            }
        }
        let dirs: Vec<String> = scenes
            .iter()
            .map(|&s| yaml_path(&root.scene_dir(s)))
            .collect();
        let selection: Vec<String> = scenes
            .iter()
            .map(|&s| {
                let list: Vec<String> = p
                    .frames()
                    .filter(|f| f.scene == s)
                    .map(|f| f.frame.to_string())
                    .collect();
                format!(
                    "{}: [{}]",
                    SceneFrame { scene: s, frame: 0 }.scene_name(),
                    list.join(", ")
                )
            })
            .collect();
        Self {
            dirs: format!("[{}]", dirs.join(", ")),
            selection: selection.join(", "),
            frames: p.frames().count(),
        }
    }
}

/// The nodes every flow of a task has: the camera (`camera_extra` appended to its params),
/// fewshot/segment fed by `teacher`'s demonstrations, the planner, and the simulated robot.
fn task_nodes(
    y: &mut String,
    p: &TaskPlan,
    r: &Replay,
    s: &FlowSettings,
    teacher: &str,
    camera_extra: &str,
    segment_extra: &str,
) {
    let t = &p.name;
    let (dirs, kind, frames) = (&r.dirs, p.kind.name(), r.frames);
    let checkpoint = yaml_path(&s.checkpoint);
    let _ = write!(
        y,
        "\x20 - id: {t}-camera\n\
         \x20   operator: camera/graspnet\n\
         \x20   params:\n\
         \x20     scene: {dirs}\n\
         \x20     frames: {{ {selection} }}{camera_extra}\n\
         \x20 - id: {t}-segment\n\
         \x20   operator: fewshot/segment\n\
         \x20   inputs: {{ frame: {t}-camera/frame, demonstration: {teacher}/demonstration }}\n\
         \x20   params: {{ checkpoint: {checkpoint}, task: {t}{segment_extra} }}\n\
         \x20 - id: {t}-planner\n\
         \x20   operator: grasp/planner\n\
         \x20   inputs: {{ frame: {t}-camera/frame, mask: {t}-segment/mask }}\n\
         \x20   params: {{ planner: {{ top_k: 10 }}, base_from_frame_pose: true, keep_frames: {frames} }}\n\
         \x20 - id: {t}-robot\n\
         \x20   operator: execute/sim\n\
         \x20   inputs: {{ grasps: {t}-planner/grasps }}\n\
         \x20   params:\n\
         \x20     scene: {dirs}\n\
         \x20     kind: {kind}\n\
         \x20     # Frames wait for the adaptation, so grasps can be old when they come: a replay,\n\
         \x20     # not a live robot. The workspace is the table and 0.5 m above.\n\
         \x20     safety: {{ ttl_s: 3600, workspace_min: [-0.5, -0.5, -0.01], workspace_max: [0.5, 0.5, 0.5] }}\n",
        selection = r.selection,
    );
}

/// The dataflow YAML of the demo: per task a camera replaying its taught then its held-out
/// frames, the ground truth, the simulated teacher, `fewshot/segment`, the planner, the
/// simulated robot and a recorder.
pub fn dataflow_yaml(plans: &[TaskPlan], s: &FlowSettings) -> String {
    let root = GraspNetRoot::new(&s.graspnet);
    let mut y = String::new();
    y.push_str(
        "# Written by `gasflow demo` for the tasks it was given; rerun it with\n\
         #   gasflow run <this file>\n\
         # Per task: the camera replays the frames the simulated teacher demonstrates on, then one\n\
         # frame of each held-out scene; the teacher clicks as the standard click protocol does\n\
         # (against the ground truth); fewshot/segment adapts the meta-checkpoint once every\n\
         # demonstration is there and predicts the grasp area on every frame; the planner plans\n\
         # inside the prediction; the simulated robot executes the best grasp on the scene's\n\
         # true geometry; the recorder keeps it all for the report.\n\
         name: demo\n\
         startup_timeout_s: 120\n\
         nodes:\n",
    );
    for p in plans {
        let t = &p.name;
        let r = Replay::of(p, &root);
        let (shots, frames) = (s.shots, r.frames);
        let _ = writeln!(
            y,
            "\n  # {t}: {shots} demonstrations, then {} held-out scenes",
            p.held_out.len()
        );
        task_nodes(
            &mut y,
            p,
            &r,
            s,
            &format!("{t}-teacher"),
            "",
            &format!(", shots: {shots}, min_shots: {shots}, wait_frames: {frames}"),
        );
        let _ = write!(
            y,
            "\x20 - id: {t}-truth\n\
             \x20   operator: camera/part-mask\n\
             \x20   inputs: {{ frame: {t}-camera/frame }}\n\
             \x20   params: {{ scene: {dirs}, kind: {kind}, task: {t} }}\n\
             \x20 - id: {t}-teacher\n\
             \x20   operator: teach/simulated\n\
             \x20   inputs: {{ frame: {t}-camera/frame, truth: {t}-truth/mask }}\n\
             \x20   params: {{ task: {t}, demonstrations: {shots} }}\n\
             \x20 - id: {t}-record\n\
             \x20   operator: record/files\n\
             \x20   inputs: {{ frames: {t}-camera/frame, truth: {t}-truth/mask, demonstrations: {t}-teacher/demonstration, masks: {t}-segment/mask, statuses: {t}-segment/status, grasps: {t}-planner/grasps, results: {t}-robot/result }}\n\
             \x20   params: {{ dir: {record}, replace: true }}\n",
            dirs = r.dirs,
            kind = p.kind.name(),
            record = yaml_path(&s.recorded.join(t)),
        );
    }
    y
}

/// Where `gasflow demo --serve`'s page listens and what it keeps.
#[derive(Clone, Debug)]
pub struct Serve {
    pub listen: String,
    pub tokens_file: PathBuf,
    /// The teaching page's task store.
    pub store: PathBuf,
}

/// The dataflow of `gasflow demo --serve`: one task's frames on a loop (one a second) for a
/// person to teach on the teaching page; each accepted demonstration adapts the
/// meta-checkpoint, and the planner and the simulated robot act on its predictions, which the
/// page offers for review.
pub fn serve_yaml(p: &TaskPlan, s: &FlowSettings, serve: &Serve) -> String {
    let root = GraspNetRoot::new(&s.graspnet);
    let r = Replay::of(p, &root);
    let t = &p.name;
    let mut y = format!(
        "# Written by `gasflow demo --serve`: teach {t} on the page, the model in the loop;\n\
         #   gasflow run <this file>          # Ctrl-C stops it\n\
         name: demo-serve\n\
         startup_timeout_s: 120\n\
         nodes:\n\
         \x20 - id: teach\n\
         \x20   operator: teach/web\n\
         \x20   inputs: {{ frame: {t}-camera/frame, prediction: {t}-segment/mask, status: {t}-segment/status }}\n\
         \x20   params: {{ listen: {listen}, store: {store}, tokens_file: {tokens} }}\n",
        listen = serde_json::to_string(&serve.listen).expect("a string serialises"),
        store = yaml_path(&serve.store),
        tokens = yaml_path(&serve.tokens_file),
    );
    task_nodes(
        &mut y,
        p,
        &r,
        s,
        "teach",
        "\n      loop: true\n      rate_hz: 1",
        ", shots: 10",
    );
    let _ = write!(
        y,
        "\x20 - id: {t}-record\n\
         \x20   operator: record/files\n\
         \x20   inputs: {{ demonstrations: teach/demonstration, masks: {t}-segment/mask, statuses: {t}-segment/status, grasps: {t}-planner/grasps, results: {t}-robot/result }}\n\
         \x20   params: {{ dir: {record}, replace: true }}\n",
        record = yaml_path(&s.recorded.join(t)),
    );
    y
}

/// A path as a YAML flow scalar (forward slashes; quoted when it holds a character YAML reads).
fn yaml_path(p: &Path) -> String {
    let s = p.to_string_lossy().replace('\\', "/");
    if s.chars()
        .all(|c| c.is_ascii_alphanumeric() || "/._-".contains(c))
    {
        s
    } else {
        serde_json::to_string(&s).expect("a string serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> TaskPlan {
        let f = |scene, frame| SceneFrame { scene, frame };
        TaskPlan {
            name: "drill_grip".into(),
            kind: ObjectKind::Drill,
            taught: vec![f(0, 3), f(0, 1), f(1, 2)],
            held_out: vec![f(4, 0), f(5, 6)],
        }
    }

    #[test]
    fn the_dataflow_checks_and_replays_taught_then_held_out_frames() {
        let settings = FlowSettings {
            graspnet: "out/demo/custom/graspnet".into(),
            checkpoint: "models/parts-w256".into(),
            shots: 3,
            recorded: "out/demo/recorded".into(),
        };
        let yaml = dataflow_yaml(&[plan()], &settings);
        assert!(
            yaml.contains(
                "frames: { scene_0000: [3, 1], scene_0001: [2], scene_0004: [0], scene_0005: [6] }"
            ),
            "{yaml}"
        );
        let d = crate::dataflow::parse(Path::new("demo.yaml"), &yaml, crate::registry::OPERATORS)
            .unwrap_or_else(|e| panic!("{e}\n{yaml}"));
        assert_eq!(d.nodes.len(), 7);
        assert!(yaml.contains("min_shots: 3, wait_frames: 5"));
        assert!(yaml.contains("dir: out/demo/recorded/drill_grip"));
    }

    #[test]
    fn odd_paths_are_quoted() {
        assert_eq!(yaml_path(Path::new("a b/c")), "\"a b/c\"");
        assert_eq!(yaml_path(Path::new("out/x_1.y")), "out/x_1.y");
    }
}
