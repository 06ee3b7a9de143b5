//! The `execute/sim` executor's scoring: a grasp succeeds on ground-truth geometry when the
//! Panda hand (pads and finger links at the commanded opening, body, approach corridor) is
//! collision-free with every mesh, and the pads, closing, first touch the target part on both
//! sides with the two contacts in force closure at the given friction coefficient.

use crate::mesh::MeshObject;
use gasflow_hand::friction::required_friction;
use gasflow_hand::grasp::{Grasp, to_matrix4};
use gasflow_hand::panda_hand::PandaHand;
use parry3d::math::{Pose, Vector};
use parry3d::query::{PointQuery, Ray, RayCast, intersection_test};
use parry3d::shape::{Cuboid, TriMesh, TriMeshFlags};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};

/// Hits within this distance of a jaw's first touch form its contact patch, metres.
pub const CONTACT_PATCH: f32 = 0.002;

/// Building the simulated scene failed.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("object {index} ({name}): {reason}")]
    BadMesh {
        index: usize,
        name: String,
        reason: String,
    },
}

/// The scene's meshes, placed in one frame (the grasps' frame), ready for queries.
pub struct SimScene {
    meshes: Vec<TriMesh>,
    /// Per object, its closed pieces: the only ones an inside test can trust.
    solids: Vec<Vec<TriMesh>>,
    parts: Vec<Vec<u32>>,
    names: Vec<String>,
}

/// A ray hit on the scene.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneHit {
    /// Distance along the (unit) ray, metres.
    pub distance: f32,
    pub point: [f32; 3],
    /// Face normal at the hit (not oriented).
    pub normal: [f32; 3],
    pub object: usize,
    pub part: u32,
}

/// Which part the task asks to grasp: an object, and optionally one of its parts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TargetPart {
    pub object: usize,
    /// `None`: any part of the object.
    pub part: Option<u32>,
}

impl TargetPart {
    pub fn matches(&self, hit: &SceneHit) -> bool {
        hit.object == self.object && self.part.is_none_or(|p| p == hit.part)
    }
}

/// What happened to one grasp in simulation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimOutcome {
    /// The hand box and object that collide, if any.
    pub collision: Option<String>,
    /// The first surface each jaw touches (left = -y, right = +y), when both touch something.
    pub contacts: Option<[SceneHit; 2]>,
    /// Friction needed for force closure of the true contacts (infinite when not closing).
    pub required_friction: f32,
    /// Both contacts are on the target part.
    pub on_target: bool,
}

impl SimOutcome {
    /// Success at friction `mu`: no collision, both contacts on the target, force closure.
    pub fn success_at(&self, mu: f32) -> bool {
        self.collision.is_none() && self.on_target && self.required_friction <= mu + 1e-5
    }
}

fn v3(p: [f32; 3]) -> Vector {
    Vector::new(p[0], p[1], p[2])
}

