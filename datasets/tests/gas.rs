//! The GAS builder on generated scenes: masks equal an independent computation of the recipe,
//! the filters, Parquet read-back, resume, and refusal of bad input.

use std::collections::BTreeSet;
use std::path::Path;

mod common;

use gasflow_datasets::Silent;
use gasflow_datasets::gas::shards::{
    for_each_task, read_manifest, read_task, sha256_file, shard_counts, task_index,
};
use gasflow_datasets::gas::{GasConfig, SplitRule, assign_splits, build, spread};
use gasflow_datasets::graspnet::{GraspNetRoot, read_rgb_png};
use gasflow_datasets::synth::{SynthConfig, generate};

const W: u32 = 320;
const H: u32 = 180;

fn synth_config() -> SynthConfig {
    common::simple_kinds(3, W, H, 6, 40)
}

fn gas_config() -> GasConfig {
    GasConfig {
        frame_step: 1,
        last_frame: 5,
        images_per_task: 4,
        min_area_fraction: 0.002,
        scenes_per_shard: 1,
        ..GasConfig::default()
    }
}

/// The recipe, written again the plain way: 2-D windows, no separable filters.
fn independent_area(root: &GraspNetRoot, scene_no: u32, frame: u32) -> (Vec<u8>, Vec<u8>) {
    let scene = root.open_scene(scene_no, "kinect").unwrap();
    let k = scene.camera.intrinsics;
    let (w, h) = (W as i64, H as i64);
    let mut map = vec![0u8; (w * h) as usize];
    scene
        .for_each_grasp(frame, 0.1, |g| {
            let tips = g.fingertips();
            let proj = |p: [f32; 3]| {
                let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
                (k[0] * x / z + k[2], k[4] * y / z + k[5])
            };
            let (a, b) = (proj(tips[0]), proj(tips[1]));
            let (u, v) = (
                ((a.0 + b.0) / 2.0).round() as i64,
                ((a.1 + b.1) / 2.0).round() as i64,
            );
            if u >= 0 && v >= 0 && u < w && v < h {
                map[(v * w + u) as usize] = 255;
            }
        })
        .unwrap();
    let g: Vec<f64> = (-2..=2)
        .map(|i: i32| (-(i * i) as f64 / 32.0).exp())
        .collect();
    let gs: f64 = g.iter().sum();
    let refl = |i: i64, n: i64| {
        if i < 0 {
            -i
        } else if i >= n {
            2 * (n - 1) - i
        } else {
            i
        }
    };
    let mut blur = vec![0u8; map.len()];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for dy in -2..=2i64 {
                for dx in -2..=2i64 {
                    let wgt = g[(dy + 2) as usize] * g[(dx + 2) as usize] / (gs * gs);
                    s += wgt * map[(refl(y + dy, h) * w + refl(x + dx, w)) as usize] as f64;
                }
            }
            blur[(y * w + x) as usize] = s.round() as u8;
        }
    }
    let window = |img: &[u8], r: i64, dilate: bool| -> Vec<u8> {
        let mut out = vec![0u8; img.len()];
        for y in 0..h {
            for x in 0..w {
                let mut v = if dilate { 0 } else { 255 };
                for yy in (y - r).max(0)..=(y + r).min(h - 1) {
                    for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                        let p = img[(yy * w + xx) as usize];
                        v = if dilate { v.max(p) } else { v.min(p) };
                    }
                }
                out[(y * w + x) as usize] = v;
            }
        }
        out
    };
    let area = window(&window(&window(&blur, 3, false), 7, true), 7, true);
    (area, scene.read_label(frame).unwrap().data)
}

fn independent_mask(area: &[u8], label: &[u8], object: u32) -> (Vec<u8>, usize) {
    let mask: Vec<u8> = area
        .iter()
        .zip(label)
        .map(|(&a, &l)| {
            if a > 1 && l as u32 == object + 1 {
                255
            } else {
                0
            }
        })
        .collect();
    let n = mask.iter().filter(|&&v| v != 0).count();
    (mask, n)
}

fn decode_gray(png: &[u8]) -> Vec<u8> {
    image::load_from_memory_with_format(png, image::ImageFormat::Png)
        .unwrap()
        .to_luma8()
        .into_raw()
}

