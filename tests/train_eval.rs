//! `gasflow train` / `gasflow eval` end to end on real Parquet shards (written with
//! `gasflow-datasets`' writer from generated tasks): train 2 + resume 2 iterations, evaluate,
//! read the JSON and overlays back.

mod common;

use gasflow::cli::eval::{EvalArgs, run_eval};
use gasflow::cli::pretrain::{PretrainArgs, run_pretrain};
use gasflow::cli::train::{TrainArgs, run_train};
use gasflow::cli::tune::{TuneArgs, run_tune};
use gasflow_fewshot::tuning::StepsChoice;
use gasflow_fewshot::weights::{Selection, Weights};

#[test]
fn train_resume_and_eval_on_shards() {
    let (root, data) = gas_shards();
    let config = root.path().join("config.json");
    let write_config = |iterations: u64| {
        std::fs::write(
            &config,
            format!(
                r#"{{"model": {{"base_width": 2, "depth": 2, "in_channels": 3}},
                    "reptile": {{"iterations": {iterations}, "meta_batch": 2, "inner_steps": 2,
                                 "inner_steps_val": 2, "inner_steps_test": 2, "image_size": 32,
                                 "test_image_size": 32, "validate_every": 2, "validation_tasks": 1,
                                 "checkpoint_every": 2}}}}"#
            ),
        )
        .unwrap()
    };
    write_config(2);
    let run = root.path().join("run");
    let mut args = TrainArgs {
        shards: data.clone(),
        out: run.clone(),
        config: Some(config.clone()),
        resume: false,
        init: None,
        until: Some(1),
        device: gasflow_fewshot::Device::flex(),
    };
    // Stop at iteration 1 (checkpointed), as if killed after logging a later iteration ...
    run_train(&args).unwrap();
    assert!(run.join("checkpoint.safetensors").exists() && run.join("config.json").exists());
    let log_path = run.join("train-log.jsonl");
    let mut log = std::fs::read_to_string(&log_path).unwrap();
    assert_eq!(log.lines().count(), 1);
    log.push_str("{\"iteration\":2,\"meta_lr\":1.0,\"loss\":9.0,\"seconds\":1.0}\n");
    std::fs::write(&log_path, log).unwrap();
    // ... then resume to the end: the stray line is replaced by the real iteration 2.
    args.resume = true;
    args.until = None;
    run_train(&args).unwrap();
    args.resume = false;
    // A second fresh start into the same run is refused; a resume with another config too.
    assert!(
        run_train(&args)
            .unwrap_err()
            .to_string()
            .contains("--resume")
    );
    args.resume = true;
    assert!(run_train(&args).is_ok(), "resume at the end is a no-op");
    write_config(4);
    assert!(
        run_train(&args)
            .unwrap_err()
            .to_string()
            .contains("differs")
    );
    args.config = None;
    let log = std::fs::read_to_string(run.join("train-log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 2);
    assert!(
        log.contains("val_miou") && !log.contains("\"loss\":9.0"),
        "{log}"
    );

    let eval = EvalArgs {
        shots: vec![1, 5],
        outlier_elim: true,
        ..test_split_eval(&run, &data, 1, 2)
    };
    run_eval(&eval).unwrap();
    let report = test_split_report(&run);
    assert_eq!(report["tasks"].as_array().unwrap().len(), 4);
    assert_eq!(report["summary"].as_array().unwrap().len(), 2);
    // Every mIoU comes with a 95 % bootstrap interval that holds it.
    for row in report["summary"]
        .as_array()
        .unwrap()
        .iter()
        .chain(report["tasks"].as_array().unwrap())
    {
        for key in ["miou", "miou_outlier_elim"] {
            let (m, ci) = (row[key].as_f64().unwrap(), &row[format!("{key}_ci")]);
            let (lo, hi) = (ci["lo"].as_f64().unwrap(), ci["hi"].as_f64().unwrap());
            assert!(
                lo <= m + 1e-12 && m <= hi + 1e-12,
                "{key} {m} outside [{lo}, {hi}]"
            );
        }
    }
    let overlays = std::fs::read_dir(run.join("eval-test-overlays"))
        .unwrap()
        .count();
    assert_eq!(overlays, 2 * 2 * 4, "tasks x shots x query images");
    let too_many = EvalArgs {
        shots: vec![6],
        ..eval.clone()
    };
    let err = run_eval(&too_many).unwrap_err();
    assert!(
        format!("{err:#}").contains("6 shots requested but only 5"),
        "{err:#}"
    );
    // The paper's GAS 8-shot figure: support 0-7, query 8; predicted masks for the grasp bench;
    // adapted at another input size than the run's (masks still come back at the image's size).
    let masks = root.path().join("masks");
    let tables = root.path().join("tables.json");
    let eight = EvalArgs {
        shots: vec![8],
        support_first: Some(8),
        image_size: Some(24),
        masks_out: Some(masks.clone()),
        json: Some(tables.clone()),
        ..eval
    };
    run_eval(&eight).unwrap();
    let index = std::fs::read_to_string(masks.join("index.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = index
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "2 test tasks x 1 query image");
    for line in &lines {
        let mask = image::open(masks.join(line["mask"].as_str().unwrap())).unwrap();
        assert_eq!((mask.width(), mask.height()), (32, 32));
        assert!(line["part"].is_null(), "GAS tasks are whole objects");
        assert!(line["scene"].is_u64() && line["frame"].is_u64() && line["object"].is_u64());
    }
    let runs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&tables).unwrap()).unwrap();
    assert_eq!(runs[0]["summary"][0]["shots"], 8);
    assert_eq!(runs[0]["adaptation"]["image_size"], 24);

    // Steps chosen per shot count on the validation tasks, then used by eval.
    let tune = TuneArgs {
        run: run.clone(),
        shards: eight.shards.clone(),
        split: "val".into(),
        shots: vec![1, 3],
        steps: vec![2, 1],
        tasks: None,
        image_size: None,
        dry_run: false,
        quiet: true,
        device: gasflow_fewshot::Device::flex(),
    };
    run_tune(&tune).unwrap();
    let choice = StepsChoice::load(&run).unwrap().expect("written");
    assert!(choice.chosen_on.contains("val"), "{}", choice.chosen_on);
    assert_eq!(choice.steps.keys().copied().collect::<Vec<_>>(), vec![1, 3]);
    assert!(choice.steps.values().all(|s| [1, 2].contains(s)));
    // A second tune for another shot count keeps the first one's choices.
    run_tune(&TuneArgs {
        shots: vec![2],
        ..tune.clone()
    })
    .unwrap();
    let both = StepsChoice::load(&run).unwrap().expect("written");
    assert_eq!(
        both.steps.keys().copied().collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
    assert_eq!(
        (both.steps[&1], both.steps[&3]),
        (choice.steps[&1], choice.steps[&3])
    );
    assert!(
        both.chosen_on.contains("for 1, 3 shots; "),
        "{}",
        both.chosen_on
    );
    run_eval(&EvalArgs {
        shots: vec![1, 5],
        steps: None,
        support_first: None,
        image_size: None,
        masks_out: None,
        json: Some(tables.clone()),
        ..eight
    })
    .unwrap();
    let runs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&tables).unwrap()).unwrap();
    assert_eq!(runs[0]["steps"]["1"], choice.steps[&1]);
    assert_eq!(
        runs[0]["steps"]["5"], choice.steps[&3],
        "5 shots take 3's steps"
    );
    for split in ["test", "custom"] {
        let e = run_tune(&TuneArgs {
            split: split.into(),
            ..tune.clone()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("validation tasks"), "{e}");
    }
}

