//! The grasp planner: depth + mask + intrinsics -> the best parallel-jaw grasps whose contacts
//! lie on the masked area, checked against the whole scene.
//!
//! 1. Back-project the depth image, voxel-downsample (target = masked pixels, kept apart).
//! 2. Sample grasp points on the target, one per `sample_spacing` cube, at most `num_samples`.
//! 3. At each: PCA normal; approaches = the camera ray, GraspNet views within
//!    `approach_cone_deg` of it, and the inverted normal; 12 in-plane angles; 5 depths.
//! 4. Close the jaws on the cloud ([`crate::candidate_search`], [`crate::jaw_contacts`]):
//!    empty, too wide, contact off the mask, finger collision, hand body / approach corridor
//!    collision (coarse cloud), force closure over the friction ladder.
//! 5. Rank, NMS (3 cm, 30 degrees), keep the top K, express in camera and robot base frames.

use crate::candidate_search::plan_on_cloud;
use crate::free_space::FreeSpace;
use crate::jaw_contacts::Rejection;
use crate::nms::non_maximum_suppression;
use crate::point_cloud::{CloudParams, SceneCloud, build_scene_cloud};
use crate::support_plane::{SupportParams, SupportPlane, find_support_plane};
use crate::voxel_grid::{CellMap, cell_key, cell_of};
use gasflow_hand::frame::{DepthImage, Intrinsics, Mask};
use gasflow_hand::grasp::{Grasp, IDENTITY_POSE, PandaPose, Pose4, is_rigid};
use gasflow_hand::panda_hand::PandaHand;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The fingertip depth square to the support plane puts the fingers exactly `support_gap`
/// above it; their lowest point, recomputed through the hand's boxes, may come out a rounding
/// error lower. It counts as touching only this far below, metres (a tenth of the depth
/// image's resolution). Without it, most grasps square to the table were refused: on the
/// custom scenes every fork grip that failed.
pub(crate) const SUPPORT_TOLERANCE: f32 = 1e-4;

