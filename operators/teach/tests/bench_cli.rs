//! `gasflow bench clicks` end to end on a tiny generated benchmark directory.

use clap::{CommandFactory, Parser};
use gasflow_teach::cli::{BenchClicksArgs, run_bench_clicks};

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
