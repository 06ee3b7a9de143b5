//! A second judge of grasps, written after the rules of GraspNet-1Billion's evaluation
//! (graspnetAPI's `graspnet_eval.py` and `utils/eval_utils.py`, REFERENCE.md §2), so that the
//! planner is not judged only by the simulator of [`crate::trial`], which shares its modelling
//! choices (pads, links, soft contact patches). The rules, for one grasp on one target:
//!
//! 1. **The scene as points**: every object's surface sampled and voxel-averaged at 8 mm
//!    ([`VOXEL`]; GraspNet voxel-samples each model's points at 0.008), the table (the objects
//!    named [`TABLE_NAME`]) likewise; cropped to the target object's bounding box grown by
//!    [`OUTLIER`] (5 cm) on every side.
//! 2. **Which object**: the grasp belongs to the object whose sampled point lies nearest to its
//!    translation (the table is never one); a grasp that belongs to another object fails.
//! 3. **The gripper as boxes** (gripper frame: x approach, y closing, z height; GraspNet's
//!    collision model, not the Panda's): two fingers [`FINGER_WIDTH`] (1 cm) thick beside the
//!    opening, from [`DEPTH_BASE`] (2 cm) behind the grasp point to the fingertip depth, and a
//!    bottom plate 1 cm thick behind that, all [`HEIGHT`] (2 cm) high. Any scene point inside
//!    them is a collision; fewer than [`EMPTY_THRESHOLD`] (10) points between the fingers is an
//!    empty grasp.
//! 4. **Contacts** (dexnet's `close_fingers`, without its approach check as GraspNet sets it):
//!    each jaw closes from its end of the opening at the fingertip depth, along the closing
//!    axis, over the whole opening, and touches the target **object's** surface first hit; the
//!    normal is that surface's. Both must touch, and (this project's tasks are parts) both on
//!    the target part.
//! 5. **Score**: the smallest rung of the friction ladder 0.2 .. 1.2 at which the two contacts
//!    are in force closure (inward normals within the friction cone of the contact line), as
//!    GraspNet descends the ladder from 1.2; a grasp not in closure at 1.2 fails.
//!
//! What it does not model, unlike [`crate::trial`]: the Panda's real finger shape and its body
//! (GraspNet's box fingers are 1 cm by 2 cm, the bottom plate stands for the hand), the
//! approach path, soft contact patches (one point per jaw), and anything thinner than its
//! 8 mm sampling (a point cloud that sparse lets a finger pass through a thin wall).

use crate::trial::{SceneHit, SimScene, TargetPart};
use gasflow_hand::friction::{ladder_mu, required_friction};
use gasflow_hand::grasp::Grasp;
use gasflow_hand::vec3::{dot, norm, sub};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Voxel edge of the sampled scene, metres (GraspNet: 0.008).
pub const VOXEL: f32 = 0.008;
/// The workspace: the target object's bounding box grown by this, metres (GraspNet: 0.05).
pub const OUTLIER: f32 = 0.05;
/// Fewer scene points between the fingers is an empty grasp (GraspNet: 10).
pub const EMPTY_THRESHOLD: usize = 10;
/// GraspNet's finger thickness along the closing axis, metres.
pub const FINGER_WIDTH: f32 = 0.01;
/// How far behind the grasp point the fingers begin, metres.
pub const DEPTH_BASE: f32 = 0.02;
/// The gripper's height, metres.
pub const HEIGHT: f32 = 0.02;
/// Objects of this name are the environment: sampled as obstacles, never a grasp's object.
pub const TABLE_NAME: &str = "table";

/// Surface samples this far apart before the voxel average, metres (a quarter voxel: every
/// voxel a surface crosses gets points).
const SAMPLE_SPACING: f32 = VOXEL / 4.0;

/// Why the rules refuse a grasp.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum RulesFailure {
    /// The nearest object to the grasp point is another one.
    OtherObject { object: String },
    /// Scene points inside a finger or the bottom plate.
    Collision { points: usize, with: String },
    /// Too few points between the fingers.
    Empty { points: usize },
    /// A jaw closes on nothing of the target object.
    NoContact,
    /// A contact lies on another part of the target object.
    OffPart,
    /// Not in force closure at the ladder's top (1.2).
    NoForceClosure { required: f32 },
}

