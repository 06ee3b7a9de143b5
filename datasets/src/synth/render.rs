//! Ray-cast rendering of a generated scene with parry3d: depth (uint16 mm, sensor-like noise
//! and missing pixels), label (object id + 1), RGB (Lambert + specular shading, per-object
//! colours and stripe textures, lighting variation) and part labels (part index + 1).

use parry3d::math::{Pose, Vec3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::graspnet::Mesh;

/// Owner of a triangle: an object index, the table or the floor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Owner {
    Object(u16),
    Table,
    Floor,
}

/// How one object looks.
#[derive(Clone, Debug)]
pub struct Appearance {
    /// Linear RGB in 0..1 per part.
    pub part_colours: Vec<[f32; 3]>,
    /// Stripe texture: period in metres along the model x axis (0 = plain) and contrast.
    pub stripe_period: f32,
    pub stripe_contrast: f32,
}

/// The lighting and look of a scene.
#[derive(Clone, Debug)]
pub struct SceneLook {
    pub table_colour: [f32; 3],
    pub floor_colour: [f32; 3],
    /// Direction towards the light, table frame (unit).
    pub light_dir: Vec3,
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
}

/// Everything the renderer needs, in the table frame.
pub struct RenderScene {
    pub shape: TriMesh,
    pub owners: Vec<Owner>,
    pub parts: Vec<u8>,
    /// Per object: GraspNet object id, model-to-table pose, appearance.
    pub objects: Vec<(u32, Pose, Appearance)>,
    pub look: SceneLook,
}

impl RenderScene {
    /// Merges the placed models, a 1 x 1 x 0.05 m table (top at z = 0) and a floor 0.7 m below.
    pub fn new(
        models: &[(&Mesh, &[u8])],
        objects: Vec<(u32, Pose, Appearance)>,
        look: SceneLook,
    ) -> Self {
        let mut verts: Vec<Vec3> = Vec::new();
        let mut tris: Vec<[u32; 3]> = Vec::new();
        let mut owners = Vec::new();
        let mut parts = Vec::new();
        for (k, ((mesh, tparts), (_, pose, _))) in models.iter().zip(&objects).enumerate() {
            let base = verts.len() as u32;
            verts.extend(mesh.vertices.iter().map(|v| *pose * Vec3::from(*v)));
            tris.extend(mesh.triangles.iter().map(|t| t.map(|i| i + base)));
            owners.extend(std::iter::repeat_n(
                Owner::Object(k as u16),
                mesh.triangles.len(),
            ));
            parts.extend_from_slice(tparts);
        }
        let mut quad_box = |lo: Vec3, hi: Vec3, owner: Owner| {
            let base = verts.len() as u32;
            for k in 0..8 {
                verts.push(Vec3::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                ));
            }
            for t in super::objects::BOX_TRIANGLES {
                tris.push([t[0] + base, t[1] + base, t[2] + base]);
                owners.push(owner);
                parts.push(0);
            }
        };
        quad_box(
            Vec3::new(-0.5, -0.5, -0.05),
            Vec3::new(0.5, 0.5, 0.0),
            Owner::Table,
        );
        quad_box(
            Vec3::new(-3.0, -3.0, -0.75),
            Vec3::new(3.0, 3.0, -0.7),
            Owner::Floor,
        );
        let shape = TriMesh::new(verts, tris).expect("scene mesh is valid");
        Self {
            shape,
            owners,
            parts,
            objects,
            look,
        }
    }
}

/// A pinhole camera: intrinsics and its pose in the table frame (camera to table;
/// OpenCV axes: x right, y down, z forward).
#[derive(Clone, Copy, Debug)]
pub struct View {
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy in pixels.
    pub k: [f32; 4],
    pub pose: Pose,
}

/// Sensor imperfections.
#[derive(Clone, Copy, Debug)]
pub struct Sensor {
    /// Depth noise standard deviation at 1 m, millimetres (it grows with depth squared).
    pub depth_noise_mm: f32,
    /// Fraction of pixels without a depth reading, at random.
    pub missing_fraction: f32,
    /// Pixels seen at grazing angles (|cos| below this) have no reading either.
    pub grazing_cos: f32,
    /// RGB noise standard deviation, 8-bit levels.
    pub rgb_noise: f32,
    /// Exposure multiplier of this frame.
    pub exposure: f32,
}