#[test]
fn gas_from_generated_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("graspnet");
    let out = dir.path().join("gas");
    generate(&synth_config(), &src, &Silent).unwrap();
    let root = GraspNetRoot::new(&src);
    let cfg = gas_config();
    let manifest = build(&src, &out, &cfg, &Silent).unwrap();
    let splits: Vec<&str> = manifest.shards.iter().map(|s| s.split.as_str()).collect();
    assert_eq!(splits, ["train", "val", "test"]);

    // Expected tasks from the independent recipe: objects whose every frame passes the filter.
    let min_px = (W as f64 * H as f64 * 0.002).ceil() as usize;
    let mut expected = BTreeSet::new();
    let mut masks = std::collections::HashMap::new();
    for s in 0..3u32 {
        let scene = root.open_scene(s, "kinect").unwrap();
        let areas: Vec<_> = (0..6u32).map(|f| independent_area(&root, s, f)).collect();
        for &o in &scene.object_ids {
            let mut keep = true;
            for f in 0..6u32 {
                let (m, n) = independent_mask(&areas[f as usize].0, &areas[f as usize].1, o);
                keep &= n >= min_px;
                masks.insert((s, f, o), m);
            }
            if keep {
                expected.insert(format!("scene_{s:04}/obj_{o:03}"));
            }
        }
    }
    assert!(!expected.is_empty(), "some objects pass the area filter");

    let mut got = BTreeSet::new();
    let mut rows = 0;
    for e in &manifest.shards {
        let path = out.join(&e.name);
        assert_eq!(sha256_file(&path).unwrap(), e.sha256);
        assert_eq!(shard_counts(&path).unwrap(), (e.rows, e.tasks));
        for_each_task(&path, |t| {
            assert_eq!(t.split, e.split);
            assert_eq!(t.images.len(), 4);
            let frames: Vec<u32> = t.images.iter().map(|i| i.frame).collect();
            assert_eq!(
                frames,
                spread(6, 4).iter().map(|&i| i as u32).collect::<Vec<_>>()
            );
            for im in &t.images {
                let want = &masks[&(im.scene, im.frame, im.object)];
                let mask = decode_gray(&im.mask_png);
                assert_eq!(&mask, want, "mask of {} frame {}", t.task_id, im.frame);
                assert_eq!(
                    im.mask_area as usize,
                    want.iter().filter(|&&v| v != 0).count()
                );
                let rgb =
                    image::load_from_memory_with_format(&im.image_png, image::ImageFormat::Png)
                        .unwrap()
                        .to_rgb8();
                let file = read_rgb_png(&src.join(format!(
                    "scenes/scene_{:04}/kinect/rgb/{:04}.png",
                    im.scene, im.frame
                )))
                .unwrap();
                assert_eq!(rgb.into_raw(), file.data);
                assert_eq!((im.width, im.height), (W, H));
                rows += 1;
            }
            got.insert(t.task_id);
            Ok(())
        })
        .unwrap();
        // The index (names only) points at the same tasks, one row group each.
        let index = task_index(&path).unwrap();
        assert_eq!(index.len() as u64, e.tasks);
        for entry in &index {
            let task = read_task(&path, entry.group).unwrap();
            assert_eq!(
                (&task.task_id, &task.split, task.images.len()),
                (&entry.task_id, &entry.split, entry.images)
            );
        }
        let err = read_task(&path, index.len()).unwrap_err().to_string();
        assert!(err.contains("no row group"), "{err}");
    }
    assert_eq!(got, expected);
    assert_eq!(rows, manifest.shards.iter().map(|s| s.rows).sum::<u64>());

    // Resume: a second run keeps every shard as it is.
    let before: Vec<_> = manifest
        .shards
        .iter()
        .map(|s| {
            std::fs::metadata(out.join(&s.name))
                .unwrap()
                .modified()
                .unwrap()
        })
        .collect();
    let again = build(&src, &out, &cfg, &Silent).unwrap();
    assert_eq!(again.shards, manifest.shards);
    let after: Vec<_> = manifest
        .shards
        .iter()
        .map(|s| {
            std::fs::metadata(out.join(&s.name))
                .unwrap()
                .modified()
                .unwrap()
        })
        .collect();
    assert_eq!(before, after);
    assert_eq!(read_manifest(&out).unwrap(), again);
    // Other settings into the same directory are refused, not mixed in.
    let other = GasConfig {
        blur: gasflow_datasets::gas::mask::BlurVariant::PaperText,
        ..cfg.clone()
    };
    let e = build(&src, &out, &other, &Silent).unwrap_err().to_string();
    assert!(
        e.contains("manifest.json") && e.contains("other settings"),
        "{e}"
    );

    // The area filter drops everything at an impossible threshold.
    let strict = GasConfig {
        min_area_fraction: 1.01,
        ..cfg.clone()
    };
    let m = build(&src, &dir.path().join("strict"), &strict, &Silent).unwrap();
    assert_eq!(m.shards.iter().map(|s| s.tasks).sum::<u64>(), 0);

    // Inspect reads it and draws a sheet.
    let sheet = dir.path().join("sheet.png");
    let r = gasflow_datasets::inspect::inspect(&out, Some(&sheet), 8).unwrap();
    assert_eq!(
        r.splits.values().map(|s| s.tasks).sum::<u64>() as usize,
        expected.len()
    );
    assert!(r.checksum_mismatches.is_empty());
    let img = image::open(&sheet).unwrap();
    assert!(img.width() > 100);

    bad_inputs(&src, dir.path());
}