impl std::fmt::Display for RulesFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RulesFailure::OtherObject { object } => {
                write!(f, "the grasp point lies nearest to {object}")
            }
            RulesFailure::Collision { points, with } => {
                write!(
                    f,
                    "collision: {points} points of {with} inside the gripper boxes"
                )
            }
            RulesFailure::Empty { points } => write!(
                f,
                "empty: {points} points between the fingers (fewer than {EMPTY_THRESHOLD})"
            ),
            RulesFailure::NoContact => write!(f, "a jaw closes on nothing of the target"),
            RulesFailure::OffPart => write!(f, "a contact is off the target part"),
            RulesFailure::NoForceClosure { required } => {
                write!(f, "needs friction {required:.2}, over the ladder's 1.2")
            }
        }
    }
}

/// The rules' verdict on one grasp.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RulesOutcome {
    /// The rung of the friction ladder the grasp holds from (GraspNet's score), when it passes.
    pub score_mu: Option<f32>,
    pub failure: Option<RulesFailure>,
    /// The two jaws' contacts (left = -y first), when both touch the target.
    pub contacts: Option<[SceneHit; 2]>,
}

impl RulesOutcome {
    /// Success at friction `mu`: every rule passes and the score is at most `mu`.
    pub fn success_at(&self, mu: f32) -> bool {
        self.score_mu.is_some_and(|s| s <= mu + 1e-5)
    }
}

/// The rules set up for one target of one scene: the sampled points, cropped.
pub struct GraspNetRules<'a> {
    scene: &'a SimScene,
    target: TargetPart,
    /// Voxel-averaged surface points of every object but the environment, and their object.
    objects: Vec<([f32; 3], usize)>,
    /// Every sampled point (objects and environment) within the workspace, and its object.
    workspace: Vec<([f32; 3], usize)>,
}

