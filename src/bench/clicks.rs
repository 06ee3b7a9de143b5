//! `gasflow bench clicks`: the click protocol on a directory of images and ground-truth masks.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use gasflow_teach::segmenter::click_segmenter::{ImageIndex, SegmenterConfig};
use gasflow_teach::segmenter::noc::{GroundTruth, NocSummary, SampleRun, run_sample, summarise};
use gasflow_teach::segmenter::raster::RgbImage;

/// Measure click segmentation with the standard protocol (NoC@85 / NoC@90).
#[derive(clap::Args, Debug, Clone)]
#[command(
    about = "Measure click segmentation with the standard click protocol (NoC@85, NoC@90)",
    long_about = "Measure click segmentation with the standard click protocol (f-BRS / RITM).\n\n\
For every image, a simulated user clicks first at the point deepest inside the object, then at \
the point deepest inside the largest error (false negative: positive click, false positive: \
negative click), until the IoU reaches 90 % or --max-clicks clicks were made. Prints NoC@85, \
NoC@90 (mean number of clicks to reach 85 / 90 % IoU, a sample that never does counts as \
--max-clicks), the number of images that never reach 90 %, and the mean time per click \
(one core, per-image precomputation excluded and reported apart).\n\n\
--images DIR holds images/NAME.png (RGB) and masks/NAME.png (8-bit: 255 object, 0 background, \
128 ignored band), the layout of the GrabCut benchmark.\n\n\
--shards PATH reads GAS-format shards instead (a .parquet shard, or a directory of them, e.g. \
the output of `gasflow dataset custom`): every image of every task is a sample, its mask \
(0 / 255, no ignored band) the ground truth, and the summary is also given per task name \
(cup_handle, drill_grip, ...).",
    after_long_help = "The 50-image GrabCut set that the literature reports on is not in the repository \
(research use only): get it in that layout and pass its directory to --images. Generated part masks \
need nothing beyond the project itself.\n\n\
Examples:\n  gasflow dataset custom --out data/custom-640 --size 640x360\n  \
gasflow bench clicks --shards data/custom-640 --baseline\n  \
gasflow bench clicks --images path/to/grabcut --json bench-clicks.json"
)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["images", "shards"])))]
pub struct BenchClicksArgs {
    /// Directory with images/ and masks/ (PNG files of the same names).
    #[arg(long, value_name = "DIR")]
    pub images: Option<PathBuf>,
    /// GAS-format shard (.parquet) or a directory of shards: each task image is a sample.
    #[arg(long, value_name = "PATH")]
    pub shards: Option<PathBuf>,
    /// Most clicks per image; an image that never reaches the target IoU counts as this many.
    #[arg(long, default_value_t = 20)]
    pub max_clicks: usize,
    /// Write the summary and every image's IoU per click to this JSON file.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Segmenter settings as a JSON object (fields of the segmenter config; missing ones keep
    /// their defaults).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Only the first N images (sorted by name; with --shards the first N of each task name).
    #[arg(long, value_name = "N")]
    pub limit: Option<usize>,
    /// Also run the baseline (GrabCut energy on the same superpixels, without the border seed,
    /// the geodesic term and star convexity) and print both, with their ratio.
    #[arg(long)]
    pub baseline: bool,
    /// Do not draw the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Serialize)]
struct Report<'a> {
    images: String,
    config: &'a SegmenterConfig,
    summary: &'a NocSummary,
    /// Per task name (`--shards` only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    groups: Vec<GroupReport>,
    runs: &'a [SampleRun],
    baseline: Option<BaselineReport<'a>>,
}

#[derive(Serialize)]
struct GroupReport {
    group: String,
    summary: NocSummary,
    baseline: Option<NocSummary>,
}

#[derive(Serialize)]
struct BaselineReport<'a> {
    config: &'a SegmenterConfig,
    summary: &'a NocSummary,
    runs: &'a [SampleRun],
}

