//! `gasflow demo`, reduced (one task, two demonstrations, two held-out scenes, small images),
//! end to end with the real binary: it generates the scenes, teaches, adapts the shipped
//! checkpoint, predicts, plans and executes, and the report's figures equal what the run's
//! recorders kept. The report then loads in headless Chromium with every picture resolved.
//!
//! Needs Debian's `chromium`: `operators/teach/scripts/install-browser.sh`.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{gasflow, recorded_messages, text, wait_with_limit};
use gasflow_schemas::{Demonstration, ExecutionResult, Mask};
use serde_json::Value;

const TASK: &str = "drill_grip";

fn iou(a: &[u8], b: &[u8]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        inter += (x > 0 && y > 0) as usize;
        union += (x > 0 || y > 0) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

#[test]
fn a_reduced_demo_reports_what_its_recorders_kept() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/parts-w256");
    let child = gasflow()
        .current_dir(dir.path())
        .args(["demo", "--tasks", TASK, "--shots", "2", "--held-out", "2"])
        .args(["--size", "320x180", "--checkpoint"])
        .arg(&checkpoint)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = wait_with_limit(child, Duration::from_secs(900));
    let printed = text(&out);
    assert!(out.status.success(), "{printed}");
    assert!(
        printed.contains("report: out/demo/report.html"),
        "{printed}"
    );

    let demo = dir.path().join("out/demo");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(demo.join("report.json")).unwrap()).unwrap();
    let task = &report["tasks"][0];
    assert_eq!(task["name"], TASK);

    // The demonstrations are the teacher's, as recorded.
    let recorded = demo.join("recorded").join(TASK);
    let demos: Vec<Demonstration> = recorded_messages(&recorded, "demonstrations");
    assert_eq!(demos.len(), 2, "{printed}");
    let clicks: Vec<u64> = demos.iter().map(|d| d.clicks.len() as u64).collect();
    let reported: Vec<u64> = task["taught"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["clicks"].as_u64().unwrap())
        .collect();
    assert_eq!(reported, clicks);

    // Every held-out frame's IoU is the recorded prediction's against the recorded truth.
    let masks: Vec<Mask> = recorded_messages(&recorded, "masks");
    let truths: Vec<Mask> = recorded_messages(&recorded, "truth");
    let results: Vec<ExecutionResult> = recorded_messages(&recorded, "results");
    let held = task["held_out"].as_array().unwrap();
    assert_eq!(held.len(), 2);
    let mut ious = Vec::new();
    for h in held {
        let (scene, frame) = (h["scene"].as_str().unwrap(), h["frame"].as_u64().unwrap());
        let find = |list: &[Mask]| {
            list.iter()
                .find(|m| m.scene == scene && u64::from(m.frame_index) == frame)
                .cloned()
        };
        let truth = find(&truths).unwrap_or_else(|| panic!("no truth for {scene}/{frame}"));
        let predicted =
            find(&masks).unwrap_or_else(|| panic!("no prediction for {scene}/{frame}: {printed}"));
        let expected = iou(&predicted.mask, &truth.mask);
        let got = h["iou"].as_f64().unwrap();
        assert!(
            (got - expected).abs() < 1e-9,
            "{scene}/{frame}: {got} vs {expected}"
        );
        ious.push(expected);
        let result = results
            .iter()
            .find(|r| r.scene == scene && u64::from(r.frame_index) == frame)
            .unwrap_or_else(|| panic!("no execution result for {scene}/{frame}"));
        assert_eq!(h["success"].as_bool().unwrap(), result.success);
        assert_eq!(h["outcome"].as_str().unwrap(), result.outcome);
    }
    let miou = ious.iter().sum::<f64>() / ious.len() as f64;
    assert!((report["miou"].as_f64().unwrap() - miou).abs() < 1e-9);
    let grasped = held.iter().filter(|h| h["success"] == true).count() as u64;
    assert_eq!(report["grasped"].as_u64().unwrap(), grasped);

    // The teaching-effort curves: three modes, a point per demonstration; the fresh one
    // re-teaches what the run's teacher did, and every mode shares the first demonstration.
    let effort = task["effort"].as_array().unwrap();
    let modes: Vec<&str> = effort.iter().map(|c| c["mode"].as_str().unwrap()).collect();
    assert_eq!(modes, ["fresh", "review", "prior"]);
    let points = |c: &Value| c["points"].as_array().unwrap().clone();
    for c in effort {
        let p = points(c);
        assert_eq!(p.len(), 2, "{c}");
        assert!(p[0]["clicks"].as_u64() <= p[1]["clicks"].as_u64(), "{c}");
        assert!(
            p.iter()
                .all(|p| (0.0..=1.0).contains(&p["miou"].as_f64().unwrap()))
        );
        assert_eq!(p[0]["clicks"], points(&effort[0])[0]["clicks"]);
    }
    assert_eq!(
        points(&effort[0])[1]["clicks"].as_u64().unwrap(),
        clicks.iter().sum::<u64>(),
        "the fresh curve's clicks are the run's"
    );

    // The page in a real browser: it loads, every picture resolves, and its summary shows the
    // same figures.
    let page = demo.join("report.html");
    let dom = Command::new("/usr/bin/chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=15000",
            "--dump-dom",
        ])
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("chromium (operators/teach/scripts/install-browser.sh)");
    let dom = String::from_utf8_lossy(&dom.stdout);
    let pictures = 2 + 2 * 2; // two demonstrations, two held-out scenes with their truth
    assert!(
        dom.contains(&format!("data-images=\"{pictures}\"")) && dom.contains("data-missing=\"0\""),
        "the report's pictures did not all load:\n{dom}"
    );
    assert!(dom.contains(&format!("<td id=\"miou\">{miou:.3}")), "{dom}");
    assert!(
        dom.contains(&format!("<td id=\"grasped\">{grasped} of 2</td>")),
        "{dom}"
    );
    assert_eq!(
        dom.matches("<tr data-task=\"drill_grip\" data-mode=")
            .count(),
        3,
        "{dom}"
    );
    assert_eq!(dom.matches("<svg class=\"effort\"").count(), 1, "{dom}");
}

