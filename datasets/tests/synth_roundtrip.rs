//! Generator -> reader round trip on a tiny scene: poses, intrinsics, back-projected depth
//! on the rendered surface, decoded grasp fingertips on the mesh.

use gasflow_datasets::Silent;
use gasflow_datasets::graspnet::{GraspNetRoot, Scene, read_ply};
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::{SynthConfig, generate, pose_to_rows};
use parry3d::math::{Mat3, Pose, Rot3, Vec3};
use parry3d::query::{PointQuery, Ray, RayCast};
use parry3d::shape::TriMesh;

pub fn tiny_config() -> SynthConfig {
    let mut cfg = SynthConfig {
        scenes: 1,
        width: 160,
        height: 90,
        frames: 4,
        models: 3,
        kinds: vec![
            ObjectKind::Mug,
            ObjectKind::Screwdriver,
            ObjectKind::BoxDistractor,
        ],
        objects_min: 2,
        objects_max: 2,
        seed: 11,
        depth_noise_mm: 0.0,
        missing_fraction: 0.0,
        camera_distance: (0.45, 0.5),
        ..SynthConfig::default()
    };
    cfg.labels.points = 8;
    cfg.labels.collision_samples = 800;
    cfg
}

fn rows_to_pose(m: &[f64; 16]) -> Pose {
    let col = |c: usize| Vec3::new(m[c] as f32, m[4 + c] as f32, m[8 + c] as f32);
    Pose::from_parts(
        col(3),
        Rot3::from_mat3(&Mat3::from_cols(col(0), col(1), col(2))),
    )
}