/// One rendered frame.
pub struct Frame {
    pub rgb: Vec<u8>,
    pub depth_mm: Vec<u16>,
    /// Object id + 1, 0 elsewhere.
    pub label: Vec<u8>,
    /// Part index + 1 on objects, 0 elsewhere.
    pub parts: Vec<u8>,
    /// Exact (noise-free) z depth in metres of each pixel's surface, 0 where nothing was hit.
    pub true_depth: Vec<f32>,
}

fn gauss(rng: &mut StdRng) -> f32 {
    // Box-Muller.
    let u1 = rng.random::<f32>().max(1e-7);
    let u2 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn srgb(x: f32) -> u8 {
    let x = x.clamp(0.0, 1.0);
    let s = if x <= 0.0031308 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// Renders one view. Pixel (u, v) is the ray through pixel coordinates (u, v), the
/// convention of GraspNet's back-projection x = (u - cx) z / fx.
pub fn render(scene: &RenderScene, view: &View, sensor: &Sensor, seed: u64) -> Frame {
    let (w, h) = (view.width as usize, view.height as usize);
    let mut rng = StdRng::seed_from_u64(seed);
    let mut f = Frame {
        rgb: vec![0; w * h * 3],
        depth_mm: vec![0; w * h],
        label: vec![0; w * h],
        parts: vec![0; w * h],
        true_depth: vec![0.0; w * h],
    };
    let [fx, fy, cx, cy] = view.k;
    let origin = view.pose.translation;
    let look = &scene.look;
    let inv_poses: Vec<Pose> = scene.objects.iter().map(|(_, p, _)| p.inverse()).collect();
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let dc = Vec3::new((u as f32 - cx) / fx, (v as f32 - cy) / fy, 1.0);
            let dir = view.pose.rotation * dc;
            let ray = Ray::new(origin, dir);
            let noise_rgb = gauss(&mut rng) * sensor.rgb_noise;
            let Some(hit) = scene
                .shape
                .cast_ray_and_get_normal(&Pose::IDENTITY, &ray, 6.0, false)
            else {
                for c in 0..3 {
                    f.rgb[i * 3 + c] = (20.0 + noise_rgb).clamp(0.0, 255.0) as u8;
                }
                continue;
            };
            let tri = hit.subshape as usize;
            let z = hit.time_of_impact; // dc.z = 1, so the ray parameter is the z depth
            let p = ray.point_at(z);
            let mut n = hit.normal.normalize_or_zero();
            let dn = dir.normalize();
            if n.dot(dn) > 0.0 {
                n = -n;
            }
            f.true_depth[i] = z;
            let owner = scene.owners.get(tri).copied().unwrap_or(Owner::Floor);
            let base = match owner {
                Owner::Object(k) => {
                    let (id, _, app) = &scene.objects[k as usize];
                    let part = scene.parts[tri];
                    f.label[i] = (*id + 1).min(255) as u8;
                    f.parts[i] = part + 1;
                    let mut c = app.part_colours[part as usize % app.part_colours.len()];
                    if app.stripe_period > 0.0 {
                        let local = inv_poses[k as usize] * p;
                        let s =
                            0.5 + 0.5 * (local.x * std::f32::consts::TAU / app.stripe_period).sin();
                        let m = 1.0 - app.stripe_contrast * s;
                        c = c.map(|x| x * m);
                    }
                    c
                }
                Owner::Table => {
                    let grain = 0.96 + 0.04 * (p.x * 90.0 + (p.y * 7.0).sin() * 2.0).sin();
                    look.table_colour.map(|x| x * grain)
                }
                Owner::Floor => look.floor_colour,
            };
            let lambert = n.dot(look.light_dir).max(0.0);
            let half = (look.light_dir - dn).normalize_or_zero();
            let spec = n.dot(half).max(0.0).powf(40.0) * look.specular;
            let shade = (look.ambient + look.diffuse * lambert) * sensor.exposure;
            for (c, b) in base.iter().enumerate() {
                let s = srgb(b * shade + spec) as f32 + noise_rgb;
                f.rgb[i * 3 + c] = s.clamp(0.0, 255.0) as u8;
            }
            let grazing = n.dot(-dn) < sensor.grazing_cos;
            let missing = rng.random::<f32>() < sensor.missing_fraction;
            if !grazing && !missing {
                let sigma = sensor.depth_noise_mm * z * z;
                let mm = z * 1000.0 + gauss(&mut rng) * sigma;
                f.depth_mm[i] = mm.round().clamp(0.0, 65535.0) as u16;
            }
        }
    }
    f
}
