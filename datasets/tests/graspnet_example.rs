//! The readers on the one real GraspNet-1Billion frame in `tests/fixtures/graspnet-example/`.

use std::path::PathBuf;

use gasflow_datasets::graspnet::{read_depth_png, read_mat, read_meta, read_rgb_png};

fn example_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/graspnet-example")
}

#[test]
fn real_meta_mat() {
    let path = example_dir().join("meta.mat");
    let mat = read_mat(&path).unwrap();
    let poses = mat.get("poses").expect("poses");
    assert_eq!(poses.dims, vec![3, 4, 9]);
    let meta = read_meta(&path).unwrap();
    assert_eq!(meta.cls_indexes, vec![1, 3, 6, 9, 23, 27, 52, 62, 39]);
    let k = meta.intrinsic_matrix;
    assert!(
        (k[0] - 631.5486).abs() < 1e-3 && (k[4] - 631.2075).abs() < 1e-3,
        "{k:?}"
    );
    assert!(
        (k[2] - 638.4352).abs() < 1e-3 && (k[5] - 366.4990).abs() < 1e-3,
        "{k:?}"
    );
    assert_eq!(k[8], 1.0);
    assert_eq!(meta.factor_depth, 1000.0);
    for p in &meta.poses {
        // Rotations are orthonormal; objects sit in front of the camera, within a metre or so.
        for a in 0..3 {
            for b in 0..3 {
                let d: f64 = (0..3).map(|r| p[r * 4 + a] * p[r * 4 + b]).sum();
                assert!((d - if a == b { 1.0 } else { 0.0 }).abs() < 1e-4, "{p:?}");
            }
        }
        assert!(p[11] > 0.2 && p[11] < 1.5, "z = {}", p[11]);
    }
}

#[test]
fn real_depth_and_rgb_png() {
    let depth = read_depth_png(&example_dir().join("depth.png")).unwrap();
    assert_eq!((depth.width, depth.height), (1280, 720));
    let zeros = depth.data.iter().filter(|&&d| d == 0).count() as f64 / depth.data.len() as f64;
    assert!(zeros > 0.01 && zeros < 0.3, "{zeros}");
    let valid: Vec<u16> = depth.data.iter().copied().filter(|&d| d > 0).collect();
    let mean = valid.iter().map(|&d| d as f64).sum::<f64>() / valid.len() as f64;
    assert!(mean > 300.0 && mean < 1500.0, "mean depth {mean} mm");
    let rgb = read_rgb_png(&example_dir().join("color.png")).unwrap();
    assert_eq!(
        (rgb.width, rgb.height, rgb.data.len()),
        (1280, 720, 1280 * 720 * 3)
    );
    // Depth is refused as RGB and vice versa, with the file named.
    let e = read_depth_png(&example_dir().join("color.png"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("color.png") && e.contains("16-bit"), "{e}");
}
