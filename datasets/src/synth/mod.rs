//! The synthetic GraspNet-format scene generator: procedural part-labelled models, clutter
//! on a table, a camera trajectory, ray-cast images, grasp and collision labels. It writes
//! the layout of `REFERENCE.md` §2 and nothing the reader would refuse, plus two side files
//! that do not disturb it: `models/NNN/parts.json` (part label per triangle) and
//! `scenes/scene_XXXX/<camera>/gasflow_parts/NNNN.png` (part index + 1 per pixel).

pub mod grasps;
pub mod label_cache;
pub mod objects;
pub mod render;

use std::path::{Path, PathBuf};

use parry3d::math::{Mat3, Pose, Rot3, Vec3};
use parry3d::query::intersection_test;
use parry3d::shape::ConvexPolyhedron;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::graspnet::annotation::{ObjectAnnotation, matrix_to_quat, write_annotations};
use crate::graspnet::grasp_label::{GraspLabels, write_collision_labels, write_grasp_labels};
use crate::graspnet::npy::write_f64_array;
use crate::graspnet::scene::{FrameMeta, LabelImage, read_label_png, write_meta};
use crate::graspnet::{GraspNetRoot, Mesh, read_ply, write_ply};
use crate::{DatasetError, Progress};
use grasps::{LabelConfig, label_model, sample_surface, scene_collision};
use label_cache::LabelCache;
use objects::{ObjectKind, PartMesh, PartsFile, build_object};
use render::{Appearance, Material, RenderScene, SceneLook, Sensor, Texture, View, render};

/// The Kinect intrinsics of GraspNet-1Billion at 1280x720 (fx, fy, cx, cy).
pub const KINECT_K: [f64; 4] = [631.55, 631.21, 638.43, 366.50];

/// Generator settings. Defaults give GraspNet's shape (1280x720, 256 frames a scene).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SynthConfig {
    pub scenes: u32,
    /// Number of the first scene written (`scene_XXXX`).
    pub first_scene: u32,
    pub width: u32,
    pub height: u32,
    /// Frames per scene (GraspNet: 256): the camera trajectory has this many poses.
    pub frames: u32,
    /// Render only frames 0, N, 2N, ... of the trajectory (GAS uses 0, 20, ..., 240 of 256:
    /// `render_every: 20` renders exactly those, with their GraspNet numbers).
    pub render_every: u32,
    /// Models in the pool (`models/000` ...), cycling through `kinds`.
    pub models: u32,
    pub kinds: Vec<ObjectKind>,
    /// Objects per scene, inclusive range.
    pub objects_min: u32,
    pub objects_max: u32,
    pub seed: u64,
    /// Camera distance from the table centre, metres (range).
    pub camera_distance: (f32, f32),
    /// Camera elevation over the table along the trajectory, degrees (start, end).
    pub camera_elevation: (f32, f32),
    pub depth_noise_mm: f32,
    pub missing_fraction: f32,
    /// Write grasp and collision labels (the custom test set does not need them).
    pub grasp_labels: bool,
    pub labels: LabelConfig,
    /// Light: ambient range; diffuse is 1 - ambient, scaled by a random strength.
    pub ambient: (f32, f32),
    /// Tables: grey level range of their base colour.
    pub table_brightness: (f32, f32),
    /// Where labelled models are kept across roots and runs (not a setting of the data: the
    /// labels are the same with or without it).
    #[serde(skip)]
    pub label_cache: Option<label_cache::LabelCache>,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            scenes: 1,
            first_scene: 0,
            width: 1280,
            height: 720,
            frames: 256,
            render_every: 1,
            models: 33,
            kinds: ObjectKind::ALL.to_vec(),
            objects_min: 5,
            objects_max: 9,
            seed: 0,
            camera_distance: (0.55, 0.75),
            camera_elevation: (40.0, 80.0),
            depth_noise_mm: 2.0,
            missing_fraction: 0.01,
            grasp_labels: true,
            labels: LabelConfig::default(),
            ambient: (0.25, 0.45),
            table_brightness: (0.35, 0.75),
            label_cache: None,
        }
    }
}

impl SynthConfig {
    /// The frames rendered of each scene's trajectory: 0, `render_every`, ... below `frames`.
    pub fn rendered_frames(&self) -> Vec<u32> {
        (0..self.frames)
            .step_by(self.render_every.max(1) as usize)
            .collect()
    }

    /// The intrinsics at this size: GraspNet's Kinect K scaled with the image (row-major 3x3).
    pub fn intrinsics(&self) -> [f64; 9] {
        let sx = self.width as f64 / 1280.0;
        let sy = self.height as f64 / 720.0;
        [
            KINECT_K[0] * sx,
            0.0,
            KINECT_K[2] * sx,
            0.0,
            KINECT_K[1] * sy,
            KINECT_K[3] * sy,
            0.0,
            0.0,
            1.0,
        ]
    }
}

