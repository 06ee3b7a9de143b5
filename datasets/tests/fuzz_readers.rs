//! Every GraspNet-format reader against corrupted files: from a valid file of each format
//! (written by this crate's own writers), seeded mutations (bit flips, overwritten bytes, huge
//! length fields, truncations, insertions, repeated chunks) are read back. Each read must give
//! a value or an error, never a panic. A fixed budget of mutations per format keeps it a few
//! seconds; a failure names the format and the seed that reproduces it.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use gasflow_datasets::graspnet::grasp_label::{GRID, read_label_points};
use gasflow_datasets::graspnet::npy::{read_float_array, write_f64_array};
use gasflow_datasets::graspnet::scene::{read_label_png, read_object_id_list};
use gasflow_datasets::graspnet::{
    FrameMeta, GraspLabels, MatArray, MatClass, Mesh, ObjectAnnotation, decode_object_grasps,
    read_annotations, read_depth_png, read_mat, read_meta, read_ply, read_rgb_png,
    write_annotations, write_mat, write_meta, write_ply,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Mutations tried per format.
const TRIES: u64 = 1000;

/// One random change to `bytes`.
fn mutate(bytes: &mut Vec<u8>, rng: &mut StdRng) {
    let len = bytes.len().max(1);
    match rng.random_range(0..6) {
        0 => {
            for _ in 0..rng.random_range(1..8) {
                let i = rng.random_range(0..len).min(bytes.len().saturating_sub(1));
                if let Some(b) = bytes.get_mut(i) {
                    *b ^= 1 << rng.random_range(0..8);
                }
            }
        }
        1 => {
            let i = rng.random_range(0..len);
            for j in i..(i + rng.random_range(1..16)).min(bytes.len()) {
                bytes[j] = rng.random();
            }
        }
        2 => {
            // A length or count field read as huge.
            let i = rng.random_range(0..len).min(bytes.len().saturating_sub(4));
            let v: [u8; 4] = match rng.random_range(0..3) {
                0 => [0xff; 4],
                1 => 0x7fff_ffffu32.to_le_bytes(),
                _ => 0x7fff_ffffu32.to_be_bytes(),
            };
            for (k, b) in v.iter().enumerate() {
                if let Some(x) = bytes.get_mut(i + k) {
                    *x = *b;
                }
            }
        }
        3 => bytes.truncate(rng.random_range(0..len)),
        4 => {
            let i = rng.random_range(0..=bytes.len());
            let n = rng.random_range(1..64);
            let extra: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            bytes.splice(i..i, extra);
        }
        _ => {
            let i = rng.random_range(0..len).min(bytes.len());
            let end = (i + rng.random_range(1..256)).min(bytes.len());
            let chunk = bytes[i..end].to_vec();
            bytes.splice(i..i, chunk);
        }
    }
}

/// Reads `TRIES` mutations of `valid` (written to `path`) with `read`; panics name the seed.
fn fuzz(name: &str, path: &Path, valid: &[u8], read: impl Fn(&Path) -> bool) {
    assert!(read(path), "{name}: the valid file does not read");
    let mut panics = Vec::new();
    for seed in 0..TRIES {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut bytes = valid.to_vec();
        for _ in 0..rng.random_range(1..4) {
            mutate(&mut bytes, &mut rng);
        }
        std::fs::write(path, &bytes).unwrap();
        if catch_unwind(AssertUnwindSafe(|| read(path))).is_err() {
            panics.push(seed);
        }
    }
    assert!(
        panics.is_empty(),
        "{name}: {} of {TRIES} corrupt files panicked the reader (seeds {panics:?})",
        panics.len()
    );
}

/// Writes a valid file with `write`, then fuzzes `read` on it.
fn check(name: &str, file: &str, write: impl FnOnce(&Path), read: impl Fn(&Path) -> bool) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(file);
    write(&path);
    let valid = std::fs::read(&path).unwrap();
    fuzz(name, &path, &valid, read);
}

#[test]
fn mat_files() {
    check(
        "MAT v5",
        "x.mat",
        |p| {
            let arrays = [
                MatArray {
                    name: "poses".into(),
                    class: MatClass::Double,
                    dims: vec![3, 4, 2],
                    data: (0..24).map(f64::from).collect(),
                },
                MatArray {
                    name: "cls_indexes".into(),
                    class: MatClass::Double,
                    dims: vec![1, 2],
                    data: vec![1.0, 5.0],
                },
            ];
            write_mat(p, &arrays).unwrap();
        },
        |p| read_mat(p).is_ok(),
    );
}

#[test]
fn frame_meta() {
    check(
        "meta.mat",
        "meta.mat",
        |p| {
            let mut pose = [0.0; 16];
            pose[0] = 1.0;
            pose[5] = 1.0;
            pose[10] = 1.0;
            pose[15] = 1.0;
            let meta = FrameMeta {
                poses: vec![pose, pose],
                cls_indexes: vec![1, 3],
                intrinsic_matrix: [631.5, 0.0, 638.4, 0.0, 631.2, 366.5, 0.0, 0.0, 1.0],
                factor_depth: 1000.0,
            };
            write_meta(p, &meta).unwrap();
        },
        |p| read_meta(p).is_ok(),
    );
}