#[test]
fn generated_scene_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny_config();
    let summary = generate(&cfg, dir.path(), &Silent).unwrap().scenes;
    let root = GraspNetRoot::new(dir.path());
    let s = &summary[0];
    assert_eq!(s.placements.len(), 2, "two objects placed");
    let scene = root.open_scene(0, "kinect").unwrap();
    assert_eq!(
        scene.object_ids,
        s.placements.iter().map(|p| p.model).collect::<Vec<_>>()
    );
    assert_eq!(scene.camera.frames, vec![0, 1, 2, 3]);
    let k = scene.camera.intrinsics;
    let want = cfg.intrinsics();
    for i in 0..9 {
        assert!((k[i] - want[i]).abs() < 1e-9);
    }
    assert!((k[0] - 631.55 * 160.0 / 1280.0).abs() < 1e-9);

    // Meshes read back, placed by the annotation poses, in camera frames.
    let meshes: Vec<TriMesh> = scene
        .object_ids
        .iter()
        .map(|&id| {
            let m = read_ply(&root.model_path(id)).unwrap();
            TriMesh::new(
                m.vertices.iter().map(|v| Vec3::from(*v)).collect(),
                m.triangles.clone(),
            )
            .unwrap()
        })
        .collect();
    let mut grasps_total = 0usize;
    for frame in 0..4u32 {
        let cam_pose = scene.camera.pose(frame).unwrap();
        let expect = pose_to_rows(&s.camera_poses[frame as usize]);
        for i in 0..16 {
            assert!(
                (cam_pose[i] - expect[i]).abs() < 1e-5,
                "camera pose of frame {frame}"
            );
        }
        let anns = scene.read_annotations(frame).unwrap();
        let meta = scene.read_meta(frame).unwrap();
        assert_eq!(meta.factor_depth, 1000.0);
        assert_eq!(
            meta.cls_indexes,
            scene.object_ids.iter().map(|i| i + 1).collect::<Vec<_>>()
        );
        for (i, a) in anns.iter().enumerate() {
            let p = a.pose();
            let truth =
                pose_to_rows(&(s.camera_poses[frame as usize].inverse() * s.placements[i].pose));
            for j in 0..16 {
                assert!((p[j] - truth[j]).abs() < 1e-5, "annotation pose");
                assert!((meta.poses[i][j] - truth[j]).abs() < 1e-5, "meta pose");
            }
        }
        let obj_poses: Vec<Pose> = anns.iter().map(|a| rows_to_pose(&a.pose())).collect();

        // Depth: each back-projected pixel lies within 1 mm of the surface its label names.
        let depth = scene.camera.read_depth(frame).unwrap();
        let label = scene.read_label(frame).unwrap();
        assert_eq!(
            (depth.width, depth.height, label.width, label.height),
            (160, 90, 160, 90)
        );
        let cam = rows_to_pose(&cam_pose);
        let mut object_pixels = 0;
        for v in 0..90usize {
            for u in 0..160usize {
                let d = depth.data[v * 160 + u];
                if d == 0 {
                    continue;
                }
                let z = d as f64 / 1000.0;
                let pc = Vec3::new(
                    ((u as f64 - k[2]) * z / k[0]) as f32,
                    ((v as f64 - k[5]) * z / k[4]) as f32,
                    z as f32,
                );
                let l = label.data[v * 160 + u];
                let dist = if l == 0 {
                    let pw = cam * pc;
                    // Table top (z = 0) or floor (z = -0.7) in the table frame.
                    pw.z.abs().min((pw.z + 0.7).abs())
                } else {
                    let i = scene
                        .object_ids
                        .iter()
                        .position(|&o| o + 1 == l as u32)
                        .expect("label names an object");
                    object_pixels += 1;
                    meshes[i].distance_to_point(&obj_poses[i], pc, false)
                };
                assert!(
                    dist < 0.001 + 1e-4,
                    "frame {frame} pixel ({u}, {v}) label {l}: {dist} m off the surface"
                );
            }
        }
        assert!(
            object_pixels > 30,
            "objects are visible ({object_pixels} px)"
        );

        // Grasps: fingertips within the jaw clearance of the mesh, and the jaws enclose it.
        scene
            .for_each_grasp(frame, 1.0, |g| {
                grasps_total += 1;
                let i = scene
                    .object_ids
                    .iter()
                    .position(|&o| o == g.object_id())
                    .unwrap();
                // Closing from each fingertip towards the other meets the surface; the
                // farther contact lies 7 mm inside its fingertip (1 cm of width clearance
                // split over both sides, plus graspnetAPI's 2 mm).
                let [a, b] = g.fingertips().map(Vec3::from);
                let span = (b - a).length();
                assert!((span - (g.width() + 0.004)).abs() < 1e-4);
                let hit = |from: Vec3, to: Vec3| {
                    let ray = Ray::new(from, (to - from).normalize());
                    meshes[i]
                        .cast_ray(&obj_poses[i], &ray, span, false)
                        .expect("the jaws close on the object")
                };
                let (ha, hb) = (hit(a, b), hit(b, a));
                assert!(
                    ha.min(hb) > 0.007 - 1e-3 && ha.min(hb) < 0.007 + 1e-3,
                    "contacts {ha} {hb} from the fingertips"
                );
                assert!(ha.max(hb) <= g.width() / 2.0 + 0.002 + 1e-4);
                assert!(g.score() >= 0.1 - 1e-6 && g.score() <= 1.0 + 1e-6);
            })
            .unwrap();
    }
    assert!(
        grasps_total > 0,
        "some grasps survive friction and collision"
    );

    // Resuming with other settings is refused; with the same settings (more scenes) it works.
    let other = SynthConfig {
        width: 200,
        ..cfg.clone()
    };
    let e = generate(&other, dir.path(), &Silent)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("gasflow_synth.json") && e.contains("width"),
        "{e}"
    );
    let more = SynthConfig {
        scenes: 1,
        first_scene: 1,
        ..cfg.clone()
    };
    let g = generate(&more, dir.path(), &Silent).unwrap();
    assert_eq!(g.scenes[0].scene, 1);
    assert_eq!(root.scenes().unwrap(), vec![0, 1]);
}