/// Camera folder written (GraspNet also has `realsense`; GAS uses the Kinect only).
pub const CAMERA: &str = "kinect";
/// Side folder of per-frame part labels.
pub const PARTS_DIR: &str = "gasflow_parts";

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut x =
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^ (x >> 29)
}

/// Writes `bytes` to `path` through a temporary name, so a crash never leaves half a file.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), DatasetError>,
) -> Result<(), DatasetError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // The process id keeps writers of the same file apart (parts of a job array share models).
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    write(&tmp)?;
    std::fs::rename(&tmp, path).map_err(|e| DatasetError::io(path, e))
}

/// Copies `src` to `dest` through a temporary name, so `dest` is whole or absent.
pub fn copy_atomic(src: &Path, dest: &Path) -> Result<(), DatasetError> {
    write_atomic(dest, |tmp| {
        std::fs::copy(src, tmp)
            .map(|_| ())
            .map_err(|e| DatasetError::io(src, e))
    })
}

fn mkdir(p: &Path) -> Result<(), DatasetError> {
    std::fs::create_dir_all(p).map_err(|e| DatasetError::io(p, e))
}

/// One model of the pool, with its part labels.
pub struct Model {
    pub id: u32,
    pub kind: ObjectKind,
    pub part_mesh: PartMesh,
}

/// Builds (deterministically) model `id` of the pool.
pub fn build_model(cfg: &SynthConfig, id: u32) -> Model {
    let kind = cfg.kinds[id as usize % cfg.kinds.len()];
    let mut rng = StdRng::seed_from_u64(mix(cfg.seed, 1, id as u64));
    Model {
        id,
        kind,
        part_mesh: build_object(kind, &mut rng),
    }
}

pub fn read_parts(path: &Path) -> Result<PartsFile, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    serde_json::from_str(&text)
        .map_err(|e| DatasetError::invalid(path, format!("not a parts file: {e}")))
}

/// Writes the model pool: mesh, parts file and grasp labels of each model. Finished models
/// (all files present) are kept, so an interrupted run resumes.
pub fn write_models(
    cfg: &SynthConfig,
    root: &GraspNetRoot,
    progress: &dyn Progress,
) -> Result<Vec<Model>, DatasetError> {
    mkdir(&root.root.join("grasp_label"))?;
    let mut out = Vec::new();
    for id in 0..cfg.models {
        let model = build_model(cfg, id);
        let dir = root.root.join("models").join(format!("{id:03}"));
        mkdir(&dir)?;
        let ply = dir.join("nontextured.ply");
        let parts = dir.join("parts.json");
        let label = root.grasp_label_path(id);
        if !ply.is_file() {
            write_atomic(&ply, |p| write_ply(p, &model.part_mesh.mesh))?;
        }
        if !parts.is_file() {
            let pf = PartsFile {
                kind: model.kind,
                parts: model.kind.parts().iter().map(|s| s.to_string()).collect(),
                grasp_part: model.kind.grasp_part(),
                triangle_parts: model.part_mesh.triangle_parts.clone(),
            };
            let text = serde_json::to_string(&pf).expect("serialisable");
            write_atomic(&parts, |p| {
                std::fs::write(p, &text).map_err(|e| DatasetError::io(p, e))
            })?;
        }
        if cfg.grasp_labels && !label.is_file() {
            let seed = mix(cfg.seed, 2, id as u64);
            let cached = cfg.label_cache.as_ref().map(|cache| {
                let key = LabelCache::key(&model.part_mesh.mesh, &cfg.labels, seed);
                (cache, key)
            });
            let hit = match &cached {
                Some((cache, key)) => cache.fetch(key, &label)?,
                None => false,
            };
            if hit {
                progress.note(&format!("model {id:03}: labels from the cache"));
            } else {
                let g = label_model(&model.part_mesh.mesh, &cfg.labels, seed);
                write_atomic(&label, |p| write_grasp_labels(p, &g.labels))?;
                if let Some((cache, key)) = &cached {
                    cache.store(key, &label)?;
                }
            }
        }
        progress.advance(1);
        out.push(model);
    }
    Ok(out)
}

/// An object placed in a scene.
#[derive(Clone, Debug)]
pub struct Placement {
    pub model: u32,
    /// Model to table frame.
    pub pose: Pose,
}