impl SimScene {
    /// Places every object's mesh by its pose in the scene frame.
    pub fn new(objects: &[MeshObject]) -> Result<SimScene, SimError> {
        let mut meshes = Vec::new();
        let mut solids = Vec::new();
        let mut parts = Vec::new();
        let mut names = Vec::new();
        for (index, o) in objects.iter().enumerate() {
            let bad = |reason: String| SimError::BadMesh {
                index,
                name: o.name.clone(),
                reason,
            };
            if o.face_parts.len() != o.faces.len() {
                return Err(bad(format!(
                    "{} faces but {} part labels",
                    o.faces.len(),
                    o.face_parts.len()
                )));
            }
            if let Some(f) = o
                .faces
                .iter()
                .find(|f| f.iter().any(|&i| i as usize >= o.vertices.len()))
            {
                return Err(bad(format!(
                    "face {f:?} indexes past {} vertices",
                    o.vertices.len()
                )));
            }
            let m = to_matrix4(&o.pose);
            let verts: Vec<Vector> = o
                .vertices
                .iter()
                .map(|p| {
                    let q = m * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                    Vector::new(q.x as f32, q.y as f32, q.z as f32)
                })
                .collect();
            let pieces = closed_pieces(&verts, &o.faces)
                .into_iter()
                .map(|(v, f)| TriMesh::with_flags(v, f, TriMeshFlags::ORIENTED))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| bad(format!("{e:?}")))?;
            let mesh = TriMesh::with_flags(verts, o.faces.clone(), TriMeshFlags::ORIENTED)
                .map_err(|e| bad(format!("{e:?}")))?;
            meshes.push(mesh);
            solids.push(pieces);
            parts.push(o.face_parts.clone());
            names.push(o.name.clone());
        }
        Ok(SimScene {
            meshes,
            solids,
            parts,
            names,
        })
    }

    pub fn len(&self) -> usize {
        self.meshes.len()
    }
    pub fn is_empty(&self) -> bool {
        self.meshes.is_empty()
    }

    /// The nearest hit of a ray (unit `dir`) within `max_distance`.
    pub fn cast_ray(&self, origin: [f32; 3], dir: [f32; 3], max_distance: f32) -> Option<SceneHit> {
        let mut best: Option<SceneHit> = None;
        for object in 0..self.meshes.len() {
            let limit = best.map_or(max_distance, |b| b.distance);
            if let Some(hit) = self.cast_ray_on(object, origin, dir, limit) {
                best = Some(hit);
            }
        }
        best
    }

    /// The nearest hit of a ray (unit `dir`) on object `object` alone within `max_distance`.
    pub fn cast_ray_on(
        &self,
        object: usize,
        origin: [f32; 3],
        dir: [f32; 3],
        max_distance: f32,
    ) -> Option<SceneHit> {
        let ray = Ray::new(v3(origin), v3(dir));
        let hit = self.meshes[object].cast_local_ray_and_get_normal(&ray, max_distance, false)?;
        let tri = hit.subshape as usize % self.parts[object].len().max(1);
        let p = ray.point_at(hit.time_of_impact);
        Some(SceneHit {
            distance: hit.time_of_impact,
            point: [p.x, p.y, p.z],
            normal: [hit.normal.x, hit.normal.y, hit.normal.z],
            object,
            part: self.parts[object].get(tri).copied().unwrap_or(0),
        })
    }

    /// Object `object`'s triangles, placed.
    pub fn triangles(&self, object: usize) -> impl Iterator<Item = [[f32; 3]; 3]> + '_ {
        let m = &self.meshes[object];
        m.indices()
            .iter()
            .map(|f| f.map(|i| m.vertices()[i as usize].to_array()))
    }

    /// Object `object`'s axis-aligned bounding box (min, max), placed.
    pub fn bounds(&self, object: usize) -> ([f32; 3], [f32; 3]) {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for v in self.meshes[object].vertices() {
            for (k, c) in v.to_array().into_iter().enumerate() {
                lo[k] = lo[k].min(c);
                hi[k] = hi[k].max(c);
            }
        }
        (lo, hi)
    }

    /// The first hand box that touches or sits inside a mesh, as "box / object".
    pub fn hand_collision(&self, grasp: &Grasp, hand: &PandaHand) -> Option<String> {
        let r = &grasp.rotation;
        let m3 =
            parry3d::math::Mat3::from_cols(v3(grasp.axis(0)), v3(grasp.axis(1)), v3(grasp.axis(2)));
        let rot = parry3d::math::Rotation::from_mat3(&m3);
        for b in hand.boxes(grasp.width, grasp.depth, true) {
            let c = b.centre();
            let mut w = grasp.translation;
            for (i, wi) in w.iter_mut().enumerate() {
                *wi += r[i][0] * c[0] + r[i][1] * c[1] + r[i][2] * c[2];
            }
            let pose = Pose::from_parts(v3(w), rot);
            let cuboid = Cuboid::new(v3(b.half_extents()));
            for (object, mesh) in self.meshes.iter().enumerate() {
                let touching = intersection_test(&pose, &cuboid, &Pose::IDENTITY, mesh)
                    .map(|i| i.intersecting)
                    .unwrap_or(false);
                // A box that touches no surface may still sit inside a solid piece. Open
                // pieces (a mug's handle tube, its ends buried in the wall; a scan with holes)
                // have no inside: parry's test would call points beside them inside. A hand
                // inside such a piece still crosses its surface with another of its boxes.
                let inside = || {
                    self.solids[object]
                        .iter()
                        .any(|s| s.contains_point(&Pose::IDENTITY, v3(w)))
                };
                if touching || inside() {
                    return Some(format!("{} / {}", b.name, self.names[object]));
                }
            }
        }
        None
    }

    /// Scores one grasp (in this scene's frame) against the target part.
    pub fn simulate(&self, grasp: &Grasp, target: &TargetPart, hand: &PandaHand) -> SimOutcome {
        if let Some(c) = self.hand_collision(grasp, hand) {
            return SimOutcome {
                collision: Some(c),
                contacts: None,
                required_friction: f32::INFINITY,
                on_target: false,
            };
        }
        let Some([left, right]) = self.jaw_patches(grasp, hand) else {
            return SimOutcome {
                collision: None,
                contacts: None,
                required_friction: f32::INFINITY,
                on_target: false,
            };
        };
        // Plates touching patches: the grasp holds if any pair of patch points does.
        let mut best = (f32::INFINITY, left[0], right[0]);
        for l in &left {
            for r in &right {
                let n_l = [-l.normal[0], -l.normal[1], -l.normal[2]];
                let n_r = [-r.normal[0], -r.normal[1], -r.normal[2]];
                let mu = required_friction(l.point, n_l, r.point, n_r);
                if mu < best.0 {
                    best = (mu, *l, *r);
                }
            }
        }
        SimOutcome {
            collision: None,
            contacts: Some([best.1, best.2]),
            required_friction: best.0,
            // The whole of both patches must be on the target part.
            on_target: left.iter().chain(&right).all(|h| target.matches(h)),
        }
    }

    /// Where each jaw touches when closing. Rays from a grid on each pad's inner face (the
    /// fingers touch with their pads only) along the closing axis; the pad is a plate, so it
    /// touches a patch: every hit within
    /// [`CONTACT_PATCH`] of the first touch, normals turned to face the finger. `None` when a
    /// jaw touches nothing.
    pub fn jaw_patches(&self, grasp: &Grasp, hand: &PandaHand) -> Option<[Vec<SceneHit>; 2]> {
        let r = &grasp.rotation;
        let y = grasp.axis(1);
        let to_world = |q: [f32; 3]| {
            let mut w = grasp.translation;
            for (i, wi) in w.iter_mut().enumerate() {
                *wi += r[i][0] * q[0] + r[i][1] * q[1] + r[i][2] * q[2];
            }
            w
        };
        let hw = 0.5 * grasp.width;
        let (nx, nz) = (9usize, 5usize);
        let mut out: [Vec<SceneHit>; 2] = [Vec::new(), Vec::new()];
        for (side, sign) in [(0usize, -1.0f32), (1, 1.0)] {
            let dir = [-sign * y[0], -sign * y[1], -sign * y[2]];
            let mut hits = Vec::new();
            for i in 0..nx {
                let x = grasp.depth - hand.pad_length * (0.02 + 0.96 * i as f32 / (nx - 1) as f32);
                for k in 0..nz {
                    let z = hand.pad_height * (-0.45 + 0.9 * k as f32 / (nz - 1) as f32);
                    if let Some(mut h) =
                        self.cast_ray(to_world([x, sign * hw, z]), dir, grasp.width)
                    {
                        if h.normal[0] * dir[0] + h.normal[1] * dir[1] + h.normal[2] * dir[2] > 0.0
                        {
                            h.normal = [-h.normal[0], -h.normal[1], -h.normal[2]];
                        }
                        hits.push(h);
                    }
                }
            }
            let first = hits
                .iter()
                .map(|h| h.distance)
                .fold(f32::INFINITY, f32::min);
            if !first.is_finite() {
                return None;
            }
            out[side] = hits
                .into_iter()
                .filter(|h| h.distance <= first + CONTACT_PATCH)
                .collect();
        }
        Some(out)
    }

    /// Name of object `i`.
    pub fn name(&self, i: usize) -> &str {
        &self.names[i]
    }
}

