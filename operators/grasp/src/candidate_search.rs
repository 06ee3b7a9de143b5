//! The search for grasp candidates on a ready cloud: at every sampled grasp point, each
//! approach, in-plane angle and depth, the jaws close on the cloud ([`crate::jaw_contacts`]),
//! then a candidate must touch the target first, be in force closure, keep its fingers above
//! the support, keep the hand body free and stay out of space the camera could not see.
//! What survives is a [`Grasp`], ranked by [`grasp_quality`]; [`crate::planner`] does the rest
//! (NMS, frames, the top K).

use std::sync::OnceLock;

use gasflow_hand::friction::{MU_LADDER, ladder_mu, required_friction};
use gasflow_hand::grasp::{Grasp, approach_basis};
use gasflow_hand::panda_hand::PandaHand;
use gasflow_hand::vec3::{dot, normalise};
use rayon::prelude::*;

use crate::candidates::{approach_directions, fibonacci_views};
use crate::free_space::FreeSpace;
use crate::jaw_contacts::{
    Closing, ClosingParams, LocalPoint, Rejection, body_collides, close_jaws_at_depths,
};
use crate::normals::{pca_normal, pca_normal_among};
use crate::planner::{
    PlannerConfig, RejectionCounts, SUPPORT_TOLERANCE, sample_points_among, support_band,
    support_plane_of,
};
use crate::point_cloud::{SceneCloud, downsample};
use crate::support_plane::{SupportPlane, lowest_height};
use crate::voxel_grid::VoxelGrid;

/// Most observed points per contact patch the friction looks at.
const MAX_PATCH: usize = 12;

/// Candidates on a ready cloud (camera frame): every valid candidate (before NMS) and the
/// rejection counts. With `free_space`, hand points hidden behind observed surfaces are
/// refused.
pub fn plan_on_cloud(
    cloud: &SceneCloud,
    free_space: Option<&FreeSpace>,
    cfg: &PlannerConfig,
) -> (Vec<Grasp>, RejectionCounts) {
    let search = Search::new(cloud, free_space, cfg);
    let per_sample: Vec<(Vec<Grasp>, RejectionCounts)> = search
        .samples
        .par_iter()
        .map(|&si| search.grasps_at(si))
        .collect();
    let mut counts = RejectionCounts::default();
    let mut grasps = Vec::new();
    for (g, c) in per_sample {
        counts.add(&c);
        grasps.extend(g);
    }
    (grasps, counts)
}

/// What every grasp point of one cloud shares: the neighbour grids, the normals (each
/// computed once, when first asked for), the support plane, and the reach of the hand.
struct Search<'a> {
    cloud: &'a SceneCloud,
    free_space: Option<&'a FreeSpace>,
    cfg: &'a PlannerConfig,
    grid: VoxelGrid,
    coarse: Vec<[f32; 3]>,
    coarse_grid: VoxelGrid,
    normals: Vec<OnceLock<Option<[f32; 3]>>>,
    views: Vec<[f32; 3]>,
    /// The grasp points to try, indices into the cloud.
    samples: Vec<usize>,
    support: Option<SupportPlane>,
    /// Points within the support plane's band (they stand for the plane in the finger tests).
    on_support: Vec<bool>,
    /// How far above the support the fingertips stop, metres.
    support_gap: f32,
    /// The finger depths of the grid: the deepest, and the shallowest (at most 0 over a
    /// support, whose own depths may be shallower than the grid).
    d_max: f32,
    d_min: f32,
    grid_min: f32,
    /// Reach of the fingers and of the whole hand from the grasp point.
    fine_radius: f32,
    body_radius: f32,
    closing: ClosingParams,
    cone: f32,
    normal_cone: f32,
    facing_cos: f32,
    /// Half a coarse voxel's diagonal: no fine point inside the body escapes the coarse check.
    body_margin: f32,
    angle_step: f32,
    /// Points that can touch a finger lie within this height band ...
    band: f32,
    /// ... and within this distance of the approach axis along the closing axis (the widest
    /// opening, the clearance and the fingers' reach, grown by the margin): so within
    /// `y_limit.hypot(band)` of the axis whatever the in-plane angle.
    y_limit: f32,
    axis_radius2: f32,
    max_friction: f32,
}