/// Loads the image / mask pairs of `dir`, sorted by name.
pub fn load_pairs(dir: &Path) -> anyhow::Result<Vec<(String, RgbImage, GroundTruth)>> {
    let images_dir = dir.join("images");
    let masks_dir = dir.join("masks");
    let mut names: Vec<String> = std::fs::read_dir(&images_dir)
        .with_context(|| {
            format!(
                "reading {}: expected a directory of PNG images",
                images_dir.display()
            )
        })?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.to_ascii_lowercase().ends_with(".png"))
        .collect();
    names.sort();
    if names.is_empty() {
        bail!("{} holds no .png image", images_dir.display());
    }
    let mut pairs = Vec::new();
    for name in names {
        let ip = images_dir.join(&name);
        let mp = masks_dir.join(&name);
        let img = image::open(&ip)
            .with_context(|| format!("decoding image {}", ip.display()))?
            .to_rgb8();
        let mask = image::open(&mp)
            .with_context(|| {
                format!(
                    "decoding mask {} (one mask per image, same name)",
                    mp.display()
                )
            })?
            .to_luma8();
        if img.dimensions() != mask.dimensions() {
            bail!(
                "{}: image is {:?} but mask {} is {:?}",
                ip.display(),
                img.dimensions(),
                mp.display(),
                mask.dimensions()
            );
        }
        let (w, h) = img.dimensions();
        let stem = name
            .trim_end_matches(".png")
            .trim_end_matches(".PNG")
            .to_string();
        let rgb = RgbImage::new(w, h, img.into_raw())
            .with_context(|| format!("image {}", ip.display()))?;
        pairs.push((
            stem,
            rgb,
            GroundTruth {
                width: w as usize,
                height: h as usize,
                data: mask.into_raw(),
            },
        ));
    }
    Ok(pairs)
}

/// The shards at `path`: the file itself, or the `.parquet` files of a directory, sorted.
fn shard_files(path: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| {
            format!(
                "reading {}: expected a GAS shard (.parquet) or a directory of them",
                path.display()
            )
        })?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!(
            "{} holds no .parquet shard (make one with `gasflow dataset custom --out {}`)",
            path.display(),
            path.display()
        );
    }
    Ok(files)
}

/// Loads every image of every task of the GAS shards at `path` with its mask as ground truth
/// (0 / 255; no ignored band), named `TASK_ID/IMAGE` (e.g. `cup_handle/0/03`), in shard order;
/// with `per_task`, only the first that many images of each task name. Returns the samples and
/// each one's task name.
pub fn load_shard_pairs(
    path: &Path,
    per_task: Option<usize>,
) -> anyhow::Result<(Vec<(String, RgbImage, GroundTruth)>, Vec<String>)> {
    let mut pairs = Vec::new();
    let mut groups: Vec<String> = Vec::new();
    let mut taken: std::collections::HashMap<String, usize> = Default::default();
    for shard in shard_files(path)? {
        gasflow_datasets::gas::shards::for_each_task(&shard, |task| {
            for (i, im) in task.images.iter().enumerate() {
                let count = taken.entry(task.task_name.clone()).or_default();
                if per_task.is_some_and(|n| *count >= n) {
                    break;
                }
                *count += 1;
                let name = format!("{}/{i:02}", task.task_id);
                let decode = |what: &str, png: &[u8]| {
                    image::load_from_memory_with_format(png, image::ImageFormat::Png).map_err(|e| {
                        gasflow_datasets::DatasetError::invalid(
                            &shard,
                            format!("{name}: the {what} is not a PNG: {e}"),
                        )
                    })
                };
                let img = decode("image", &im.image_png)?.to_rgb8();
                let mask = decode("mask", &im.mask_png)?.to_luma8();
                if img.dimensions() != mask.dimensions() {
                    return Err(gasflow_datasets::DatasetError::invalid(
                        &shard,
                        format!(
                            "{name}: image is {:?} but its mask {:?}",
                            img.dimensions(),
                            mask.dimensions()
                        ),
                    ));
                }
                let (w, h) = img.dimensions();
                let rgb = RgbImage::new(w, h, img.into_raw()).map_err(|e| {
                    gasflow_datasets::DatasetError::invalid(&shard, format!("{name}: {e}"))
                })?;
                let truth = GroundTruth {
                    width: w as usize,
                    height: h as usize,
                    // Any other value would be read as the ignored band: the masks are binary.
                    data: mask
                        .into_raw()
                        .into_iter()
                        .map(|v| if v > 127 { 255 } else { 0 })
                        .collect(),
                };
                pairs.push((name, rgb, truth));
                groups.push(task.task_name.clone());
            }
            Ok(())
        })
        .with_context(|| format!("reading the shard {}", shard.display()))?;
    }
    if pairs.is_empty() {
        bail!("the shards at {} hold no image", path.display());
    }
    Ok((pairs, groups))
}

