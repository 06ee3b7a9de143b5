//! Grasp labels for generated models over GraspNet's grid (300 views x 12 angles x 4
//! depths), each scored with the two-contact friction test (Nguyen), and the gripper-box
//! collision model of graspnetAPI (`REFERENCE.md` §2, §4).
//!
//! A grid cell at surface point p, approach ax (= -view), closing axis ay and depth d closes
//! the jaws along the line through c = p + d ax: a ray from each side (from c +- L ay towards
//! c) finds the two contacts. Width = their distance + 1 cm clearance. With inward normals n_i
//! and the line between the contacts, the grasp holds at friction mu when both angles are
//! <= atan(mu); the label is the smallest mu of the ladder that holds, -1 when none does, the
//! approach does not enter the surface, a side misses, or the width exceeds the gripper.

use parry3d::math::{Pose, Vec3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::graspnet::Mesh;
use crate::graspnet::grasp_label::{
    DEPTHS, GRID, GraspLabels, NUM_ANGLES, NUM_DEPTHS, NUM_VIEWS, fibonacci_views, grid_angle,
    viewpoint_to_matrix,
};

/// The gripper as graspnetAPI's collision model sees it (`REFERENCE.md` §4), metres, in the
/// grasp frame (x approach, y closing, z height; origin at the grasp point).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GripperModel {
    /// Finger thickness along y (0.01).
    pub finger_width: f32,
    /// Height along z (0.02).
    pub height: f32,
    /// The palm sits this far behind the grasp point (0.02); fingers reach from it to x = depth.
    pub palm_depth: f32,
    /// Maximum opening (graspnetAPI's widths go up to 0.1).
    pub max_width: f32,
}

impl Default for GripperModel {
    fn default() -> Self {
        Self {
            finger_width: 0.01,
            height: 0.02,
            palm_depth: 0.02,
            max_width: 0.1,
        }
    }
}

impl GripperModel {
    /// Whether a point in the grasp frame lies in a finger or the palm of a grasp with this
    /// depth and width.
    pub fn collides(&self, p: Vec3, depth: f32, width: f32) -> bool {
        if p.z.abs() >= self.height / 2.0 {
            return false;
        }
        let outer = width / 2.0 + self.finger_width;
        let ay = p.y.abs();
        let in_fingers = p.x > -self.palm_depth && p.x < depth && ay > width / 2.0 && ay < outer;
        let in_palm =
            p.x <= -self.palm_depth && p.x > -self.palm_depth - self.finger_width && ay < outer;
        in_fingers || in_palm
    }

    /// The 8 corners of each of the three boxes (two fingers, palm) in the grasp frame.
    pub fn box_corners(&self, depth: f32, width: f32) -> [[Vec3; 8]; 3] {
        let h = self.height / 2.0;
        let w = width / 2.0;
        let o = w + self.finger_width;
        let bx = |x0: f32, x1: f32, y0: f32, y1: f32| -> [Vec3; 8] {
            std::array::from_fn(|k| {
                Vec3::new(
                    if k & 1 == 0 { x0 } else { x1 },
                    if k & 2 == 0 { y0 } else { y1 },
                    if k & 4 == 0 { -h } else { h },
                )
            })
        };
        [
            bx(-self.palm_depth, depth, w, o),
            bx(-self.palm_depth, depth, -o, -w),
            bx(
                -self.palm_depth - self.finger_width,
                -self.palm_depth,
                -o,
                o,
            ),
        ]
    }
}

/// How grasp labels are made.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LabelConfig {
    /// Surface points per model (GraspNet samples thousands; a few hundred is plenty for GAS).
    pub points: usize,
    /// GraspNet's labelling ladder of friction coefficients, ascending (0.1 ... 1.0).
    pub mu_ladder: Vec<f32>,
    /// Surface samples per model for the gripper-box collision test.
    pub collision_samples: usize,
    /// Largest difference of the two contacts' distances from the grasp line, metres (the
    /// jaws close symmetrically about the grasp point).
    pub max_offcentre: f32,
    pub gripper: GripperModel,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            points: 192,
            mu_ladder: (1..=10).map(|k| k as f32 / 10.0).collect(),
            collision_samples: 3000,
            max_offcentre: 0.04,
            gripper: GripperModel::default(),
        }
    }
}

/// A surface sample with its outward normal.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    pub p: Vec3,
    pub n: Vec3,
}