/// Every parameter of the planner. Defaults follow GraspNet (REFERENCE.md §2, §4) where it has
/// a value: 300 views, 12 angles, depths 0.005..0.04 m, the friction ladder up to 1.2, empty
/// below 10 points, NMS 3 cm / 30 degrees; the rest are this planner's own choices.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Voxel edge of the scene cloud, metres (0.004).
    pub voxel_size: f32,
    /// Voxel edge of the coarse cloud checked against the hand body, metres (0.01).
    pub coarse_voxel_size: f32,
    /// Depth readings outside [min_depth, max_depth] metres are ignored (0.1, 2.5).
    pub min_depth: f32,
    pub max_depth: f32,
    /// Back-project pixels at most this far apart on the target's surface, metres: every n-th
    /// pixel in each direction, n = this x fx / the target's median depth rounded down, at
    /// least 1 (0.0025: at 640 x 360 every pixel beyond 0.4 m, at 1280 x 720 every second one
    /// up to 0.8 m, so that the cloud, and the time it takes, do not depend on the camera's
    /// resolution; 0: every pixel). Chosen on the generated scenes at 1280 x 720
    /// (`gasflow bench grasp --scenes 20`): 0 and 0.002 give the same top-1 (98.3 %) at 0.30 and
    /// 0.27 s of CPU / 2 a plan, 0.0025 gives it at 0.17 s (the 640 x 360 time), 0.003 loses
    /// two tasks (95.0 %).
    pub cloud_spacing: f32,
    /// Neighbourhood radius of the PCA normals, metres (0.012).
    pub normal_radius: f32,
    /// Fewest neighbours for a normal (6).
    pub normal_min_neighbours: usize,
    /// Grasp points: at most this many target points (128) ...
    pub num_samples: usize,
    /// ... at most one per cube of this edge, metres (0.01).
    pub sample_spacing: f32,
    /// Seed of the sample choice (0).
    pub seed: u64,
    /// GraspNet views on the Fibonacci sphere (300).
    pub num_views: usize,
    /// Approaches within this angle of the camera ray, degrees (30).
    pub approach_cone_deg: f32,
    /// The inverted normal is tried when within this angle of the camera ray, degrees (60).
    pub normal_cone_deg: f32,
    /// In-plane angles k pi / n (12).
    pub num_angles: usize,
    /// Fingertip depths beyond the grasp point, metres (0.005, 0.01, 0.02, 0.03, 0.04):
    /// GraspNet's grid plus 0.005, so the fingertips can stop just above the table on low and
    /// flat parts (custom-set scenes: top-1 69.2 -> 74.2 %, AP 0.346 -> 0.401; synthetic
    /// 93.3 -> 95.0 %; about 12 % more CPU per plan).
    pub depths: Vec<f32>,
    /// A contact's own observed normal replaces the swept envelope's when it is within this
    /// angle of the finger's outward direction, degrees (75).
    pub contact_facing_deg: f32,
    /// Find the support plane (the table: RANSAC on the points off the mask, see
    /// [`crate::support_plane`]). Its points (masked or not: the support is never the thing
    /// grasped), those within `support_gap` of it, are then the plane: the fingers are checked
    /// against the plane itself (fitted on thousands of points, known far better than
    /// `collision_margin`), and they are not sampled. Also approach square to it where that is
    /// within `normal_cone_deg` of the camera ray, with one more fingertip depth that stops
    /// the fingers just above it: a part lying flat, a few millimetres high (a fork's grip),
    /// is pinched from straight above or not at all (true).
    pub support_approach: bool,
    /// The support plane's points are those within this distance of it, or 3 x its noise
    /// where more (up to `voxel_size`); the fingers stay above that band, metres (0.002: twice
    /// the depth image's resolution).
    pub support_gap: f32,
    /// Soft pads touch every point within this distance of their first touch (the
    /// simulator's contact patch, `sim::CONTACT_PATCH`), metres (0.002): the friction needed is
    /// the least over pairs of observed patch points, where that is less than the contacts'
    /// (0: the two contacts only). A patch point's normal is its own where that faces the
    /// finger, else the swept envelope's, as for the contacts: on a flat part's straight edges
    /// (a fork's grip, whose normals are the top face's) the extremes may lie anywhere along
    /// the pad, and only pairs across the edge show that it is square.
    pub contact_patch: f32,
    /// A hand point this far behind the observed surface is in unseen space, metres (0.01).
    pub occlusion_margin: f32,
    /// Ranking: a grasp loses this much quality per margin its fingers reach behind the
    /// observed surface (the friction scale: 0.1 = needing 0.1 more mu; 0: none).
    pub hidden_penalty: f32,
    /// Ranking: a grasp loses this much quality per contact that lies above its pad, so that
    /// only the swept-surface model carries it down to the pad (0.1). Where the camera could
    /// not see that the object goes on down (a mug handle's round tube, a body behind it), the
    /// pad may meet something else: custom scenes 90.6 -> 91.2 % (a mug handle), synthetic
    /// 96.7 -> 98.3 %.
    pub swept_penalty: f32,
    /// A depth pixel without a reading takes the nearest reading within this distance for the
    /// unseen-space test, metres at the frame's median depth, rounded to whole pixels (0.006:
    /// 3 pixels at 640 x 360 with half-Kinect intrinsics at 0.6 m, 6 at 1280 x 720): such holes
    /// lie on silhouettes, where the surface is.
    pub occlusion_hole: f32,
    /// The fingers are grown by this on every side for the collision test, metres (0.003).
    pub collision_margin: f32,
    /// Contacts may lie up to this far outside the mask, metres at the target's median depth
    /// (on points inside the mask grown by that many pixels, rounded; grasps are still sampled
    /// on the mask itself), for masks (predicted ones) that stop short of the object's outline
    /// where the jaws touch (0: strictly inside).
    pub mask_tolerance: f32,
    /// Free space each finger needs beside the object, metres (0.005).
    pub clearance: f32,
    /// ... or what the opening leaves, down to this, where the object is too wide for
    /// `clearance`; the collision margin then shrinks to the clearance less half of this,
    /// metres (0.0015). Custom scenes: a 8.8 cm ball, pinched on a 7.7 cm chord, 0 -> 5 of 9
    /// (1 mm: its pads hit it; 2 mm and more: it needs mu 0.61-0.69).
    pub min_clearance: f32,
    /// Fewer points between the fingers is an empty grasp (10, graspnetAPI).
    pub empty_threshold: usize,
    /// Candidates needing more friction than this are dropped (1.2, the ladder's top).
    pub max_friction: f32,
    /// NMS translation threshold, metres (0.03).
    pub nms_translation: f32,
    /// NMS rotation threshold, degrees (30).
    pub nms_rotation_deg: f32,
    /// Grasps returned (50: GraspNet's AP looks at the top 50).
    pub top_k: usize,
    /// Hand-eye calibration: the camera frame in the robot base frame, row-major 4x4 (identity).
    pub base_from_camera: Pose4,
    /// The hand.
    pub hand: PandaHand,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            voxel_size: 0.004,
            coarse_voxel_size: 0.01,
            min_depth: 0.1,
            max_depth: 2.5,
            cloud_spacing: 0.0025,
            normal_radius: 0.012,
            normal_min_neighbours: 6,
            num_samples: 128,
            sample_spacing: 0.01,
            seed: 0,
            num_views: 300,
            approach_cone_deg: 30.0,
            normal_cone_deg: 60.0,
            num_angles: 12,
            depths: vec![0.005, 0.01, 0.02, 0.03, 0.04],
            contact_facing_deg: 75.0,
            contact_patch: 0.002,
            support_approach: true,
            support_gap: 0.002,
            occlusion_margin: 0.01,
            occlusion_hole: 0.006,
            hidden_penalty: 0.1,
            swept_penalty: 0.1,
            collision_margin: 0.003,
            mask_tolerance: 0.0,
            clearance: 0.005,
            min_clearance: 0.0015,
            empty_threshold: 10,
            max_friction: 1.2,
            nms_translation: 0.03,
            nms_rotation_deg: 30.0,
            top_k: 50,
            base_from_camera: IDENTITY_POSE,
            hand: PandaHand::default(),
        }
    }
}