#[test]
fn the_served_demo_teaches_a_person_s_demonstration_into_the_loop() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/parts-w256");
    let port = common::free_port();
    let mut child = gasflow()
        .current_dir(dir.path())
        .args([
            "demo",
            "--serve",
            "--tasks",
            TASK,
            "--shots",
            "1",
            "--held-out",
            "1",
        ])
        .args([
            "--size",
            "320x180",
            "--listen",
            &format!("127.0.0.1:{port}"),
        ])
        .arg("--checkpoint")
        .arg(&checkpoint)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(dir.path().join("stderr.log")).unwrap())
        .spawn()
        .unwrap();
    // What the run said, when a step fails.
    let said = || std::fs::read_to_string(dir.path().join("stderr.log")).unwrap_or_default();
    let steps = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        served_steps(&mut child, port)
    }));
    if let Err(e) = steps {
        let _ = child.kill();
        eprintln!("gasflow demo --serve said:\n{}", said());
        std::panic::resume_unwind(e);
    }
    let out = wait_with_limit(child, Duration::from_secs(30));
    assert!(out.status.success(), "{}", said());
    let stored = dir.path().join("out/demo/serve/tasks").join(TASK);
    assert_eq!(
        std::fs::read_dir(&stored).unwrap().count(),
        1,
        "one demonstration stored"
    );
}

/// The served demo's steps: the page, a click and an accept, the adaptation, a prediction to
/// review; then Ctrl-C ends it cleanly.
fn served_steps(child: &mut std::process::Child, port: u16) {
    use std::io::BufRead as _;
    // The first line printed names the page with its token.
    let mut line = String::new();
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    stdout.read_line(&mut line).unwrap();
    // The rest is read too, so that the run never writes into a closed pipe.
    std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
    let url = format!("http://127.0.0.1:{port}/#token=");
    let token = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix(&url))
        .unwrap_or_else(|| panic!("no {url}... in {line:?}"))
        .to_string();
    let tasks = common::poll(child, "the page", Duration::from_secs(300), || {
        common::http(port, "GET", "/api/tasks", Some(&token), None)
            .ok()
            .filter(|r| r.0 == 200)
    });
    let tasks: Value = serde_json::from_slice(&tasks.1).unwrap();
    assert!(
        tasks["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .any(|t| t["name"] == TASK),
        "the task is not in the picker: {tasks}"
    );
    let (code, _) = common::http(
        port,
        "GET",
        "/api/tasks",
        Some("not-the-token-at-all"),
        None,
    )
    .unwrap();
    assert_eq!(code, 401);

    // A person's click and accept adapt the model, whose predictions come back for review.
    common::poll(child, "a frame", Duration::from_secs(30), || {
        common::http(port, "GET", "/api/frame.png", Some(&token), None)
            .ok()
            .filter(|r| r.0 == 200)
    });
    let state = common::api(
        port,
        "POST",
        "/api/click",
        &token,
        Some(r#"{"x":160,"y":90,"positive":true}"#),
    );
    assert!(state["area"].as_u64().unwrap() > 0, "{state}");
    let body = format!(r#"{{"task":"{TASK}"}}"#);
    let accepted = common::api(port, "POST", "/api/accept", &token, Some(&body));
    assert_eq!(accepted["stored"], true, "{accepted}");
    common::poll(child, "the adaptation", Duration::from_secs(120), || {
        let task = common::task_summary(port, &token, TASK)?;
        (task["adaptation"]["state"] == "adapted").then_some(())
    });
    common::poll(
        child,
        "a prediction to review",
        Duration::from_secs(60),
        || common::api(port, "GET", "/api/state", &token, None)["review_frame_id"].as_u64(),
    );

    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}
