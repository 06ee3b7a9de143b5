//! Ray-cast rendering of a generated scene with parry3d: depth (uint16 mm, sensor-like noise
//! and missing pixels), label (object id + 1), RGB and part labels (part index + 1).
//!
//! RGB: smooth shading (normals interpolated across edges under 40 degrees, creases kept),
//! hard shadows of a directional light, Lambert + Blinn-Phong per material, procedural
//! textures in the object's own frame (stripes, value noise, checks, grain), a tinted light,
//! vignetting, exposure and sensor noise. Depth uses only the geometry, so the look never
//! changes a depth image.

use std::collections::HashMap;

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

/// A procedural surface pattern, evaluated in the surface's own frame (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Texture {
    Plain,
    /// Bands across `axis` (unit), `period` metres apart, darkening by up to `contrast`.
    Stripes {
        axis: Vec3,
        period: f32,
        contrast: f32,
    },
    /// Two octaves of value noise with features of about `scale` metres.
    Noise {
        scale: f32,
        contrast: f32,
    },
    /// A 3-D checkerboard of `period`-metre cells.
    Checker {
        period: f32,
        contrast: f32,
    },
    /// Fine wavy grain along x, as of wood.
    Grain {
        contrast: f32,
    },
}

impl Texture {
    /// Brightness multiplier at `p`, in `1 - contrast ..= 1`.
    pub fn at(&self, p: Vec3) -> f32 {
        use std::f32::consts::TAU;
        match *self {
            Texture::Plain => 1.0,
            Texture::Stripes {
                axis,
                period,
                contrast,
            } => 1.0 - contrast * (0.5 + 0.5 * (p.dot(axis) * TAU / period).sin()),
            Texture::Noise { scale, contrast } => {
                let q = p / scale;
                let n = 0.65 * value_noise(q) + 0.35 * value_noise(q * 2.7 + Vec3::splat(17.0));
                1.0 - contrast * n
            }
            Texture::Checker { period, contrast } => {
                let c = (p / period).floor();
                let odd = (c.x as i64 + c.y as i64 + c.z as i64).rem_euclid(2) == 1;
                if odd { 1.0 - contrast } else { 1.0 }
            }
            Texture::Grain { contrast } => {
                let s = (p.x * 90.0 + (p.y * 7.0).sin() * 2.0).sin();
                1.0 - contrast * (0.5 + 0.5 * s)
            }
        }
    }
}

/// Trilinear value noise in 0..1 on the integer lattice, smoothstep-interpolated.
fn value_noise(p: Vec3) -> f32 {
    let cell = p.floor();
    let f = p - cell;
    let w = f * f * (Vec3::splat(3.0) - 2.0 * f);
    let corner = |dx: i64, dy: i64, dz: i64| {
        let h = (cell.x as i64 + dx).wrapping_mul(0x9E37_79B9)
            ^ (cell.y as i64 + dy).wrapping_mul(0x85EB_CA6B)
            ^ (cell.z as i64 + dz).wrapping_mul(0xC2B2_AE35);
        let h = (h as u64 ^ (h as u64 >> 29)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        ((h >> 40) & 0xFFFF) as f32 / 65535.0
    };
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let x00 = lerp(corner(0, 0, 0), corner(1, 0, 0), w.x);
    let x10 = lerp(corner(0, 1, 0), corner(1, 1, 0), w.x);
    let x01 = lerp(corner(0, 0, 1), corner(1, 0, 1), w.x);
    let x11 = lerp(corner(0, 1, 1), corner(1, 1, 1), w.x);
    lerp(lerp(x00, x10, w.y), lerp(x01, x11, w.y), w.z)
}

/// What a surface is made of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Linear RGB in 0..1.
    pub colour: [f32; 3],
    pub texture: Texture,
    /// Strength and exponent of the Blinn-Phong highlight.
    pub specular: f32,
    pub shininess: f32,
}

/// How one object looks: a material per part (parts may share one).
#[derive(Clone, Debug)]
pub struct Appearance {
    pub part_materials: Vec<Material>,
}