/// Why no grasp came back.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(
        "mask is {mask_width}x{mask_height} but the depth image is {depth_width}x{depth_height}"
    )]
    SizeMismatch {
        mask_width: u32,
        mask_height: u32,
        depth_width: u32,
        depth_height: u32,
    },
    #[error("{what} holds {len} values, expected width x height = {expected}")]
    BadBuffer {
        what: &'static str,
        len: usize,
        expected: usize,
    },
    #[error("intrinsics are not usable (fx, fy must be finite and positive): {0:?}")]
    BadIntrinsics(Intrinsics),
    #[error("invalid configuration: {0}")]
    BadConfig(String),
    #[error("the mask is empty: no grasp area was given")]
    EmptyMask,
    #[error("the depth image has no reading within {min_depth}..{max_depth} m")]
    NoDepth { min_depth: f32, max_depth: f32 },
    #[error("no valid depth inside the mask ({mask_pixels} masked pixels, none with depth)")]
    NoDepthInMask { mask_pixels: usize },
    #[error("no valid grasp: {0}")]
    NoValidCandidate(RejectionCounts),
}

/// How many candidates each test dropped.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectionCounts {
    pub samples: usize,
    pub no_normal: usize,
    pub candidates: usize,
    pub empty: usize,
    pub too_wide: usize,
    pub off_target: usize,
    pub collision: usize,
    pub no_force_closure: usize,
    pub occluded: usize,
    pub valid: usize,
}

impl std::fmt::Display for RejectionCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} candidates at {} grasp points ({} without a normal): {} empty, {} wider than the \
             gripper, {} with a contact off the mask, {} in collision, {} not in force closure, {} reaching into unseen space",
            self.candidates,
            self.samples,
            self.no_normal,
            self.empty,
            self.too_wide,
            self.off_target,
            self.collision,
            self.no_force_closure,
            self.occluded
        )
    }
}

impl RejectionCounts {
    pub(crate) fn add(&mut self, o: &RejectionCounts) {
        self.samples += o.samples;
        self.no_normal += o.no_normal;
        self.candidates += o.candidates;
        self.empty += o.empty;
        self.too_wide += o.too_wide;
        self.off_target += o.off_target;
        self.collision += o.collision;
        self.no_force_closure += o.no_force_closure;
        self.occluded += o.occluded;
        self.valid += o.valid;
    }
    pub(crate) fn count(&mut self, r: Rejection) {
        match r {
            Rejection::Empty => self.empty += 1,
            Rejection::TooWide => self.too_wide += 1,
            Rejection::OffTarget => self.off_target += 1,
            Rejection::Collision => self.collision += 1,
            Rejection::NoForceClosure => self.no_force_closure += 1,
        }
    }
}

