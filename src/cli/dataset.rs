//! `gasflow dataset synth|gas|custom|parts|merge|inspect`: the arguments of the dataset verbs and the
//! calls into `gasflow-datasets` behind them.

use std::path::PathBuf;

use anyhow::{Context, bail};

use super::progress::Bars;

use gasflow_datasets::custom::CustomConfig;
use gasflow_datasets::gas::mask::BlurVariant;
use gasflow_datasets::gas::shards::ShardEntry;
use gasflow_datasets::gas::{GasConfig, Part, SplitRule};
use gasflow_datasets::parts::PartsConfig;
use gasflow_datasets::synth::SynthConfig;
use gasflow_datasets::synth::label_cache::LabelCache;

#[derive(Debug, clap::Subcommand)]
pub enum DatasetCommand {
    /// Generate synthetic scenes in GraspNet-1Billion's on-disk format.
    #[command(
        long_about = "Generate synthetic scenes in GraspNet-1Billion's on-disk format: procedural \
part-labelled models (models/NNN/nontextured.ply + parts.json), 6-DOF grasp labels \
(grasp_label/NNN_labels.npz), per-scene collision labels, and per scene a Kinect camera \
trajectory with RGB, 16-bit depth, label, meta .mat and annotation .xml files, plus per-frame \
part labels in kinect/gasflow_parts/. Anything that reads GraspNet reads the result.\n\n\
Example (two small scenes for a quick look):\n  \
gasflow dataset synth --out data/graspnet --scenes 2 --size 640x360 --frames 16\n\n\
Example (GraspNet's shape: 1280x720, 256 frames a scene):\n  \
gasflow dataset synth --out data/graspnet --scenes 100 --seed 1\n\n\
Example (for GAS only: the 13 frames it reads, 0, 20, ..., 240, 20x less rendering):\n  \
gasflow dataset synth --out data/graspnet --scenes 100 --size 640x360 --render-every 20\n\n\
Re-running with the same arguments resumes: finished models, labels and frames are kept."
    )]
    Synth(SynthArgs),
    /// Build the GAS dataset (Parquet shards) from GraspNet-format scenes.
    #[command(
        long_about = "Build the Grasp Area Segmentation dataset from a GraspNet-format root (real or \
generated) exactly as the paper's code does: Kinect frames 0, 20, ..., 240; grasps with mu <= 0.1; \
fingertip midpoints; 5x5 Gaussian (sigma 4), 7x7 erosion, two 15x15 dilations, threshold; times \
the object's label; objects dropped when any frame's mask covers < 0.2 % of the image; tasks of \
9 images of one object; train / val / test split by scene. Output: Parquet shards (one row group \
per task, PNG image and mask) and manifest.json (names, row counts, sha256).\n\n\
Example:\n  gasflow dataset gas --graspnet data/graspnet --out data/gas\n\n\
Example (the paper text's blur instead of the code's sigma 4):\n  \
gasflow dataset gas --graspnet data/graspnet --out data/gas-text --blur paper-text\n\n\
Re-running resumes: shards that exist and read back are kept."
    )]
    Gas(GasArgs),
    /// Build the custom test set: the paper's five household tasks.
    #[command(
        long_about = "Build the custom test set: cup handle, drill grip, fork grip, screwdriver grip and \
tennis racket grip, ground truth from part labels, in generated scenes unlike the training ones \
(new instances, other tables, lighting, distractors and camera heights). Per task, images 0-9 \
are support (the best views of 4 scenes) and each further image is the query view of its own \
scene (--query-scenes, default 12), with other instances of the object kind than the support \
scenes show. Written as one GAS-format shard with a manifest; the scenes stay in \
DIR/graspnet/.\n\n\
Example:\n  gasflow dataset custom --out data/custom\n\n\
Example (small, fast):\n  gasflow dataset custom --out data/custom-small --size 320x180"
    )]
    Custom(CustomArgs),
    /// Build part tasks across scenes (a meta-training set like the custom set) from generated scenes.
    #[command(
        long_about = "Build part tasks across scenes from scenes made by `gasflow dataset synth`: a \
meta-training set whose tasks look like the custom set's. A GAS task is one object in one scene \
from 9 viewpoints; a part task is one part of one object kind (mug_handle, drill_grip, \
hammer_head, ball_body, ...), each image from another scene, the support images (0, 2, 4, 6, 8) \
showing some instances of the kind and the query images (1, 3, 5, 7) other instances. Ground \
truth from the generator's part labels; grasp labels are not needed. Split by scene (80 / 10 / \
10 % by default); `gasflow train` reads the shards as it reads GAS.\n\n\
Example (about 300 scenes' worth of tasks):\n  \
gasflow dataset synth --out data/parts-graspnet --scenes 300 --size 640x360 --frames 8 \\\n    \
--models 66 --objects 6-11 --seed 3 --no-grasp-labels\n  \
gasflow dataset parts --graspnet data/parts-graspnet --out data/parts\n\n\
Re-running rebuilds every shard (it takes minutes, not hours)."
    )]
    Parts(PartsArgs),
    /// Join the parts of a job array (`gas --part I/N`) into one checked shard directory.
    #[command(
        long_about = "Join the parts of a GAS job array into one shard directory: reads every \
manifest.part-I-of-N.json in PARTS, checks that each part 0..N-1 is there once, that all were \
built with the same settings from the same scenes, and that every planned shard exists once \
with the SHA-256 its part recorded; then writes manifest.json (copying shards from other \
directories into --out).\n\n\
Example (4 machines sharing data/):\n  \
gasflow dataset synth --out data/graspnet --scenes 200 --render-every 20 --part I/4   # I = 0..3\n  \
gasflow dataset gas --graspnet data/graspnet --out data/gas --part I/4               # I = 0..3\n  \
gasflow dataset merge data/gas"
    )]
    Merge(MergeArgs),
    /// Print counts and statistics of shards and draw a contact sheet.
    #[command(
        long_about = "Print counts and statistics of a shard directory (or one .parquet shard): tasks, \
images, scenes and objects per split, mask coverage, checksum mismatches against the manifest; \
and write a contact sheet PNG of each task's first image with its mask overlaid in red.\n\n\
Example:\n  gasflow dataset inspect data/gas\n\n\
Example (sheet elsewhere, more tiles):\n  gasflow dataset inspect data/gas --sheet gas.png --tiles 48"
    )]
    Inspect(InspectArgs),
}