#[test]
fn npy_arrays() {
    check(
        "npy",
        "camK.npy",
        |p| write_f64_array(p, &[3, 3], &[1.0, 0.0, 2.0, 0.0, 1.0, 3.0, 0.0, 0.0, 1.0]).unwrap(),
        |p| read_float_array(p).is_ok(),
    );
}

#[test]
fn ply_meshes() {
    check(
        "PLY",
        "m.ply",
        |p| {
            let mesh = Mesh {
                vertices: vec![
                    [0.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0],
                    [0.0, 0.0, 1.0],
                ],
                triangles: vec![[0, 1, 2], [0, 1, 3], [1, 2, 3]],
            };
            write_ply(p, &mesh).unwrap();
        },
        |p| read_ply(p).is_ok(),
    );
}

#[test]
fn annotation_xml() {
    check(
        "annotation XML",
        "0000.xml",
        |p| {
            let objects = [
                ObjectAnnotation {
                    obj_id: 3,
                    position: [0.1, -0.2, 0.6],
                    orientation: [1.0, 0.0, 0.0, 0.0],
                },
                ObjectAnnotation {
                    obj_id: 17,
                    position: [0.0, 0.1, 0.5],
                    orientation: [0.5, 0.5, 0.5, 0.5],
                },
            ];
            write_annotations(p, &objects).unwrap();
        },
        |p| read_annotations(p).is_ok(),
    );
}

#[test]
fn png_images() {
    check(
        "RGB PNG",
        "rgb.png",
        |p| {
            image::RgbImage::from_fn(24, 16, |x, y| image::Rgb([x as u8, y as u8, 7]))
                .save(p)
                .unwrap()
        },
        |p| read_rgb_png(p).is_ok(),
    );
    check(
        "16-bit depth PNG",
        "depth.png",
        |p| {
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(24, 16, |x, y| {
                image::Luma([(400 + x * 7 + y) as u16])
            })
            .save(p)
            .unwrap()
        },
        |p| read_depth_png(p).is_ok(),
    );
    check(
        "label PNG",
        "label.png",
        |p| {
            image::GrayImage::from_fn(24, 16, |x, _| image::Luma([(x / 8) as u8]))
                .save(p)
                .unwrap()
        },
        |p| read_label_png(p).is_ok(),
    );
}

#[test]
fn object_id_lists() {
    check(
        "object_id_list.txt",
        "object_id_list.txt",
        |p| std::fs::write(p, "0\n3\n17\n").unwrap(),
        |p| read_object_id_list(p).is_ok(),
    );
}

#[test]
fn grasp_label_npz() {
    check(
        "grasp labels npz",
        "000_labels.npz",
        |p| {
            let labels = GraspLabels {
                points: vec![[0.0, 0.0, 0.01]],
                offsets: (0..GRID * 3).map(|i| (i % 5) as f32 * 0.01).collect(),
                collision: (0..GRID).map(|i| i % 7 == 0).collect(),
                scores: (0..GRID)
                    .map(|i| if i % 3 == 0 { 0.4 } else { -1.0 })
                    .collect(),
            };
            gasflow_datasets::graspnet::grasp_label::write_grasp_labels(p, &labels).unwrap();
        },
        |p| {
            let identity = [
                1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 1.0,
            ];
            read_label_points(p).is_ok()
                && decode_object_grasps(p, None, &identity, 0, 0.4, |_| {}).is_ok()
        },
    );
}

#[test]
fn gas_shards() {
    use gasflow_datasets::gas::shards::{
        ShardWriter, Task, TaskImage, encode_gray_png, encode_rgb_png, read_task, task_index,
    };
    check(
        "GAS shard (Parquet)",
        "shard-00000.parquet",
        |p| {
            let (w, h) = (16u32, 12u32);
            let mask: Vec<u8> = (0..w * h)
                .map(|i| if i % 5 == 0 { 255 } else { 0 })
                .collect();
            let image = TaskImage {
                scene: 0,
                frame: 1,
                object: 3,
                camera: "kinect".into(),
                width: w,
                height: h,
                intrinsics: [631.5, 0.0, 8.0, 0.0, 631.2, 6.0, 0.0, 0.0, 1.0],
                camera_pose: [0.0; 16],
                image_png: encode_rgb_png(w, h, &vec![90; (w * h * 3) as usize]),
                mask_png: encode_gray_png(w, h, &mask),
                mask_area: mask.iter().filter(|&&v| v > 0).count() as u32,
            };
            let mut writer = ShardWriter::create(p).unwrap();
            for t in 0..2 {
                writer
                    .write_task(&Task {
                        task_id: format!("scene_0000/obj_00{t}"),
                        split: "train".into(),
                        task_name: "grasp_area".into(),
                        images: vec![image.clone(), image.clone()],
                    })
                    .unwrap();
            }
            writer.finish().unwrap();
        },
        |p| task_index(p).is_ok() && read_task(p, 1).is_ok(),
    );
}