fn bad_inputs(src: &Path, tmp: &Path) {
    let cfg = gas_config();
    // A wrong-schema Parquet file is refused by name and column.
    let bad = tmp.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let schema = std::sync::Arc::new(arrow_schema::Schema::new(vec![arrow_schema::Field::new(
        "x",
        arrow_schema::DataType::UInt32,
        false,
    )]));
    let batch = arrow_array::RecordBatch::try_new(
        schema.clone(),
        vec![std::sync::Arc::new(arrow_array::UInt32Array::from(vec![
            1, 2,
        ]))],
    )
    .unwrap();
    let p = bad.join("other.parquet");
    let mut w =
        parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&p).unwrap(), schema, None)
            .unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
    let e = shard_counts(&p).unwrap_err().to_string();
    assert!(e.contains("other.parquet") && e.contains("task_id"), "{e}");
    assert!(gasflow_datasets::inspect::inspect(&bad, None, 4).is_err());
    // A truncated shard.
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    assert!(
        shard_counts(&p)
            .unwrap_err()
            .to_string()
            .contains("Parquet")
    );

    // Corrupt scene files: the error names the file.
    let copy = tmp.join("copy");
    copy_dir(src, &copy);
    let label = copy.join("scenes/scene_0000/kinect/label/0002.png");
    std::fs::write(&label, b"not a png").unwrap();
    let e = build(&copy, &tmp.join("out1"), &cfg, &Silent)
        .unwrap_err()
        .to_string();
    assert!(e.contains("0002.png") && e.contains("PNG"), "{e}");
    image::GrayImage::new(10, 10).save(&label).unwrap();
    let e = build(&copy, &tmp.join("out2"), &cfg, &Silent)
        .unwrap_err()
        .to_string();
    assert!(e.contains("0002.png") && e.contains("10x10"), "{e}");
    std::fs::copy(src.join("scenes/scene_0000/kinect/label/0002.png"), &label).unwrap();
    let ann = copy.join("scenes/scene_0000/kinect/annotations/0001.xml");
    std::fs::write(&ann, "<scene><obj>").unwrap();
    let e = build(&copy, &tmp.join("out3"), &cfg, &Silent)
        .unwrap_err()
        .to_string();
    assert!(e.contains("0001.xml"), "{e}");
    std::fs::copy(
        src.join("scenes/scene_0000/kinect/annotations/0001.xml"),
        &ann,
    )
    .unwrap();
    let gl = copy.join("grasp_label/000_labels.npz");
    let bytes = std::fs::read(&gl).unwrap();
    std::fs::write(&gl, &bytes[..bytes.len() / 3]).unwrap();
    let e = build(&copy, &tmp.join("out4"), &cfg, &Silent)
        .unwrap_err()
        .to_string();
    assert!(e.contains("000_labels.npz"), "{e}");
    std::fs::remove_file(&gl).unwrap();
    let e = build(&copy, &tmp.join("out5"), &cfg, &Silent)
        .unwrap_err()
        .to_string();
    assert!(e.contains("000_labels.npz") && e.contains("missing"), "{e}");
    // Nothing half-written is left behind by failed runs.
    for d in ["out1", "out2", "out3", "out4", "out5"] {
        for e in std::fs::read_dir(tmp.join(d)).unwrap() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(!name.ends_with(".tmp"), "{d}/{name} left behind");
        }
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn splits_and_spread() {
    assert_eq!(
        assign_splits(&[0, 5, 95, 100, 150], SplitRule::Auto),
        ["train", "train", "val", "test", "test"]
    );
    let s = assign_splits(&(0..10).collect::<Vec<_>>(), SplitRule::Auto);
    assert_eq!(s.iter().filter(|&&x| x == "train").count(), 8);
    assert_eq!(s[8], "val");
    assert_eq!(s[9], "test");
    assert_eq!(spread(13, 9), vec![0, 2, 3, 5, 6, 8, 9, 11, 12]);
    assert_eq!(spread(3, 9), vec![0, 1, 2]);
}