/// Random, non-penetrating clutter: yaw and position on the table, tested against the
/// already placed objects' convex hulls with parry3d. Objects that find no room are left out.
pub fn place_objects(models: &[&Model], rng: &mut impl Rng) -> Vec<Placement> {
    let hulls: Vec<Option<ConvexPolyhedron>> = models
        .iter()
        .map(|m| {
            ConvexPolyhedron::from_convex_hull(
                &m.part_mesh
                    .mesh
                    .vertices
                    .iter()
                    .map(|v| Vec3::from(*v))
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    let half = (0.1 + 0.022 * models.len() as f32).min(0.35);
    let mut placed: Vec<(usize, Pose)> = Vec::new();
    for (k, hull) in hulls.iter().enumerate() {
        let Some(hull) = hull else { continue };
        for _ in 0..300 {
            let yaw = rng.random_range(0.0..std::f32::consts::TAU);
            let pos = Vec3::new(
                rng.random_range(-half..half),
                rng.random_range(-half..half),
                0.0005,
            );
            let pose = Pose::from_parts(pos, Rot3::from_rotation_z(yaw));
            let clear = placed.iter().all(|(j, pj)| {
                let other = hulls[*j].as_ref().expect("placed hulls exist");
                !intersection_test(&pose, hull, pj, other)
                    .map(|r| r.intersecting)
                    .unwrap_or(true)
            });
            if clear {
                placed.push((k, pose));
                break;
            }
        }
    }
    placed
        .into_iter()
        .map(|(k, pose)| Placement {
            model: models[k].id,
            pose,
        })
        .collect()
}

/// The camera trajectory: frame i looks at the table centre from azimuth and elevation that
/// sweep along the sequence, at a per-scene distance. Poses are camera to table (OpenCV axes).
pub fn camera_trajectory(cfg: &SynthConfig, rng: &mut impl Rng) -> Vec<Pose> {
    let dist = rng.random_range(cfg.camera_distance.0..=cfg.camera_distance.1);
    let az0 = rng.random_range(0.0..std::f32::consts::TAU);
    let target = Vec3::new(
        rng.random_range(-0.03..0.03),
        rng.random_range(-0.03..0.03),
        0.0,
    );
    let n = cfg.frames.max(1);
    (0..n)
        .map(|i| {
            let t = if n > 1 {
                i as f32 / (n - 1) as f32
            } else {
                0.0
            };
            let el = (cfg.camera_elevation.0
                + (cfg.camera_elevation.1 - cfg.camera_elevation.0) * t)
                .to_radians();
            let az = az0 + 1.5 * std::f32::consts::PI * t;
            let pos = target + Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * dist;
            let z = (target - pos).normalize();
            let x = z.cross(Vec3::Z).normalize();
            let y = z.cross(x);
            Pose::from_parts(pos, Rot3::from_mat3(&Mat3::from_cols(x, y, z)))
        })
        .collect()
}

pub fn pose_to_rows(p: &Pose) -> [f64; 16] {
    let m = p.to_mat4().to_cols_array_2d();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[c][r] as f64;
        }
    }
    out
}

fn random_colour(rng: &mut impl Rng) -> [f32; 3] {
    let h = rng.random_range(0.0..6.0f32);
    let s = rng.random_range(0.4..0.9f32);
    let v = rng.random_range(0.25..0.9f32);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

/// What a generated scene holds (for tests and the custom set).
pub struct SceneSummary {
    pub scene: u32,
    pub placements: Vec<Placement>,
    pub camera_poses: Vec<Pose>,
    /// Wall time of the scene's collision labels and of its frames, seconds.
    pub collision_seconds: f64,
    pub render_seconds: f64,
    /// Frames rendered by this run (an interrupted run's finished frames are kept, not redone).
    pub frames_rendered: u64,
}

/// Generates one scene: layout, collision labels, and every frame.
pub fn write_scene(
    cfg: &SynthConfig,
    root: &GraspNetRoot,
    models: &[Model],
    scene: u32,
    progress: &dyn Progress,
) -> Result<SceneSummary, DatasetError> {
    let mut rng = StdRng::seed_from_u64(mix(cfg.seed, 3, scene as u64));
    let chosen = choose_models(cfg, models, &mut rng);
    let placements = place_objects(&chosen, &mut rng);
    let poses = camera_trajectory(cfg, &mut rng);
    let cam_dir = write_scene_layout(cfg, root, scene, &placements, &poses)?;

    let t_collision = std::time::Instant::now();
    if cfg.grasp_labels {
        write_scene_collisions(cfg, root, models, scene, &placements)?;
    }
    let collision_seconds = t_collision.elapsed().as_secs_f64();

    let t_render = std::time::Instant::now();
    let frames = SceneFrames {
        cfg,
        scene,
        cam_dir,
        render_scene: scene_to_render(cfg, models, scene, &placements),
        placements: &placements,
        k: cfg.intrinsics(),
        cls_indexes: placements.iter().map(|p| p.model + 1).collect(),
    };
    let frames_rendered = frames.write_all(&poses, progress)?;
    Ok(SceneSummary {
        scene,
        placements,
        camera_poses: poses,
        collision_seconds,
        render_seconds: t_render.elapsed().as_secs_f64(),
        frames_rendered,
    })
}

/// Draws a scene's models from the pool: how many (in the configured range, at most the
/// pool), then which (a partial shuffle of the pool).
fn choose_models<'a>(cfg: &SynthConfig, models: &'a [Model], rng: &mut impl Rng) -> Vec<&'a Model> {
    let count = rng
        .random_range(cfg.objects_min..=cfg.objects_max.max(cfg.objects_min))
        .min(models.len() as u32) as usize;
    let mut ids: Vec<usize> = (0..models.len()).collect();
    for i in 0..count {
        let j = rng.random_range(i..ids.len());
        ids.swap(i, j);
    }
    ids[..count].iter().map(|&i| &models[i]).collect()
}