/// Image size `WxH`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Size {
    pub width: u32,
    pub height: u32,
}

impl std::str::FromStr for Size {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (w, h) = s
            .split_once(['x', 'X'])
            .ok_or_else(|| format!("`{s}`: expected WIDTHxHEIGHT, e.g. 1280x720"))?;
        let width: u32 = w
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: width `{w}` is not a number"))?;
        let height: u32 = h
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: height `{h}` is not a number"))?;
        if width < 8 || height < 8 || width > 8192 || height > 8192 {
            return Err(format!("`{s}`: sizes from 8x8 to 8192x8192"));
        }
        Ok(Size { width, height })
    }
}

#[derive(Debug, clap::Args)]
pub struct SynthArgs {
    /// Dataset root to write (models/, grasp_label/, collision_label/, scenes/).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Number of scenes.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub scenes: u32,
    /// Image size (the Kinect intrinsics are scaled with it).
    #[arg(long, value_name = "WxH", default_value = "1280x720")]
    pub size: Size,
    /// Random seed: the same seed and arguments give the same dataset.
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
    /// Frames per scene (GraspNet: 256; GAS uses 0, 20, ..., 240).
    #[arg(long, default_value_t = 256)]
    pub frames: u32,
    /// Render only every Nth frame of the trajectory, keeping GraspNet's frame numbers
    /// (`--render-every 20` renders exactly the 13 frames GAS reads, 0, 20, ..., 240).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub render_every: u32,
    /// Models in the pool (they cycle through the 11 kinds).
    #[arg(long, default_value_t = 33)]
    pub models: u32,
    /// Number of the first scene.
    #[arg(long, default_value_t = 0)]
    pub first_scene: u32,
    /// Objects per scene, MIN-MAX.
    #[arg(long, value_name = "MIN-MAX", default_value = "5-9")]
    pub objects: String,
    /// Labelled surface points per model.
    #[arg(long, default_value_t = 192)]
    pub grasp_points: usize,
    /// One part of a job array, I/N counted from 0: this run makes the I-th of N contiguous
    /// shares of the scenes (and the whole model pool, which every part needs). Parts may write
    /// into one shared root at the same time.
    #[arg(long, value_name = "I/N")]
    pub part: Option<Part>,
    /// Where labelled models are kept and looked up across roots and runs (default:
    /// $GASFLOW_LABEL_CACHE, else $XDG_CACHE_HOME/gasflow/grasp-labels, else
    /// ~/.cache/gasflow/grasp-labels).
    #[arg(long, value_name = "DIR", conflicts_with = "no_label_cache")]
    pub label_cache: Option<PathBuf>,
    /// Label every model afresh and keep no copy.
    #[arg(long)]
    pub no_label_cache: bool,
    /// Write no grasp or collision labels: scenes for part-label tasks (`gasflow dataset
    /// parts`) or looks only; many times faster than labelling.
    #[arg(long, conflicts_with_all = ["label_cache", "no_label_cache", "grasp_points"])]
    pub no_grasp_labels: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, clap::Args)]