#[test]
fn render_every_keeps_graspnet_frame_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        frames: 9,
        render_every: 4,
        grasp_labels: false,
        ..tiny_config()
    };
    let g = generate(&cfg, dir.path(), &Silent).unwrap();
    assert_eq!(g.frames, 3);
    let root = GraspNetRoot::new(dir.path());
    let cam = gasflow_datasets::graspnet::SceneCamera::open(&root.scene_dir(0), "kinect").unwrap();
    assert_eq!(cam.frames, vec![0, 4, 8]);
    // The trajectory keeps every pose, so frame 8 is where it would be among 9 rendered.
    let all = SynthConfig {
        render_every: 1,
        ..cfg.clone()
    };
    let dir_all = tempfile::tempdir().unwrap();
    generate(&all, dir_all.path(), &Silent).unwrap();
    let cam_all = gasflow_datasets::graspnet::SceneCamera::open(
        &GraspNetRoot::new(dir_all.path()).scene_dir(0),
        "kinect",
    )
    .unwrap();
    assert_eq!(cam.pose(8).unwrap(), cam_all.pose(8).unwrap());
    let rgb = |c: &gasflow_datasets::graspnet::SceneCamera| std::fs::read(c.rgb_path(8)).unwrap();
    assert_eq!(rgb(&cam), rgb(&cam_all));
}

/// A generated tiny root (kept alive by the returned directory) and its scene 0.
fn tiny_scene() -> (tempfile::TempDir, Scene) {
    let dir = tempfile::tempdir().unwrap();
    generate(&tiny_config(), dir.path(), &Silent).unwrap();
    let scene = GraspNetRoot::new(dir.path())
        .open_scene(0, "kinect")
        .unwrap();
    (dir, scene)
}

#[test]
fn the_depth_is_read_as_its_meta_says() {
    use gasflow_datasets::graspnet::{FrameMeta, read_meta, write_meta};
    let (_dir, scene) = tiny_scene();
    let cam = &scene.camera;
    let mm = cam.read_depth(0).unwrap();
    let path = cam.meta_path(0);
    let meta = read_meta(&path).unwrap();

    // Depth stored in tenths of a millimetre comes back in millimetres.
    write_meta(
        &path,
        &FrameMeta {
            factor_depth: 10000.0,
            ..meta.clone()
        },
    )
    .unwrap();
    let converted = cam.read_depth(0).unwrap();
    assert!(
        mm.data
            .iter()
            .zip(&converted.data)
            .all(|(&a, &b)| b == (a as f64 / 10.0).round() as u16)
    );

    // Intrinsics that disagree with camK.npy, then a corrupt file: errors that name the file.
    let mut k = meta.intrinsic_matrix;
    k[0] += 5.0;
    write_meta(
        &path,
        &FrameMeta {
            intrinsic_matrix: k,
            ..meta.clone()
        },
    )
    .unwrap();
    let e = cam.read_depth(0).unwrap_err().to_string();
    assert!(e.contains("0000.mat") && e.contains("camK.npy"), "{e}");
    std::fs::write(&path, b"MATLAB 5.0 MAT-file, but cut short").unwrap();
    let e = cam.read_depth(0).unwrap_err().to_string();
    assert!(e.contains("0000.mat"), "{e}");
    // The other frames still read.
    assert_eq!(cam.read_depth(1).unwrap().data.len(), mm.data.len());
}

#[test]
fn annotations_are_refused_where_the_meta_disagrees() {
    use gasflow_datasets::graspnet::{FrameMeta, read_meta, write_meta};
    let (_dir, scene) = tiny_scene();
    let path = scene.meta_path(0);
    let meta = read_meta(&path).unwrap();
    let annotations = scene.read_annotations(0).unwrap();
    assert_eq!(annotations.len(), meta.cls_indexes.len());

    // One object moved by 1 cm in the .mat.
    let mut poses = meta.poses.clone();
    poses[0][3] += 0.01;
    write_meta(
        &path,
        &FrameMeta {
            poses,
            ..meta.clone()
        },
    )
    .unwrap();
    let e = scene.read_annotations(0).unwrap_err().to_string();
    assert!(
        e.contains("0000.mat") && e.contains("10.0 mm") && e.contains("0000.xml"),
        "{e}"
    );
    // Another object's id.
    let mut cls_indexes = meta.cls_indexes.clone();
    cls_indexes[0] += 50;
    write_meta(
        &path,
        &FrameMeta {
            cls_indexes,
            ..meta.clone()
        },
    )
    .unwrap();
    let e = scene.read_annotations(0).unwrap_err().to_string();
    assert!(e.contains("lists objects") && e.contains("0000.xml"), "{e}");
    // The frame's grasps are refused too; the other frames still read.
    let e = scene
        .for_each_grasp(0, 1.0, |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("0000.mat"), "{e}");
    assert!(scene.read_annotations(1).is_ok());
}