/// One returned grasp in both frames and both conventions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedGrasp {
    /// GraspNet convention, camera frame.
    pub camera: Grasp,
    /// GraspNet convention, robot base frame (`base_from_camera * camera`).
    pub base: Grasp,
    /// Panda convention, camera frame.
    pub panda_camera: PandaPose,
    /// Panda convention, robot base frame.
    pub panda_base: PandaPose,
}

/// Time spent per stage, seconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanTimings {
    pub cloud: f64,
    pub candidates: f64,
    pub nms: f64,
    pub total: f64,
}

/// The planner's answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspSet {
    /// Best first, at most `top_k`.
    pub grasps: Vec<PlannedGrasp>,
    pub counts: RejectionCounts,
    pub cloud_points: usize,
    pub target_points: usize,
    pub timings: PlanTimings,
}

impl GraspSet {
    /// The camera-frame grasps as GraspNet arrays (N x 17).
    pub fn graspnet_arrays(&self) -> Vec<[f32; 17]> {
        self.grasps
            .iter()
            .map(|g| g.camera.to_graspnet_array())
            .collect()
    }
}

fn validate_frame(depth: &DepthImage, k: &Intrinsics) -> Result<(), PlanError> {
    check_len("depth", depth.data.len(), depth)?;
    if !k.is_valid() {
        return Err(PlanError::BadIntrinsics(*k));
    }
    Ok(())
}

fn validate_mask(depth: &DepthImage, mask: &Mask) -> Result<(), PlanError> {
    if mask.width != depth.width || mask.height != depth.height {
        return Err(PlanError::SizeMismatch {
            mask_width: mask.width,
            mask_height: mask.height,
            depth_width: depth.width,
            depth_height: depth.height,
        });
    }
    check_len("mask", mask.data.len(), depth)
}

/// A buffer of `len` values must hold one per pixel of `depth`.
fn check_len(what: &'static str, len: usize, depth: &DepthImage) -> Result<(), PlanError> {
    let expected = depth.width as usize * depth.height as usize;
    if len != expected {
        return Err(PlanError::BadBuffer {
            what,
            len,
            expected,
        });
    }
    Ok(())
}

impl PlannerConfig {
    /// Refuses settings the planner cannot work with (non-positive sizes, ranges the wrong way
    /// round, searches that would not end): at `gasflow check` time through the operator's
    /// build, and again before each plan.
    pub fn validate(&self) -> Result<(), PlanError> {
        validate_config(self)
    }
}