pub struct GasArgs {
    /// GraspNet-format root (scenes/, grasp_label/, collision_label/).
    #[arg(long, value_name = "DIR")]
    pub graspnet: PathBuf,
    /// Directory for the shards and manifest.json.
    #[arg(long, value_name = "SHARDS")]
    pub out: PathBuf,
    /// Gaussian of the recipe: `code` (sigma 4, the paper's code) or `paper-text` (sigma 1.1).
    #[arg(long, default_value = "code", value_parser = serde_name::<BlurVariant>)]
    pub blur: BlurVariant,
    /// Scene split rule: `auto` (GraspNet numbering when any scene is >= 100, else
    /// `fractions`), `graspnet` (scenes 0-89 train, 90-99 val, 100 and up test) or `fractions`
    /// (in scene order: 80 % train, 10 % val, 10 % test).
    #[arg(long, default_value = "auto", value_parser = serde_name::<SplitRule>)]
    pub split: SplitRule,
    /// Images per task (paper 9, its code's task maker 10).
    #[arg(long, default_value_t = 9)]
    pub images_per_task: usize,
    /// Minimum mask area as a fraction of the image, every frame of an object.
    #[arg(long, default_value_t = 0.002)]
    pub min_area: f64,
    /// Friction threshold of the grasps used.
    #[arg(long, default_value_t = 0.1)]
    pub fric: f32,
    /// Scenes per shard.
    #[arg(long, default_value_t = 8)]
    pub scenes_per_shard: usize,
    /// Camera folder.
    #[arg(long, default_value = "kinect")]
    pub camera: String,
    /// Frames used: 0, STEP, 2 STEP, ... up to --last-frame (the paper: 20).
    #[arg(long, value_name = "STEP", default_value_t = 20)]
    pub frame_step: u32,
    #[arg(long, value_name = "FRAME", default_value_t = 240)]
    pub last_frame: u32,
    /// One part of a job array, I/N counted from 0: builds every Nth shard of the plan from
    /// the I-th, and `manifest.part-I-of-N.json` instead of `manifest.json`. Every part must
    /// see the whole GraspNet root; join the parts with `gasflow dataset merge`.
    #[arg(long, value_name = "I/N")]
    pub part: Option<Part>,
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Directories holding parts (their shards and manifest.part-I-of-N.json files).
    #[arg(value_name = "PARTS", required = true)]
    pub parts: Vec<PathBuf>,
    /// The merged shard directory (default: the first PARTS directory); shards that lie
    /// elsewhere are copied into it.
    #[arg(long, value_name = "SHARDS")]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct CustomArgs {
    /// Output directory (shard, manifest, and the generated scenes in graspnet/).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[arg(long, value_name = "WxH", default_value = "1280x720")]
    pub size: Size,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Query scenes per task, one query image each.
    #[arg(long, value_name = "N", default_value_t = 12, value_parser = clap::value_parser!(u32).range(1..))]
    pub query_scenes: u32,
    /// Build only these tasks (comma-separated; default all five: cup_handle, drill_grip,
    /// fork_grip, screwdriver_grip, tennis_racket_grip).
    #[arg(long, value_name = "TASK,...", value_delimiter = ',')]
    pub tasks: Vec<String>,
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, clap::Args)]
pub struct PartsArgs {
    /// Root made by `gasflow dataset synth` (scenes with `kinect/gasflow_parts/`).
    #[arg(long, value_name = "DIR")]
    pub graspnet: PathBuf,
    /// Directory for the shards and manifest.json.
    #[arg(long, value_name = "SHARDS")]
    pub out: PathBuf,
    /// Images per task: even positions support, odd ones query.
    #[arg(long, default_value_t = 9)]
    pub images_per_task: usize,
    /// Each kept view appears in this many tasks on average.
    #[arg(long, default_value_t = 2)]
    pub uses_per_view: usize,
    /// A view is kept when its part covers at least this fraction of the image.
    #[arg(long, default_value_t = 0.0005)]
    pub min_area: f64,
    /// Scene split rule (as for `gas`).
    #[arg(long, default_value = "fractions", value_parser = serde_name::<SplitRule>)]
    pub split: SplitRule,
    /// Seed of the view and task draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// A shard directory (with manifest.json) or one .parquet shard.
    #[arg(value_name = "SHARDS")]
    pub shards: PathBuf,
    /// Contact sheet to write (default: SHARDS/contact_sheet.png, or next to a single shard).
    #[arg(long, value_name = "PNG")]
    pub sheet: Option<PathBuf>,
    /// Tasks drawn on the sheet.
    #[arg(long, default_value_t = 24)]
    pub tiles: usize,
}

