//! The custom test set (ground truth from part labels) and the `gasflow dataset` verbs.

use clap::{CommandFactory, Parser};
use gasflow::cli::dataset::{DatasetCommand, run};
use gasflow_datasets::custom::{CustomConfig, TASKS, build};
use gasflow_datasets::gas::shards::{TaskImage, for_each_task};
use gasflow_datasets::graspnet::read_label_png;

#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: DatasetCommand,
}

/// A shard image's mask, decoded.
fn decoded_mask(im: &TaskImage) -> Vec<u8> {
    image::load_from_memory(&im.mask_png)
        .unwrap()
        .to_luma8()
        .into_raw()
}

/// The mask an image of generated root `root` should carry: 255 where the frame's label shows
/// the image's object and its part label is `part` (part index + 1).
fn expected_mask(root: &std::path::Path, im: &TaskImage, part: u8) -> Vec<u8> {
    let cam = root.join(format!("scenes/scene_{:04}/kinect", im.scene));
    let label = read_label_png(&cam.join(format!("label/{:04}.png", im.frame))).unwrap();
    let parts = read_label_png(&cam.join(format!("gasflow_parts/{:04}.png", im.frame))).unwrap();
    label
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
        .collect()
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
        let set = |images: &[TaskImage], of: fn(&TaskImage) -> u32| {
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
            assert_eq!(
                decoded_mask(im),
                expected_mask(&dir.path().join("graspnet"), im, part)
            );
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
    for verb in ["synth", "gas", "custom", "parts", "inspect", "merge"] {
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

/// Part tasks across scenes, through the verbs a user runs: scenes without grasp labels, then
/// tasks whose images come from distinct scenes, support and query showing other instances.
#[test]
fn part_tasks_across_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("graspnet");
    let shards = dir.path().join("parts");
    let (root_s, shards_s) = (root.to_str().unwrap(), shards.to_str().unwrap());
    let synth = [
        "dataset",
        "synth",
        "--out",
        root_s,
        "--scenes",
        "16",
        "--size",
        "160x90",
        "--frames",
        "3",
        "--models",
        "22",
        "--objects",
        "6-8",
        "--seed",
        "4",
        "--no-grasp-labels",
        "--quiet",
    ];
    run(Cli::try_parse_from(synth).unwrap().cmd).unwrap();
    assert!(
        !root.join("grasp_label/000_labels.npz").exists(),
        "--no-grasp-labels writes no labels"
    );
    let parts = [
        "dataset",
        "parts",
        "--graspnet",
        root_s,
        "--out",
        shards_s,
        "--images-per-task",
        "4",
        "--quiet",
    ];
    run(Cli::try_parse_from(parts).unwrap().cmd).unwrap();
    let manifest = gasflow_datasets::gas::shards::read_manifest(&shards).unwrap();
    assert!(
        manifest.shards.iter().all(|s| s.split == "train"),
        "val and test hold 2 scenes each: too few for 4 images"
    );
    let mut names = std::collections::BTreeSet::new();
    let mut order = Vec::new();
    let mut tasks = 0;
    for shard in &manifest.shards {
        for_each_task(&shards.join(&shard.name), |t| {
            tasks += 1;
            assert_eq!(t.images.len(), 4);
            let scenes: std::collections::BTreeSet<u32> =
                t.images.iter().map(|i| i.scene).collect();
            assert_eq!(
                scenes.len(),
                4,
                "{}: every image from its own scene",
                t.task_id
            );
            assert!(
                t.images.iter().all(|i| i.scene < 12),
                "train scenes are the first 80 %"
            );
            let object = |i: usize| t.images[i].object;
            assert!(
                [0, 2]
                    .iter()
                    .all(|&s| object(s) != object(1) && object(s) != object(3)),
                "{}: query instances differ from the support's",
                t.task_id
            );
            let (kind, part) = t.task_name.rsplit_once('_').unwrap();
            for im in &t.images {
                let parts_file = root.join(format!("models/{:03}/parts.json", im.object));
                let pf = gasflow_datasets::synth::read_parts(&parts_file).unwrap();
                assert_eq!(pf.kind.name(), kind, "{}", t.task_id);
                let value = pf.parts.iter().position(|p| p == part).unwrap() as u8 + 1;
                assert_eq!(
                    decoded_mask(im),
                    expected_mask(&root, im, value),
                    "{}",
                    t.task_id
                );
                assert!(im.mask_area > 0);
            }
            names.insert(t.task_name.clone());
            order.push(t.task_name);
            Ok(())
        })
        .unwrap();
    }
    assert!(tasks >= 10, "{tasks} tasks");
    assert!(names.len() >= 5, "several kinds and parts: {names:?}");
    assert!(names.iter().any(|n| n.ends_with("_grip")), "{names:?}");
    // The first tasks cover every part task (validation reads the first N).
    let first: std::collections::BTreeSet<&String> = order[..names.len()].iter().collect();
    assert_eq!(first.len(), names.len(), "{order:?}");
    // A root without part labels (not made by the generator) is refused, naming the fix.
    std::fs::remove_dir_all(root.join("scenes/scene_0000/kinect/gasflow_parts")).unwrap();
    let e = format!(
        "{:#}",
        run(Cli::try_parse_from(parts).unwrap().cmd).unwrap_err()
    );
    assert!(
        e.contains("gasflow_parts") && e.contains("gasflow dataset synth"),
        "{e}"
    );
}