fn validate_config(cfg: &PlannerConfig) -> Result<(), PlanError> {
    let positive = |v: f32| v.is_finite() && v > 0.0;
    let bad = |s: &str| Err(PlanError::BadConfig(s.to_string()));
    if !positive(cfg.voxel_size) || !positive(cfg.coarse_voxel_size) {
        return bad("voxel_size and coarse_voxel_size must be positive");
    }
    if !positive(cfg.sample_spacing) || !positive(cfg.normal_radius) {
        return bad("sample_spacing and normal_radius must be positive");
    }
    if !(cfg.min_depth >= 0.0 && cfg.max_depth > cfg.min_depth) {
        return bad("need 0 <= min_depth < max_depth");
    }
    if cfg.depths.is_empty() || cfg.depths.iter().any(|&d| !d.is_finite()) {
        return bad("depths must be a non-empty list of finite values");
    }
    if cfg.num_angles == 0 || cfg.top_k == 0 || cfg.num_samples == 0 {
        return bad("num_angles, num_samples and top_k must be at least 1");
    }
    if !is_rigid(&cfg.base_from_camera) {
        return bad("base_from_camera must be a rigid 4x4 transform (last row 0 0 0 1)");
    }
    let h = &cfg.hand;
    let dims = [
        h.max_opening,
        h.finger_length,
        h.finger_height,
        h.pad_length,
        h.pad_thickness,
        h.pad_height,
        h.link_setback,
        h.link_thickness,
        h.link_height,
        h.body_length,
        h.body_width,
        h.body_height,
        h.approach_distance,
        h.tcp_offset,
    ];
    if !(positive(h.max_opening)
        && positive(h.finger_length)
        && positive(h.finger_height)
        && positive(h.pad_length)
        && positive(h.pad_height))
        || h.pad_length > h.finger_length
        || dims.iter().any(|&v| !(0.0..=0.5).contains(&v))
    {
        return bad(
            "hand dimensions must lie in 0..0.5 m (opening, finger length and height, pad length \
             and height > 0; the pad no longer than the finger)",
        );
    }
    // Bounds that keep the neighbour searches finite.
    if cfg.depths.iter().any(|d| d.abs() > 0.2) || cfg.normal_radius > 0.1 || cfg.voxel_size > 0.05
    {
        return bad(
            "depths must lie within 0.2 m, normal_radius within 0.1 m, voxel_size within 0.05 m",
        );
    }
    if !(0.0..=0.05).contains(&cfg.support_gap) || !(0.0..=0.05).contains(&cfg.contact_patch) {
        return bad("support_gap and contact_patch must lie in 0..0.05 m");
    }
    if !(0.0..=0.05).contains(&cfg.clearance) || !(0.0..=0.05).contains(&cfg.min_clearance) {
        return bad("clearance and min_clearance must lie in 0..0.05 m");
    }
    if !(0.0..=0.05).contains(&cfg.mask_tolerance) || !(0.0..=0.05).contains(&cfg.occlusion_hole) {
        return bad("mask_tolerance and occlusion_hole must lie in 0..0.05 m");
    }
    if [cfg.hidden_penalty, cfg.swept_penalty]
        .iter()
        .any(|p| !(0.0..=10.0).contains(p))
    {
        return bad("hidden_penalty and swept_penalty must lie in 0..10");
    }
    if !(0.0..=cfg.voxel_size).contains(&cfg.cloud_spacing) {
        return bad("cloud_spacing must lie in 0..voxel_size");
    }
    if cfg.num_angles > 360 || cfg.num_views > 100_000 || cfg.num_samples > 1_000_000 {
        return bad("num_angles <= 360, num_views <= 100000, num_samples <= 1000000");
    }
    Ok(())
}

/// Plans grasps on the masked area of a depth image. Both contacts of every returned grasp
/// project onto a masked pixel (of the mask grown by `mask_tolerance`, 0 by default). Never
/// panics on bad input: every failure is a [`PlanError`] that says why.
///
/// Several targets of one frame: [`PreparedFrame`] does the frame's own work once.
pub fn plan_grasps(
    depth: &DepthImage,
    mask: &Mask,
    k: &Intrinsics,
    cfg: &PlannerConfig,
) -> Result<GraspSet, PlanError> {
    let t0 = Instant::now();
    let frame = PreparedFrame::new(depth, k, cfg)?;
    let prepare = t0.elapsed().as_secs_f64();
    let mut set = frame.plan(mask, cfg)?;
    set.timings.cloud += prepare;
    set.timings.total += prepare;
    Ok(set)
}

/// A depth frame ready for planning on any number of its targets: what does not depend on the
/// mask (the unseen-space map with its holes filled) is done once.
pub struct PreparedFrame<'a> {
    depth: &'a DepthImage,
    k: Intrinsics,
    free_space: FreeSpace,
}

