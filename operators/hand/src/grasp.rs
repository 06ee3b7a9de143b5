//! A planned grasp, its GraspNet 17-float array (both directions: this is the codec's one home),
//! frame changes and the Panda TCP convention.

use crate::panda_hand::PandaHand;
use crate::vec3::{cross, lin};
use gasflow_schemas::GRASP_ARRAY_LEN;
use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A 4x4 homogeneous transform, row-major, metres.
pub type Pose4 = [[f64; 4]; 4];

/// The identity transform.
pub const IDENTITY_POSE: Pose4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// One parallel-jaw grasp in the GraspNet convention (REFERENCE.md §2): gripper frame x =
/// approach, y = closing, z = height, origin at the grasp point, fingertips at
/// `translation + rotation * [depth, +-width/2, 0]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grasp {
    /// GraspNet score, `1.1 - friction`.
    pub score: f32,
    /// The smallest rung of the friction ladder {0.2, ..., 1.2} at which the estimated contacts
    /// are in force closure.
    pub friction: f32,
    /// The estimated friction coefficient needed (continuous).
    pub required_friction: f32,
    /// Ranking value: higher is better (the order of the returned set).
    pub quality: f32,
    /// Opening of the jaws before closing, metres (object width plus clearance on both sides).
    pub width: f32,
    /// Object width between the two contacts along the closing axis, metres.
    pub contact_width: f32,
    /// Finger height, metres (GraspNet: 0.02).
    pub height: f32,
    /// Fingertip distance beyond the grasp point along the approach, metres.
    pub depth: f32,
    /// Rotation, row-major; its columns are the approach, closing and height axes.
    pub rotation: [[f32; 3]; 3],
    /// Grasp point, metres.
    pub translation: [f32; 3],
    /// The two contact points (observed scene points from masked pixels), metres.
    pub contacts: [[f32; 3]; 2],
    /// GraspNet object id, -1 when unknown.
    pub object_id: i32,
}

/// Why 17 floats are not a grasp.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GraspArrayError {
    #[error("a value is not finite")]
    NotFinite,
    #[error(
        "R is not a rotation (orthonormality error {orthonormality:.2e}, determinant {determinant:.4})"
    )]
    NotARotation {
        orthonormality: f32,
        determinant: f32,
    },
    #[error(
        "width {width} m, height {height} m and depth {depth} m must not be negative (height > 0)"
    )]
    BadSize { width: f32, height: f32, depth: f32 },
}

/// The Panda hand's pose for a grasp: the `panda_hand` frame and the TCP (0.1034 m ahead of it
/// along its z), both with `R_hand = [-g_z, g_y, g_x]` (REFERENCE.md §4), plus the opening.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PandaPose {
    /// Pose of the `panda_hand` frame, row-major 4x4.
    pub hand: Pose4,
    /// Pose of the TCP (between the finger pads), row-major 4x4.
    pub tcp: Pose4,
    /// Opening to command before closing, metres.
    pub width: f32,
}

impl Grasp {
    /// Gripper axis `i` (0 approach, 1 closing, 2 height) as a unit vector.
    pub fn axis(&self, i: usize) -> [f32; 3] {
        [
            self.rotation[0][i],
            self.rotation[1][i],
            self.rotation[2][i],
        ]
    }