/// A candidate's frame: the grasp point, the approach and the closing and height axes.
struct Frame {
    p: [f32; 3],
    a: [f32; 3],
    y_axis: [f32; 3],
    z_axis: [f32; 3],
}

impl Frame {
    /// A camera-frame direction in the gripper frame.
    fn to_local(&self, v: [f32; 3]) -> [f32; 3] {
        [dot(v, self.a), dot(v, self.y_axis), dot(v, self.z_axis)]
    }
}

/// The coarse cloud around a grasp point, for the hand body test: gathered once per point,
/// projected once per approach, turned once per in-plane angle, and only for candidates that
/// got that far.
#[derive(Default)]
struct FarPoints {
    around: Option<Vec<[f32; 3]>>,
    /// `around` in the approach basis `(a, ay0, az0)`, for the current approach.
    xuv: Vec<[f32; 3]>,
    xuv_ready: bool,
    /// `xuv` turned by the current in-plane angle.
    local: Vec<[f32; 3]>,
    local_ready: bool,
}

impl<'a> Search<'a> {
    fn new(
        cloud: &'a SceneCloud,
        free_space: Option<&'a FreeSpace>,
        cfg: &'a PlannerConfig,
    ) -> Self {
        let hand = &cfg.hand;
        let grid = VoxelGrid::new(&cloud.points, cfg.normal_radius.max(0.02));
        let coarse = downsample(&cloud.points, cfg.coarse_voxel_size);
        let coarse_grid = VoxelGrid::new(&coarse, 0.05);
        let normals = (0..cloud.len()).map(|_| OnceLock::new()).collect();
        let views = fibonacci_views(cfg.num_views);
        let d_max = cfg.depths.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let support = if cfg.support_approach {
            support_plane_of(cloud, cfg)
        } else {
            None
        };
        let on_support: Vec<bool> = match &support {
            Some(plane) => {
                let b = support_band(plane, cfg);
                cloud
                    .points
                    .iter()
                    .map(|&q| plane.height(q).abs() < b)
                    .collect()
            }
            None => vec![false; cloud.len()],
        };
        let support_gap = support
            .as_ref()
            .map_or(cfg.support_gap, |plane| support_band(plane, cfg));
        let graspable: Vec<bool> = cloud
            .is_target
            .iter()
            .zip(&on_support)
            .map(|(&t, &s)| t && !s)
            .collect();
        let samples = sample_points_among(&cloud.points, &graspable, cfg);
        let grid_min = cfg.depths.iter().copied().fold(f32::INFINITY, f32::min);
        let d_min = if support.is_some() {
            grid_min.min(0.0)
        } else {
            grid_min
        };
        let y_reach = 0.5 * hand.max_opening + cfg.clearance + hand.finger_reach();
        let x_reach = d_max.abs().max((d_min - hand.finger_length).abs());
        let fine_radius =
            (x_reach * x_reach + y_reach * y_reach + hand.finger_half_height().powi(2)).sqrt()
                + cfg.voxel_size
                + 2.0 * cfg.collision_margin;
        let back = (d_min - hand.finger_length - hand.body_length - hand.approach_distance).abs();
        let body_radius = (back.max(d_max.abs()).powi(2)
            + 0.25 * hand.body_width.powi(2)
            + 0.25 * hand.body_height.powi(2))
        .sqrt()
            + 2.0 * cfg.coarse_voxel_size;
        let band = hand.finger_half_height() + cfg.collision_margin;
        let y_limit =
            0.5 * hand.max_opening + cfg.clearance + hand.finger_reach() + cfg.collision_margin;
        Search {
            cloud,
            free_space,
            cfg,
            grid,
            coarse,
            coarse_grid,
            normals,
            views,
            samples,
            support,
            on_support,
            support_gap,
            d_max,
            d_min,
            grid_min,
            fine_radius,
            body_radius,
            closing: ClosingParams {
                clearance: cfg.clearance,
                min_clearance: cfg.min_clearance,
                empty_threshold: cfg.empty_threshold,
                collision_margin: cfg.collision_margin,
            },
            cone: cfg.approach_cone_deg.to_radians(),
            normal_cone: cfg.normal_cone_deg.to_radians(),
            facing_cos: cfg.contact_facing_deg.to_radians().cos(),
            body_margin: 0.87 * cfg.coarse_voxel_size,
            angle_step: std::f32::consts::PI / cfg.num_angles as f32,
            band,
            y_limit,
            axis_radius2: y_limit * y_limit + band * band,
            max_friction: cfg.max_friction.min(*MU_LADDER.last().unwrap_or(&1.2)),
        }
    }

