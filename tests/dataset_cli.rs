//! The custom test set (ground truth from part labels) and the `gasflow dataset` verbs.

use clap::{CommandFactory, Parser};
use gasflow::cli::dataset::{DatasetCommand, run};
use gasflow_datasets::custom::{CustomConfig, TASKS, build};
use gasflow_datasets::gas::shards::for_each_task;
use gasflow_datasets::graspnet::read_label_png;

#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: DatasetCommand,
}

#[test]
fn custom_set_from_part_labels() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = CustomConfig {
        width: 256,
        height: 144,
        frames_per_scene: 4,
        query_scenes: 3,
        ..CustomConfig::default()
    };
    assert!(CustomConfig::default().query_scenes >= 10);
    let m = build(dir.path(), &cfg, &gasflow_datasets::Silent).unwrap();
    assert_eq!(m.shards.len(), 1);
    assert_eq!((m.shards[0].tasks, m.shards[0].rows), (5, 65));
    let mut names = Vec::new();
    for_each_task(&dir.path().join(&m.shards[0].name), |t| {
        assert_eq!(t.split, "custom");
        assert_eq!(t.images.len(), 13);
        let kind = TASKS.iter().find(|(n, _)| *n == t.task_name).unwrap().1;
        let part = kind.grasp_part().unwrap() + 1;
        let (support, query) = t.images.split_at(10);
        let set = |images: &[gasflow_datasets::gas::shards::TaskImage],
                   of: fn(&gasflow_datasets::gas::shards::TaskImage) -> u32| {
            images
                .iter()
                .map(of)
                .collect::<std::collections::BTreeSet<u32>>()
        };
        assert!(
            set(support, |i| i.scene).len() >= 3,
            "support spread over scenes"
        );
        // Every query image is its own scene, none of the support's, with another instance.
        assert_eq!(set(query, |i| i.scene).len(), 3);
        assert!(set(query, |i| i.scene).is_disjoint(&set(support, |i| i.scene)));
        assert!(set(query, |i| i.object).is_disjoint(&set(support, |i| i.object)));
        for im in &t.images {
            let cam = dir
                .path()
                .join(format!("graspnet/scenes/scene_{:04}/kinect", im.scene));
            let label = read_label_png(&cam.join(format!("label/{:04}.png", im.frame))).unwrap();
            let parts =
                read_label_png(&cam.join(format!("gasflow_parts/{:04}.png", im.frame))).unwrap();
            let mask = image::load_from_memory(&im.mask_png)
                .unwrap()
                .to_luma8()
                .into_raw();
            let want: Vec<u8> = label
                .data
                .iter()
                .zip(&parts.data)
                .map(|(&l, &p)| {
                    if l as u32 == im.object + 1 && p == part {
                        255
                    } else {
                        0
                    }
                })
                .collect();
            assert_eq!(mask, want);
            assert!(im.mask_area > 0);
        }
        names.push(t.task_name);
        Ok(())
    })
    .unwrap();
    assert_eq!(
        names,
        TASKS.iter().map(|t| t.0.to_string()).collect::<Vec<_>>()
    );

    // `inspect` on it, through the command-line verb.
    let sheet = dir.path().join("sheet.png");
    let cli = Cli::try_parse_from([
        "dataset",
        "inspect",
        dir.path().to_str().unwrap(),
        "--sheet",
        sheet.to_str().unwrap(),
    ])
    .unwrap();
    run(cli.cmd).unwrap();
    assert!(image::open(&sheet).unwrap().width() > 256);
}

#[test]
fn help_teaches_and_flags_parse() {
    let mut cmd = Cli::command();
    for verb in ["synth", "gas", "custom", "inspect", "merge"] {
        let sub = cmd.find_subcommand_mut(verb).unwrap();
        let help = sub.render_long_help().to_string();
        assert!(
            help.contains("Example"),
            "{verb} --help has an example:\n{help}"
        );
        assert!(help.contains(&format!("gasflow dataset {verb}")), "{verb}");
    }
    let c = Cli::try_parse_from([
        "dataset", "synth", "--out", "x", "--scenes", "3", "--size", "640x360", "--seed", "9",
    ])
    .unwrap();
    match c.cmd {
        DatasetCommand::Synth(a) => assert_eq!(
            (a.scenes, a.size.width, a.size.height, a.seed),
            (3, 640, 360, 9)
        ),
        _ => panic!(),
    }
    assert!(Cli::try_parse_from(["dataset", "synth", "--out", "x", "--size", "640by360"]).is_err());
    // Job arrays: parts count from 0, and a bad part says so.
    let c = Cli::try_parse_from([
        "dataset",
        "gas",
        "--graspnet",
        "g",
        "--out",
        "s",
        "--part",
        "2/4",
    ])
    .unwrap();
    match c.cmd {
        DatasetCommand::Gas(a) => assert_eq!(a.part.map(|p| (p.index, p.count)), Some((2, 4))),
        _ => panic!(),
    }
    let e = Cli::try_parse_from(["dataset", "synth", "--out", "x", "--part", "4/4"])
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("count from 0"), "{e}");
    assert!(
        Cli::try_parse_from(["dataset", "merge"]).is_err(),
        "merge needs PARTS"
    );
    let c = Cli::try_parse_from([
        "dataset",
        "gas",
        "--graspnet",
        "g",
        "--out",
        "s",
        "--blur",
        "paper-text",
    ])
    .unwrap();
    assert!(matches!(c.cmd, DatasetCommand::Gas(_)));
    // A missing dataset is an error naming the directory, not a panic.
    let c = Cli::try_parse_from([
        "dataset",
        "gas",
        "--graspnet",
        "/nonexistent/g",
        "--out",
        "/nonexistent/s",
        "--quiet",
    ])
    .unwrap();
    let e = format!("{:#}", run(c.cmd).unwrap_err());
    assert!(e.contains("/nonexistent/g"), "{e}");
}