/// Area-weighted random surface samples.
pub fn sample_surface(mesh: &Mesh, n: usize, rng: &mut impl Rng) -> Vec<SurfacePoint> {
    let tri: Vec<[Vec3; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| Vec3::from(mesh.vertices[i as usize])))
        .collect();
    let mut cum = Vec::with_capacity(tri.len());
    let mut total = 0.0f64;
    for [a, b, c] in &tri {
        total += ((*b - *a).cross(*c - *a).length() * 0.5) as f64;
        cum.push(total);
    }
    (0..n)
        .map(|_| {
            let x = rng.random::<f64>() * total;
            let k = cum.partition_point(|&c| c < x).min(tri.len() - 1);
            let [a, b, c] = tri[k];
            let (mut u, mut v) = (rng.random::<f32>(), rng.random::<f32>());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            let n = (b - a).cross(c - a).normalize_or_zero();
            SurfacePoint {
                p: a + (b - a) * u + (c - a) * v,
                n,
            }
        })
        .collect()
}

pub fn trimesh(mesh: &Mesh) -> TriMesh {
    TriMesh::new(
        mesh.vertices.iter().map(|v| Vec3::from(*v)).collect(),
        mesh.triangles.clone(),
    )
    .expect("generated meshes are valid")
}

/// The rotation columns (approach, closing, height) of every (view, angle) of the grid.
pub fn grid_rotations() -> Vec<[Vec3; 3]> {
    let views = fibonacci_views(NUM_VIEWS);
    let mut out = Vec::with_capacity(NUM_VIEWS * NUM_ANGLES);
    for v in &views {
        for k in 0..NUM_ANGLES {
            let r = viewpoint_to_matrix([-v[0], -v[1], -v[2]], grid_angle(k));
            out.push([0, 1, 2].map(|c| Vec3::new(r[c], r[3 + c], r[6 + c])));
        }
    }
    out
}

/// A model's labels plus what the scene collision labelling needs.
pub struct ModelGrasps {
    pub labels: GraspLabels,
    /// The collision samples, model frame.
    pub samples: Vec<SurfacePoint>,
}

/// Labels one model. Deterministic for a seed (rayon does not change the result).
pub fn label_model(mesh: &Mesh, cfg: &LabelConfig, seed: u64) -> ModelGrasps {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let points = sample_surface(mesh, cfg.points, &mut rng);
    let samples = sample_surface(mesh, cfg.collision_samples, &mut rng);
    let shape = trimesh(mesh);
    let rots = grid_rotations();
    let half_reach = cfg.gripper.max_width / 2.0 + 0.01;
    let reach2 = (0.1f32).powi(2);
    let blocks: Vec<(Vec<f32>, Vec<bool>, Vec<f32>)> = points
        .par_iter()
        .map(|sp| {
            let mut offsets = vec![0.0f32; GRID * 3];
            let mut collision = vec![false; GRID];
            let mut scores = vec![-1.0f32; GRID];
            let near: Vec<Vec3> = samples
                .iter()
                .map(|s| s.p - sp.p)
                .filter(|d| d.length_squared() < reach2)
                .collect();
            for (va, [ax, ay, az]) in rots.iter().enumerate() {
                let k = va % NUM_ANGLES;
                for (d, depth) in DEPTHS.iter().enumerate() {
                    let cell = va * NUM_DEPTHS + d;
                    offsets[cell * 3] = grid_angle(k);
                    offsets[cell * 3 + 1] = *depth;
                }
                if ax.dot(sp.n) >= -0.05 {
                    continue; // the approach does not enter the surface
                }
                let mut local: Option<Vec<Vec3>> = None;
                for (d, &depth) in DEPTHS.iter().enumerate() {
                    let cell = va * NUM_DEPTHS + d;
                    let c = sp.p + *ax * depth;
                    let Some((s1, n1)) = contact(&shape, c, *ay, half_reach) else {
                        continue;
                    };
                    let Some((s2, n2)) = contact(&shape, c, -*ay, half_reach) else {
                        continue;
                    };
                    // The jaws are centred on the grasp point: both contacts must fit inside them.
                    if (s1 - s2).abs() > cfg.max_offcentre {
                        continue;
                    }
                    let width = 2.0 * s1.max(s2) + 0.01;
                    if width > cfg.gripper.max_width {
                        continue;
                    }
                    offsets[cell * 3 + 2] = width;
                    // Inward normals against the line between the contacts (ay-aligned).
                    let cos1 = n1.dot(*ay).clamp(-1.0, 1.0);
                    let cos2 = (-n2.dot(*ay)).clamp(-1.0, 1.0);
                    let need = cos1.acos().max(cos2.acos());
                    let Some(&mu) = cfg.mu_ladder.iter().find(|&&mu| mu.atan() >= need) else {
                        continue;
                    };
                    scores[cell] = mu;
                    // The gripper boxes against the object's own surface (computed only for
                    // cells that hold).
                    let local = local.get_or_insert_with(|| {
                        near.iter()
                            .map(|q| Vec3::new(q.dot(*ax), q.dot(*ay), q.dot(*az)))
                            .filter(|l| l.z.abs() < cfg.gripper.height / 2.0)
                            .collect()
                    });
                    collision[cell] = local.iter().any(|l| cfg.gripper.collides(*l, depth, width));
                }
            }
            (offsets, collision, scores)
        })
        .collect();
    let mut labels = GraspLabels {
        points: points.iter().map(|s| [s.p.x, s.p.y, s.p.z]).collect(),
        offsets: Vec::with_capacity(points.len() * GRID * 3),
        collision: Vec::with_capacity(points.len() * GRID),
        scores: Vec::with_capacity(points.len() * GRID),
    };
    for (o, c, s) in blocks {
        labels.offsets.extend(o);
        labels.collision.extend(c);
        labels.scores.extend(s);
    }
    ModelGrasps { labels, samples }
}

