//! The demo's report: figures computed from what the recorders kept (`recorded/<task>/`), the
//! pictures (PNG) and one HTML page that needs no network, plus `report.json` with the same
//! figures for programs.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use arrow_buffer::Buffer;
use gasflow_fewshot::interval::{Interval, miou_interval};
use gasflow_fewshot::outlier::iou;
use gasflow_fewshot::overlay::overlay;
use gasflow_schemas::{
    AdaptationState, AdaptationStatus, Demonstration, ExecutionResult, Frame, GraspSet, Mask,
    Message,
};
use image::{GrayImage, RgbImage};
use serde::Serialize;

use super::effort::{Curve, Labelled, Measure, TARGET_MIOU, curves, demonstrations};
use super::picture;
use super::plan::TaskPlan;
use gasflow_teach::simulated_operator::Params as TeacherParams;

/// How the report was made, shown at its top.
#[derive(Clone, Debug, Serialize)]
pub struct RunInfo {
    pub command: String,
    pub version: String,
    pub checkpoint: String,
    pub started: String,
    /// Wall seconds of the dataflow run (generation excluded).
    pub run_seconds: f64,
}

/// The whole report.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub run: RunInfo,
    pub tasks: Vec<TaskReport>,
    /// Mean over tasks of each task's held-out mIoU, with its 95 % bootstrap interval.
    pub miou: Option<f64>,
    pub miou_interval: Option<Interval>,
    pub grasped: usize,
    pub held_out: usize,
}

/// One demonstration the simulated teacher gave.
#[derive(Clone, Debug, Serialize)]
pub struct Taught {
    pub scene: String,
    pub frame: u32,
    pub clicks: usize,
    /// IoU of the accepted click segmentation with the ground truth.
    pub iou: f64,
    pub picture: String,
}

/// One held-out frame: what was predicted, planned and executed on it.
#[derive(Clone, Debug, Serialize)]
pub struct HeldOut {
    pub scene: String,
    pub frame: u32,
    /// IoU of the prediction with the ground truth; `None` when nothing was predicted.
    pub iou: Option<f64>,
    pub grasps: usize,
    pub best_score: Option<f32>,
    pub outcome: String,
    pub success: bool,
    pub detail: String,
    pub predicted_picture: String,
    pub truth_picture: String,
}

/// Median seconds of each stage on the held-out frames, as the recorder saw the messages come.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Latency {
    /// The adaptation on every demonstration (reported by `fewshot/segment`).
    pub adapt_s: Option<f64>,
    /// From the later of the frame and the adapted model to the mask.
    pub predict_s: Option<f64>,
    /// From the mask to the grasp set.
    pub plan_s: Option<f64>,
    /// From the grasp set to the execution result.
    pub execute_s: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TaskReport {
    pub name: String,
    pub taught: Vec<Taught>,
    pub held_out: Vec<HeldOut>,
    /// Mean IoU over held-out frames (a frame with no prediction counts 0).
    pub miou: Option<f64>,
    pub successes: usize,
    pub latency: Latency,
    /// Why the adaptation failed, when it did.
    pub adaptation_error: Option<String>,
    /// Teaching-effort curves (fresh, correct-and-teach, prior); empty when not measured.
    pub effort: Vec<Curve>,
}

/// A recorded message and when the recorder got it (ns since the Unix epoch).
struct Received<M> {
    message: M,
    received_ns: u64,
}

/// Every message recorded on `port` in `dir`, in sequence order, with the time the recorder's
/// index gives it.
fn read_port<M: Message>(dir: &Path, port: &str) -> anyhow::Result<Vec<Received<M>>> {
    let index_path = dir.join("index.jsonl");
    let index = std::fs::read_to_string(&index_path)
        .with_context(|| format!("nothing was recorded in {}", dir.display()))?;
    let mut received: HashMap<u64, u64> = HashMap::new();
    for (n, line) in index.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("{}:{}: not JSON", index_path.display(), n + 1))?;
        if v["port"] == port
            && let (Some(seq), Some(at)) = (v["sequence"].as_u64(), v["received_ns"].as_u64())
        {
            received.insert(seq, at);
        }
    }
    let port_dir = dir.join(port);
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(&port_dir) else {
        return Ok(out); // nothing came on this port
    };
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "arrows"))
        .collect();
    paths.sort();
    for p in paths {
        let seq: u64 = p
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.parse().ok())
            .with_context(|| format!("{}: not a recorder file name", p.display()))?;
        let bytes = std::fs::read(&p).with_context(|| format!("cannot read {}", p.display()))?;
        let message: M = gasflow_schemas::decode(Buffer::from_vec(bytes))
            .with_context(|| p.display().to_string())?;
        let received_ns = *received
            .get(&seq)
            .with_context(|| format!("{}: not in {}", p.display(), index_path.display()))?;
        out.push(Received {
            message,
            received_ns,
        });
    }
    Ok(out)
}