    /// Point `i`'s normal: its own surface's, from the neighbours on its side of the mask
    /// (all of them where the target is too small for a fit).
    fn normal_of(&self, i: usize) -> Option<[f32; 3]> {
        let (cloud, cfg) = (self.cloud, self.cfg);
        *self.normals[i].get_or_init(|| {
            let own = cloud.is_target[i];
            pca_normal_among(
                &cloud.points,
                &self.grid,
                i,
                cfg.normal_radius,
                cfg.normal_min_neighbours,
                |j| cloud.is_target[j as usize] == own,
            )
            .or_else(|| {
                pca_normal(
                    &cloud.points,
                    &self.grid,
                    i,
                    cfg.normal_radius,
                    cfg.normal_min_neighbours,
                )
            })
        })
    }

    /// The approaches to try at grasp point `p`, each with the depth square to the support
    /// plane where it is the plane's normal (the fingertips stop `support_gap` above it).
    fn approaches(&self, p: [f32; 3], normal: [f32; 3]) -> Vec<([f32; 3], Option<f32>)> {
        let mut approaches: Vec<([f32; 3], Option<f32>)> =
            approach_directions(p, normal, &self.views, self.cone, self.normal_cone)
                .into_iter()
                .map(|a| (a, None))
                .collect();
        if let Some(plane) = &self.support {
            let a = [-plane.normal[0], -plane.normal[1], -plane.normal[2]];
            if dot(a, normalise(p)) >= self.normal_cone.cos() {
                let d = plane.height(p) - self.support_gap;
                approaches.push((a, (d > 0.0 && d < self.grid_min).then_some(d)));
            }
        }
        approaches
    }

