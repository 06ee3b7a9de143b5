//! `gasflow bench clicks` end to end on a tiny generated benchmark directory.

use clap::{CommandFactory, Parser};
use gasflow::bench::clicks::{BenchClicksArgs, run_bench_clicks};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: BenchClicksArgs,
}

/// A blue disc on a noisy orange background, and its mask with a 128 band on the boundary.
fn write_sample(dir: &std::path::Path, name: &str, cx: f32, cy: f32, r: f32) {
    let (w, h) = (96u32, 72u32);
    let mut img = image::RgbImage::new(w, h);
    let mut mask = image::GrayImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let d = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt();
            let n = ((x * 7 + y * 13) % 17) as u8;
            img.put_pixel(
                x,
                y,
                if d <= r {
                    image::Rgb([30 + n, 60, 200])
                } else {
                    image::Rgb([220, 140 + n, 40])
                },
            );
            mask.put_pixel(
                x,
                y,
                image::Luma([if (d - r).abs() < 1.0 {
                    128
                } else if d < r {
                    255
                } else {
                    0
                }]),
            );
        }
    }
    img.save(dir.join("images").join(format!("{name}.png")))
        .unwrap();
    mask.save(dir.join("masks").join(format!("{name}.png")))
        .unwrap();
}

#[test]
fn bench_clicks_writes_a_json_report() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("images")).unwrap();
    std::fs::create_dir(dir.path().join("masks")).unwrap();
    write_sample(dir.path(), "a", 40.0, 30.0, 18.0);
    write_sample(dir.path(), "b", 60.0, 40.0, 22.0);
    let out = dir.path().join("report.json");
    let cli = Cli::try_parse_from([
        "bench",
        "--images",
        dir.path().to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
        "--quiet",
        "--baseline",
    ])
    .unwrap();
    assert_eq!(cli.args.max_clicks, 20);
    run_bench_clicks(cli.args).unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(report["summary"]["samples"], 2);
    let noc90 = report["summary"]["noc90"].as_f64().unwrap();
    assert!(
        (1.0..=3.0).contains(&noc90),
        "NoC@90 {noc90} on two plain discs"
    );
    assert_eq!(report["runs"].as_array().unwrap().len(), 2);
    assert_eq!(report["baseline"]["summary"]["samples"], 2);
}

#[test]
fn bench_clicks_explains_itself_and_refuses_a_missing_directory() {
    let help = Cli::command().render_long_help().to_string();
    assert!(help.contains("gasflow bench clicks --images"), "{help}");
    let cli = Cli::try_parse_from(["bench", "--images", "no/such/dir", "--quiet"]).unwrap();
    let err = run_bench_clicks(cli.args).unwrap_err();
    assert!(format!("{err:#}").contains("no/such/dir"), "{err:#}");
}

/// A shard of two tasks of generated discs (masks 0 / 255), written with the dataset crate's
/// own writer.
fn write_shard(path: &std::path::Path) {
    use gasflow_datasets::gas::shards::{
        ShardWriter, Task, TaskImage, encode_gray_png, encode_rgb_png,
    };
    let (w, h) = (80u32, 60u32);
    let image = |cx: f32, cy: f32, r: f32| {
        let mut rgb = Vec::new();
        let mut mask = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let inside = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt() <= r;
                let n = ((x * 7 + y * 13) % 17) as u8;
                rgb.extend_from_slice(&if inside {
                    [30 + n, 60, 200]
                } else {
                    [220, 140 + n, 40]
                });
                mask.push(if inside { 255 } else { 0 });
            }
        }
        TaskImage {
            scene: 0,
            frame: 0,
            object: 0,
            camera: "kinect".into(),
            width: w,
            height: h,
            intrinsics: [0.0; 9],
            camera_pose: [0.0; 16],
            image_png: encode_rgb_png(w, h, &rgb),
            mask_area: mask.iter().filter(|&&v| v > 0).count() as u32,
            mask_png: encode_gray_png(w, h, &mask),
        }
    };
    let mut writer = ShardWriter::create(path).unwrap();
    for (name, images) in [
        (
            "cup_handle",
            vec![image(30.0, 30.0, 14.0), image(50.0, 25.0, 16.0)],
        ),
        ("drill_grip", vec![image(40.0, 30.0, 18.0)]),
    ] {
        writer
            .write_task(&Task {
                task_id: format!("{name}/0"),
                split: "custom".into(),
                task_name: name.into(),
                images,
            })
            .unwrap();
    }
    writer.finish().unwrap();
}

#[test]
fn bench_clicks_reads_gas_shards_and_summarises_per_task() {
    let dir = tempfile::tempdir().unwrap();
    write_shard(&dir.path().join("custom-00000.parquet"));
    let out = dir.path().join("report.json");
    let cli = Cli::try_parse_from([
        "bench",
        "--shards",
        dir.path().to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
        "--quiet",
        "--baseline",
    ])
    .unwrap();
    run_bench_clicks(cli.args).unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(report["summary"]["samples"], 3);
    let names: Vec<&str> = report["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["cup_handle/0/00", "cup_handle/0/01", "drill_grip/0/00"]
    );
    let groups = report["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 2);
    assert_eq!(groups[0]["group"], "cup_handle");
    assert_eq!(groups[0]["summary"]["samples"], 2);
    assert_eq!(groups[1]["baseline"]["samples"], 1);
    let noc90 = report["summary"]["noc90"].as_f64().unwrap();
    assert!(
        (1.0..=3.0).contains(&noc90),
        "NoC@90 {noc90} on plain discs"
    );

    // --limit takes the first N images of each task name.
    let cli = Cli::try_parse_from([
        "bench",
        "--shards",
        dir.path().join("custom-00000.parquet").to_str().unwrap(),
        "--limit",
        "1",
        "--json",
        out.to_str().unwrap(),
        "--quiet",
    ])
    .unwrap();
    run_bench_clicks(cli.args).unwrap();
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(report["summary"]["samples"], 2);

    // Neither or both inputs: refused by the parser; an empty directory names itself.
    assert!(Cli::try_parse_from(["bench", "--quiet"]).is_err());
    assert!(Cli::try_parse_from(["bench", "--images", "a", "--shards", "b"]).is_err());
    let empty = tempfile::tempdir().unwrap();
    let cli = Cli::try_parse_from(["bench", "--shards", empty.path().to_str().unwrap()]).unwrap();
    let err = format!("{:#}", run_bench_clicks(cli.args).unwrap_err());
    assert!(err.contains("no .parquet shard"), "{err}");
}
