//! Procedural, part-labelled objects: tools whose grasp part is a separate part (mug handle,
//! screwdriver grip, ...) and distractors. Every model rests on the plane z = 0 in its own
//! frame (metres), so a table placement is a yaw and a translation.

use std::f32::consts::{PI, TAU};

use parry3d::math::{Mat3, Vec3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::graspnet::Mesh;

/// A part that an object kind does not have ([`ObjectKind::part_index`]).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PartError {
    #[error("a {} has no part `{part}` (parts: {})", kind.name(), kind.parts().join(", "))]
    NoSuchPart { kind: ObjectKind, part: String },
    #[error("a {} has no grasp part: name one with `part`", kind.name())]
    NoGraspPart { kind: ObjectKind },
}

/// The kinds of object the generator makes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Mug,
    Screwdriver,
    Fork,
    Drill,
    TennisRacket,
    Hammer,
    Knife,
    Spatula,
    BoxDistractor,
    Ball,
    Can,
}

impl ObjectKind {
    pub const ALL: [ObjectKind; 11] = [
        Self::Mug,
        Self::Screwdriver,
        Self::Fork,
        Self::Drill,
        Self::TennisRacket,
        Self::Hammer,
        Self::Knife,
        Self::Spatula,
        Self::BoxDistractor,
        Self::Ball,
        Self::Can,
    ];

    /// The part names, index = part label.
    pub fn parts(self) -> &'static [&'static str] {
        match self {
            Self::Mug => &["body", "handle"],
            Self::Screwdriver => &["grip", "shaft"],
            Self::Fork => &["grip", "tines"],
            Self::Drill => &["grip", "body"],
            Self::TennisRacket => &["grip", "frame"],
            Self::Hammer => &["grip", "head"],
            Self::Knife => &["grip", "blade"],
            Self::Spatula => &["grip", "blade"],
            Self::BoxDistractor | Self::Ball | Self::Can => &["body"],
        }
    }

    /// The index of part `name` among this kind's parts, or of its grasp part when `None`.
    pub fn part_index(self, name: Option<&str>) -> Result<u8, PartError> {
        match name {
            Some(name) => self
                .parts()
                .iter()
                .position(|p| *p == name)
                .map(|i| i as u8)
                .ok_or_else(|| PartError::NoSuchPart {
                    kind: self,
                    part: name.to_string(),
                }),
            None => self
                .grasp_part()
                .ok_or(PartError::NoGraspPart { kind: self }),
        }
    }

    /// The part a person would grasp for the kind's task (the paper's custom tasks), if any.
    pub fn grasp_part(self) -> Option<u8> {
        match self {
            Self::Mug => Some(1),
            Self::BoxDistractor | Self::Ball | Self::Can => None,
            _ => Some(0),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Mug => "mug",
            Self::Screwdriver => "screwdriver",
            Self::Fork => "fork",
            Self::Drill => "drill",
            Self::TennisRacket => "tennis_racket",
            Self::Hammer => "hammer",
            Self::Knife => "knife",
            Self::Spatula => "spatula",
            Self::BoxDistractor => "box",
            Self::Ball => "ball",
            Self::Can => "can",
        }
    }
}

/// A mesh with one part label per triangle.
#[derive(Clone, Debug, Default)]
pub struct PartMesh {
    pub mesh: Mesh,
    pub triangle_parts: Vec<u8>,
}

/// The 12 outward-facing triangles of a box whose corner `k` has x, y, z at the low (bit 0, 1, 2
/// of `k` clear) or high side.
pub(crate) const BOX_TRIANGLES: [[u32; 3]; 12] = [
    [0, 2, 1],
    [1, 2, 3],
    [4, 5, 6],
    [5, 7, 6],
    [0, 1, 4],
    [1, 5, 4],
    [2, 6, 3],
    [3, 6, 7],
    [0, 4, 2],
    [2, 4, 6],
    [1, 3, 5],
    [3, 7, 5],
];