impl<'a> PreparedFrame<'a> {
    /// Checks the frame and the configuration and builds the frame's unseen-space map.
    pub fn new(
        depth: &'a DepthImage,
        k: &Intrinsics,
        cfg: &PlannerConfig,
    ) -> Result<PreparedFrame<'a>, PlanError> {
        validate_frame(depth, k)?;
        cfg.validate()?;
        let (lo, hi) = (cfg.min_depth, cfg.max_depth);
        // Hole filling reaches `occlusion_hole` at the frame's median depth.
        let hole_px = median_depth(depth, None, lo, hi, 7)
            .map_or(0, |z| pixels_at(cfg.occlusion_hole, k, z).round() as u32);
        let free_space = FreeSpace::new(
            depth,
            k,
            cfg.occlusion_margin,
            cfg.collision_margin,
            hole_px,
        );
        Ok(PreparedFrame {
            depth,
            k: *k,
            free_space,
        })
    }

    /// The frame's unseen-space map (holes filled).
    pub fn free_space(&self) -> &FreeSpace {
        &self.free_space
    }

    /// Plans grasps on one target of the frame (see [`plan_grasps`]).
    pub fn plan(&self, mask: &Mask, cfg: &PlannerConfig) -> Result<GraspSet, PlanError> {
        let t0 = Instant::now();
        let (depth, k) = (self.depth, &self.k);
        validate_mask(depth, mask)?;
        cfg.validate()?;
        let mask_pixels = mask.area();
        if mask_pixels == 0 {
            return Err(PlanError::EmptyMask);
        }
        let Some(target_depth) = median_depth(depth, Some(mask), cfg.min_depth, cfg.max_depth, 1)
        else {
            return Err(
                if median_depth(depth, None, cfg.min_depth, cfg.max_depth, 1).is_none() {
                    PlanError::NoDepth {
                        min_depth: cfg.min_depth,
                        max_depth: cfg.max_depth,
                    }
                } else {
                    PlanError::NoDepthInMask { mask_pixels }
                },
            );
        };
        let (cloud, grown) = target_cloud(depth, mask, k, cfg, target_depth);
        let mask = grown.as_ref().unwrap_or(mask);
        if cloud.is_empty() {
            return Err(PlanError::NoDepth {
                min_depth: cfg.min_depth,
                max_depth: cfg.max_depth,
            });
        }
        let target_points = cloud.target_count();
        if target_points == 0 {
            return Err(PlanError::NoDepthInMask { mask_pixels });
        }
        let t_cloud = t0.elapsed().as_secs_f64();

        let (grasps, counts) = plan_on_cloud(&cloud, Some(&self.free_space), cfg);
        let t_cand = t0.elapsed().as_secs_f64();

        // The guarantee: both contacts project onto masked pixels (holds by construction;
        // checked).
        let grasps: Vec<Grasp> = grasps
            .into_iter()
            .filter(|g| g.contacts.iter().all(|&c| k.projects_into(c, mask)))
            .collect();
        let kept = non_maximum_suppression(
            grasps,
            cfg.nms_translation,
            cfg.nms_rotation_deg.to_radians(),
            cfg.top_k,
        );
        if kept.is_empty() {
            return Err(PlanError::NoValidCandidate(counts));
        }
        let planned = kept
            .into_iter()
            .map(|g| {
                let base = g.transformed(&cfg.base_from_camera);
                PlannedGrasp {
                    panda_camera: g.panda_pose(&cfg.hand),
                    panda_base: base.panda_pose(&cfg.hand),
                    camera: g,
                    base,
                }
            })
            .collect();
        let total = t0.elapsed().as_secs_f64();
        Ok(GraspSet {
            grasps: planned,
            counts,
            cloud_points: cloud.len(),
            target_points,
            timings: PlanTimings {
                cloud: t_cloud,
                candidates: t_cand - t_cloud,
                nms: total - t_cand,
                total,
            },
        })
    }
}

/// How far behind the target's median depth the hand can touch anything, metres (a hand is
/// about 0.15 m long, and a target's far side lies behind its median).
const OUTLINE_REACH: f32 = 0.25;

impl PlannerConfig {
    /// How the cloud is built for a target at `target_depth` metres: the whole pixel stride
    /// that puts back-projected pixels at most `cloud_spacing` apart there, and the objects'
    /// outlines up to `OUTLINE_REACH` behind the target.
    pub fn cloud_params(&self, k: &Intrinsics, target_depth: f32) -> CloudParams {
        CloudParams {
            voxel_size: self.voxel_size,
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            pixel_stride: (pixels_at(self.cloud_spacing, k, target_depth) as u32).max(1),
            outline_max_depth: target_depth + OUTLINE_REACH,
        }
    }
}

/// The scene cloud the planner builds for `mask` (the examples' and debug tools' view of it).
pub fn scene_cloud_for(
    depth: &DepthImage,
    mask: &Mask,
    k: &Intrinsics,
    cfg: &PlannerConfig,
) -> SceneCloud {
    let z = median_depth(depth, Some(mask), cfg.min_depth, cfg.max_depth, 1).unwrap_or(1.0);
    target_cloud(depth, mask, k, cfg, z).0
}

