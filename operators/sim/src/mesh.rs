//! Part-labelled triangle meshes of the objects a simulated scene holds, and builders for the
//! shapes of the synthetic scenes (box, cylinder, mug with a handle). Metres; every triangle is
//! counter-clockwise seen from outside.

use gasflow_hand::grasp::{IDENTITY_POSE, Pose4};
use serde::{Deserialize, Serialize};

/// One object: a triangle mesh in its own frame, placed by `pose`, with a part label per face.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeshObject {
    pub name: String,
    /// Vertices in the object frame, metres.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles, indices into `vertices`, counter-clockwise from outside.
    pub faces: Vec<[u32; 3]>,
    /// Part label of each face (e.g. mug: 0 body, 1 handle).
    pub face_parts: Vec<u32>,
    /// The object frame in the scene frame, row-major 4x4.
    pub pose: Pose4,
}

/// Part labels of the mug.
pub const MUG_BODY: u32 = 0;
pub const MUG_HANDLE: u32 = 1;

#[derive(Default)]
struct Builder {
    v: Vec<[f32; 3]>,
    f: Vec<[u32; 3]>,
    parts: Vec<u32>,
}

impl Builder {
    fn vert(&mut self, p: [f32; 3]) -> u32 {
        self.v.push(p);
        (self.v.len() - 1) as u32
    }
    /// Adds a triangle, flipped if needed so that its normal points away from `inside`.
    fn tri(&mut self, a: u32, b: u32, c: u32, inside: [f32; 3], part: u32) {
        let (pa, pb, pc) = (self.v[a as usize], self.v[b as usize], self.v[c as usize]);
        let e1 = sub(pb, pa);
        let e2 = sub(pc, pa);
        let n = cross(e1, e2);
        let centroid = [
            (pa[0] + pb[0] + pc[0]) / 3.0,
            (pa[1] + pb[1] + pc[1]) / 3.0,
            (pa[2] + pb[2] + pc[2]) / 3.0,
        ];
        let out = sub(centroid, inside);
        if dot(n, out) >= 0.0 {
            self.f.push([a, b, c])
        } else {
            self.f.push([a, c, b])
        }
        self.parts.push(part);
    }
    fn finish(self, name: &str, pose: Pose4) -> MeshObject {
        MeshObject {
            name: name.into(),
            vertices: self.v,
            faces: self.f,
            face_parts: self.parts,
            pose,
        }
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn add_box(b: &mut Builder, min: [f32; 3], max: [f32; 3], part: u32) {
    let c = [
        0.5 * (min[0] + max[0]),
        0.5 * (min[1] + max[1]),
        0.5 * (min[2] + max[2]),
    ];
    let idx: Vec<u32> = (0..8)
        .map(|i| {
            b.vert([
                if i & 1 == 0 { min[0] } else { max[0] },
                if i & 2 == 0 { min[1] } else { max[1] },
                if i & 4 == 0 { min[2] } else { max[2] },
            ])
        })
        .collect();
    // The six faces as quads of corner bits.
    for q in [
        [0, 1, 3, 2],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 3, 7, 5],
    ] {
        b.tri(idx[q[0]], idx[q[1]], idx[q[2]], c, part);
        b.tri(idx[q[0]], idx[q[2]], idx[q[3]], c, part);
    }
}

/// An axis-aligned box with its bottom face at z = 0, centred in x and y.
pub fn box_mesh(name: &str, size: [f32; 3], pose: Pose4) -> MeshObject {
    let mut b = Builder::default();
    add_box(
        &mut b,
        [-0.5 * size[0], -0.5 * size[1], 0.0],
        [0.5 * size[0], 0.5 * size[1], size[2]],
        0,
    );
    b.finish(name, pose)
}

/// The GraspNet table: 1 x 1 x 0.05 m, its top face at z = 0.
pub fn table_mesh(pose: Pose4) -> MeshObject {
    let mut b = Builder::default();
    add_box(&mut b, [-0.5, -0.5, -0.05], [0.5, 0.5, 0.0], 0);
    b.finish(crate::graspnet_rules::TABLE_NAME, pose)
}

/// Adds a closed cylinder along `axis` (0 = x, 2 = z) from `base` for `length`.
fn add_cylinder(
    b: &mut Builder,
    base: [f32; 3],
    axis: usize,
    radius: f32,
    length: f32,
    n: usize,
    part: u32,
) {
    let place = |a: f32, r: f32, s: f32| -> [f32; 3] {
        // a: along the axis; (r cos, r sin) around it.
        let (c, si) = (r * s.cos(), r * s.sin());
        match axis {
            0 => [base[0] + a, base[1] + c, base[2] + si],
            _ => [base[0] + c, base[1] + si, base[2] + a],
        }
    };
    let centre = place(0.5 * length, 0.0, 0.0);
    let c0 = b.vert(place(0.0, 0.0, 0.0));
    let c1 = b.vert(place(length, 0.0, 0.0));
    let ring0: Vec<u32> = (0..n)
        .map(|i| {
            b.vert(place(
                0.0,
                radius,
                i as f32 * std::f32::consts::TAU / n as f32,
            ))
        })
        .collect();
    let ring1: Vec<u32> = (0..n)
        .map(|i| {
            b.vert(place(
                length,
                radius,
                i as f32 * std::f32::consts::TAU / n as f32,
            ))
        })
        .collect();
    for i in 0..n {
        let j = (i + 1) % n;
        b.tri(ring0[i], ring0[j], ring1[j], centre, part);
        b.tri(ring0[i], ring1[j], ring1[i], centre, part);
        b.tri(c0, ring0[i], ring0[j], centre, part);
        b.tri(c1, ring1[i], ring1[j], centre, part);
    }
}

/// An upright cylinder standing on z = 0.
pub fn cylinder_mesh(name: &str, radius: f32, height: f32, pose: Pose4) -> MeshObject {
    let mut b = Builder::default();
    add_cylinder(&mut b, [0.0, 0.0, 0.0], 2, radius, height, 32, 0);
    b.finish(name, pose)
}

/// A cylinder lying on z = 0 with its axis along x, centred in x.
pub fn lying_cylinder_mesh(name: &str, radius: f32, length: f32, pose: Pose4) -> MeshObject {
    let mut b = Builder::default();
    add_cylinder(
        &mut b,
        [-0.5 * length, 0.0, radius],
        0,
        radius,
        length,
        32,
        0,
    );
    b.finish(name, pose)
}

/// A mug: a closed cylindrical body (part [`MUG_BODY`]) standing on z = 0 and a half-torus
/// handle (part [`MUG_HANDLE`]) in the x-z plane on the +x side, its ends sunk into the body.
pub fn mug_mesh(name: &str, body_radius: f32, body_height: f32, pose: Pose4) -> MeshObject {
    let mut b = Builder::default();
    add_cylinder(
        &mut b,
        [0.0, 0.0, 0.0],
        2,
        body_radius,
        body_height,
        32,
        MUG_BODY,
    );
    let ring = 0.3 * body_height;
    let tube = 0.085 * body_height;
    let centre = [body_radius - 0.1 * body_radius, 0.0, 0.52 * body_height];
    let (np, nt) = (32usize, 24usize);
    let at = |phi: f32, psi: f32| {
        let rr = ring + tube * psi.cos();
        [
            centre[0] + rr * phi.cos(),
            tube * psi.sin(),
            centre[2] + rr * phi.sin(),
        ]
    };
    let tube_centre = |phi: f32| {
        [
            centre[0] + ring * phi.cos(),
            0.0,
            centre[2] + ring * phi.sin(),
        ]
    };
    let phis: Vec<f32> = (0..=np)
        .map(|i| -std::f32::consts::FRAC_PI_2 + std::f32::consts::PI * i as f32 / np as f32)
        .collect();
    let rows: Vec<Vec<u32>> = phis
        .iter()
        .map(|&phi| {
            (0..nt)
                .map(|k| b.vert(at(phi, std::f32::consts::TAU * k as f32 / nt as f32)))
                .collect()
        })
        .collect();
    for i in 0..np {
        let mid = tube_centre(0.5 * (phis[i] + phis[i + 1]));
        for k in 0..nt {
            let l = (k + 1) % nt;
            b.tri(rows[i][k], rows[i][l], rows[i + 1][l], mid, MUG_HANDLE);
            b.tri(rows[i][k], rows[i + 1][l], rows[i + 1][k], mid, MUG_HANDLE);
        }
    }
    // Caps at both ends (inside the body) keep the handle a closed surface.
    for (row, phi) in [(0usize, phis[0]), (np, phis[np])] {
        let c = tube_centre(phi);
        let ci = b.vert(c);
        let step = if row == 0 { 1e-3 } else { -1e-3 };
        let inside = tube_centre(phi + step);
        for k in 0..nt {
            let l = (k + 1) % nt;
            b.tri(ci, rows[row][k], rows[row][l], inside, MUG_HANDLE);
        }
    }
    b.finish(name, pose)
}

/// A pose that turns by `yaw` radians about z and then moves to `(x, y, z)`.
pub fn yaw_pose(x: f32, y: f32, z: f32, yaw: f32) -> Pose4 {
    let (s, c) = (yaw as f64).sin_cos();
    let mut p = IDENTITY_POSE;
    p[0][0] = c;
    p[0][1] = -s;
    p[1][0] = s;
    p[1][1] = c;
    p[0][3] = x as f64;
    p[1][3] = y as f64;
    p[2][3] = z as f64;
    p
}