/// The part-label side file, `models/NNN/parts.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PartsFile {
    pub kind: ObjectKind,
    pub parts: Vec<String>,
    /// The part grasped in the kind's task, when it has one.
    pub grasp_part: Option<u8>,
    /// One part index per triangle of `nontextured.ply`, in file order.
    pub triangle_parts: Vec<u8>,
}

impl PartMesh {
    fn add(&mut self, prim: Primitive, rot: Mat3, at: Vec3, part: u8, seg: usize) {
        let (verts, tris) = prim.build(seg);
        let base = self.mesh.vertices.len() as u32;
        for v in &verts {
            let p = rot * *v + at;
            self.mesh.vertices.push([p.x, p.y, p.z]);
        }
        for t in tris {
            self.mesh
                .triangles
                .push([t[0] + base, t[1] + base, t[2] + base]);
            self.triangle_parts.push(part);
        }
    }

    /// Adds a box with half extents `hx`, `hy`, `hz`, axis-aligned and centred on `at`.
    fn add_box(&mut self, hx: f32, hy: f32, hz: f32, at: Vec3, part: u8) {
        let cuboid = Primitive::Cuboid { hx, hy, hz };
        self.add(cuboid, Mat3::IDENTITY, at, part, SEGMENTS);
    }

    /// Adds a box along +x from `x0` to `x0 + len`, centred on the x axis at height `z`, with
    /// half extents `hy` across and `hz` up.
    fn add_bar_x(&mut self, x0: f32, len: f32, hy: f32, hz: f32, z: f32, part: u8) {
        self.add_box(len / 2.0, hy, hz, Vec3::new(x0 + len / 2.0, 0.0, z), part);
    }

    /// Adds a closed rod along +x from `at`, `len` long: radius `r0` at `at`, `r1` at the end.
    fn add_rod_x(&mut self, r0: f32, r1: f32, len: f32, at: Vec3, part: u8, seg: usize) {
        // Long tools lie along +x; a cylinder along x is a z-frustum rotated +90 deg about y.
        let along_x = Mat3::from_rotation_y(PI / 2.0);
        self.add(
            Primitive::Frustum { r0, r1, h: len },
            along_x,
            at,
            part,
            seg,
        );
    }

    /// Shifts the mesh so that it rests on z = 0 and is centred in x, y.
    fn settle(&mut self) {
        let (lo, hi) = bounds(&self.mesh);
        let c = Vec3::new((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0, lo.z);
        for v in &mut self.mesh.vertices {
            v[0] -= c.x;
            v[1] -= c.y;
            v[2] -= c.z;
        }
    }
}

pub fn bounds(mesh: &Mesh) -> (Vec3, Vec3) {
    let mut lo = Vec3::splat(f32::MAX);
    let mut hi = Vec3::splat(f32::MIN);
    for v in &mesh.vertices {
        let p = Vec3::from(*v);
        lo = lo.min(p);
        hi = hi.max(p);
    }
    (lo, hi)
}

/// Primitive surfaces. Each builds outward-facing triangles (checked against an analytic
/// outward direction, so every face winds counter-clockwise seen from outside).
#[derive(Clone, Copy, Debug)]
enum Primitive {
    /// Frustum along +z from 0 to `h`, radii `r0` (bottom) and `r1` (top), closed.
    Frustum {
        r0: f32,
        r1: f32,
        h: f32,
    },
    /// Box centred on the origin with half extents.
    Cuboid {
        hx: f32,
        hy: f32,
        hz: f32,
    },
    /// Torus in the xy plane around an ellipse (a, b), tube radius r, major angles a0..a1.
    Torus {
        a: f32,
        b: f32,
        r: f32,
        a0: f32,
        a1: f32,
    },
    Sphere {
        r: f32,
    },
    /// Open cup along +z: outer radius `r`, height `h`, wall (and bottom) thickness `wall`.
    Cup {
        r: f32,
        h: f32,
        wall: f32,
    },
}

impl Primitive {
    fn outward(&self, p: Vec3) -> Vec3 {
        match *self {
            Primitive::Frustum { h, .. } => {
                if p.z <= 1e-6 {
                    -Vec3::Z
                } else if p.z >= h - 1e-6 {
                    Vec3::Z
                } else {
                    Vec3::new(p.x, p.y, 0.0)
                }
            }
            Primitive::Cuboid { hx, hy, hz } => {
                let q = Vec3::new(p.x / hx, p.y / hy, p.z / hz);
                let a = q.abs();
                if a.x >= a.y && a.x >= a.z {
                    Vec3::new(q.x.signum(), 0.0, 0.0)
                } else if a.y >= a.z {
                    Vec3::new(0.0, q.y.signum(), 0.0)
                } else {
                    Vec3::new(0.0, 0.0, q.z.signum())
                }
            }
            Primitive::Torus { a, b, .. } => {
                let th = (p.y / b).atan2(p.x / a);
                p - Vec3::new(a * th.cos(), b * th.sin(), 0.0)
            }
            Primitive::Sphere { .. } => p,
            Primitive::Cup { r, h, wall } => {
                let rad = (p.x * p.x + p.y * p.y).sqrt();
                if p.z <= 1e-6 {
                    -Vec3::Z
                } else if p.z >= h - 1e-6 {
                    Vec3::Z
                } else if rad > r - wall / 2.0 {
                    Vec3::new(p.x, p.y, 0.0)
                } else if p.z > wall + 1e-6 {
                    Vec3::new(-p.x, -p.y, 0.0)
                } else {
                    Vec3::Z
                }
            }
        }
    }