fn gray(width: u32, height: u32, data: Vec<u8>, what: &str) -> anyhow::Result<GrayImage> {
    GrayImage::from_raw(width, height, data)
        .with_context(|| format!("{what}: the mask does not fill {width}x{height}"))
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn seconds_between(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 * 1e-9
}

fn save(img: &RgbImage, dir: &Path, name: &str) -> anyhow::Result<String> {
    let path = dir.join(name);
    img.save(&path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(name.to_string())
}

/// The report of one task from its recorder's directory; pictures go to `pictures`, named
/// relative to the report's directory as `<pictures' name>/<file>`.
fn task_report(
    plan: &TaskPlan,
    recorded: &Path,
    pictures: &Path,
    effort: Option<&Measure>,
) -> anyhow::Result<TaskReport> {
    let dir = recorded.join(&plan.name);
    let frames: Vec<Received<Frame>> = read_port(&dir, "frames")?;
    let truths: Vec<Received<Mask>> = read_port(&dir, "truth")?;
    let demos: Vec<Received<Demonstration>> = read_port(&dir, "demonstrations")?;
    let masks: Vec<Received<Mask>> = read_port(&dir, "masks")?;
    let statuses: Vec<Received<AdaptationStatus>> = read_port(&dir, "statuses")?;
    let sets: Vec<Received<GraspSet>> = read_port(&dir, "grasps")?;
    let results: Vec<Received<ExecutionResult>> = read_port(&dir, "results")?;
    std::fs::create_dir_all(pictures)
        .with_context(|| format!("cannot create {}", pictures.display()))?;
    let folder = pictures
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let rel = |name: String| format!("{folder}/{name}");
    let key = |scene: &str, frame: u32| (scene.to_string(), frame);
    let truth_of: HashMap<_, _> = truths
        .iter()
        .map(|t| (key(&t.message.scene, t.message.frame_index), &t.message))
        .collect();

    let mut taught = Vec::new();
    let mut taught_frames = Vec::new();
    for (n, d) in demos.iter().enumerate() {
        let d = &d.message;
        let what = format!("demonstration {} of {}", d.id, plan.name);
        let rgb = RgbImage::from_raw(d.width, d.height, d.rgb.clone())
            .with_context(|| format!("{what}: RGB does not fill the image"))?;
        let mask = gray(d.width, d.height, d.mask.clone(), &what)?;
        let truth = truth_of
            .get(&key(&d.scene, d.frame_index))
            .map(|t| gray(t.width, t.height, t.mask.clone(), &what))
            .transpose()?;
        let mut img = overlay(&rgb, &mask, truth.as_ref());
        picture::clicks(&mut img, &d.clicks);
        taught.push(Taught {
            scene: d.scene.clone(),
            frame: d.frame_index,
            clicks: d.clicks.len(),
            iou: truth.as_ref().map_or(0.0, |t| iou(&mask, t)),
            picture: rel(save(&img, pictures, &format!("taught_{n}.png"))?),
        });
        let truth = truth.with_context(|| format!("{what}: no ground truth was recorded"))?;
        taught_frames.push(Labelled { rgb, truth });
    }

    let adapted = statuses
        .iter()
        .rev()
        .find(|s| s.message.state == AdaptationState::Adapted);
    let adaptation_error = statuses
        .iter()
        .rev()
        .find(|s| s.message.state == AdaptationState::Failed)
        .and_then(|s| s.message.message.clone())
        .filter(|_| adapted.is_none());
    let mut latency = Latency {
        adapt_s: adapted.and_then(|s| s.message.seconds).map(f64::from),
        ..Latency::default()
    };
    let (mut predict, mut plan_s, mut execute) = (Vec::new(), Vec::new(), Vec::new());
    let mut held_out = Vec::new();
    let mut held_frames = Vec::new();
    for (n, f) in plan.held_out.iter().enumerate() {
        let scene = f.scene_name();
        let k = key(&scene, f.frame);
        let what = format!("{} frame {} of {scene}", plan.name, f.frame);
        let frame = frames
            .iter()
            .find(|r| key(&r.message.scene, r.message.index) == k)
            .with_context(|| format!("{what}: the camera's frame was not recorded"))?;
        let fm = &frame.message;
        let rgb = RgbImage::from_raw(fm.width, fm.height, fm.rgb.to_vec())
            .with_context(|| format!("{what}: RGB does not fill the frame"))?;
        let truth = truth_of
            .get(&k)
            .with_context(|| format!("{what}: no ground truth was recorded"))?;
        let truth = gray(truth.width, truth.height, truth.mask.clone(), &what)?;
        let mask = masks
            .iter()
            .find(|m| key(&m.message.scene, m.message.frame_index) == k);
        let set = sets
            .iter()
            .find(|s| key(&s.message.scene, s.message.frame_index) == k);
        let result = results
            .iter()
            .find(|r| key(&r.message.scene, r.message.frame_index) == k);
        let predicted = mask
            .map(|m| {
                gray(
                    m.message.width,
                    m.message.height,
                    m.message.mask.clone(),
                    &what,
                )
            })
            .transpose()?;
        if let Some(m) = mask {
            let ready = adapted.map_or(frame.received_ns, |a| a.received_ns);
            predict.push(seconds_between(frame.received_ns.max(ready), m.received_ns));
            if let Some(s) = set {
                plan_s.push(seconds_between(m.received_ns, s.received_ns));
                if let Some(r) = result {
                    execute.push(seconds_between(s.received_ns, r.received_ns));
                }
            }
        }
        let empty = GrayImage::new(fm.width, fm.height);
        let mut img = overlay(&rgb, predicted.as_ref().unwrap_or(&empty), Some(&truth));
        let success = result.is_some_and(|r| r.message.success);
        if let Some(best) = set.and_then(|s| s.message.grasps.first()) {
            let colour = if success {
                picture::GREEN
            } else {
                picture::ORANGE
            };
            picture::grasp(&mut img, best, &fm.intrinsics, colour);
        }
        let truth_img = overlay(&rgb, &truth, None);
        held_frames.push(Labelled {
            rgb: rgb.clone(),
            truth: truth.clone(),
        });
        held_out.push(HeldOut {
            scene: scene.clone(),
            frame: f.frame,
            iou: predicted.as_ref().map(|p| iou(p, &truth)),
            grasps: set.map_or(0, |s| s.message.grasps.len()),
            best_score: set.and_then(|s| s.message.grasps.first()).map(|g| g[0]),
            outcome: result.map_or_else(
                || {
                    if mask.is_none() {
                        "not predicted".into()
                    } else {
                        "not executed".into()
                    }
                },
                |r| r.message.outcome.clone(),
            ),
            success,
            detail: result
                .map(|r| r.message.detail.clone())
                .or_else(|| set.and_then(|s| s.message.reason.clone()))
                .unwrap_or_default(),
            predicted_picture: rel(save(&img, pictures, &format!("held_out_{n}.png"))?),
            truth_picture: rel(save(
                &truth_img,
                pictures,
                &format!("held_out_{n}_truth.png"),
            )?),
        });
    }
    latency.predict_s = median(predict);
    latency.plan_s = median(plan_s);
    latency.execute_s = median(execute);
    let ious: Vec<f64> = held_out.iter().map(|h| h.iou.unwrap_or(0.0)).collect();
    let effort = match effort {
        Some(measure) => {
            measure.progress.note(&plan.name);
            let teacher: TeacherParams =
                serde_json::from_value(serde_json::json!({ "task": plan.name }))
                    .expect("teach/simulated's defaults");
            curves(measure, &teacher, &taught_frames, &held_frames)
                .context("measuring the teaching effort")?
        }
        None => Vec::new(),
    };
    Ok(TaskReport {
        name: plan.name.clone(),
        taught,
        miou: (!ious.is_empty()).then(|| ious.iter().sum::<f64>() / ious.len() as f64),
        successes: held_out.iter().filter(|h| h.success).count(),
        held_out,
        latency,
        adaptation_error,
        effort,
    })
}

/// The report of a demo run from the recorders' directories under `recorded`, with its
/// pictures in `<out>/report/`.
/// With `effort`, each task's teaching-effort curves are measured (one progress stage).
pub fn build(
    plans: &[TaskPlan],
    recorded: &Path,
    out: &Path,
    run: RunInfo,
    effort: Option<&Measure>,
) -> anyhow::Result<Report> {
    if let Some(m) = effort {
        let total = plans.iter().map(|p| demonstrations(p.taught.len())).sum();
        m.progress.start("effort", total);
    }
    let mut tasks = Vec::new();
    for plan in plans {
        let pictures = out.join("report").join(&plan.name);
        tasks.push(
            task_report(plan, recorded, &pictures, effort)
                .with_context(|| format!("the report of task {}", plan.name))?,
        );
        // Picture paths are relative to the report: `report/<task>/<file>`.
        let t = tasks.last_mut().expect("just pushed");
        let prefix = |p: &mut String| *p = format!("report/{p}");
        t.taught.iter_mut().for_each(|x| prefix(&mut x.picture));
        for h in &mut t.held_out {
            prefix(&mut h.predicted_picture);
            prefix(&mut h.truth_picture);
        }
    }
    if let Some(m) = effort {
        m.progress.finish();
    }
    let per_task: Vec<Vec<f64>> = tasks
        .iter()
        .map(|t| t.held_out.iter().map(|h| h.iou.unwrap_or(0.0)).collect())
        .collect();
    let refs: Vec<&[f64]> = per_task.iter().map(Vec::as_slice).collect();
    let miou = (!tasks.is_empty())
        .then(|| tasks.iter().filter_map(|t| t.miou).sum::<f64>() / tasks.len() as f64);
    Ok(Report {
        run,
        miou,
        miou_interval: miou_interval(&refs),
        grasped: tasks.iter().map(|t| t.successes).sum(),
        held_out: tasks.iter().map(|t| t.held_out.len()).sum(),
        tasks,
    })
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".into(), |v| format!("{v:.digits$}"))
}

/// Line colours of the effort modes, in [`super::effort::MODES`]' order.
const MODE_COLOURS: [&str; 3] = ["#1f77b4", "#d62728", "#2ca02c"];

/// The table of clicks until the target per task and mode (nothing when not measured).
fn effort_table(h: &mut String, r: &Report) {
    if r.tasks.iter().all(|t| t.effort.is_empty()) {
        return;
    }
    let _ = write!(
        h,
        r#"<h2>Teaching effort</h2>
<p>Clicks (and compute seconds: the click segmenter's answers and every adaptation) until the
held-out mIoU reaches {TARGET_MIOU}, or, where it never does, until the best mIoU reached. Each
task's frames were taught again in three ways, the model adapted after each demonstration:
<i>fresh demonstrations</i> (from nothing, as the run's teacher did), <i>correct-and-teach</i>
(the next demonstration starts from the model's prediction, review mode, and only its errors
are clicked) and <i>prediction as prior</i> (clicks from nothing, the prediction a prior of the
click segmenter). A person's own time per click is not simulated.</p>
<table id="effort"><thead><tr><th>task</th><th>mode</th><th>demonstrations</th><th>clicks</th><th>seconds</th><th>held-out mIoU</th><th>reached {TARGET_MIOU}</th></tr></thead><tbody>
"#
    );
    for t in &r.tasks {
        for c in &t.effort {
            let Some(p) = c.at() else { continue };
            let _ = writeln!(
                h,
                r#"<tr data-task="{task}" data-mode="{mode:?}"><td>{task}</td><td>{name}</td><td>{d}</td><td class="clicks">{k}</td><td>{s:.0}</td><td class="effort-miou">{m:.3}</td><td>{yes}</td></tr>"#,
                task = esc(&t.name),
                mode = c.mode,
                name = c.mode.name(),
                d = p.demonstrations,
                k = p.clicks,
                s = p.seconds,
                m = p.miou,
                yes = if c.reached { "yes" } else { "no (best)" },
            );
        }
    }
    h.push_str("</tbody></table>\n");
}

/// The curves clicks -> held-out mIoU of one task, as inline SVG.
fn effort_svg(curves: &[Curve]) -> String {
    let (w, ht, left, bottom) = (520.0, 260.0, 48.0, 36.0);
    let max_clicks = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.clicks))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let x = |clicks: usize| left + (w - left - 12.0) * clicks as f64 / max_clicks;
    let y = |miou: f64| (ht - bottom) * (1.0 - miou.clamp(0.0, 1.0)) + 8.0;
    let mut s = format!(
        r##"<svg class="effort" width="{w}" height="{ht}" viewBox="0 0 {w} {ht}" role="img" aria-label="clicks against held-out mIoU"><g font-size="11" fill="#555">"##
    );
    for tick in [0.0, 0.2, 0.4, 0.6, 0.8, 1.0] {
        let _ = write!(
            s,
            r##"<line x1="{l}" x2="{r}" y1="{yy:.1}" y2="{yy:.1}" stroke="{c}"/><text x="{tx}" y="{ty:.1}" text-anchor="end">{tick:.1}</text>"##,
            l = left,
            r = w - 12.0,
            yy = y(tick),
            c = if tick == TARGET_MIOU { "#999" } else { "#eee" },
            tx = left - 4.0,
            ty = y(tick) + 4.0,
        );
    }
    let _ = write!(
        s,
        r#"<text x="{cx}" y="{by}" text-anchor="middle">clicks (all demonstrations so far); 0 to {max_clicks}</text><text x="12" y="{my}" transform="rotate(-90 12 {my})" text-anchor="middle">held-out mIoU</text></g>"#,
        cx = (left + w) / 2.0,
        by = ht - 6.0,
        my = (ht - bottom) / 2.0,
    );
    for (c, colour) in curves.iter().zip(MODE_COLOURS) {
        let pts: Vec<String> = c
            .points
            .iter()
            .map(|p| format!("{:.1},{:.1}", x(p.clicks), y(p.miou)))
            .collect();
        let _ = write!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2"/>"#,
            pts.join(" ")
        );
        for p in &c.points {
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{colour}"><title>{}: {} demonstrations, {} clicks, mIoU {:.3}</title></circle>"#,
                x(p.clicks),
                y(p.miou),
                c.mode.name(),
                p.demonstrations,
                p.clicks,
                p.miou
            );
        }
    }
    for (i, (c, colour)) in curves.iter().zip(MODE_COLOURS).enumerate() {
        let ly = 16.0 + 15.0 * i as f64;
        let _ = write!(
            s,
            r#"<rect x="{lx}" y="{ry}" width="12" height="3" fill="{colour}"/><text x="{tx}" y="{ty}" font-size="11">{}</text>"#,
            c.mode.name(),
            lx = w - 170.0,
            ry = ly - 4.0,
            tx = w - 154.0,
            ty = ly,
        );
    }
    s.push_str("</svg>\n");
    s
}