    /// Every candidate at grasp point `si`: its approaches, in-plane angles and depths.
    fn grasps_at(&self, si: usize) -> (Vec<Grasp>, RejectionCounts) {
        let (cloud, cfg) = (self.cloud, self.cfg);
        let hand = &cfg.hand;
        let mut counts = RejectionCounts {
            samples: 1,
            ..Default::default()
        };
        let mut out = Vec::new();
        let p = cloud.points[si];
        let Some(normal) = self.normal_of(si) else {
            counts.no_normal += 1;
            return (out, counts);
        };
        // The cloud around the point (off the support), relative to it.
        let mut fine: Vec<([f32; 3], bool, u32)> = Vec::new();
        self.grid
            .for_each_within(&cloud.points, p, self.fine_radius, |j| {
                if self.on_support[j as usize] {
                    return;
                }
                let q = cloud.points[j as usize];
                fine.push((
                    [q[0] - p[0], q[1] - p[1], q[2] - p[2]],
                    cloud.contact_allowed[j as usize],
                    j,
                ));
            });
        let mut far = FarPoints::default();
        let mut fine_xuv: Vec<([f32; 3], bool, u32)> = Vec::with_capacity(fine.len());
        let mut local: Vec<LocalPoint> = Vec::with_capacity(fine.len());
        let mut patches: [Vec<([f32; 3], [f32; 3])>; 2] = [Vec::new(), Vec::new()];
        let mut depths: Vec<f32> = Vec::with_capacity(cfg.depths.len() + 1);
        let mut closings = Vec::with_capacity(cfg.depths.len() + 1);
        for (a, support_depth) in self.approaches(p, normal) {
            depths.clear();
            depths.extend(support_depth);
            depths.extend_from_slice(&cfg.depths);
            let (ay0, az0) = approach_basis(a);
            let p_height = self.support.as_ref().map(|plane| plane.height(p));
            // The points the fingers can reach along this approach, in its basis.
            fine_xuv.clear();
            for &(r, t, j) in &fine {
                let x = dot(r, a);
                if x > self.d_min - hand.finger_length - cfg.collision_margin
                    && x <= self.d_max + cfg.collision_margin
                {
                    let (u, v) = (dot(r, ay0), dot(r, az0));
                    if u * u + v * v < self.axis_radius2 {
                        fine_xuv.push(([x, u, v], t, j));
                    }
                }
            }
            far.xuv_ready = false;
            for k in 0..cfg.num_angles {
                let angle = k as f32 * self.angle_step;
                let (s, c) = angle.sin_cos();
                local.clear();
                for &(q, t, j) in &fine_xuv {
                    let z = -s * q[1] + c * q[2];
                    let y = c * q[1] + s * q[2];
                    if z.abs() < self.band && y.abs() < self.y_limit {
                        local.push(LocalPoint {
                            p: [q[0], y, z],
                            target: t,
                            index: j,
                        });
                    }
                }
                let frame = Frame {
                    p,
                    a,
                    y_axis: [
                        c * ay0[0] + s * az0[0],
                        c * ay0[1] + s * az0[1],
                        c * ay0[2] + s * az0[2],
                    ],
                    z_axis: [
                        -s * ay0[0] + c * az0[0],
                        -s * ay0[1] + c * az0[1],
                        -s * ay0[2] + c * az0[2],
                    ],
                };
                far.local_ready = false;
                close_jaws_at_depths(&local, &depths, hand, &self.closing, &mut closings);
                for (&d, closing) in depths.iter().zip(&closings) {
                    counts.candidates += 1;
                    let verdict = (*closing).map_err(Refused::Rejected).and_then(|closing| {
                        self.judge(
                            &Candidate {
                                frame: &frame,
                                basis: (ay0, az0, s, c),
                                depth: d,
                                closing,
                                local: &local,
                                p_height,
                            },
                            &mut far,
                            &mut patches,
                        )
                    });
                    match verdict {
                        Ok(g) => {
                            counts.valid += 1;
                            out.push(g);
                        }
                        Err(Refused::Rejected(r)) => counts.count(r),
                        Err(Refused::Occluded) => counts.occluded += 1,
                    }
                }
            }
        }
        (out, counts)
    }