impl<'a> GraspNetRules<'a> {
    /// Samples the scene's surfaces for judging grasps on `target`.
    pub fn new(scene: &'a SimScene, target: TargetPart) -> GraspNetRules<'a> {
        let (lo, hi) = scene.bounds(target.object);
        let lo = lo.map(|v| v - OUTLIER);
        let hi = hi.map(|v| v + OUTLIER);
        let inside = |p: &[f32; 3]| (0..3).all(|i| p[i] > lo[i] && p[i] < hi[i]);
        let mut objects = Vec::new();
        let mut workspace = Vec::new();
        for object in 0..scene.len() {
            let environment = scene.name(object) == TABLE_NAME;
            for p in voxel_surface(scene, object, &lo, &hi, environment) {
                if !environment {
                    objects.push((p, object));
                }
                if inside(&p) {
                    workspace.push((p, object));
                }
            }
        }
        GraspNetRules {
            scene,
            target,
            objects,
            workspace,
        }
    }

    /// Judges one grasp (in the scene's frame).
    pub fn judge(&self, g: &Grasp) -> RulesOutcome {
        let fail = |failure| RulesOutcome {
            score_mu: None,
            failure: Some(failure),
            contacts: None,
        };
        let t = g.translation;
        let nearest = self
            .objects
            .iter()
            .min_by(|a, b| norm(sub(a.0, t)).total_cmp(&norm(sub(b.0, t))))
            .map(|&(_, o)| o);
        if let Some(o) = nearest.filter(|&o| o != self.target.object) {
            return fail(RulesFailure::OtherObject {
                object: self.scene.name(o).to_string(),
            });
        }
        let axes = [g.axis(0), g.axis(1), g.axis(2)];
        let hw = 0.5 * g.width;
        let mut inner = 0;
        let mut hits: HashMap<usize, usize> = HashMap::new();
        for &(p, object) in &self.workspace {
            let d = sub(p, t);
            let (x, y, z) = (dot(d, axes[0]), dot(d, axes[1]), dot(d, axes[2]));
            if z.abs() >= 0.5 * HEIGHT {
                continue;
            }
            let along = x > -DEPTH_BASE && x < g.depth;
            let beside = y.abs() > hw && y.abs() < hw + FINGER_WIDTH;
            let bottom = x < -DEPTH_BASE && x > -DEPTH_BASE - FINGER_WIDTH;
            if (along && beside) || (bottom && y.abs() < hw + FINGER_WIDTH) {
                *hits.entry(object).or_default() += 1;
            } else if along && y.abs() <= hw {
                inner += 1;
            }
        }
        if let Some((&object, _)) = hits.iter().max_by_key(|(o, n)| (**n, usize::MAX - **o)) {
            return fail(RulesFailure::Collision {
                points: hits.values().sum(),
                with: self.scene.name(object).to_string(),
            });
        }
        if inner < EMPTY_THRESHOLD {
            return fail(RulesFailure::Empty { points: inner });
        }
        // Each jaw from its end of the opening at the fingertips, towards the other.
        let tip = |s: f32| {
            let mut w = t;
            for (i, wi) in w.iter_mut().enumerate() {
                *wi += g.depth * axes[0][i] + s * hw * axes[1][i];
            }
            w
        };
        let mut contacts = Vec::with_capacity(2);
        for sign in [-1.0f32, 1.0] {
            let dir = axes[1].map(|v| -sign * v);
            match self
                .scene
                .cast_ray_on(self.target.object, tip(sign), dir, g.width)
            {
                Some(mut h) => {
                    if dot(h.normal, dir) > 0.0 {
                        h.normal = h.normal.map(|v| -v);
                    }
                    contacts.push(h);
                }
                None => return fail(RulesFailure::NoContact),
            }
        }
        let (l, r) = (contacts[0], contacts[1]);
        if !(self.target.matches(&l) && self.target.matches(&r)) {
            return RulesOutcome {
                contacts: Some([l, r]),
                ..fail(RulesFailure::OffPart)
            };
        }
        let required =
            required_friction(l.point, l.normal.map(|v| -v), r.point, r.normal.map(|v| -v));
        RulesOutcome {
            score_mu: ladder_mu(required),
            failure: ladder_mu(required)
                .is_none()
                .then_some(RulesFailure::NoForceClosure { required }),
            contacts: Some([l, r]),
        }
    }
}

/// Object `object`'s surface sampled every [`SAMPLE_SPACING`] and averaged per [`VOXEL`] cube.
/// The environment (a 1 m table) is sampled only within `lo`..`hi`, where the rules look at it.
fn voxel_surface(
    scene: &SimScene,
    object: usize,
    lo: &[f32; 3],
    hi: &[f32; 3],
    crop: bool,
) -> Vec<[f32; 3]> {
    let mut cells: HashMap<[i32; 3], ([f64; 3], u32)> = HashMap::new();
    let mut order = Vec::new();
    for [a, b, c] in scene.triangles(object) {
        let (e1, e2) = (sub(b, a), sub(c, a));
        let n1 = (norm(e1) / SAMPLE_SPACING).ceil().max(1.0) as usize;
        let n2 = (norm(e2) / SAMPLE_SPACING).ceil().max(1.0) as usize;
        for i in 0..=n1 {
            for j in 0..=n2 {
                let (s, u) = (i as f32 / n1 as f32, j as f32 / n2 as f32);
                if s + u > 1.0 + 1e-6 {
                    continue;
                }
                let p = [0, 1, 2].map(|k| a[k] + s * e1[k] + u * e2[k]);
                if crop && !(0..3).all(|k| p[k] > lo[k] && p[k] < hi[k]) {
                    continue;
                }
                let key = p.map(|v| (v / VOXEL).floor() as i32);
                let e = cells.entry(key).or_insert_with(|| {
                    order.push(key);
                    ([0.0; 3], 0)
                });
                for k in 0..3 {
                    e.0[k] += p[k] as f64;
                }
                e.1 += 1;
            }
        }
    }
    order
        .iter()
        .map(|key| {
            let (s, n) = cells[key];
            s.map(|v| (v / n as f64) as f32)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{box_mesh, table_mesh};
    use gasflow_hand::grasp::IDENTITY_POSE;

    /// A 4 x 4 x 4 cm box on a table (its top at z = 0), world frame.
    fn scene() -> SimScene {
        SimScene::new(&[
            table_mesh(IDENTITY_POSE),
            box_mesh("box", [0.04, 0.04, 0.04], IDENTITY_POSE),
        ])
        .expect("valid meshes")
    }

    /// The box, the target of every test.
    const THE_BOX: TargetPart = TargetPart {
        object: 1,
        part: None,
    };

    /// A grasp from straight above (approach -z), closing along y, at height `z`.
    fn top_grasp(width: f32, depth: f32, z: f32) -> Grasp {
        Grasp {
            score: 1.0,
            friction: 0.2,
            required_friction: 0.0,
            quality: 1.0,
            width,
            contact_width: 0.04,
            height: 0.02,
            depth,
            // Columns: approach -z, closing y, height x.
            rotation: [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]],
            translation: [0.0, 0.0, z],
            contacts: [[0.0, -0.02, z - depth], [0.0, 0.02, z - depth]],
            object_id: -1,
        }
    }

    #[test]
    fn a_square_grasp_across_a_box_holds_at_the_lowest_rung() {
        let s = scene();
        let rules = GraspNetRules::new(&s, THE_BOX);
        let o = rules.judge(&top_grasp(0.06, 0.02, 0.04));
        assert_eq!(o.failure, None, "{o:?}");
        assert_eq!(o.score_mu, Some(0.2));
        let [l, r] = o.contacts.expect("contacts");
        assert!((l.point[1] + 0.02).abs() < 1e-4 && (r.point[1] - 0.02).abs() < 1e-4);
    }

    #[test]
    fn fingers_in_the_box_or_the_table_collide_and_air_is_empty() {
        let s = scene();
        let rules = GraspNetRules::new(&s, THE_BOX);
        // Narrower than the box: the fingers stand in it.
        let o = rules.judge(&top_grasp(0.03, 0.02, 0.04));
        assert!(
            matches!(&o.failure, Some(RulesFailure::Collision { with, .. }) if with == "box"),
            "{o:?}"
        );
        // Deep enough that the fingertips go 1 cm into the table.
        let o = rules.judge(&top_grasp(0.06, 0.05, 0.04));
        assert!(
            matches!(&o.failure, Some(RulesFailure::Collision { with, .. }) if with == TABLE_NAME),
            "{o:?}"
        );
        // 5 cm above the box: nothing between the fingers.
        let o = rules.judge(&top_grasp(0.06, 0.01, 0.1));
        assert!(
            matches!(o.failure, Some(RulesFailure::Empty { .. })),
            "{o:?}"
        );
        assert!(!o.success_at(1.2));
    }

    #[test]
    fn a_grasp_nearest_another_object_is_not_the_targets() {
        // The table is never a grasp's object; a second box is.
        let mut pose = IDENTITY_POSE;
        pose[0][3] = 0.2;
        let objects = [
            table_mesh(IDENTITY_POSE),
            box_mesh("box", [0.04, 0.04, 0.04], IDENTITY_POSE),
            box_mesh("other", [0.04, 0.04, 0.04], pose),
        ];
        let two = SimScene::new(&objects).expect("valid meshes");
        let rules = GraspNetRules::new(&two, THE_BOX);
        let mut g = top_grasp(0.06, 0.02, 0.04);
        assert_eq!(rules.judge(&g).failure, None);
        g.translation[0] = 0.2;
        assert!(matches!(
            rules.judge(&g).failure,
            Some(RulesFailure::OtherObject { object }) if object == "other"
        ));
    }

    #[test]
    fn a_tilted_grasp_needs_the_friction_of_its_tilt() {
        let s = scene();
        let rules = GraspNetRules::new(&s, THE_BOX);
        // Turn the closing axis 35 degrees about the approach (z): the jaws meet the box's
        // faces 35 degrees off their normals, mu tan 35 = 0.70 -> the 0.8 rung.
        let a = 35f32.to_radians();
        let (c, sn) = (a.cos(), a.sin());
        let mut g = top_grasp(0.075, 0.02, 0.04);
        // Columns approach (0,0,-1), closing (-sin, cos, 0), height (cos, sin, 0)... as rows:
        g.rotation = [[0.0, -sn, c], [0.0, c, sn], [-1.0, 0.0, 0.0]];
        let o = rules.judge(&g);
        assert_eq!(o.score_mu, Some(0.8), "{o:?}");
        assert!(!o.success_at(0.6) && o.success_at(0.8));
    }
}