/// The closed pieces of a mesh (connected by shared vertices, every edge shared by exactly two
/// faces), each re-indexed.
fn closed_pieces(verts: &[Vector], faces: &[[u32; 3]]) -> Vec<(Vec<Vector>, Vec<[u32; 3]>)> {
    fn root(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    let mut parent: Vec<u32> = (0..verts.len() as u32).collect();
    for f in faces {
        for k in 1..3 {
            let (a, b) = (root(&mut parent, f[0]), root(&mut parent, f[k]));
            parent[a as usize] = b;
        }
    }
    let mut groups: BTreeMap<u32, Vec<[u32; 3]>> = BTreeMap::new();
    for f in faces {
        groups.entry(root(&mut parent, f[0])).or_default().push(*f);
    }
    let mut out = Vec::new();
    for fs in groups.into_values() {
        let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
        for f in &fs {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        if edges.values().any(|&n| n != 2) {
            continue;
        }
        let mut index: HashMap<u32, u32> = HashMap::new();
        let mut vs = Vec::new();
        let fs = fs
            .iter()
            .map(|f| {
                f.map(|i| {
                    *index.entry(i).or_insert_with(|| {
                        vs.push(verts[i as usize]);
                        vs.len() as u32 - 1
                    })
                })
            })
            .collect();
        out.push((vs, fs));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::box_mesh;
    use gasflow_hand::grasp::IDENTITY_POSE;

    #[test]
    fn open_pieces_have_no_inside() {
        // Two boxes in one mesh; the second loses two of its twelve triangles: open.
        let (closed, open) = (
            box_mesh("closed", [1.0, 1.0, 1.0], IDENTITY_POSE),
            box_mesh("open", [1.0, 1.0, 1.0], IDENTITY_POSE),
        );
        let n = closed.vertices.len() as u32;
        let verts: Vec<Vector> = closed
            .vertices
            .iter()
            .chain(&open.vertices)
            .map(|&p| v3(p))
            .collect();
        let mut faces = closed.faces.clone();
        faces.extend(open.faces[2..].iter().map(|f| f.map(|i| i + n)));
        let pieces = closed_pieces(&verts, &faces);
        assert_eq!(pieces.len(), 1);
        assert_eq!(pieces[0].0.len(), closed.vertices.len());
        assert_eq!(pieces[0].1.len(), 12);
        assert!(pieces[0].1.iter().flatten().all(|&i| i < n));
    }
}