    /// The tests a closed candidate must pass after the jaws' own (wrong part first, force
    /// closure, fingers above the support, hand body, unseen space), and its grasp.
    fn judge(
        &self,
        c: &Candidate,
        far: &mut FarPoints,
        patches: &mut [Vec<([f32; 3], [f32; 3])>; 2],
    ) -> Result<Grasp, Refused> {
        let (cloud, cfg) = (self.cloud, self.cfg);
        let hand = &cfg.hand;
        let (frame, d, closing) = (c.frame, c.depth, &c.closing);
        let (p, a) = (frame.p, frame.a);
        let pad_top = d - hand.pad_length;
        // How far each contact lies above the pad's top, along the approach.
        let lacks: [f32; 2] = std::array::from_fn(|side| {
            let q = cloud.points[closing.contacts[side] as usize];
            pad_top - dot([q[0] - p[0], q[1] - p[1], q[2] - p[2]], a)
        });
        if self.swept_onto_another_part(c, &lacks) {
            return Err(Refused::Rejected(Rejection::OffTarget));
        }
        // Contacts above the pad: reached only by the sweep (ranked lower).
        let swept = lacks.iter().filter(|&&lack| lack > 0.0).count() as f32;
        let mu = self.required_friction(c, patches);
        let Some(rung) = ladder_mu(mu).filter(|&r| r <= self.max_friction + 1e-6) else {
            return Err(Refused::Rejected(Rejection::NoForceClosure));
        };
        let yc = 0.5 * (closing.y_min + closing.y_max);
        if self.fingers_below_support(c, yc) {
            return Err(Refused::Rejected(Rejection::Collision));
        }
        if body_collides(self.far_local(far, c), d, yc, hand, self.body_margin) {
            return Err(Refused::Rejected(Rejection::Collision));
        }
        let y_axis = frame.y_axis;
        let t = [
            p[0] + yc * y_axis[0],
            p[1] + yc * y_axis[1],
            p[2] + yc * y_axis[2],
        ];
        let rotation: [[f32; 3]; 3] = std::array::from_fn(|i| [a[i], y_axis[i], frame.z_axis[i]]);
        let hidden = match self.free_space {
            Some(fs) => {
                hand_hidden(fs, &rotation, t, closing.width, d, hand).ok_or(Refused::Occluded)?
            }
            None => 0.0,
        };
        Ok(Grasp {
            score: 1.1 - rung,
            friction: rung,
            required_friction: mu,
            quality: grasp_quality(mu, d, self.d_max)
                - cfg.hidden_penalty * hidden
                - cfg.swept_penalty * swept,
            width: closing.width,
            contact_width: closing.y_max - closing.y_min,
            height: hand.finger_height,
            depth: d,
            rotation,
            translation: t,
            contacts: [
                cloud.points[closing.contacts[0] as usize],
                cloud.points[closing.contacts[1] as usize],
            ],
            object_id: -1,
        })
    }

    /// A contact above the pad reaches it only as the object swept along the approach. Where
    /// the camera saw that sweep's end (the contact carried down to the pad's top) as free
    /// space, the object does not reach the pad there: the pad closes on whatever lies
    /// outermost at its own depth, and when that is not the target it touches the wrong part.
    fn swept_onto_another_part(&self, c: &Candidate, lacks: &[f32; 2]) -> bool {
        let Some(fs) = self.free_space else {
            return false;
        };
        let (cfg, hand) = (self.cfg, &self.cfg.hand);
        let (a, d, closing) = (c.frame.a, c.depth, &c.closing);
        let pad_top = d - hand.pad_length;
        (0..2).any(|side| {
            let q = self.cloud.points[closing.contacts[side] as usize];
            let lack = lacks[side];
            let seen_free = lack > 0.0
                && fs
                    .behind([q[0] + lack * a[0], q[1] + lack * a[1], q[2] + lack * a[2]])
                    .is_some_and(|(b, _)| b < -cfg.occlusion_margin);
            if !seen_free {
                return false;
            }
            // Outermost target and other points at the pad's depth (outward positive); within
            // the collision margin of each other the other part may be touched first.
            let sign = if side == 0 { -1.0 } else { 1.0 };
            let mut outer = [f32::NEG_INFINITY; 2];
            for lp in c.local {
                if lp.p[0] >= pad_top
                    && lp.p[0] <= d
                    && lp.p[2].abs() < 0.5 * hand.pad_height
                    && lp.p[1] >= closing.y_min
                    && lp.p[1] <= closing.y_max
                {
                    let o = &mut outer[lp.target as usize];
                    *o = o.max(sign * lp.p[1]);
                }
            }
            outer[0] > outer[1] - cfg.collision_margin
        })
    }