    fn build(&self, seg: usize) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        let mut v = Vec::new();
        let mut t: Vec<[u32; 3]> = Vec::new();
        match *self {
            Primitive::Frustum { r0, r1, h } => {
                for ring in 0..2 {
                    let (r, z) = if ring == 0 { (r0, 0.0) } else { (r1, h) };
                    for i in 0..seg {
                        let a = TAU * i as f32 / seg as f32;
                        v.push(Vec3::new(r * a.cos(), r * a.sin(), z));
                    }
                }
                let c0 = v.len() as u32;
                v.push(Vec3::ZERO);
                v.push(Vec3::new(0.0, 0.0, h));
                let s = seg as u32;
                for i in 0..s {
                    let j = (i + 1) % s;
                    t.push([i, j, s + j]);
                    t.push([i, s + j, s + i]);
                    t.push([c0, j, i]);
                    t.push([c0 + 1, s + i, s + j]);
                }
            }
            Primitive::Cuboid { hx, hy, hz } => {
                for k in 0..8 {
                    v.push(Vec3::new(
                        if k & 1 == 0 { -hx } else { hx },
                        if k & 2 == 0 { -hy } else { hy },
                        if k & 4 == 0 { -hz } else { hz },
                    ));
                }
                t = BOX_TRIANGLES.to_vec();
            }
            Primitive::Torus { a, b, r, a0, a1 } => {
                let full = (a1 - a0 - TAU).abs() < 1e-4;
                let nu = if full { seg * 2 } else { seg + 1 };
                let nv = (seg / 2).max(8);
                for i in 0..nu {
                    let th =
                        a0 + (a1 - a0) * i as f32 / if full { nu as f32 } else { (nu - 1) as f32 };
                    let c = Vec3::new(a * th.cos(), b * th.sin(), 0.0);
                    // Outward normal of the ellipse in the plane.
                    let n = Vec3::new(b * th.cos(), a * th.sin(), 0.0).normalize();
                    for j in 0..nv {
                        let ph = TAU * j as f32 / nv as f32;
                        v.push(c + n * (r * ph.cos()) + Vec3::Z * (r * ph.sin()));
                    }
                }
                let rows = if full { nu } else { nu - 1 };
                for i in 0..rows {
                    let i2 = (i + 1) % nu;
                    for j in 0..nv {
                        let j2 = (j + 1) % nv;
                        let (p, q, r_, s) = (
                            (i * nv + j) as u32,
                            (i2 * nv + j) as u32,
                            (i2 * nv + j2) as u32,
                            (i * nv + j2) as u32,
                        );
                        t.push([p, q, r_]);
                        t.push([p, r_, s]);
                    }
                }
            }
            Primitive::Cup { r, h, wall } => {
                let ri = r - wall;
                for (rr, z) in [(r, 0.0), (r, h), (ri, h), (ri, wall)] {
                    for i in 0..seg {
                        let a = TAU * i as f32 / seg as f32;
                        v.push(Vec3::new(rr * a.cos(), rr * a.sin(), z));
                    }
                }
                let e0 = v.len() as u32;
                v.push(Vec3::ZERO);
                v.push(Vec3::new(0.0, 0.0, wall));
                let s = seg as u32;
                for i in 0..s {
                    let j = (i + 1) % s;
                    for ring in 0..3u32 {
                        let (a, b) = (ring * s, (ring + 1) * s);
                        t.push([a + i, a + j, b + j]);
                        t.push([a + i, b + j, b + i]);
                    }
                    t.push([e0, j, i]);
                    t.push([e0 + 1, 3 * s + i, 3 * s + j]);
                }
            }
            Primitive::Sphere { r } => {
                let nl = seg / 2;
                for i in 0..=nl {
                    let th = PI * i as f32 / nl as f32;
                    for j in 0..seg {
                        let ph = TAU * j as f32 / seg as f32;
                        v.push(Vec3::new(
                            r * th.sin() * ph.cos(),
                            r * th.sin() * ph.sin(),
                            r * th.cos(),
                        ));
                    }
                }
                for i in 0..nl {
                    for j in 0..seg {
                        let j2 = (j + 1) % seg;
                        let (p, q, r_, s) = (
                            (i * seg + j) as u32,
                            ((i + 1) * seg + j) as u32,
                            ((i + 1) * seg + j2) as u32,
                            (i * seg + j2) as u32,
                        );
                        if i != 0 {
                            t.push([p, q, s]);
                        }
                        if i != nl - 1 {
                            t.push([q, r_, s]);
                        }
                    }
                }
            }
        }
        // Orient every triangle outward.
        for tri in &mut t {
            let (a, b, c) = (v[tri[0] as usize], v[tri[1] as usize], v[tri[2] as usize]);
            let n = (b - a).cross(c - a);
            let centre = (a + b + c) / 3.0;
            if n.dot(self.outward(centre)) < 0.0 {
                tri.swap(1, 2);
            }
        }
        (v, t)
    }
}