/// Writes what all frames of a scene share: its folders, `object_id_list.txt`, the
/// intrinsics, and the camera poses (relative to the first camera, and the first camera in
/// the table frame). Returns the camera folder.
fn write_scene_layout(
    cfg: &SynthConfig,
    root: &GraspNetRoot,
    scene: u32,
    placements: &[Placement],
    poses: &[Pose],
) -> Result<PathBuf, DatasetError> {
    let scene_dir = root.scene_dir(scene);
    let cam_dir = scene_dir.join(CAMERA);
    for sub in ["rgb", "depth", "label", "meta", "annotations", PARTS_DIR] {
        mkdir(&cam_dir.join(sub))?;
    }
    let ids_text: String = placements
        .iter()
        .map(|p| format!("{}\n", p.model))
        .collect();
    let ids_path = scene_dir.join("object_id_list.txt");
    std::fs::write(&ids_path, ids_text).map_err(|e| DatasetError::io(&ids_path, e))?;
    write_f64_array(&cam_dir.join("camK.npy"), &[3, 3], &cfg.intrinsics())?;
    let cam0 = poses[0];
    let rel: Vec<f64> = poses
        .iter()
        .flat_map(|p| pose_to_rows(&(cam0.inverse() * *p)))
        .collect();
    write_f64_array(
        &cam_dir.join("camera_poses.npy"),
        &[poses.len() as u64, 4, 4],
        &rel,
    )?;
    write_f64_array(
        &cam_dir.join("cam0_wrt_table.npy"),
        &[4, 4],
        &pose_to_rows(&cam0),
    )?;
    Ok(cam_dir)
}

/// Writes the scene's collision labels (unless an earlier run did): each object's labelled
/// grasps against the table, the other objects and itself.
fn write_scene_collisions(
    cfg: &SynthConfig,
    root: &GraspNetRoot,
    models: &[Model],
    scene: u32,
    placements: &[Placement],
) -> Result<(), DatasetError> {
    let coll_path = root.collision_label_path(scene);
    if coll_path.is_file() {
        return Ok(());
    }
    mkdir(coll_path.parent().expect("has a parent"))?;
    let world_samples = placed_surface_samples(cfg, models, scene, placements);
    let mut flags = Vec::new();
    for (i, pl) in placements.iter().enumerate() {
        let labels = read_generated_labels(root, pl.model)?;
        let others: Vec<Vec3> = world_samples
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .flat_map(|(_, s)| s.iter().copied())
            .collect();
        flags.push(scene_collision(
            &labels,
            &pl.pose,
            &others,
            &cfg.labels.gripper,
        ));
    }
    write_atomic(&coll_path, |p| write_collision_labels(p, &flags))
}

/// Surface samples of every placed object, in the table frame: the obstacles of the
/// collision labels.
fn placed_surface_samples(
    cfg: &SynthConfig,
    models: &[Model],
    scene: u32,
    placements: &[Placement],
) -> Vec<Vec<Vec3>> {
    let mut samples_rng = StdRng::seed_from_u64(mix(cfg.seed, 4, scene as u64));
    placements
        .iter()
        .map(|pl| {
            let m = model_by_id(models, pl.model);
            sample_surface(
                &m.part_mesh.mesh,
                cfg.labels.collision_samples,
                &mut samples_rng,
            )
            .iter()
            .map(|s| pl.pose * s.p)
            .collect()
        })
        .collect()
}

/// The placed models with the scene's look and their appearances, all drawn from the scene's
/// look stream: first the table and light, then each object in placement order.
fn scene_to_render(
    cfg: &SynthConfig,
    models: &[Model],
    scene: u32,
    placements: &[Placement],
) -> RenderScene {
    let mut look_rng = StdRng::seed_from_u64(mix(cfg.seed, 5, scene as u64));
    let look = random_look(cfg, &mut look_rng);
    let objects: Vec<(u32, Pose, Appearance)> = placements
        .iter()
        .map(|pl| {
            let kind = model_by_id(models, pl.model).kind;
            (pl.model, pl.pose, random_appearance(kind, &mut look_rng))
        })
        .collect();
    let model_refs: Vec<(&Mesh, &[u8])> = placements
        .iter()
        .map(|pl| {
            let m = model_by_id(models, pl.model);
            (&m.part_mesh.mesh, &m.part_mesh.triangle_parts[..])
        })
        .collect();
    RenderScene::new(&model_refs, objects, look)
}

