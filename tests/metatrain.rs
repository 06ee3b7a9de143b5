//! Distributed Reptile (`dataflows/metatrain.yaml`) with real processes on loopback: one
//! worker in the paper's `carried` mode equals `gasflow train` bit for bit; in `per_iteration`
//! mode 1, 2 and 3 worker processes give the same meta-weights, and so does a run whose
//! worker is killed mid-run, whose coordinator is killed and resumed, and which a new worker
//! joins; a worker with other shards is refused by name; Ctrl-C keeps the last finished
//! iteration; the benchmark reports exact weights.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::{free_port, gasflow, text, wait_with_limit, write_gas_shards};
use gasflow_fewshot::checkpoint;
use gasflow_fewshot::weights::{Selection, Weights};

const LIMIT: Duration = Duration::from_secs(240);

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A small training config: `state` is the inner Adam's mode.
fn write_config(dir: &Path, state: &str, iterations: u64, size: u32, steps: u32) -> PathBuf {
    let path = dir.join(format!("config-{state}.json"));
    std::fs::write(
        &path,
        format!(
            r#"{{"model": {{"base_width": 2, "depth": 2, "in_channels": 3}},
                "reptile": {{"iterations": {iterations}, "meta_batch": 3, "inner_steps": {steps},
                             "inner_steps_val": 2, "image_size": {size}, "test_image_size": {size},
                             "validate_every": 2, "validation_tasks": 1, "checkpoint_every": 1,
                             "inner_adam_state": "{state}", "seed": 5}}}}"#
        ),
    )
    .unwrap();
    path
}