    /// `normal` (camera frame) as the inward normal of a contact on `side` when its observed
    /// surface faces that finger.
    fn facing_normal(&self, frame: &Frame, normal: [f32; 3], sign: f32) -> Option<[f32; 3]> {
        let nl = frame.to_local(normal);
        (sign * nl[1] >= self.facing_cos).then_some([-nl[0], -nl[1], -nl[2]])
    }

    /// The friction the candidate needs. A contact whose observed surface faces the finger is
    /// touched on that surface: its own normal replaces the envelope's. Soft pads touch a
    /// patch: any pair of it may carry the squeeze.
    fn required_friction(
        &self,
        c: &Candidate,
        patches: &mut [Vec<([f32; 3], [f32; 3])>; 2],
    ) -> f32 {
        let (cfg, hand) = (self.cfg, &self.cfg.hand);
        let (d, closing) = (c.depth, &c.closing);
        let pad_top = d - hand.pad_length;
        let mut n_in = closing.envelope_normals;
        for (side, sign) in [(0usize, -1.0f32), (1, 1.0)] {
            if let Some(n) = self.normal_of(closing.contacts[side] as usize)
                && let Some(own) = self.facing_normal(c.frame, n, sign)
            {
                n_in[side] = own;
            }
        }
        let [c_lo, c_hi] = closing.local_contacts;
        let mut mu = required_friction(c_lo, n_in[0], c_hi, n_in[1]);
        if cfg.contact_patch > 0.0 && mu > MU_LADDER[0] {
            patches[0].clear();
            patches[1].clear();
            for lp in c.local {
                let q = lp.p;
                if !lp.target
                    || q[2].abs() >= 0.5 * hand.pad_height
                    || q[0] <= pad_top
                    || q[0] > d
                    || q[1] < closing.y_min
                    || q[1] > closing.y_max
                {
                    continue;
                }
                let side = if q[1] <= closing.y_min + cfg.contact_patch {
                    0
                } else if q[1] >= closing.y_max - cfg.contact_patch {
                    1
                } else {
                    continue;
                };
                let sign = if side == 0 { -1.0 } else { 1.0 };
                if patches[side].len() < MAX_PATCH {
                    // As for the contacts: a point's own normal where it faces the finger,
                    // else the swept envelope's.
                    let own = self
                        .normal_of(lp.index as usize)
                        .and_then(|n| self.facing_normal(c.frame, n, sign));
                    patches[side].push((q, own.unwrap_or(n_in[side])));
                }
            }
            for &(a, na) in &patches[0] {
                for &(b, nb) in &patches[1] {
                    mu = mu.min(required_friction(a, na, b, nb));
                }
            }
        }
        mu
    }

    /// Whether a finger (pad or link) of the candidate, centred at `yc` on the closing axis,
    /// comes within `support_gap` of the support plane.
    fn fingers_below_support(&self, c: &Candidate, yc: f32) -> bool {
        let (Some(plane), Some(h0)) = (&self.support, c.p_height) else {
            return false;
        };
        let n = plane.normal;
        let axis_heights = [
            dot(n, c.frame.a),
            dot(n, c.frame.y_axis),
            dot(n, c.frame.z_axis),
        ];
        let low = self.cfg.hand.boxes(c.closing.width, c.depth, false)[..4]
            .iter()
            .map(|b| {
                lowest_height(
                    h0,
                    axis_heights,
                    [b.min[0], b.min[1] + yc, b.min[2]],
                    [b.max[0], b.max[1] + yc, b.max[2]],
                )
            })
            .fold(f32::INFINITY, f32::min);
        low < self.support_gap - SUPPORT_TOLERANCE
    }