/// A fixed-width run (`input_width`, crops) started with `--init` from another run's weights:
/// it trains and validates through the crops, and eval predicts whole frames at that width,
/// masks back at the image's size.
#[test]
fn fixed_width_run_from_another_runs_weights() {
    let (root, data) = gas_shards();
    let config = |extra: &str, name: &str| {
        let path = root.path().join(name);
        std::fs::write(
            &path,
            format!(
                r#"{{"model": {{"base_width": 2, "depth": 2, "in_channels": 3}},
                    "reptile": {{"iterations": 2, "meta_batch": 2, "inner_steps": 2,
                                 "inner_steps_val": 2, "inner_steps_test": 2, "image_size": 16,
                                 "test_image_size": 16, "validate_every": 1, "validation_tasks": 1,
                                 "checkpoint_every": 1{extra}}}}}"#
            ),
        )
        .unwrap();
        path
    };
    let base = TrainArgs {
        shards: data.clone(),
        out: root.path().join("base"),
        config: Some(config("", "base.json")),
        resume: false,
        init: None,
        until: Some(1),
        device: gasflow_fewshot::Device::flex(),
    };
    run_train(&base).unwrap();
    let wide = TrainArgs {
        out: root.path().join("wide"),
        config: Some(config(
            r#", "input_width": 24, "crops_per_image": 2"#,
            "wide.json",
        )),
        init: Some(base.out.clone()),
        until: None,
        ..base.clone()
    };
    run_train(&wide).unwrap();
    let log = std::fs::read_to_string(wide.out.join("train-log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 2, "a new run counts from 0: {log}");
    assert!(log.contains("val_miou"), "{log}");
    // --init names a run; another U-Net is refused with both widths named.
    let other_config = root.path().join("other.json");
    std::fs::write(
        &other_config,
        r#"{"model": {"base_width": 4, "depth": 2}, "reptile": {"iterations": 1}}"#,
    )
    .unwrap();
    let other = TrainArgs {
        out: root.path().join("other"),
        config: Some(other_config),
        ..wide.clone()
    };
    let e = format!("{:#}", run_train(&other).unwrap_err());
    assert!(e.contains("--init") && e.contains("base width 2"), "{e}");

    let masks = root.path().join("masks");
    run_eval(&EvalArgs {
        masks_out: Some(masks.clone()),
        ..test_split_eval(&wide.out, &data, 5, 2)
    })
    .unwrap();
    let report = test_split_report(&wide.out);
    assert_eq!(report["adaptation"]["input_width"], 24);
    let index = std::fs::read_to_string(masks.join("index.jsonl")).unwrap();
    for line in index.lines() {
        let line: serde_json::Value = serde_json::from_str(line).unwrap();
        let mask = image::open(masks.join(line["mask"].as_str().unwrap())).unwrap();
        assert_eq!((mask.width(), mask.height()), (32, 32));
    }
}

/// `gasflow pretrain` on real shards: stops at `--until`, resumes to the end with its own
/// settings and log, refuses to overwrite a run, and leaves a meta-checkpoint that `eval`
/// adapts and `train --init` meta-trains from.
#[test]
fn pretrain_resume_then_eval_and_meta_train_from_it() {
    let (root, data) = gas_shards();
    let config = root.path().join("config.json");
    std::fs::write(
        &config,
        r#"{"model": {"base_width": 2, "depth": 2},
            "reptile": {"iterations": 1, "meta_batch": 2, "inner_steps": 1, "inner_steps_val": 1,
                        "inner_steps_test": 2, "image_size": 16, "test_image_size": 16,
                        "validation_tasks": 1, "input_width": 24, "crops_per_image": 2}}"#,
    )
    .unwrap();
    let args = PretrainArgs {
        shards: data.clone(),
        out: root.path().join("pre"),
        config: Some(config.clone()),
        init: None,
        resume: false,
        steps: Some(4),
        images: Some(2),
        lr: None,
        validate_every: 2,
        until: Some(2),
        device: gasflow_fewshot::Device::flex(),
    };
    run_pretrain(&args).unwrap();
    let e = format!("{:#}", run_pretrain(&args).unwrap_err());
    assert!(e.contains("--resume"), "{e}");
    run_pretrain(&PretrainArgs {
        resume: true,
        config: None,
        steps: None,
        images: None,
        until: None,
        ..args.clone()
    })
    .unwrap();
    let log_path = args.out.join("pretrain-log.jsonl");
    let log = std::fs::read_to_string(&log_path).unwrap();
    let steps = common::log_field(&log_path, "step");
    assert_eq!(
        steps,
        [1, 2, 3, 4],
        "resumed with the run's own 4 steps: {log}"
    );
    assert_eq!(log.matches("val_miou").count(), 2, "{log}");
    // The body trained, not only the head: its first convolution left its initialisation.
    let device = gasflow_fewshot::Device::flex();
    let trained = gasflow_fewshot::checkpoint::load(&args.out, &device).unwrap();
    let init = trained
        .config
        .model
        .init_seeded(&device, trained.config.reptile.seed);
    let first = |m: &gasflow_fewshot::UNet| {
        let w = Weights::of(m, Selection::Parameters);
        let v: Vec<f32> = w.entries["inc.conv1.weight"]
            .value
            .to_data()
            .try_to_vec()
            .unwrap();
        v
    };
    assert_ne!(first(&trained.model), first(&init));

    run_eval(&test_split_eval(&args.out, &data, 2, 1)).unwrap();
    let report = test_split_report(&args.out);
    assert!(report["summary"][0]["miou"].as_f64().unwrap().is_finite());

    let meta = TrainArgs {
        shards: data,
        out: root.path().join("meta"),
        config: Some(config),
        resume: false,
        init: Some(args.out.clone()),
        until: None,
        device: gasflow_fewshot::Device::flex(),
    };
    run_train(&meta).unwrap();
    assert!(meta.out.join("checkpoint.safetensors").is_file());
}

/// `gasflow eval` of `run` on the test split of `shards`: `shots` shots, `steps` steps, quiet.
fn test_split_eval(
    run: &std::path::Path,
    shards: &std::path::Path,
    shots: usize,
    steps: usize,
) -> EvalArgs {
    EvalArgs {
        run: vec![run.to_path_buf()],
        shards: shards.to_path_buf(),
        shots: vec![shots],
        outlier_elim: false,
        split: Some("test".into()),
        steps: Some(steps),
        image_size: None,
        support_first: None,
        masks_out: None,
        json: None,
        quiet: true,
        device: gasflow_fewshot::Device::flex(),
    }
}

/// The `eval-test.json` report `gasflow eval` left in `run`.
fn test_split_report(run: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("eval-test.json")).unwrap()).unwrap()
}

/// A temporary directory holding generated GAS shards (32 px; 4 train, 2 val, 2 test tasks)
/// in `gas/`.
fn gas_shards() -> (tempfile::TempDir, std::path::PathBuf) {
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join("gas");
    common::write_gas_shards(&data, 32, [4, 2, 2]);
    (root, data)
}