/// Segments around a round primitive.
const SEGMENTS: usize = 48;

/// Builds one instance of `kind` with random proportions (scale about +-15 %).
pub fn build_object(kind: ObjectKind, rng: &mut impl Rng) -> PartMesh {
    let s = rng.random_range(0.85f32..1.15);
    let mut m = match kind {
        ObjectKind::Mug => mug(s, rng),
        ObjectKind::Screwdriver => screwdriver(s, rng),
        ObjectKind::Fork => fork(s, rng),
        ObjectKind::Drill => drill(s, rng),
        ObjectKind::TennisRacket => tennis_racket(s, rng),
        ObjectKind::Hammer => hammer(s, rng),
        ObjectKind::Knife => knife(s, rng),
        ObjectKind::Spatula => spatula(s, rng),
        ObjectKind::BoxDistractor => box_distractor(s, rng),
        ObjectKind::Ball => ball(s, rng),
        ObjectKind::Can => can(s, rng),
    };
    m.settle();
    m
}

// The kinds, each at scale `s`. Parts are numbered as in `ObjectKind::parts`.

/// An open cup (body) with a half-torus handle on its side.
fn mug(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let r = rng.random_range(0.035..0.048) * s;
    let h = rng.random_range(0.08..0.105) * s;
    let cup = Primitive::Cup {
        r,
        h,
        wall: 0.004 * s,
    };
    m.add(cup, Mat3::IDENTITY, Vec3::ZERO, 0, SEGMENTS);
    let ra = h * rng.random_range(0.26..0.32);
    let tube = 0.0075 * s;
    // Half torus in the xz plane, outside the body.
    let handle = Primitive::Torus {
        a: ra,
        b: ra,
        r: tube,
        a0: -PI / 2.0 - 0.25,
        a1: PI / 2.0 + 0.25,
    };
    let at = Vec3::new(r - tube * 0.5, 0.0, h / 2.0);
    m.add(handle, Mat3::from_rotation_x(PI / 2.0), at, 1, SEGMENTS);
    m
}