/// The report as one HTML page (pictures by relative path, no script or style from elsewhere).
pub fn html(r: &Report) -> String {
    let mut h = String::new();
    let miou = match (r.miou, r.miou_interval) {
        (Some(m), Some(i)) => format!("{m:.3} [{:.3}, {:.3}]", i.lo, i.hi),
        (m, _) => opt(m, 3),
    };
    let _ = write!(
        h,
        r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>gasflow demo report</title>
<style>
body {{ font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1200px; padding: 0 1em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ border: 1px solid #ccc; padding: 4px 8px; text-align: right; }}
th:first-child, td:first-child, #run td {{ text-align: left; }}
figure {{ display: inline-block; margin: 0 8px 12px 0; vertical-align: top; }}
figure img {{ width: 380px; display: block; }}
figcaption {{ font-size: 13px; color: #555; max-width: 380px; }}
.ok {{ color: #17803d; }} .bad {{ color: #b42318; }}
#missing {{ display: none; background: #fde2e1; padding: 8px; }}
code {{ background: #f3f3f3; padding: 1px 4px; }}
</style></head><body>
<h1>gasflow demo: a few clicks → a learned grasp area → grasps</h1>
<p id="missing"></p>
<p>For each task a simulated non-expert clicked on a few camera images (the standard click
protocol, against the ground truth); the meta-trained U-Net adapted to those masks; it predicted
the grasp area on scenes it was not taught on; the planner planned grasps only inside the
prediction; a simulated Panda hand executed the best one on the scene's true geometry.</p>
<table id="summary"><thead><tr><th>task</th><th>demonstrations</th><th>clicks</th><th>held-out scenes</th>
<th>mIoU</th><th>grasped in simulation</th><th>adapt s</th><th>predict s</th><th>plan s</th><th>execute s</th></tr></thead><tbody>
"#
    );
    for t in &r.tasks {
        let clicks: usize = t.taught.iter().map(|d| d.clicks).sum();
        let _ = writeln!(
            h,
            r#"<tr data-task="{name}"><td>{name}</td><td>{demos}</td><td>{clicks}</td><td>{held}</td><td class="miou">{miou}</td><td class="grasped">{ok} of {held}</td><td>{a}</td><td>{p}</td><td>{pl}</td><td>{e}</td></tr>"#,
            name = esc(&t.name),
            demos = t.taught.len(),
            held = t.held_out.len(),
            miou = opt(t.miou, 3),
            ok = t.successes,
            a = opt(t.latency.adapt_s, 1),
            p = opt(t.latency.predict_s, 2),
            pl = opt(t.latency.plan_s, 2),
            e = opt(t.latency.execute_s, 2),
        );
    }
    let _ = write!(
        h,
        r#"<tr><th>all</th><td></td><td></td><td>{held}</td><td id="miou">{miou}</td><td id="grasped">{ok} of {held}</td><td colspan="4"></td></tr>
</tbody></table>
<p>mIoU: mean over tasks of each task's mean IoU on its held-out scenes, with the 95 %
bootstrap interval over tasks and images. Latencies are medians over the held-out frames as the
recorder saw the messages arrive, with every task's nodes sharing the machine's cores.</p>
<table id="run"><tbody>
<tr><td>command</td><td><code>{command}</code></td></tr>
<tr><td>gasflow</td><td>{version}</td></tr>
<tr><td>checkpoint</td><td><code>{checkpoint}</code></td></tr>
<tr><td>started</td><td>{started}</td></tr>
<tr><td>dataflow run</td><td>{secs:.0} s</td></tr>
</tbody></table>
"#,
        held = r.held_out,
        ok = r.grasped,
        command = esc(&r.run.command),
        version = esc(&r.run.version),
        checkpoint = esc(&r.run.checkpoint),
        started = esc(&r.run.started),
        secs = r.run.run_seconds,
    );
    effort_table(&mut h, r);
    for t in &r.tasks {
        let _ = writeln!(h, "<h2 id=\"{0}\">{0}</h2>", esc(&t.name));
        if let Some(e) = &t.adaptation_error {
            let _ = writeln!(h, "<p class=\"bad\">The adaptation failed: {}</p>", esc(e));
        }
        h.push_str("<h3>Demonstrations</h3>\n<p>The click segmentation the teacher accepted (red), the ground truth's outline (green), positive clicks green, negative red.</p>\n");
        for d in &t.taught {
            let _ = writeln!(
                h,
                r#"<figure><img src="{src}" alt="demonstration"><figcaption>{scene} frame {frame}: {clicks} clicks, IoU {iou:.2} with the ground truth</figcaption></figure>"#,
                src = esc(&d.picture),
                scene = esc(&d.scene),
                frame = d.frame,
                clicks = d.clicks,
                iou = d.iou,
            );
        }
        if !t.effort.is_empty() {
            h.push_str("<h3>Teaching effort</h3>\n");
            h.push_str(&effort_svg(&t.effort));
        }
        h.push_str("<h3>Held-out scenes</h3>\n<p>Left: the predicted grasp area (red), the ground truth's outline (green) and the best planned grasp (green when it held in simulation, orange when it did not). Right: the ground truth.</p>\n");
        for x in &t.held_out {
            let verdict = if x.success {
                "<span class=\"ok\">grasped</span>".to_string()
            } else {
                format!("<span class=\"bad\">{}</span>", esc(&x.outcome))
            };
            let score = x
                .best_score
                .map_or_else(String::new, |s| format!(", best score {s:.2}"));
            let _ = writeln!(
                h,
                r#"<div><figure><img src="{p}" alt="prediction and grasp"><figcaption>{scene} frame {frame}: IoU {iou}, {n} grasps{score}; {verdict}. {detail}</figcaption></figure><figure><img src="{t}" alt="ground truth"><figcaption>ground truth</figcaption></figure></div>"#,
                p = esc(&x.predicted_picture),
                t = esc(&x.truth_picture),
                scene = esc(&x.scene),
                frame = x.frame,
                iou = opt(x.iou, 2),
                n = x.grasps,
                detail = esc(&x.detail),
            );
        }
    }
    // Says so on the page when a picture is missing (a report copied without its folder).
    h.push_str(
        r#"<script>
window.addEventListener("load", () => {
  const bad = [...document.images].filter(i => !(i.complete && i.naturalWidth > 0));
  document.body.dataset.images = document.images.length;
  document.body.dataset.missing = bad.length;
  if (bad.length) {
    const m = document.getElementById("missing");
    m.textContent = bad.length + " of " + document.images.length + " pictures did not load (first: " + bad[0].getAttribute("src") + "): keep report.html beside its report/ folder.";
    m.style.display = "block";
  }
});
</script>
</body></html>
"#,
    );
    h
}