/// The lighting and look of a scene.
#[derive(Clone, Debug)]
pub struct SceneLook {
    pub table: Material,
    pub floor: Material,
    /// Linear RGB where a ray hits nothing.
    pub background: [f32; 3],
    /// Direction towards the light, table frame (unit).
    pub light_dir: Vec3,
    /// Colour of the light (white balance), about 1 per channel.
    pub light_colour: [f32; 3],
    pub ambient: f32,
    pub diffuse: f32,
    /// Brightness lost at the image corners (0 = none).
    pub vignetting: f32,
}

/// Everything the renderer needs, in the table frame.
pub struct RenderScene {
    pub shape: TriMesh,
    /// Per triangle, the shading normal at each corner (table frame, unit).
    pub corner_normals: Vec<[Vec3; 3]>,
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
        let corner_normals = corner_normals(&verts, &tris);
        let shape = TriMesh::new(verts, tris).expect("scene mesh is valid");
        Self {
            shape,
            corner_normals,
            owners,
            parts,
            objects,
            look,
        }
    }
}

/// Shading normals: at each corner of a triangle, the area-weighted mean of the normals of the
/// triangles around that point (vertices welded by position) that lie within 40 degrees of
/// the triangle's own, so curved surfaces look smooth and creases stay sharp.
fn corner_normals(verts: &[Vec3], tris: &[[u32; 3]]) -> Vec<[Vec3; 3]> {
    let face: Vec<Vec3> = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| verts[i as usize]);
            (b - a).cross(c - a)
        })
        .collect();
    let key = |v: Vec3| (v * 1e5).round().to_array().map(|x| x as i64);
    let mut around: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for (f, t) in tris.iter().enumerate() {
        for &i in t {
            around
                .entry(key(verts[i as usize]))
                .or_default()
                .push(f as u32);
        }
    }
    let cos_limit = 40f32.to_radians().cos();
    tris.iter()
        .enumerate()
        .map(|(f, t)| {
            let own = face[f].normalize_or_zero();
            t.map(|i| {
                let sum: Vec3 = around[&key(verts[i as usize])]
                    .iter()
                    .map(|&g| face[g as usize])
                    .filter(|n| n.normalize_or_zero().dot(own) >= cos_limit)
                    .sum();
                let n = sum.normalize_or_zero();
                if n == Vec3::ZERO { own } else { n }
            })
        })
        .collect()
}