    /// GraspNet's 17 floats: score, width, height, depth, rotation (9, row-major),
    /// translation (3), object id.
    pub fn to_graspnet_array(&self) -> [f32; GRASP_ARRAY_LEN] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            self.score,
            self.width,
            self.height,
            self.depth,
            r[0][0],
            r[0][1],
            r[0][2],
            r[1][0],
            r[1][1],
            r[1][2],
            r[2][0],
            r[2][1],
            r[2][2],
            t[0],
            t[1],
            t[2],
            self.object_id as f32,
        ]
    }

    /// A grasp from graspnetAPI's 17 floats (score, width, height, depth, R row-major, t, object
    /// id), the inverse of [`Grasp::to_graspnet_array`]. The fields the array does not carry are
    /// derived: friction = 1.1 - score (GraspNet's convention), contacts at the grasp point
    /// (unknown). Refuses non-finite values, a rotation that is not one, and a negative width
    /// or depth (bytes from the network are untrusted).
    pub fn from_graspnet_array(a: &[f32; GRASP_ARRAY_LEN]) -> Result<Grasp, GraspArrayError> {
        if a.iter().any(|v| !v.is_finite()) {
            return Err(GraspArrayError::NotFinite);
        }
        let rotation: [[f32; 3]; 3] =
            std::array::from_fn(|r| std::array::from_fn(|c| a[4 + 3 * r + c]));
        let mut worst = 0.0f32;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| rotation[k][i] * rotation[k][j]).sum();
                worst = worst.max((dot - if i == j { 1.0 } else { 0.0 }).abs());
            }
        }
        let r = &rotation;
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if worst > 1e-3 || (det - 1.0).abs() > 1e-3 {
            return Err(GraspArrayError::NotARotation {
                orthonormality: worst,
                determinant: det,
            });
        }
        if a[1] < 0.0 || a[3] < 0.0 || a[2] <= 0.0 {
            return Err(GraspArrayError::BadSize {
                width: a[1],
                height: a[2],
                depth: a[3],
            });
        }
        let friction = 1.1 - a[0];
        let t = [a[13], a[14], a[15]];
        Ok(Grasp {
            score: a[0],
            friction,
            required_friction: friction,
            quality: a[0],
            width: a[1],
            contact_width: a[1],
            height: a[2],
            depth: a[3],
            rotation,
            translation: t,
            contacts: [t, t],
            object_id: a[16] as i32,
        })
    }

    /// The fingertip centres, `t + R [depth, -+(width/2 + 0.002), 0]` as GraspNet plots them.
    pub fn fingertips(&self) -> [[f32; 3]; 2] {
        let off = 0.5 * self.width + 0.002;
        let at = |s: f32| {
            let mut p = self.translation;
            for (i, pi) in p.iter_mut().enumerate() {
                *pi += self.rotation[i][0] * self.depth + self.rotation[i][1] * s * off;
            }
            p
        };
        [at(-1.0), at(1.0)]
    }

    /// The same grasp expressed in another frame: `target_from_this` maps this grasp's frame
    /// to the target frame (e.g. the hand-eye transform `base_from_camera`).
    pub fn transformed(&self, target_from_this: &Pose4) -> Grasp {
        let m = to_matrix4(target_from_this);
        let rot = m.fixed_view::<3, 3>(0, 0).into_owned();
        let r = Matrix3::from_fn(|i, j| self.rotation[i][j] as f64);
        let nr = rot * r;
        let tp = |p: [f32; 3]| {
            let q = m * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            [q.x as f32, q.y as f32, q.z as f32]
        };
        let mut g = self.clone();
        g.rotation = std::array::from_fn(|i| std::array::from_fn(|j| nr[(i, j)] as f32));
        g.translation = tp(self.translation);
        g.contacts = [tp(self.contacts[0]), tp(self.contacts[1])];
        g
    }

    /// The Panda pose in this grasp's frame: `R_hand = [-g_z, g_y, g_x]`, TCP at the pad centre
    /// (`depth - pad_length/2` along the approach), `panda_hand` `tcp_offset` behind the TCP.
    pub fn panda_pose(&self, hand: &PandaHand) -> PandaPose {
        let gx = Vector3::from(self.axis(0)).cast::<f64>();
        let gy = Vector3::from(self.axis(1)).cast::<f64>();
        let gz = Vector3::from(self.axis(2)).cast::<f64>();
        let r_hand = Matrix3::from_columns(&[-gz, gy, gx]);
        let t = Vector3::from(self.translation).cast::<f64>();
        let tcp = t + gx * hand.tcp_depth(self.depth) as f64;
        let flange = tcp - gx * hand.tcp_offset as f64;
        PandaPose {
            hand: pose_from(&r_hand, &flange),
            tcp: pose_from(&r_hand, &tcp),
            width: self.width,
        }
    }
}

/// GraspNet's base frame of an approach `ax` (unit): `ay = (-ax.y, ax.x, 0)` normalised
/// (`(0, 1, 0)` when zero), `az = ax x ay`. Returns `(ay, az)`.
pub fn approach_basis(ax: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    let mut ay = [-ax[1], ax[0], 0.0];
    let n = (ay[0] * ay[0] + ay[1] * ay[1]).sqrt();
    if n < 1e-6 {
        ay = [0.0, 1.0, 0.0];
    } else {
        ay = [ay[0] / n, ay[1] / n, 0.0];
    }
    let az = cross(ax, ay);
    (ay, az)
}