/// The contact on the `side` of `c`: distance from c along `side` and the outward normal.
fn contact(shape: &TriMesh, c: Vec3, side: Vec3, reach: f32) -> Option<(f32, Vec3)> {
    let ray = Ray::new(c + side * reach, -side);
    let hit = shape.cast_ray_and_get_normal(&Pose::IDENTITY, &ray, reach, false)?;
    let mut n = hit.normal;
    if n.dot(ray.dir) > 0.0 {
        n = -n;
    }
    Some((reach - hit.time_of_impact, n))
}

/// Scene collision flags of one object: the gripper of each labelled cell against the table
/// (the half-space below z = 0 of the table frame), the other objects' surface samples, and
/// the object itself. `pose` maps model to table frame; `others` are table-frame points.
pub fn scene_collision(
    labels: &GraspLabels,
    pose: &Pose,
    others: &[Vec3],
    gripper: &GripperModel,
) -> Vec<bool> {
    let rots = grid_rotations();
    let np = labels.points.len();
    let reach2 = (0.12f32).powi(2);
    let blocks: Vec<Vec<bool>> = (0..np)
        .into_par_iter()
        .map(|i| {
            let p = Vec3::from(labels.points[i]);
            let pw = *pose * p;
            let near: Vec<Vec3> = others
                .iter()
                .map(|q| *q - pw)
                .filter(|d| d.length_squared() < reach2)
                .collect();
            let mut out = vec![false; GRID];
            // The rotation is shared by the 4 depths of a (view, angle): transform the nearby
            // points once per (view, angle) that has a labelled cell, keeping only those in
            // the slab and reach of any gripper of the grid.
            let reach_y = gripper.max_width / 2.0 + gripper.finger_width;
            let x_min = -gripper.palm_depth - gripper.finger_width;
            let x_max = DEPTHS[NUM_DEPTHS - 1];
            let mut local: Vec<Vec3> = Vec::new();
            for (va, [ax, ay, az]) in rots.iter().enumerate() {
                let cells = va * NUM_DEPTHS..(va + 1) * NUM_DEPTHS;
                let labelled = |c: usize| {
                    let s = labels.scores[i * GRID + c];
                    !s.is_nan() && s > 0.0
                };
                if !cells.clone().any(labelled) {
                    continue;
                }
                let (wax, way, waz) = (
                    pose.rotation * *ax,
                    pose.rotation * *ay,
                    pose.rotation * *az,
                );
                local.clear();
                local.extend(
                    near.iter()
                        .map(|q| Vec3::new(q.dot(wax), q.dot(way), q.dot(waz)))
                        .filter(|l| {
                            l.z.abs() < gripper.height / 2.0
                                && l.x > x_min
                                && l.x < x_max
                                && l.y.abs() < reach_y
                        }),
                );
                for cell in cells {
                    if !labelled(cell) {
                        continue;
                    }
                    if labels.collision[i * GRID + cell] {
                        out[cell] = true;
                        continue;
                    }
                    let depth = labels.offsets[(i * GRID + cell) * 3 + 1];
                    let width = labels.offsets[(i * GRID + cell) * 3 + 2];
                    let table = gripper
                        .box_corners(depth, width)
                        .iter()
                        .flatten()
                        .any(|l| (pw + wax * l.x + way * l.y + waz * l.z).z < 0.0);
                    out[cell] = table || local.iter().any(|l| gripper.collides(*l, depth, width));
                }
            }
            out
        })
        .collect();
    blocks.concat()
}