/// The shading normal of triangle `tri` at `p` (on it): its corner normals weighted by the
/// barycentric coordinates of `p`.
fn shading_normal(scene: &RenderScene, tri: usize, p: Vec3) -> Option<Vec3> {
    let t = scene.shape.indices().get(tri)?;
    let v = scene.shape.vertices();
    let [a, b, c] = t.map(|i| v[i as usize]);
    let (e0, e1, ep) = (b - a, c - a, p - a);
    let (d00, d01, d11) = (e0.dot(e0), e0.dot(e1), e1.dot(e1));
    let (d20, d21) = (ep.dot(e0), ep.dot(e1));
    let den = d00 * d11 - d01 * d01;
    if den.abs() < 1e-20 {
        return None;
    }
    let wb = (d11 * d20 - d01 * d21) / den;
    let wc = (d00 * d21 - d01 * d20) / den;
    let [na, nb, nc] = scene.corner_normals[tri];
    Some((na * (1.0 - wb - wc) + nb * wb + nc * wc).normalize_or_zero())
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
    let corner = (cx * cx + cy * cy).max(1.0);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let dc = Vec3::new((u as f32 - cx) / fx, (v as f32 - cy) / fy, 1.0);
            let dir = view.pose.rotation * dc;
            let ray = Ray::new(origin, dir);
            let noise_rgb = gauss(&mut rng) * sensor.rgb_noise;
            let (du, dv) = (u as f32 - cx, v as f32 - cy);
            let gain = sensor.exposure * (1.0 - look.vignetting * (du * du + dv * dv) / corner);
            let Some(hit) = scene
                .shape
                .cast_ray_and_get_normal(&Pose::IDENTITY, &ray, 6.0, false)
            else {
                for (c, b) in look.background.iter().enumerate() {
                    let s = srgb(b * gain) as f32 + noise_rgb;
                    f.rgb[i * 3 + c] = s.clamp(0.0, 255.0) as u8;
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
            let (material, local) = match owner {
                Owner::Object(k) => {
                    let (id, _, app) = &scene.objects[k as usize];
                    let part = scene.parts[tri];
                    f.label[i] = (*id + 1).min(255) as u8;
                    f.parts[i] = part + 1;
                    let m = &app.part_materials[part as usize % app.part_materials.len()];
                    (m, inv_poses[k as usize] * p)
                }
                Owner::Table => (&look.table, p),
                Owner::Floor => (&look.floor, p),
            };
            let pattern = material.texture.at(local);
            // The shading normal faces the camera as the geometric one does.
            let mut ns = shading_normal(scene, tri, p).unwrap_or(n);
            if ns.dot(n) < 0.0 {
                ns = -ns;
            }
            let towards = look.light_dir;
            let lit = n.dot(towards) > 0.0
                && !scene.shape.intersects_ray(
                    &Pose::IDENTITY,
                    &Ray::new(p + n * 1e-4, towards),
                    6.0,
                );
            let (lambert, spec) = if lit {
                let half = (towards - dn).normalize_or_zero();
                let highlight = ns.dot(half).max(0.0).powf(material.shininess);
                (ns.dot(towards).max(0.0), highlight * material.specular)
            } else {
                (0.0, 0.0)
            };
            for c in 0..3 {
                let light = look.light_colour[c];
                let diffuse =
                    material.colour[c] * pattern * (look.ambient + look.diffuse * lambert);
                let s = srgb((diffuse + spec) * light * gain) as f32 + noise_rgb;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn textures_stay_in_range() {
        let textures = [
            Texture::Plain,
            Texture::Stripes {
                axis: Vec3::X,
                period: 0.02,
                contrast: 0.4,
            },
            Texture::Noise {
                scale: 0.01,
                contrast: 0.5,
            },
            Texture::Checker {
                period: 0.01,
                contrast: 0.3,
            },
            Texture::Grain { contrast: 0.1 },
        ];
        for t in textures {
            let (mut lo, mut hi) = (f32::MAX, f32::MIN);
            for k in 0..2000 {
                let p = Vec3::new(
                    k as f32 * 0.0013,
                    (k % 37) as f32 * 0.0021,
                    -0.003 * k as f32,
                );
                let v = t.at(p);
                (lo, hi) = (lo.min(v), hi.max(v));
            }
            assert!(lo >= 0.0 && hi <= 1.0 + 1e-6, "{t:?}: {lo}..{hi}");
            if t != Texture::Plain {
                assert!(hi - lo > 0.05, "{t:?} varies: {lo}..{hi}");
            }
        }
    }

    #[test]
    fn smooth_normals_bend_across_a_shallow_edge_and_not_a_crease() {
        // Two triangles meeting at 20 degrees along the x axis, and a third at 90.
        let a = 20f32.to_radians();
        let verts = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, -a.cos(), a.sin()),
            Vec3::new(0.0, 0.0, -1.0),
        ];
        let tris = vec![[0, 1, 2], [0, 3, 1], [0, 4, 1]];
        let n = corner_normals(&verts, &tris);
        let flat0 = Vec3::Z;
        // Corner 0 of the first triangle averages with the second (20 degrees), not the third.
        let c = n[0][0];
        assert!(c.dot(flat0) < 0.999 && c.dot(flat0) > 0.97, "{c:?}");
        assert!(c.y > 0.0 && c.z > 0.0, "{c:?}");
        // Its far corner (vertex 2) touches only itself.
        assert!((n[0][2] - flat0).length() < 1e-6);
    }
}