/// The cloud for `mask`, its target at `target_depth` metres, and the area contacts must lie
/// in when it is more than the mask: the mask grown by `mask_tolerance`. The target (where
/// grasps are sampled, what the support plane lies under) stays the mask itself.
fn target_cloud(
    depth: &DepthImage,
    mask: &Mask,
    k: &Intrinsics,
    cfg: &PlannerConfig,
    target_depth: f32,
) -> (SceneCloud, Option<Mask>) {
    let mut cloud = build_scene_cloud(depth, mask, k, &cfg.cloud_params(k, target_depth));
    let grow = pixels_at(cfg.mask_tolerance, k, target_depth).round() as i32;
    if grow == 0 {
        return (cloud, None);
    }
    let grown = mask.grown(grow);
    for (allowed, p) in cloud.contact_allowed.iter_mut().zip(&cloud.points) {
        *allowed = *allowed || k.projects_into(*p, &grown);
    }
    (cloud, Some(grown))
}

/// Pixels that `metres` spans at depth `z` (the smaller focal length), in 0..=1000.
pub fn pixels_at(metres: f32, k: &Intrinsics, z: f32) -> f32 {
    let px = metres * k.fx.min(k.fy) / z.max(1e-3);
    if px.is_finite() {
        px.clamp(0.0, 1000.0)
    } else {
        0.0
    }
}

/// The median of the valid depth readings (metres; within `lo..=hi`) of the masked pixels, or
/// of every `step`-th pixel of the image without a mask; `None` when there is none.
pub fn median_depth(
    depth: &DepthImage,
    mask: Option<&Mask>,
    lo: f32,
    hi: f32,
    step: usize,
) -> Option<f32> {
    let (lo_mm, hi_mm) = ((lo * 1000.0).max(1.0), hi * 1000.0);
    let mut zs: Vec<u16> = depth
        .data
        .iter()
        .enumerate()
        .step_by(step.max(1))
        .filter(|&(i, &d)| {
            mask.is_none_or(|m| m.data[i] != 0) && (d as f32) >= lo_mm && (d as f32) <= hi_mm
        })
        .map(|(_, &d)| d)
        .collect();
    if zs.is_empty() {
        return None;
    }
    let mid = zs.len() / 2;
    Some(*zs.select_nth_unstable(mid).1 as f32 * 0.001)
}

/// The support plane under `cloud`'s target, fitted as the planner fits it (RANSAC on the points
/// off the mask, inliers within a voxel), whatever `support_approach` says.
pub fn support_plane_of(cloud: &SceneCloud, cfg: &PlannerConfig) -> Option<SupportPlane> {
    find_support_plane(
        &cloud.points,
        &cloud.is_target,
        &SupportParams {
            inlier_distance: cfg.voxel_size,
            min_fraction: 0.3,
            iterations: 200,
            seed: cfg.seed,
        },
    )
}

/// Points within this distance of `plane` are the plane: 3 sigma of its noise, at most the
/// fit's inlier distance (a voxel), at least `support_gap`.
pub fn support_band(plane: &SupportPlane, cfg: &PlannerConfig) -> f32 {
    (3.0 * plane.noise).min(cfg.voxel_size).max(cfg.support_gap)
}

/// Grasp points: target points, at most one per `sample_spacing` cube, a seeded random choice
/// of at most `num_samples` of them. A small target that yields fewer than half of
/// `num_samples` cubes is sampled per voxel instead, so thin parts (a handle) get enough.
pub fn sample_grasp_points(cloud: &SceneCloud, cfg: &PlannerConfig) -> Vec<usize> {
    sample_points_among(&cloud.points, &cloud.is_target, cfg)
}

/// [`sample_grasp_points`] among the points `eligible` marks.
pub fn sample_points_among(
    points: &[[f32; 3]],
    eligible: &[bool],
    cfg: &PlannerConfig,
) -> Vec<usize> {
    let mut seen: CellMap<()> = CellMap::default();
    let mut picks = Vec::new();
    for (i, p) in points.iter().enumerate() {
        if eligible[i] {
            let c = cell_of(*p, cfg.sample_spacing);
            if seen.insert(cell_key(c[0], c[1], c[2]), ()).is_none() {
                picks.push(i);
            }
        }
    }
    if picks.len() < cfg.num_samples / 2 {
        picks = (0..points.len()).filter(|&i| eligible[i]).collect();
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
    picks.shuffle(&mut rng);
    picks.truncate(cfg.num_samples);
    picks.sort_unstable();
    picks
}