/// A tapered round grip and a thin shaft.
fn screwdriver(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let rg = rng.random_range(0.011..0.016) * s;
    let lg = rng.random_range(0.08..0.11) * s;
    let ls = rng.random_range(0.07..0.12) * s;
    let rs = 0.0035 * s;
    m.add_rod_x(rg, rg * 0.85, lg, Vec3::new(0.0, 0.0, rg), 0, SEGMENTS);
    m.add_rod_x(rs, rs * 0.8, ls, Vec3::new(lg, 0.0, rg), 1, 24);
    m
}

/// A flat grip, a wider neck and four tines (neck and tines are the `tines` part).
fn fork(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let lg = rng.random_range(0.09..0.12) * s;
    let wg = rng.random_range(0.014..0.02) * s;
    let th = 0.005 * s;
    m.add_bar_x(0.0, lg, wg / 2.0, th / 2.0, th / 2.0, 0);
    let neck = 0.03 * s;
    let wn = 0.026 * s;
    m.add_bar_x(lg, neck, wn / 2.0, th / 2.0, th / 2.0, 1);
    let lt = rng.random_range(0.035..0.05) * s;
    let tines = 4;
    for k in 0..tines {
        let y = -wn / 2.0 + wn * (k as f32 + 0.5) / tines as f32;
        let at = Vec3::new(lg + neck + lt / 2.0, y, th / 2.0);
        m.add_box(lt / 2.0, 0.0015 * s, th / 2.0, at, 1);
    }
    m
}

/// Lying on its side: the body (barrel, chuck and battery) along x, the grip hanging towards -y.
fn drill(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let rb = rng.random_range(0.026..0.032) * s;
    let lb = rng.random_range(0.14..0.18) * s;
    m.add_rod_x(rb, rb, lb, Vec3::new(0.0, 0.0, rb), 1, SEGMENTS);
    m.add_rod_x(rb * 0.5, rb * 0.3, 0.03 * s, Vec3::new(lb, 0.0, rb), 1, 24);
    let lg = rng.random_range(0.1..0.13) * s;
    let gw = 0.02 * s;
    let at = Vec3::new(lb * 0.35, -rb - lg / 2.0 + 0.005, rb);
    m.add_box(gw, lg / 2.0, rb * 0.75, at, 0);
    let at = Vec3::new(lb * 0.35, -rb - lg - 0.015 * s, rb);
    m.add_box(0.04 * s, 0.02 * s, rb * 0.9, at, 1);
    m
}

/// A toy-sized racket, so that it fits the table among other objects: a round grip and an
/// elliptic frame.
fn tennis_racket(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let k = rng.random_range(0.55..0.7) * s;
    let rg = 0.014 * k / 0.6;
    let lg = 0.2 * k;
    let (a, b) = (0.13 * k, 0.1 * k);
    let tube = 0.008 * k / 0.6;
    m.add_rod_x(rg, rg, lg, Vec3::new(0.0, 0.0, rg), 0, SEGMENTS);
    let frame = Primitive::Torus {
        a,
        b,
        r: tube,
        a0: 0.0,
        a1: TAU,
    };
    let at = Vec3::new(lg + a - tube, 0.0, rg);
    m.add(frame, Mat3::IDENTITY, at, 1, SEGMENTS);
    m
}