/// The shipped dataflow with its paths and port replaced; `resume` set as given.
fn write_dataflow(
    dir: &Path,
    shards: &Path,
    run: &Path,
    config: &Path,
    port: u16,
    resume: bool,
    min_workers: usize,
) -> PathBuf {
    let text = shipped_dataflow("metatrain.yaml", shards, run, config, resume, min_workers)
        .replace("7460", &port.to_string());
    let path = dir.join(format!("metatrain-{port}-{resume}.yaml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// Shipped dataflow `name` with its data paths replaced, and `resume` and `min_workers` set as
/// given (a run that waits for all its workers cannot end before a late one joins).
fn shipped_dataflow(
    name: &str,
    shards: &Path,
    run: &Path,
    config: &Path,
    resume: bool,
    min_workers: usize,
) -> String {
    let shipped = std::fs::read_to_string(repo().join("dataflows").join(name)).unwrap();
    let text = shipped
        .replace("shards: data/gas", &format!("shards: {}", shards.display()))
        .replace("out: runs/metatrain", &format!("out: {}", run.display()))
        .replace(
            "config: models/train-configs/b16-128px-per-iteration.json",
            &format!("config: {}", config.display()),
        )
        .replace(
            "resume: false",
            &format!("resume: {resume}\n      min_workers: {min_workers}"),
        )
        // A worker that joins a run as it ends misses its end: it stops 10 s later.
        .replace(
            &format!("{{ shards: {} }}", shards.display()),
            &format!("{{ shards: {}, coordinator_wait_s: 10 }}", shards.display()),
        );
    assert_ne!(text, shipped);
    text
}

fn spawn(file: &Path, machine: Option<&str>) -> Child {
    let mut c = gasflow();
    c.arg("run").arg(file);
    if let Some(m) = machine {
        c.args(["--machine", m]);
    }
    c.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn finish(child: Child) -> String {
    let out = wait_with_limit(child, LIMIT);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    t
}

fn weights(run: &Path) -> (u64, Weights) {
    let loaded = checkpoint::load(run, &gasflow_fewshot::Device::flex()).unwrap();
    // BatchNorm's running statistics are left out: the model always normalises with batch
    // statistics (REFERENCE §1), so they never reach a prediction, and workers do not send them.
    (
        loaded.iteration,
        Weights::of(&loaded.model, Selection::Parameters),
    )
}

fn assert_same_weights(a: &Path, b: &Path) {
    let (ia, wa) = weights(a);
    let (ib, wb) = weights(b);
    assert_eq!(ia, ib, "{} vs {}", a.display(), b.display());
    assert_eq!(wa.entries.len(), wb.entries.len());
    for (path, w) in &wa.entries {
        let x: Vec<f32> = w.value.to_data().try_to_vec().unwrap();
        let y: Vec<f32> = wb.entries[path].value.to_data().try_to_vec().unwrap();
        assert!(
            x == y,
            "`{path}` differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

fn train_locally(shards: &Path, run: &Path, config: &Path) {
    let out = gasflow()
        .arg("train")
        .arg("--shards")
        .arg(shards)
        .arg("--out")
        .arg(run)
        .arg("--config")
        .arg(config)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
}

/// Lines in a run's log.
fn logged(run: &Path) -> usize {
    std::fs::read_to_string(run.join("train-log.jsonl"))
        .map(|t| t.lines().count())
        .unwrap_or(0)
}

fn wait_for(what: &str, mut ready: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ready() {
        assert!(start.elapsed() < LIMIT, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Edits the dataflow `file` with `edit`, runs it all in one process, and returns what the
/// process said, which must be a failure.
fn fails_after_edit(file: &Path, edit: impl FnOnce(String) -> String) -> String {
    let text = edit(std::fs::read_to_string(file).unwrap());
    std::fs::write(file, text).unwrap();
    let out = wait_with_limit(spawn(file, None), LIMIT);
    let said = common::text(&out);
    assert!(!out.status.success(), "{said}");
    said
}

#[test]
fn one_carried_worker_equals_gasflow_train() {
    let root = tempfile::tempdir().unwrap();
    let shards = root.path().join("gas");
    write_gas_shards(&shards, 32, [4, 2, 1]);
    let config = write_config(root.path(), "carried", 3, 32, 2);
    let local = root.path().join("local");
    train_locally(&shards, &local, &config);

    let run = root.path().join("distributed");
    let file = write_dataflow(root.path(), &shards, &run, &config, free_port(), false, 1);
    // All in one process: the coordinator and one worker.
    finish(spawn(&file, None));
    assert_same_weights(&local, &run);
    let log = std::fs::read_to_string(run.join("train-log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 3);
    assert!(
        log.contains("\"workers\":1") && log.contains("val_miou"),
        "{log}"
    );
}

/// `metatrain-cloud.yaml`: a coordinator and two workers, each its own process, through the
/// deployment's router (as shipped, on a free port of loopback) over mutual TLS and its access
/// control, end on `gasflow train`'s weights.
#[test]
fn two_workers_through_the_deployment_s_router_end_on_gasflow_train_s_weights() {
    let root = tempfile::tempdir().unwrap();
    let shards = root.path().join("gas");
    write_gas_shards(&shards, 32, [4, 2, 1]);
    let config = write_config(root.path(), "per_iteration", 3, 32, 2);
    let local = root.path().join("local");
    train_locally(&shards, &local, &config);

    let port = free_port();
    common::make_certs(&root.path().join("secrets/pki"), &["127.0.0.1"]);
    let deploy = root.path().join("deploy/cloud-edge");
    std::fs::create_dir_all(&deploy).unwrap();
    for file in ["router.json5", "compute.json5", "worker.json5"] {
        let text = std::fs::read_to_string(repo().join("deploy/cloud-edge").join(file)).unwrap();
        let text = text
            .replace("tls/0.0.0.0:7447", &format!("tls/127.0.0.1:{port}"))
            .replace("tls/localhost:7447", &format!("tls/127.0.0.1:{port}"));
        std::fs::write(deploy.join(file), text).unwrap();
    }
    let run = root.path().join("distributed");
    let file = root.path().join("metatrain-cloud.yaml");
    std::fs::write(
        &file,
        shipped_dataflow("metatrain-cloud.yaml", &shards, &run, &config, false, 2),
    )
    .unwrap();
    let start = |args: &[&str]| {
        gasflow()
            .args(args)
            .current_dir(root.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let f = file.to_str().unwrap();
    let mut router = start(&["router", "--config", "deploy/cloud-edge/router.json5"]);
    // `min_workers: 2`: both take tasks from the first iteration on.
    let coordinator = start(&["run", f, "--machine", "coordinator"]);
    let workers: Vec<Child> = (0..2)
        .map(|_| start(&["run", f, "--machine", "worker"]))
        .collect();
    finish(coordinator);
    for w in workers {
        finish(w);
    }
    router.kill().unwrap();
    router.wait().unwrap();
    assert_same_weights(&local, &run);
    let log = std::fs::read_to_string(run.join("train-log.jsonl")).unwrap();
    assert!(
        log.contains("\"workers\":2"),
        "both workers took tasks: {log}"
    );
}

#[test]
fn per_iteration_weights_do_not_depend_on_the_workers() {
    let root = tempfile::tempdir().unwrap();
    let shards = root.path().join("gas");
    write_gas_shards(&shards, 48, [5, 2, 1]);
    let config = write_config(root.path(), "per_iteration", 8, 48, 12);
    let local = root.path().join("local");
    train_locally(&shards, &local, &config);

    // 1, 2 and 3 worker processes beside a coordinator process.
    for workers in [1, 2, 3] {
        let run = root.path().join(format!("workers-{workers}"));
        let file = write_dataflow(
            root.path(),
            &shards,
            &run,
            &config,
            free_port(),
            false,
            workers,
        );
        let coordinator = spawn(&file, Some("coordinator"));
        let children: Vec<Child> = (0..workers).map(|_| spawn(&file, Some("worker"))).collect();
        finish(coordinator);
        for child in children {
            finish(child);
        }
        assert_same_weights(&local, &run);
    }

    // Faults: worker A is killed mid-run; the coordinator is killed and resumed; worker C
    // joins after that. The weights are still the same.
    let run = root.path().join("faults");
    let port = free_port();
    let file = write_dataflow(root.path(), &shards, &run, &config, port, false, 2);
    let mut coordinator = spawn(&file, Some("coordinator"));
    let mut a = spawn(&file, Some("worker"));
    let b = spawn(&file, Some("worker"));
    wait_for("iteration 2", || logged(&run) >= 2);
    a.kill().unwrap();
    a.wait().unwrap();
    wait_for("iteration 4", || logged(&run) >= 4);
    coordinator.kill().unwrap();
    coordinator.wait().unwrap();
    let before = logged(&run);
    assert!(
        before < 8,
        "the run ended before its coordinator was killed"
    );
    // B waits for the restarted coordinator, which waits for B and C.
    let resumed = write_dataflow(root.path(), &shards, &run, &config, port, true, 2);
    let coordinator = spawn(&resumed, Some("coordinator"));
    let c = spawn(&resumed, Some("worker"));
    let said = finish(coordinator);
    finish(b);
    finish(c);
    assert_same_weights(&local, &run);
    // The log holds each iteration once.
    let its = common::log_field(&run.join("train-log.jsonl"), "iteration");
    assert_eq!(its, (1..=8).collect::<Vec<_>>(), "{said}");
}

#[test]
fn a_worker_with_other_shards_is_refused_by_name() {
    let root = tempfile::tempdir().unwrap();
    let shards = root.path().join("gas");
    write_gas_shards(&shards, 32, [3, 1, 1]);
    let other = root.path().join("other");
    write_gas_shards(&other, 32, [4, 1, 1]);
    let config = write_config(root.path(), "per_iteration", 2, 32, 2);
    let run = root.path().join("run");
    let file = write_dataflow(root.path(), &shards, &run, &config, free_port(), false, 1);
    // The worker's shards differ, and the coordinator gives up after 3 s without a usable one.
    let worker_shards = format!("{{ shards: {},", shards.display());
    let said = fails_after_edit(&file, |text| {
        assert!(text.contains(&worker_shards));
        text.replace(&worker_shards, &format!("{{ shards: {},", other.display()))
            .replace("resume: false", "resume: false\n      worker_wait_s: 3")
    });
    assert!(
        said.contains("holds other training shards") && said.contains("no usable worker"),
        "{said}"
    );
}

#[test]
fn a_coordinator_short_of_its_min_workers_says_how_many_it_has() {
    let root = tempfile::tempdir().unwrap();
    let shards = root.path().join("gas");
    write_gas_shards(&shards, 32, [3, 1, 1]);
    let config = write_config(root.path(), "per_iteration", 2, 32, 2);
    let run = root.path().join("run");
    let file = write_dataflow(root.path(), &shards, &run, &config, free_port(), false, 2);
    // The all-in-one process has one worker; the coordinator asks for two.
    let said = fails_after_edit(&file, |text| {
        text.replace("resume: false", "resume: false\n      worker_wait_s: 2")
    });
    assert!(
        said.contains("1 of the 2 workers that `min_workers` asks for are live after 2 s"),
        "{said}"
    );
    assert_eq!(logged(&run), 0, "no iteration ran: {said}");
}

#[test]
fn the_benchmark_reports_exact_weights_and_its_overhead() {
    let root = tempfile::tempdir().unwrap();
    let json = root.path().join("bench.json");
    let out = gasflow()
        .args(["bench", "metatrain", "--base-width", "2", "--size", "32"])
        .args(["--iterations", "3", "--workers", "1", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[1]["weight_distance"].as_f64(), Some(0.0));
    let overhead = rows[1]["overhead"].as_f64().unwrap();
    assert!((0.0..1.0).contains(&overhead), "{overhead}");
    assert!(rows[1]["bytes"].as_f64().unwrap() > 0.0);
    assert_eq!(report["projection"].as_array().unwrap().len(), 4);
}

#[test]
fn ctrl_c_saves_the_last_finished_iteration() {
    let root = tempfile::tempdir().unwrap();
    let shards = root.path().join("gas");
    write_gas_shards(&shards, 48, [5, 2, 1]);
    let config = write_config(root.path(), "per_iteration", 8, 48, 12);
    // Checkpoints only at the end: what a stop keeps is the stop's own checkpoint.
    let written = std::fs::read_to_string(&config).unwrap();
    std::fs::write(
        &config,
        written.replace("\"checkpoint_every\": 1", "\"checkpoint_every\": 100"),
    )
    .unwrap();
    let local = root.path().join("local");
    train_locally(&shards, &local, &config);

    let run = root.path().join("run");
    let port = free_port();
    let file = write_dataflow(root.path(), &shards, &run, &config, port, false, 1);
    let child = spawn(&file, None);
    wait_for("iteration 3", || logged(&run) >= 3);
    let killed = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let said = text(&wait_with_limit(child, LIMIT));
    let (iteration, _) = weights(&run);
    assert!(
        (3..8).contains(&iteration),
        "checkpoint at {iteration}:\n{said}"
    );
    assert!(said.contains("continue with `resume: true`"), "{said}");
    let resumed = write_dataflow(root.path(), &shards, &run, &config, port, true, 1);
    finish(spawn(&resumed, None));
    assert_same_weights(&local, &run);
}

#[test]
fn a_worker_without_its_shards_names_them() {
    let root = tempfile::tempdir().unwrap();
    let shards = root.path().join("gas");
    write_gas_shards(&shards, 32, [3, 1, 1]);
    let config = write_config(root.path(), "per_iteration", 2, 32, 2);
    let run = root.path().join("run");
    let file = write_dataflow(root.path(), &shards, &run, &config, free_port(), false, 1);
    let said = fails_after_edit(&file, |text| {
        text.replace(
            &format!("{{ shards: {},", shards.display()),
            "{ shards: /nonexistent/gas,",
        )
    });
    assert!(said.contains("/nonexistent/gas"), "{said}");
}