/// Runs the protocol on every pair with the given segmenter settings.
pub fn bench(
    pairs: &[(String, RgbImage, GroundTruth)],
    config: &SegmenterConfig,
    max_clicks: usize,
    progress: &ProgressBar,
) -> anyhow::Result<Vec<SampleRun>> {
    let mut runs = Vec::new();
    for (name, image, truth) in pairs {
        progress.set_message(name.clone());
        let start = Instant::now();
        let index = ImageIndex::new(image, config).with_context(|| format!("image {name}"))?;
        let setup = start.elapsed().as_secs_f64();
        let mut run = run_sample(name, truth, max_clicks, 0.90, |clicks| {
            index.segment(clicks, None).probability.data
        });
        run.setup_seconds = setup;
        runs.push(run);
        progress.inc(1);
    }
    Ok(runs)
}

pub fn run_bench_clicks(args: BenchClicksArgs) -> anyhow::Result<()> {
    if args.max_clicks == 0 {
        bail!("--max-clicks must be at least 1");
    }
    let config: SegmenterConfig = match &args.config {
        None => SegmenterConfig::default(),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| {
                format!(
                    "{}: expected a JSON object of segmenter settings",
                    p.display()
                )
            })?
        }
    };
    let (source, pairs, groups) = match (&args.images, &args.shards) {
        (Some(dir), None) => {
            let mut pairs = load_pairs(dir)?;
            if let Some(n) = args.limit {
                pairs.truncate(n);
            }
            (dir.clone(), pairs, Vec::new())
        }
        (None, Some(path)) => {
            let (pairs, groups) = load_shard_pairs(path, args.limit)?;
            (path.clone(), pairs, groups)
        }
        _ => bail!("give either --images DIR or --shards PATH"),
    };
    let total = pairs.len() as u64 * if args.baseline { 2 } else { 1 };
    let progress = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    progress.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} {elapsed_precise} {msg}")
            .expect("valid template"),
    );
    let runs = bench(&pairs, &config, args.max_clicks, &progress)?;
    let baseline_config = SegmenterConfig::graph_cut_baseline();
    let baseline_runs = if args.baseline {
        Some(bench(&pairs, &baseline_config, args.max_clicks, &progress)?)
    } else {
        None
    };
    progress.finish_and_clear();
    let summary = summarise(&runs, args.max_clicks);
    let baseline_summary = baseline_runs
        .as_ref()
        .map(|r| summarise(r, args.max_clicks));
    println!(
        "{}",
        format_table(&source, &summary, baseline_summary.as_ref())
    );
    let groups = group_summaries(&groups, &runs, baseline_runs.as_deref(), args.max_clicks);
    if !groups.is_empty() {
        println!("\n{}", format_groups(&groups));
    }
    if let Some(out) = &args.json {
        let baseline = match (&baseline_runs, &baseline_summary) {
            (Some(runs), Some(summary)) => Some(BaselineReport {
                config: &baseline_config,
                summary,
                runs,
            }),
            _ => None,
        };
        let report = Report {
            images: source.display().to_string(),
            config: &config,
            summary: &summary,
            groups,
            runs: &runs,
            baseline,
        };
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

/// Summaries per group (task name), in order of first appearance; empty without groups.
fn group_summaries(
    groups: &[String],
    runs: &[SampleRun],
    baseline: Option<&[SampleRun]>,
    max_clicks: usize,
) -> Vec<GroupReport> {
    let mut names: Vec<&String> = Vec::new();
    for g in groups {
        if !names.contains(&g) {
            names.push(g);
        }
    }
    let pick = |runs: &[SampleRun], name: &String| -> Vec<SampleRun> {
        runs.iter()
            .zip(groups)
            .filter(|(_, g)| *g == name)
            .map(|(r, _)| r.clone())
            .collect()
    };
    names
        .into_iter()
        .map(|name| GroupReport {
            group: name.clone(),
            summary: summarise(&pick(runs, name), max_clicks),
            baseline: baseline.map(|b| summarise(&pick(b, name), max_clicks)),
        })
        .collect()
}

/// One line per group: images, NoC@85, NoC@90, images that never reach 90 % (and the baseline's).
fn format_groups(groups: &[GroupReport]) -> String {
    let mut out = format!(
        "{:<22}{:>7}{:>9}{:>9}{:>8}",
        "per task", "images", "NoC@85", "NoC@90", "fail@90"
    );
    let with_baseline = groups.iter().any(|g| g.baseline.is_some());
    if with_baseline {
        out += &format!("{:>14}{:>14}", "base NoC@85", "base NoC@90");
    }
    for g in groups {
        let s = &g.summary;
        out += &format!(
            "\n{:<22}{:>7}{:>9.2}{:>9.2}{:>8}",
            g.group, s.samples, s.noc85, s.noc90, s.failures90
        );
        if let Some(b) = &g.baseline {
            out += &format!("{:>14.2}{:>14.2}", b.noc85, b.noc90);
        }
    }
    out
}

/// The summary as a small text table, with a baseline column and the ratio when given.
pub fn format_table(dir: &Path, s: &NocSummary, baseline: Option<&NocSummary>) -> String {
    // (label, value, decimals)
    type Row = (String, Box<dyn Fn(&NocSummary) -> f64>, usize);
    let rows: Vec<Row> = vec![
        ("NoC@85".into(), Box::new(|s: &NocSummary| s.noc85), 2),
        ("NoC@90".into(), Box::new(|s: &NocSummary| s.noc90), 2),
        (
            format!("images reaching {} clicks @90", s.max_clicks),
            Box::new(|s: &NocSummary| s.failures90 as f64),
            0,
        ),
        (
            "mIoU after 5 clicks".into(),
            Box::new(|s: &NocSummary| s.miou_at_5),
            3,
        ),
        (
            "seconds per click, wall (mean)".into(),
            Box::new(|s: &NocSummary| s.seconds_per_click),
            4,
        ),
        (
            "seconds per click, CPU (mean)".into(),
            Box::new(|s: &NocSummary| s.cpu_seconds_per_click),
            4,
        ),
        (
            "seconds per click, CPU (max)".into(),
            Box::new(|s: &NocSummary| s.max_cpu_seconds_per_click),
            4,
        ),
        (
            "CPU s/click at >=640x480 (mean)".into(),
            Box::new(|s: &NocSummary| s.cpu_seconds_per_click_vga.unwrap_or(f64::NAN)),
            4,
        ),
        (
            "CPU s/click at >=640x480 (max)".into(),
            Box::new(|s: &NocSummary| s.max_cpu_seconds_per_click_vga.unwrap_or(f64::NAN)),
            4,
        ),
        (
            "setup seconds per image (mean)".into(),
            Box::new(|s: &NocSummary| s.setup_seconds),
            4,
        ),
    ];
    let mut out = format!(
        "click protocol on {} ({} images, at most {} clicks)\n",
        dir.display(),
        s.samples,
        s.max_clicks
    );
    out += &format!("{:<34}{:>10}", "metric", "value");
    if baseline.is_some() {
        out += &format!("{:>12}{:>8}", "baseline", "ratio");
    }
    let cell = |v: f64, digits: usize| {
        if v.is_finite() {
            format!("{v:.digits$}")
        } else {
            "-".to_string()
        }
    };
    for (name, get, digits) in &rows {
        let v = get(s);
        out += &format!("\n{name:<34}{:>10}", cell(v, *digits));
        if let Some(b) = baseline {
            let bv = get(b);
            out += &format!("{:>12}", cell(bv, *digits));
            if bv != 0.0 && bv.is_finite() && v.is_finite() {
                out += &format!("{:>8.2}", v / bv);
            }
        }
    }
    out
}
