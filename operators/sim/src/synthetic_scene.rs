//! Synthetic test scenes with ground truth: a table, a few part-labelled objects (boxes,
//! upright and lying cylinders, a mug with a handle), a camera looking down at an angle, and a
//! ray-cast depth image (millimetres, with noise) plus a label image.
//!
//! World frame: table top at z = 0, z up. The camera follows OpenCV (x right, y down, z
//! forward). Objects are returned with their poses in the camera frame, as the executor sees
//! them.

use crate::mesh::{
    MUG_HANDLE, MeshObject, box_mesh, cylinder_mesh, lying_cylinder_mesh, mug_mesh, table_mesh,
    yaw_pose,
};
use crate::trial::{SimError, SimScene, TargetPart};
use gasflow_hand::frame::{DepthImage, Intrinsics, Mask};
use gasflow_hand::grasp::{Pose4, to_matrix4};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How the synthetic scenes are made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneParams {
    /// Image size, pixels (640 x 360: the Kinect frame at half resolution).
    pub width: u32,
    pub height: u32,
    /// Objects per scene besides the table (3).
    pub objects: usize,
    /// Camera distance to the scene centre, metres (0.55..0.75).
    pub distance: [f32; 2],
    /// Camera elevation above the table plane, degrees (50..75).
    pub elevation_deg: [f32; 2],
    /// Depth noise standard deviation, millimetres (1.0).
    pub noise_mm: f32,
}

impl Default for SceneParams {
    fn default() -> Self {
        SceneParams {
            width: 640,
            height: 360,
            objects: 3,
            distance: [0.55, 0.75],
            elevation_deg: [50.0, 75.0],
            noise_mm: 1.0,
        }
    }
}

/// One rendered scene with its ground truth.
pub struct SyntheticScene {
    /// Index 0 is the table; poses are in the camera frame.
    pub objects: Vec<MeshObject>,
    /// What to grasp on each object (table excluded): (object, part).
    pub tasks: Vec<TargetPart>,
    pub intrinsics: Intrinsics,
    pub depth: DepthImage,
    /// Per pixel: 0 nothing, else `(object + 1) * 16 + part`.
    pub labels: Vec<u32>,
    /// The world (table) frame in the camera frame.
    pub camera_from_world: Pose4,
    /// The meshes ready for simulated grasping (camera frame).
    pub sim: SimScene,
}

impl SyntheticScene {
    /// The ground-truth mask of a task's target part.
    pub fn mask(&self, target: &TargetPart) -> Mask {
        let data = self
            .labels
            .iter()
            .map(|&l| {
                let hit = l != 0
                    && (l / 16 - 1) as usize == target.object
                    && target.part.is_none_or(|p| p == l % 16);
                if hit { 255 } else { 0 }
            })
            .collect();
        Mask {
            width: self.depth.width,
            height: self.depth.height,
            data,
        }
    }

    /// A human-readable name of a task.
    pub fn task_name(&self, target: &TargetPart) -> String {
        let name = &self.objects[target.object].name;
        match target.part {
            Some(MUG_HANDLE) if name.starts_with("mug") => format!("{name} handle"),
            Some(p) => format!("{name} part {p}"),
            None => name.clone(),
        }
    }
}

/// The camera frame (OpenCV: x right, y down, z forward) of a camera at `eye` looking at
/// `target` with world z up, as a pose in the world frame (`world_from_camera`).
pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Pose4 {
    let f = (target - eye).normalize();
    let mut x = f.cross(&Vector3::z());
    if x.norm() < 1e-6 {
        x = Vector3::x();
    }
    let x = x.normalize();
    let y = f.cross(&x);
    let r = Matrix3::from_columns(&[x, y, f]);
    gasflow_hand::grasp::pose_from(&r, &eye)
}

/// The inverse of a rigid pose.
pub fn invert(p: &Pose4) -> Pose4 {
    let m = to_matrix4(p);
    let inv = m.try_inverse().unwrap_or(nalgebra::Matrix4::identity());
    std::array::from_fn(|i| std::array::from_fn(|j| inv[(i, j)]))
}