/// A unit enum from its serde (kebab-case) name, as the configuration files spell it.
fn serde_name<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(s.to_string())).map_err(|e| e.to_string())
}

fn parse_range(s: &str) -> anyhow::Result<(u32, u32)> {
    let (a, b) = s.split_once('-').unwrap_or((s, s));
    let (a, b): (u32, u32) = (
        a.trim()
            .parse()
            .with_context(|| format!("--objects `{s}`"))?,
        b.trim()
            .parse()
            .with_context(|| format!("--objects `{s}`"))?,
    );
    if a == 0 || a > b {
        bail!("--objects `{s}`: expected MIN-MAX with 1 <= MIN <= MAX");
    }
    Ok((a, b))
}

/// One line per shard written, then where the manifest is.
fn print_shards(shards: &[ShardEntry], manifest: &std::path::Path) {
    for s in shards {
        println!(
            "{}  {:>5} tasks {:>6} images  {}",
            s.name, s.tasks, s.rows, s.split
        );
    }
    println!("manifest: {}", manifest.display());
}

/// Runs one dataset verb.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<()> {
    match cmd {
        DatasetCommand::Synth(a) => {
            let (objects_min, objects_max) = parse_range(&a.objects)?;
            let mut cfg = SynthConfig {
                scenes: a.scenes,
                first_scene: a.first_scene,
                width: a.size.width,
                height: a.size.height,
                frames: a.frames,
                render_every: a.render_every,
                models: a.models,
                objects_min,
                objects_max,
                seed: a.seed,
                grasp_labels: !a.no_grasp_labels,
                label_cache: if a.no_label_cache {
                    None
                } else {
                    a.label_cache
                        .or_else(LabelCache::default_dir)
                        .map(LabelCache::new)
                },
                ..SynthConfig::default()
            };
            if let Some(part) = a.part {
                let share = part.range(a.scenes);
                cfg.first_scene = a.first_scene + share.start;
                cfg.scenes = share.end - share.start;
            }
            cfg.labels.points = a.grasp_points;
            let g = gasflow_datasets::synth::generate(&cfg, &a.out, &Bars::new(!a.quiet))
                .with_context(|| format!("generating scenes into {}", a.out.display()))?;
            let collision: f64 = g.scenes.iter().map(|s| s.collision_seconds).sum();
            let render: f64 = g.scenes.iter().map(|s| s.render_seconds).sum();
            let rendered: u64 = g.scenes.iter().map(|s| s.frames_rendered).sum();
            println!(
                "wrote to {}: {} models ({}) in {:.1} s; {} scenes in {:.1} s: collision labels {:.1} s, {} frames at {}x{} ({} rendered, the rest kept from an earlier run) in {:.1} s ({:.2} frames/s)",
                a.out.display(),
                cfg.models,
                if cfg.grasp_labels {
                    "meshes + grasp labels"
                } else {
                    "meshes, no grasp labels"
                },
                g.model_seconds,
                g.scenes.len(),
                g.scene_seconds,
                collision,
                g.frames,
                cfg.width,
                cfg.height,
                rendered,
                render,
                rendered as f64 / render.max(1e-9),
            );
        }
        DatasetCommand::Gas(a) => {
            let cfg = GasConfig {
                camera: a.camera,
                fric_coef_thresh: a.fric,
                blur: a.blur,
                min_area_fraction: a.min_area,
                images_per_task: a.images_per_task,
                split: a.split,
                scenes_per_shard: a.scenes_per_shard,
                frame_step: a.frame_step,
                last_frame: a.last_frame,
            };
            let context = || format!("building GAS shards from {}", a.graspnet.display());
            let bars = Bars::new(!a.quiet);
            let (shards, manifest) = match a.part {
                Some(part) => {
                    let m =
                        gasflow_datasets::gas::build_part(&a.graspnet, &a.out, &cfg, part, &bars)
                            .with_context(context)?;
                    (m.shards, gasflow_datasets::gas::part_manifest_name(part))
                }
                None => {
                    let m = gasflow_datasets::gas::build(&a.graspnet, &a.out, &cfg, &bars)
                        .with_context(context)?;
                    (
                        m.shards,
                        gasflow_datasets::gas::shards::MANIFEST_NAME.to_string(),
                    )
                }
            };
            print_shards(&shards, &a.out.join(manifest));
        }
        DatasetCommand::Merge(a) => {
            let out = a.out.clone().unwrap_or_else(|| a.parts[0].clone());
            let m = gasflow_datasets::gas::merge(&a.parts, &out)
                .with_context(|| format!("merging parts into {}", out.display()))?;
            let (tasks, rows): (u64, u64) = m
                .shards
                .iter()
                .fold((0, 0), |(t, r), s| (t + s.tasks as u64, r + s.rows as u64));
            println!(
                "{} shards, {tasks} tasks, {rows} images: {}",
                m.shards.len(),
                out.join(gasflow_datasets::gas::shards::MANIFEST_NAME)
                    .display()
            );
        }
        DatasetCommand::Custom(a) => {
            let cfg = CustomConfig {
                width: a.size.width,
                height: a.size.height,
                seed: a.seed,
                query_scenes: a.query_scenes as usize,
                tasks: if a.tasks.is_empty() {
                    CustomConfig::default().tasks
                } else {
                    a.tasks.clone()
                },
                ..CustomConfig::default()
            };
            let m = gasflow_datasets::custom::build(&a.out, &cfg, &Bars::new(!a.quiet))
                .with_context(|| format!("building the custom set in {}", a.out.display()))?;
            for s in &m.shards {
                println!("{}  {} tasks {} images", s.name, s.tasks, s.rows);
            }
        }
        DatasetCommand::Parts(a) => {
            let cfg = PartsConfig {
                images_per_task: a.images_per_task,
                uses_per_view: a.uses_per_view,
                min_area_fraction: a.min_area,
                split: a.split,
                seed: a.seed,
                ..PartsConfig::default()
            };
            let m = gasflow_datasets::parts::build(&a.graspnet, &a.out, &cfg, &Bars::new(!a.quiet))
                .with_context(|| format!("building part tasks from {}", a.graspnet.display()))?;
            print_shards(
                &m.shards,
                &a.out.join(gasflow_datasets::gas::shards::MANIFEST_NAME),
            );
        }
        DatasetCommand::Inspect(a) => {
            let sheet = a.sheet.clone().unwrap_or_else(|| {
                if a.shards.is_dir() {
                    a.shards.join("contact_sheet.png")
                } else {
                    a.shards.with_extension("sheet.png")
                }
            });
            let r = gasflow_datasets::inspect::inspect(&a.shards, Some(&sheet), a.tiles)
                .with_context(|| format!("inspecting {}", a.shards.display()))?;
            println!("{} shards", r.shards.len());
            for (split, st) in &r.splits {
                println!(
                    "{split:>6}: {} tasks, {} images, {} scenes, {} objects, masks cover {:.2} % of an image on average (min {:.2} %), tasks: {}",
                    st.tasks,
                    st.images,
                    st.scenes.len(),
                    st.objects.len(),
                    st.mean_mask_fraction * 100.0,
                    st.min_mask_fraction * 100.0,
                    st.task_names.iter().cloned().collect::<Vec<_>>().join(", ")
                );
            }
            if !r.checksum_mismatches.is_empty() {
                bail!(
                    "sha256 differs from the manifest for: {}",
                    r.checksum_mismatches.join(", ")
                );
            }
            if let Some(s) = r.contact_sheet {
                println!("contact sheet: {}", s.display());
            }
        }
    }
    Ok(())
}