    /// The coarse cloud around the grasp point in the candidate's gripper frame, made once
    /// per point, approach and angle as far as needed.
    fn far_local<'f>(&self, far: &'f mut FarPoints, c: &Candidate) -> &'f [[f32; 3]] {
        if !far.local_ready {
            let p = c.frame.p;
            let around = far.around.get_or_insert_with(|| {
                let mut v = Vec::new();
                self.coarse_grid
                    .for_each_within(&self.coarse, p, self.body_radius, |j| {
                        let q = self.coarse[j as usize];
                        v.push([q[0] - p[0], q[1] - p[1], q[2] - p[2]]);
                    });
                v
            });
            let (ay0, az0, s, cs) = c.basis;
            let a = c.frame.a;
            if !far.xuv_ready {
                far.xuv.clear();
                far.xuv.extend(
                    around
                        .iter()
                        .map(|&r| [dot(r, a), dot(r, ay0), dot(r, az0)]),
                );
                far.xuv_ready = true;
            }
            far.local.clear();
            far.local.extend(
                far.xuv
                    .iter()
                    .map(|q| [q[0], cs * q[1] + s * q[2], -s * q[1] + cs * q[2]]),
            );
            far.local_ready = true;
        }
        &far.local
    }
}

/// One candidate whose jaws closed: its frame, the approach basis with the in-plane angle's
/// sine and cosine, its depth, the closing, the points near the fingers and the grasp point's
/// height above the support.
struct Candidate<'c> {
    frame: &'c Frame,
    basis: ([f32; 3], [f32; 3], f32, f32),
    depth: f32,
    closing: Closing,
    local: &'c [LocalPoint],
    p_height: Option<f32>,
}

/// Why a closed candidate is not a grasp.
enum Refused {
    Rejected(Rejection),
    /// Part of the hand lies in space the camera could not see.
    Occluded,
}

/// `None` where sample points of the fingers or the hand body lie in space the camera could
/// not see (more than the margin behind the observed surface); else how far the fingers reach
/// behind it, as a fraction of the margin (0: every finger point in front of the surface, 1: at
/// the margin). A finger that slides within the margin behind a surface may be meeting its
/// unseen far side, or only the noise of a silhouette.
pub fn hand_hidden(
    fs: &FreeSpace,
    rotation: &[[f32; 3]; 3],
    t: [f32; 3],
    width: f32,
    depth: f32,
    hand: &PandaHand,
) -> Option<f32> {
    let to_cam = |q: [f32; 3]| {
        let mut w = t;
        for (i, wi) in w.iter_mut().enumerate() {
            *wi += rotation[i][0] * q[0] + rotation[i][1] * q[1] + rotation[i][2] * q[2];
        }
        w
    };
    let mut hidden = 0.0f32;
    for b in hand.boxes(width, depth, false) {
        let body = b.name == "hand body";
        let n = if body { [2usize, 3, 2] } else { [4usize, 2, 2] };
        let f = |m: usize, n: usize| {
            if n <= 1 {
                0.5
            } else {
                m as f32 / (n - 1) as f32
            }
        };
        for i in 0..n[0] {
            for j in 0..n[1] {
                for k in 0..n[2] {
                    let q = [
                        b.min[0] + (b.max[0] - b.min[0]) * f(i, n[0]),
                        b.min[1] + (b.max[1] - b.min[1]) * f(j, n[1]),
                        b.min[2] + (b.max[2] - b.min[2]) * f(k, n[2]),
                    ];
                    if let Some((behind, margin)) = fs.behind(to_cam(q)) {
                        if behind > margin {
                            return None;
                        }
                        if !body && margin > 0.0 {
                            hidden = hidden.max(behind / margin);
                        }
                    }
                }
            }
        }
    }
    Some(hidden.max(0.0))
}

/// Ranking: less friction needed is better; among equals, deeper fingers (more of the object
/// between the pads) win.
pub fn grasp_quality(required_friction: f32, depth: f32, d_max: f32) -> f32 {
    let f = required_friction.min(1.2);
    let deep = if d_max > 0.0 {
        (depth / d_max).clamp(0.0, 1.0)
    } else {
        0.0
    };
    1.2 - f + 0.05 * deep
}