/// `a * b`.
pub fn compose(a: &Pose4, b: &Pose4) -> Pose4 {
    let m = to_matrix4(a) * to_matrix4(b);
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

/// Generates scene `seed`: objects placed without overlap on the table, one camera, rendered.
pub fn generate_scene(seed: u64, params: &SceneParams) -> Result<SyntheticScene, SimError> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x5eed_5ce7e);
    let mut world: Vec<(MeshObject, f32, Option<u32>)> = Vec::new();
    let mut placed: Vec<([f32; 2], f32)> = Vec::new();
    let kinds = ["box", "cylinder", "lying cylinder", "mug"];
    // Each scene holds a mug and a random pick of the other kinds.
    let mut order: Vec<usize> = vec![3];
    while order.len() < params.objects {
        order.push(rng.random_range(0..3));
    }
    for (n, &kind) in order.iter().enumerate() {
        let yaw = rng.random_range(0.0..std::f32::consts::TAU);
        let (obj_radius, make): (f32, Box<dyn Fn(Pose4) -> MeshObject>) = match kind {
            0 => {
                let s: [f32; 3] = [
                    rng.random_range(0.03..0.06),
                    rng.random_range(0.03..0.09),
                    rng.random_range(0.04..0.10),
                ];
                let name = format!("box {n}");
                (
                    0.5 * (s[0] * s[0] + s[1] * s[1]).sqrt(),
                    Box::new(move |p| box_mesh(&name, s, p)),
                )
            }
            1 => {
                let (r, h) = (rng.random_range(0.018..0.03), rng.random_range(0.06..0.12));
                let name = format!("cylinder {n}");
                (r, Box::new(move |p| cylinder_mesh(&name, r, h, p)))
            }
            2 => {
                let (r, l) = (rng.random_range(0.015..0.028), rng.random_range(0.10..0.16));
                let name = format!("lying cylinder {n}");
                (
                    0.5 * l,
                    Box::new(move |p| lying_cylinder_mesh(&name, r, l, p)),
                )
            }
            _ => {
                let name = format!("mug {n}");
                (0.08, Box::new(move |p| mug_mesh(&name, 0.04, 0.095, p)))
            }
        };
        let _ = kinds[kind];
        // Rejection-sample a spot with room for the fingers between objects.
        let mut spot = None;
        for _ in 0..200 {
            let c = [rng.random_range(-0.16..0.16), rng.random_range(-0.16..0.16)];
            if placed.iter().all(|(q, r)| {
                ((c[0] - q[0]).powi(2) + (c[1] - q[1]).powi(2)).sqrt() > r + obj_radius + 0.05
            }) {
                spot = Some(c);
                break;
            }
        }
        let Some(c) = spot else { continue };
        placed.push((c, obj_radius));
        let part = if kind == 3 { Some(MUG_HANDLE) } else { None };
        world.push((make(yaw_pose(c[0], c[1], 0.0, yaw)), obj_radius, part));
    }

    let dist = rng.random_range(params.distance[0]..=params.distance[1]) as f64;
    let elev =
        (rng.random_range(params.elevation_deg[0]..=params.elevation_deg[1]) as f64).to_radians();
    let azim = rng.random_range(0.0..std::f64::consts::TAU);
    let centre = Vector3::new(0.0, 0.0, 0.03);
    let eye =
        centre + dist * Vector3::new(elev.cos() * azim.cos(), elev.cos() * azim.sin(), elev.sin());
    let world_from_camera = look_at(eye, centre);
    let camera_from_world = invert(&world_from_camera);

    let mut objects = vec![table_mesh(camera_from_world)];
    let mut tasks = Vec::new();
    for (mut o, _, part) in world {
        o.pose = compose(&camera_from_world, &o.pose);
        objects.push(o);
        tasks.push(TargetPart {
            object: objects.len() - 1,
            part,
        });
    }
    let sim = SimScene::new(&objects)?;
    let scale = params.width as f32 / 1280.0;
    let k = Intrinsics {
        fx: 631.5486 * scale,
        fy: 631.2075 * scale,
        cx: 0.5 * params.width as f32,
        cy: 0.5 * params.height as f32,
    };
    let (depth, labels) = render(&sim, &k, params.width, params.height, params.noise_mm, seed);
    Ok(SyntheticScene {
        objects,
        tasks,
        intrinsics: k,
        depth,
        labels,
        camera_from_world,
        sim,
    })
}

/// Ray-casts a depth image (millimetres, Gaussian noise of `noise_mm`) and a label image.
pub fn render(
    sim: &SimScene,
    k: &Intrinsics,
    width: u32,
    height: u32,
    noise_mm: f32,
    seed: u64,
) -> (DepthImage, Vec<u32>) {
    let rows: Vec<(Vec<u16>, Vec<u32>)> = (0..height)
        .into_par_iter()
        .map(|v| {
            let mut rng = rand::rngs::StdRng::seed_from_u64(
                seed.wrapping_mul(0x9e37_79b9).wrapping_add(v as u64),
            );
            let mut d = Vec::with_capacity(width as usize);
            let mut l = Vec::with_capacity(width as usize);
            for u in 0..width {
                let dir = k.back_project(u as f32, v as f32, 1.0);
                let n = (dir[0] * dir[0] + dir[1] * dir[1] + 1.0).sqrt();
                let dir = [dir[0] / n, dir[1] / n, 1.0 / n];
                match sim.cast_ray([0.0; 3], dir, 5.0) {
                    Some(h) => {
                        let z_mm = h.distance * dir[2] * 1000.0 + noise_mm * gaussian(&mut rng);
                        d.push(z_mm.round().clamp(0.0, 65535.0) as u16);
                        l.push((h.object as u32 + 1) * 16 + h.part.min(15));
                    }
                    None => {
                        d.push(0);
                        l.push(0);
                    }
                }
            }
            (d, l)
        })
        .collect();
    let mut data = Vec::with_capacity((width * height) as usize);
    let mut labels = Vec::with_capacity((width * height) as usize);
    for (d, l) in rows {
        data.extend(d);
        labels.extend(l);
    }
    (
        DepthImage {
            width,
            height,
            data,
        },
        labels,
    )
}

/// A standard normal sample (Box-Muller).
fn gaussian(rng: &mut impl Rng) -> f32 {
    let u1: f32 = rng.random_range(1e-7..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}