/// A flat grip and a block head across its end.
fn hammer(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let lg = rng.random_range(0.18..0.24) * s;
    let wg = 0.024 * s;
    m.add_bar_x(0.0, lg, wg / 2.0, 0.009 * s, 0.016 * s, 0);
    let head_hy = rng.random_range(0.045..0.06) * s;
    let at = Vec3::new(lg + 0.016 * s, 0.0, 0.016 * s);
    m.add_box(0.016 * s, head_hy, 0.016 * s, at, 1);
    m
}

/// A thick grip and a thin blade in line with it.
fn knife(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let lg = rng.random_range(0.09..0.12) * s;
    m.add_bar_x(0.0, lg, 0.011 * s, 0.008 * s, 0.008 * s, 0);
    let lb = rng.random_range(0.1..0.14) * s;
    m.add_bar_x(lg, lb, 0.013 * s, 0.0015 * s, 0.008 * s, 1);
    m
}

/// A long grip and a wide, thin blade at its end.
fn spatula(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let lg = rng.random_range(0.14..0.18) * s;
    m.add_bar_x(0.0, lg, 0.009 * s, 0.007 * s, 0.007 * s, 0);
    let lb = rng.random_range(0.07..0.09) * s;
    let blade_hy = rng.random_range(0.03..0.04) * s;
    m.add_bar_x(lg, lb, blade_hy, 0.002 * s, 0.004 * s, 1);
    m
}

fn box_distractor(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let (hx, hy, hz) = (
        rng.random_range(0.02..0.045) * s,
        rng.random_range(0.015..0.04) * s,
        rng.random_range(0.02..0.05) * s,
    );
    m.add_box(hx, hy, hz, Vec3::new(0.0, 0.0, hz), 0);
    m
}

fn ball(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let r = rng.random_range(0.025..0.045) * s;
    m.add(
        Primitive::Sphere { r },
        Mat3::IDENTITY,
        Vec3::new(0.0, 0.0, r),
        0,
        32,
    );
    m
}

fn can(s: f32, rng: &mut impl Rng) -> PartMesh {
    let mut m = PartMesh::default();
    let r = rng.random_range(0.025..0.04) * s;
    let h = rng.random_range(0.07..0.13) * s;
    let body = Primitive::Frustum { r0: r, r1: r, h };
    m.add(body, Mat3::IDENTITY, Vec3::ZERO, 0, SEGMENTS);
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn part_index_names_the_kind_and_its_parts() {
        assert_eq!(ObjectKind::Mug.part_index(None), Ok(1));
        assert_eq!(ObjectKind::Drill.part_index(Some("body")), Ok(1));
        assert_eq!(
            ObjectKind::Mug
                .part_index(Some("grip"))
                .unwrap_err()
                .to_string(),
            "a mug has no part `grip` (parts: body, handle)"
        );
        assert_eq!(
            ObjectKind::Ball.part_index(None).unwrap_err().to_string(),
            "a ball has no grasp part: name one with `part`"
        );
    }

    #[test]
    fn every_kind_builds_outward_meshes_with_parts() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        for kind in ObjectKind::ALL {
            let m = build_object(kind, &mut rng);
            assert_eq!(m.triangle_parts.len(), m.mesh.triangles.len());
            let nparts = kind.parts().len() as u8;
            assert!(m.triangle_parts.iter().all(|&p| p < nparts));
            for p in 0..nparts {
                assert!(m.triangle_parts.contains(&p), "{kind:?} lacks part {p}");
            }
            let (lo, hi) = bounds(&m.mesh);
            assert!(lo.z.abs() < 1e-6, "{kind:?} rests on z = 0");
            let size = hi - lo;
            assert!(
                size.max_element() < 0.4 && size.max_element() > 0.04,
                "{kind:?} {size:?}"
            );
            // Signed volume is positive for outward winding.
            let vol: f32 = m
                .mesh
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| Vec3::from(m.mesh.vertices[i as usize]));
                    a.dot(b.cross(c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "{kind:?} volume {vol}");
        }
    }
}