/// A table (a grey level with a tint, any texture), a floor and a background, and a light
/// from above with a colour temperature.
fn random_look(cfg: &SynthConfig, rng: &mut impl Rng) -> SceneLook {
    let g = rng.random_range(cfg.table_brightness.0..=cfg.table_brightness.1);
    let tint = random_colour(rng);
    let ambient = rng.random_range(cfg.ambient.0..=cfg.ambient.1);
    let light_el = rng.random_range(0.9f32..1.45);
    let light_az = rng.random_range(0.0..std::f32::consts::TAU);
    let table = random_material([0, 1, 2].map(|c| g * 0.8 + 0.2 * tint[c]), rng);
    let floor_grey = rng.random_range(0.05..0.5f32);
    let floor_tint = random_colour(rng);
    let floor = random_material(
        [0, 1, 2].map(|c| floor_grey * 0.7 + 0.3 * floor_tint[c] * floor_grey),
        rng,
    );
    let background = [rng.random_range(0.01..0.3f32); 3];
    let warm = rng.random_range(-1.0..1.0f32) * 0.12;
    SceneLook {
        table,
        floor,
        background,
        light_dir: Vec3::new(
            light_el.cos() * light_az.cos(),
            light_el.cos() * light_az.sin(),
            light_el.sin(),
        ),
        light_colour: [1.0 + warm, 1.0, 1.0 - warm],
        ambient,
        diffuse: (1.0 - ambient) * rng.random_range(0.8..1.0),
        vignetting: rng.random_range(0.0..0.35),
    }
}

/// A material of `colour` with a random texture and highlight.
fn random_material(colour: [f32; 3], rng: &mut impl Rng) -> Material {
    Material {
        colour,
        texture: random_texture(rng),
        specular: rng.random_range(0.0..0.35),
        shininess: rng.random_range(8.0..80.0),
    }
}

/// Plain 40 % of the time, else stripes (any direction), value noise, checks or grain.
fn random_texture(rng: &mut impl Rng) -> Texture {
    match rng.random_range(0..10u32) {
        0..=3 => Texture::Plain,
        4 | 5 => {
            let axis = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize_or(Vec3::X);
            Texture::Stripes {
                axis,
                period: rng.random_range(0.005..0.04),
                contrast: rng.random_range(0.15..0.5),
            }
        }
        6 | 7 => Texture::Noise {
            scale: rng.random_range(0.003..0.03),
            contrast: rng.random_range(0.2..0.6),
        },
        8 => Texture::Checker {
            period: rng.random_range(0.005..0.03),
            contrast: rng.random_range(0.15..0.4),
        },
        _ => Texture::Grain {
            contrast: rng.random_range(0.05..0.2),
        },
    }
}

/// The materials of an object's parts, so that no part can be told by its colour alone:
/// a third of the objects are one material throughout (as a mug is, handle and all), a fifth
/// are shades of one colour with one texture, the rest a material per part.
fn random_appearance(kind: ObjectKind, rng: &mut impl Rng) -> Appearance {
    let parts = kind.parts().len();
    let scheme = rng.random_range(0.0..1.0f32);
    let part_materials = if scheme < 0.35 {
        vec![random_material(random_colour(rng), rng); parts]
    } else if scheme < 0.55 {
        let base = random_material(random_colour(rng), rng);
        (0..parts)
            .map(|_| {
                let shade = rng.random_range(0.45..1.3f32);
                Material {
                    colour: base.colour.map(|c| (c * shade).min(1.0)),
                    ..base
                }
            })
            .collect()
    } else {
        (0..parts)
            .map(|_| random_material(random_colour(rng), rng))
            .collect()
    };
    Appearance { part_materials }
}

/// What the frames of a scene share.
struct SceneFrames<'a> {
    cfg: &'a SynthConfig,
    scene: u32,
    /// `scenes/scene_XXXX/<camera>`.
    cam_dir: PathBuf,
    render_scene: RenderScene,
    placements: &'a [Placement],
    /// Row-major 3x3 intrinsics, pixels.
    k: [f64; 9],
    /// Per placed object, its id + 1.
    cls_indexes: Vec<u32>,
}