/// GraspNet's rotation `R = [ax, ay, az] Rx(angle)`, row-major (columns: approach, closing,
/// height).
pub fn graspnet_rotation(ax: [f32; 3], angle: f32) -> [[f32; 3]; 3] {
    let (ay0, az0) = approach_basis(ax);
    let (s, c) = angle.sin_cos();
    let ay = lin(ay0, c, az0, s);
    let az = lin(ay0, -s, az0, c);
    std::array::from_fn(|i| [ax[i], ay[i], az[i]])
}

/// Row-major array to a nalgebra matrix.
pub fn to_matrix4(p: &Pose4) -> Matrix4<f64> {
    Matrix4::from_fn(|i, j| p[i][j])
}

/// A pose from a rotation and a translation.
pub fn pose_from(r: &Matrix3<f64>, t: &Vector3<f64>) -> Pose4 {
    let mut p = IDENTITY_POSE;
    for i in 0..3 {
        for j in 0..3 {
            p[i][j] = r[(i, j)];
        }
        p[i][3] = t[i];
    }
    p
}

/// A row-major 16-array (the wire form of a pose) as a 4x4 pose.
pub fn pose4(m: &[f64; 16]) -> Pose4 {
    std::array::from_fn(|r| std::array::from_fn(|c| m[r * 4 + c]))
}

/// Position and unit quaternion `[x, y, z, w]` of a pose (its rotation block re-orthonormalised).
pub fn position_quaternion(p: &Pose4) -> ([f64; 3], [f64; 4]) {
    let r = Matrix3::from_fn(|i, j| p[i][j]);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    ([p[0][3], p[1][3], p[2][3]], [q.i, q.j, q.k, q.w])
}

/// Whether every entry of a pose is finite and its rotation block is a proper rotation.
pub fn is_rigid(p: &Pose4) -> bool {
    if p.iter().flatten().any(|v| !v.is_finite()) {
        return false;
    }
    let r = Matrix3::from_fn(|i, j| p[i][j]);
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    err < 1e-3 && (r.determinant() - 1.0).abs() < 1e-3 && p[3] == [0.0, 0.0, 0.0, 1.0]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vec3::{dot, normalise};

    fn array(width: f32) -> [f32; GRASP_ARRAY_LEN] {
        let mut a = [0.0; GRASP_ARRAY_LEN];
        a[0] = 0.9;
        a[1] = width;
        a[2] = 0.02;
        a[3] = 0.02;
        for i in 0..3 {
            a[4 + 4 * i] = 1.0;
        }
        a[15] = 0.5;
        a[16] = -1.0;
        a
    }

    #[test]
    fn the_array_round_trips_through_a_grasp() {
        let a = array(0.05);
        assert_eq!(
            Grasp::from_graspnet_array(&a).unwrap().to_graspnet_array(),
            a
        );
        let mut bad = a;
        bad[4] = 2.0;
        let err = Grasp::from_graspnet_array(&bad).unwrap_err();
        assert!(err.to_string().contains("not a rotation"), "{err}");
        bad = a;
        bad[13] = f32::NAN;
        assert_eq!(
            Grasp::from_graspnet_array(&bad),
            Err(GraspArrayError::NotFinite)
        );
        bad = a;
        bad[4] = -1.0; // a reflection
        assert!(matches!(
            Grasp::from_graspnet_array(&bad),
            Err(GraspArrayError::NotARotation { .. })
        ));
        bad = a;
        bad[1] = -0.01;
        assert!(matches!(
            Grasp::from_graspnet_array(&bad),
            Err(GraspArrayError::BadSize { .. })
        ));
    }

    #[test]
    fn rotation_is_proper_and_starts_at_the_approach() {
        for &ax in &[
            [0.0, 0.0, 1.0],
            normalise([0.2, -0.4, 0.9]),
            [1.0, 0.0, 0.0],
        ] {
            for k in 0..12 {
                let r = graspnet_rotation(ax, k as f32 * std::f32::consts::PI / 12.0);
                let col = |j: usize| [r[0][j], r[1][j], r[2][j]];
                assert!((dot(col(0), ax) - 1.0).abs() < 1e-5);
                assert!(dot(col(0), col(1)).abs() < 1e-5 && dot(col(1), col(2)).abs() < 1e-5);
                let c = cross(col(0), col(1));
                assert!((dot(c, col(2)) - 1.0).abs() < 1e-5, "right-handed");
            }
        }
    }
}