impl SceneFrames<'_> {
    /// Writes the frames of `render_every` along the camera poses, in parallel, and returns how many it rendered:
    /// a frame whose rgb image exists was written by an earlier run (rgb is written last).
    fn write_all(&self, poses: &[Pose], progress: &dyn Progress) -> Result<u64, DatasetError> {
        let skipped = std::sync::atomic::AtomicU64::new(0);
        let frames = self.cfg.rendered_frames();
        frames
            .par_iter()
            .map(|&i| i as usize)
            .try_for_each(|i| -> Result<(), DatasetError> {
                let rgb_path = self.frame_path("rgb", i as u32, "png");
                if rgb_path.is_file() {
                    skipped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                } else {
                    self.write_frame(i, &poses[i], &rgb_path)?;
                }
                progress.advance(1);
                Ok(())
            })?;
        Ok(frames.len() as u64 - skipped.into_inner())
    }

    /// `<camera>/<folder>/NNNN.<extension>`.
    fn frame_path(&self, folder: &str, frame: u32, extension: &str) -> PathBuf {
        self.cam_dir
            .join(folder)
            .join(format!("{frame:04}.{extension}"))
    }

    /// Renders frame `i` from camera pose `pose` and writes its images, meta and annotations;
    /// rgb last, at `rgb_path`.
    fn write_frame(&self, i: usize, pose: &Pose, rgb_path: &Path) -> Result<(), DatasetError> {
        let frame = i as u32;
        let f = self.render_frame(i, pose);
        let (obj_poses, anns) = object_annotations(self.placements, pose);
        let (w, h) = (self.cfg.width, self.cfg.height);
        let d = self.frame_path("depth", frame, "png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, f.depth_mm)
            .expect("size")
            .save(&d)
            .map_err(|e| png_error(&d, e))?;
        save_gray_png(&self.frame_path("label", frame, "png"), w, h, f.label)?;
        save_gray_png(&parts_path(&self.cam_dir, frame), w, h, f.parts)?;
        write_meta(
            &self.frame_path("meta", frame, "mat"),
            &FrameMeta {
                poses: obj_poses,
                cls_indexes: self.cls_indexes.clone(),
                intrinsic_matrix: self.k,
                factor_depth: 1000.0,
            },
        )?;
        write_annotations(&self.frame_path("annotations", frame, "xml"), &anns)?;
        write_atomic(rgb_path, |p| {
            image::RgbImage::from_raw(w, h, f.rgb)
                .expect("size")
                .save_with_format(p, image::ImageFormat::Png)
                .map_err(|e| png_error(p, e))
        })
    }

    /// Ray-casts frame `i`, with its own exposure and sensor noise.
    fn render_frame(&self, i: usize, pose: &Pose) -> render::Frame {
        let cfg = self.cfg;
        let k = self.k;
        let view = View {
            width: cfg.width,
            height: cfg.height,
            k: [k[0] as f32, k[4] as f32, k[2] as f32, k[5] as f32],
            pose: *pose,
        };
        let frame_key = (self.scene as u64) << 16 | i as u64;
        let mut frng = StdRng::seed_from_u64(mix(cfg.seed, 6, frame_key));
        let sensor = Sensor {
            depth_noise_mm: cfg.depth_noise_mm,
            missing_fraction: cfg.missing_fraction,
            grazing_cos: 0.08,
            exposure: frng.random_range(0.9..1.1),
            rgb_noise: frng.random_range(1.0..5.0),
        };
        render(
            &self.render_scene,
            &view,
            &sensor,
            mix(cfg.seed, 7, frame_key),
        )
    }
}

/// Every placed object's pose in the camera at `cam_pose`: as 4x4 row-major matrices (for
/// the meta file) and as position and quaternion (for the annotations file).
fn object_annotations(
    placements: &[Placement],
    cam_pose: &Pose,
) -> (Vec<[f64; 16]>, Vec<ObjectAnnotation>) {
    let cam_inv = cam_pose.inverse();
    let obj_poses: Vec<[f64; 16]> = placements
        .iter()
        .map(|pl| pose_to_rows(&(cam_inv * pl.pose)))
        .collect();
    let anns = placements
        .iter()
        .zip(&obj_poses)
        .map(|(pl, m)| ObjectAnnotation {
            obj_id: pl.model,
            position: [m[3], m[7], m[11]],
            orientation: matrix_to_quat(&[m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]]),
        })
        .collect();
    (obj_poses, anns)
}

fn png_error(path: &Path, e: image::ImageError) -> DatasetError {
    DatasetError::invalid(path, format!("cannot write PNG: {e}"))
}

/// Saves a `width` x `height` 8-bit grey image, row-major.
fn save_gray_png(
    path: &Path,
    width: u32,
    height: u32,
    pixels: Vec<u8>,
) -> Result<(), DatasetError> {
    image::GrayImage::from_raw(width, height, pixels)
        .expect("size")
        .save(path)
        .map_err(|e| png_error(path, e))
}

/// Reads a generated model's labels back in full (generated models have few points).
pub fn read_generated_labels(root: &GraspNetRoot, model: u32) -> Result<GraspLabels, DatasetError> {
    let path = root.grasp_label_path(model);
    let mut labels = GraspLabels::default();
    crate::graspnet::grasp_label::for_each_label_point(&path, None, |pl| {
        labels.points.push(pl.point);
        labels.offsets.extend_from_slice(pl.offsets);
        labels.scores.extend_from_slice(pl.scores);
        match pl.collision {
            Some(c) => labels.collision.extend_from_slice(c),
            None => labels
                .collision
                .extend(std::iter::repeat_n(false, pl.scores.len())),
        }
        Ok(())
    })?;
    Ok(labels)
}

fn model_by_id(models: &[Model], id: u32) -> &Model {
    models
        .iter()
        .find(|m| m.id == id)
        .expect("placements refer to given models")
}

/// Loads the model pool of a generated dataset (meshes and part labels).
pub fn read_models(root: &GraspNetRoot) -> Result<Vec<Model>, DatasetError> {
    let dir = root.root.join("models");
    let mut ids: Vec<u32> = std::fs::read_dir(&dir)
        .map_err(|e| DatasetError::io(&dir, e))?
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
        .collect();
    ids.sort_unstable();
    ids.into_iter()
        .map(|id| {
            let mesh = read_ply(&root.model_path(id))?;
            let ppath = dir.join(format!("{id:03}")).join("parts.json");
            let parts = read_parts(&ppath)?;
            if parts.triangle_parts.len() != mesh.triangles.len() {
                return Err(DatasetError::invalid(
                    &ppath,
                    format!(
                        "{} part labels for {} triangles",
                        parts.triangle_parts.len(),
                        mesh.triangles.len()
                    ),
                ));
            }
            Ok(Model {
                id,
                kind: parts.kind,
                part_mesh: PartMesh {
                    mesh,
                    triangle_parts: parts.triangle_parts,
                },
            })
        })
        .collect()
}

/// The settings file of a generated root: a re-run (resume, more scenes) must use the same
/// settings, or finished files of other settings would be mixed in.
pub const SETTINGS_FILE: &str = "gasflow_synth.json";

/// Records `cfg` in `out/gasflow_synth.json`, or checks that it matches the recorded one
/// (the scene range may differ).
pub fn check_settings(out: &Path, cfg: &SynthConfig) -> Result<(), DatasetError> {
    let path = out.join(SETTINGS_FILE);
    let strip = |v: &mut serde_json::Value| {
        if let Some(m) = v.as_object_mut() {
            m.remove("scenes");
            m.remove("first_scene");
        }
    };
    let mut want = serde_json::to_value(cfg).expect("serialisable");
    strip(&mut want);
    if path.is_file() {
        let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
        let mut have: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| DatasetError::invalid(&path, format!("not a settings file: {e}")))?;
        // A setting added since the root was made reads as its default.
        let defaults = serde_json::to_value(SynthConfig::default()).expect("serialisable");
        if let (Some(h), Some(d)) = (have.as_object_mut(), defaults.as_object()) {
            for (k, v) in d {
                h.entry(k.clone()).or_insert_with(|| v.clone());
            }
        }
        strip(&mut have);
        if have != want {
            let differs: Vec<String> = want
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(k, v)| have.get(k.as_str()) != Some(v))
                .map(|(k, _)| k.clone())
                .collect();
            return Err(DatasetError::invalid(
                &path,
                format!(
                    "this root was generated with other settings (differing: {}); use another --out",
                    differs.join(", ")
                ),
            ));
        }
        return Ok(());
    }
    let text = serde_json::to_string_pretty(&want).expect("serialisable");
    write_atomic(&path, |p| {
        std::fs::write(p, &text).map_err(|e| DatasetError::io(p, e))
    })
}

/// What [`generate`] made, with timings.
pub struct Generated {
    pub scenes: Vec<SceneSummary>,
    /// Wall time of the model pool (meshes and grasp labels), seconds.
    pub model_seconds: f64,
    /// Wall time of the scenes (collision labels and frames), seconds.
    pub scene_seconds: f64,
    pub frames: u64,
}

/// Generates a whole dataset under `out`: the model pool, then every scene.
pub fn generate(
    cfg: &SynthConfig,
    out: &Path,
    progress: &dyn Progress,
) -> Result<Generated, DatasetError> {
    if cfg.kinds.is_empty() || cfg.models == 0 {
        return Err(DatasetError::invalid(
            out,
            "the generator needs at least one model kind and one model",
        ));
    }
    if cfg.models > 255 {
        return Err(DatasetError::invalid(
            out,
            format!(
                "{} models: label images hold object id + 1 in 8 bits, so at most 255",
                cfg.models
            ),
        ));
    }
    if cfg.width == 0 || cfg.height == 0 || cfg.frames == 0 || cfg.render_every == 0 {
        return Err(DatasetError::invalid(
            out,
            "image size, frame count and render-every must be positive",
        ));
    }
    let root = GraspNetRoot::new(out);
    mkdir(out)?;
    check_settings(out, cfg)?;
    let t0 = std::time::Instant::now();
    progress.start("models", cfg.models as u64);
    let models = write_models(cfg, &root, progress)?;
    progress.finish();
    let model_seconds = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let frames = cfg.scenes as u64 * cfg.rendered_frames().len() as u64;
    progress.start("frames", frames);
    let mut out_scenes = Vec::new();
    for s in cfg.first_scene..cfg.first_scene + cfg.scenes {
        out_scenes.push(write_scene(cfg, &root, &models, s, progress)?);
    }
    progress.finish();
    Ok(Generated {
        scenes: out_scenes,
        model_seconds,
        scene_seconds: t1.elapsed().as_secs_f64(),
        frames,
    })
}

/// Where a scene's part-label image of `frame` lives.
pub fn parts_path(scene_camera_dir: &Path, frame: u32) -> PathBuf {
    scene_camera_dir
        .join(PARTS_DIR)
        .join(format!("{frame:04}.png"))
}

/// A generated frame's object labels (`label/`, object id + 1) and part labels
/// (`gasflow_parts/`, part index + 1), checked to be one size.
pub fn read_frame_labels(
    scene_camera_dir: &Path,
    frame: u32,
) -> Result<(LabelImage, LabelImage), DatasetError> {
    let label = read_label_png(
        &scene_camera_dir
            .join("label")
            .join(format!("{frame:04}.png")),
    )?;
    let parts = read_label_png(&parts_path(scene_camera_dir, frame))?;
    if parts.data.len() != label.data.len() {
        return Err(DatasetError::invalid(
            parts_path(scene_camera_dir, frame),
            "part label size differs from the label image",
        ));
    }
    Ok((label, parts))
}

/// 255 where a pixel shows part label `part` (part index + 1) of object `object`, else 0.
pub fn part_mask(label: &LabelImage, parts: &LabelImage, object: u32, part: u8) -> Vec<u8> {
    label
        .data
        .iter()
        .zip(&parts.data)
        .map(|(&l, &p)| {
            if l as u32 == object + 1 && p == part {
                255
            } else {
                0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d::query::{Ray, RayCast};

    /// Number of surface crossings along +z from `p`: odd means `p` is inside a closed mesh.
    fn crossings(mesh: &parry3d::shape::TriMesh, pose: &Pose, p: Vec3) -> usize {
        let mut origin = p;
        let mut n = 0;
        while let Some(t) = mesh.cast_ray(pose, &Ray::new(origin, Vec3::Z), 10.0, false) {
            n += 1;
            origin += Vec3::Z * (t + 1e-5);
            if n > 100 {
                break;
            }
        }
        n
    }

    #[test]
    fn clutter_never_interpenetrates() {
        let cfg = SynthConfig {
            kinds: vec![ObjectKind::BoxDistractor, ObjectKind::Ball, ObjectKind::Can],
            models: 9,
            ..SynthConfig::default()
        };
        let models: Vec<Model> = (0..cfg.models).map(|i| build_model(&cfg, i)).collect();
        let refs: Vec<&Model> = models.iter().collect();
        let mut rng = StdRng::seed_from_u64(3);
        let placed = place_objects(&refs, &mut rng);
        assert!(placed.len() >= 7, "{} of 9 placed", placed.len());
        let shapes: Vec<_> = placed
            .iter()
            .map(|p| grasps::trimesh(&models[p.model as usize].part_mesh.mesh))
            .collect();
        for (i, a) in placed.iter().enumerate() {
            let samples = sample_surface(&models[a.model as usize].part_mesh.mesh, 400, &mut rng);
            // The detector works: points just inside an object are inside its own mesh.
            let inside = samples
                .iter()
                .filter(|s| crossings(&shapes[i], &a.pose, a.pose * (s.p - s.n * 1e-4)) % 2 == 1)
                .count();
            assert!(inside >= 390, "{inside} of 400");
            for (j, b) in placed.iter().enumerate() {
                if i == j {
                    continue;
                }
                for s in &samples {
                    // Slightly inside object a, so touching surfaces do not count.
                    let q = a.pose * (s.p - s.n * 1e-4);
                    assert!(
                        crossings(&shapes[j], &b.pose, q) % 2 == 0,
                        "object {i} reaches into object {j}"
                    );
                }
            }
            // Everything rests on or above the table top.
            assert!(samples.iter().all(|s| (a.pose * s.p).z >= 0.0));
        }
    }
}
