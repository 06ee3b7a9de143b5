//! Where the jaws of a candidate close on the observed cloud, whether the hand's fingers hit
//! anything, and the contact normals.
//!
//! The cloud is seen from one side only. With the approach close to the camera ray, the model
//! is "the object is its observed surface swept along the approach": a point at (x, y, z) in
//! the gripper frame means the object also occupies (x' >= x, y, z). The jaws then touch the
//! envelope of the points between them (the largest and smallest y), and a contact's normal is
//! the envelope's normal there: its slope against the height axis z (the silhouette as seen
//! along the approach) and, where the envelope still widens at the fingertip, against x.

use gasflow_hand::friction::required_friction;
use gasflow_hand::panda_hand::PandaHand;

/// A scene point in the gripper frame.
#[derive(Clone, Copy, Debug)]
pub struct LocalPoint {
    pub p: [f32; 3],
    /// Whether a jaw may touch it: a target point, or one within the planner's mask tolerance.
    pub target: bool,
    /// Index into the scene cloud.
    pub index: u32,
}

/// Why a candidate was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Rejection {
    /// Fewer points between the fingers than the threshold.
    Empty,
    /// The object between the fingers is wider than the opening allows.
    TooWide,
    /// A contact point is not on the target (masked) area.
    OffTarget,
    /// A finger, the hand body or its approach corridor contains scene points.
    Collision,
    /// The contacts are not in force closure at the largest friction coefficient.
    NoForceClosure,
}

/// The jaws closed on the cloud.
#[derive(Clone, Copy, Debug)]
pub struct Closing {
    /// Extreme y of the points between the fingers (gripper frame, metres).
    pub y_min: f32,
    pub y_max: f32,
    /// Opening before closing: `y_max - y_min + 2 clearance`.
    pub width: f32,
    /// Scene indices of the contact points at `y_min` and `y_max`.
    pub contacts: [u32; 2],
    /// Contact points in the gripper frame, both at approach depth 0 (the jaws are plates).
    pub local_contacts: [[f32; 3]; 2],
    /// Inward normals of the swept envelope at the contacts (gripper frame, not unit).
    pub envelope_normals: [[f32; 3]; 2],
    /// Friction needed for force closure with the envelope normals.
    pub required_friction: f32,
    /// Points between the fingers.
    pub inner_count: usize,
}

/// Parameters of the closing test.
#[derive(Clone, Copy, Debug)]
pub struct ClosingParams {
    /// Free space the fingers need beside the object on each side, metres.
    pub clearance: f32,
    /// Where the object is too wide for `clearance` on both sides, the fingers may come this
    /// close (the collision margin then shrinks with it), metres.
    pub min_clearance: f32,
    /// Fewer points between the fingers than this is an empty grasp.
    pub empty_threshold: usize,
    /// The fingers are grown by this on every side for the collision test, metres: the cloud
    /// is sparse (voxels, pixels), true surfaces reach a little beyond the observed points.
    pub collision_margin: f32,
}

impl ClosingParams {
    /// The least free space beside each finger (`min_clearance`, never above `clearance`).
    fn least_clearance(&self) -> f32 {
        self.min_clearance.min(self.clearance)
    }
}

const X_BINS: usize = 6;
const Z_BINS: usize = 4;

/// Closes the jaws at fingertip depth `depth` on `points` (gripper frame, any order; only
/// points with `|z| <` [`PandaHand::finger_half_height`] `+ collision_margin` matter). The
/// pads close on the points within the pad height (the object swept along the approach, so
/// points above the pads count too); the pads and the links above them must be free. Checks
/// the fingers (not the hand body, see [`body_collides`]).
pub fn close_jaws(
    points: &[LocalPoint],
    depth: f32,
    hand: &PandaHand,
    params: &ClosingParams,
) -> Result<Closing, Rejection> {
    let mut out = Vec::with_capacity(1);
    close_jaws_at_depths(points, &[depth], hand, params, &mut out);
    out.pop().unwrap_or(Err(Rejection::Empty))
}

/// The points the pads squeeze at one depth: their extremes along y and how many.
#[derive(Clone, Copy, Debug)]
struct Span {
    y_min: f32,
    y_max: f32,
    i_min: usize,
    i_max: usize,
    count: usize,
    too_wide: bool,
}

/// [`close_jaws`] at each of `depths` (results in `out`, in that order): one pass over the
/// points finds the extremes for every depth, the remaining tests run per depth.
pub fn close_jaws_at_depths(
    points: &[LocalPoint],
    depths: &[f32],
    hand: &PandaHand,
    params: &ClosingParams,
    out: &mut Vec<Result<Closing, Rejection>>,
) {
    out.clear();
    let hz = 0.5 * hand.pad_height;
    let half_open = 0.5 * hand.max_opening;
    let widest = hand.max_opening - 2.0 * params.least_clearance();
    let enough = params.empty_threshold.max(1);
    let mut spans = vec![
        Span {
            y_min: f32::INFINITY,
            y_max: f32::NEG_INFINITY,
            i_min: 0,
            i_max: 0,
            count: 0,
            too_wide: false,
        };
        depths.len()
    ];
    let mut open = depths.len();
    // The depths' windows along the approach: (root, tip].
    let windows: Vec<(f32, f32)> = depths
        .iter()
        .map(|&d| (d - hand.finger_length, d))
        .collect();
    let (x_lo, x_hi) = windows
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |a, w| {
            (a.0.min(w.0), a.1.max(w.1))
        });
    for (i, lp) in points.iter().enumerate() {
        let q = lp.p;
        if q[2].abs() >= hz || q[1].abs() >= half_open || q[0] <= x_lo || q[0] > x_hi {
            continue;
        }
        for k in 0..windows.len() {
            let (root, tip) = windows[k];
            let sp = &mut spans[k];
            if sp.too_wide || q[0] <= root || q[0] > tip {
                continue;
            }
            sp.count += 1;
            if q[1] < sp.y_min {
                sp.y_min = q[1];
                sp.i_min = i;
            }
            if q[1] > sp.y_max {
                sp.y_max = q[1];
                sp.i_max = i;
            }
            // Already too wide (a table, a big object): no need to look further.
            if sp.count >= enough && sp.y_max - sp.y_min > widest {
                sp.too_wide = true;
                open -= 1;
            }
        }
        if open == 0 {
            break;
        }
    }
    for (sp, &depth) in spans.iter().zip(depths) {
        out.push(if sp.too_wide {
            Err(Rejection::TooWide)
        } else {
            finish_closing(points, depth, sp, hand, params)
        });
    }
}

/// The tests after the extremes: width, contacts on the target, finger collisions, normals.
fn finish_closing(
    points: &[LocalPoint],
    depth: f32,
    sp: &Span,
    hand: &PandaHand,
    params: &ClosingParams,
) -> Result<Closing, Rejection> {
    let hz = 0.5 * hand.pad_height;
    let root = depth - hand.finger_length;
    let inside = |q: &[f32; 3]| q[2].abs() < hz && q[0] > root && q[0] <= depth;
    let (y_min, y_max, i_min, i_max) = (sp.y_min, sp.y_max, sp.i_min, sp.i_max);
    if sp.count < params.empty_threshold.max(1) {
        return Err(Rejection::Empty);
    }
    let span = y_max - y_min;
    let clearance = params.clearance.min(0.5 * (hand.max_opening - span));
    if clearance < params.least_clearance() - 1e-7 {
        return Err(Rejection::TooWide);
    }
    let width = span + 2.0 * clearance;
    if !points[i_min].target || !points[i_max].target {
        return Err(Rejection::OffTarget);
    }
    // Pads and links (grown by the margin): anything beside the object in their boxes. The
    // inner faces sit `clearance` outside the extremes; `out` is a point's distance outward
    // of its side's inner face. Within the pads' height a point anywhere along the finger
    // counts against the pad: the object swept along the approach reaches down to it.
    let m = params
        .collision_margin
        .min(clearance - 0.5 * params.min_clearance)
        .max(0.0);
    let pad_top = depth - hand.pad_length;
    let (link_in, link_out) = (hand.link_setback, hand.link_setback + hand.link_thickness);
    let lz = 0.5 * hand.link_height;
    let reach = hand.finger_reach() + m;
    for lp in points {
        let q = lp.p;
        if q[1] > y_min && q[1] < y_max {
            continue;
        }
        let out = if q[1] <= y_min {
            (y_min - clearance) - q[1]
        } else {
            q[1] - (y_max + clearance)
        };
        if out >= reach || q[0] <= root - m || q[0] > depth + m {
            continue;
        }
        let in_pad = q[2].abs() < hz + m && out > -m && out < hand.pad_thickness + m;
        let in_link =
            q[0] <= pad_top + m && q[2].abs() < lz + m && out > link_in - m && out < link_out + m;
        if in_pad || in_link {
            return Err(Rejection::Collision);
        }
    }

    // Envelopes of the points between the fingers, binned along x (approach) and z (height).
    let dx = hand.finger_length / X_BINS as f32;
    let dz = hand.pad_height / Z_BINS as f32;
    let mut hi_x = [f32::NEG_INFINITY; X_BINS];
    let mut lo_x = [f32::INFINITY; X_BINS];
    let mut hi_z = [f32::NEG_INFINITY; Z_BINS];
    let mut lo_z = [f32::INFINITY; Z_BINS];
    let mut count = 0;
    for lp in points {
        let q = lp.p;
        if inside(&q) && q[1] >= y_min && q[1] <= y_max {
            count += 1;
            let bx = (((q[0] - root) / dx) as usize).min(X_BINS - 1);
            let bz = (((q[2] + hz) / dz) as usize).min(Z_BINS - 1);
            hi_x[bx] = hi_x[bx].max(q[1]);
            lo_x[bx] = lo_x[bx].min(q[1]);
            hi_z[bz] = hi_z[bz].max(q[1]);
            lo_z[bz] = lo_z[bz].min(q[1]);
        }
    }
    // Sweeping along +x: the envelope at depth x is the extreme over all x' <= x.
    for b in 1..X_BINS {
        hi_x[b] = hi_x[b].max(hi_x[b - 1]);
        lo_x[b] = lo_x[b].min(lo_x[b - 1]);
    }
    let slope_x = |e: &[f32; X_BINS]| {
        let (a, b) = (e[X_BINS - 3], e[X_BINS - 1]);
        if a.is_finite() && b.is_finite() {
            (b - a) / (2.0 * dx)
        } else {
            0.0
        }
    };
    let sx_hi = slope_x(&hi_x);
    let sx_lo = slope_x(&lo_x);
    let sz_hi = fit_slope(&hi_z, dz, hz);
    let sz_lo = fit_slope(&lo_z, dz, hz);
    // Outward normals: +y side of y = f(x, z) is (-f_x, 1, -f_z); -y side of y = g is
    // (g_x, -1, g_z). Inward (the push of the finger) is their negation.
    let n_hi_in = [sx_hi, -1.0, sz_hi];
    let n_lo_in = [-sx_lo, 1.0, -sz_lo];
    // The jaws are plates: both contacts sit at the same approach depth, at the height of the
    // extreme points.
    let c_lo = [0.0, y_min, points[i_min].p[2]];
    let c_hi = [0.0, y_max, points[i_max].p[2]];
    let required = required_friction(c_lo, n_lo_in, c_hi, n_hi_in);
    Ok(Closing {
        y_min,
        y_max,
        width,
        contacts: [points[i_min].index, points[i_max].index],
        local_contacts: [c_lo, c_hi],
        envelope_normals: [n_lo_in, n_hi_in],
        required_friction: required,
        inner_count: count,
    })
}

/// Least-squares slope dy/dz over the bins that hold points, 0 with fewer than two.
fn fit_slope(e: &[f32; Z_BINS], dz: f32, hz: f32) -> f32 {
    let (mut n, mut sz, mut sy, mut szz, mut szy) = (0.0f32, 0.0, 0.0, 0.0, 0.0);
    for (b, &y) in e.iter().enumerate() {
        if y.is_finite() {
            let z = -hz + (b as f32 + 0.5) * dz;
            n += 1.0;
            sz += z;
            sy += y;
            szz += z * z;
            szy += z * y;
        }
    }
    if n < 2.0 {
        return 0.0;
    }
    let den = n * szz - sz * sz;
    if den.abs() < 1e-12 {
        0.0
    } else {
        (n * szy - sz * sy) / den
    }
}

/// Whether the hand body or its approach corridor, centred at `y_centre` on the closing axis
/// and grown by `margin` on every side, contains any of `points` (gripper frame). The margin
/// makes a check against a coarse cloud conservative.
pub fn body_collides(
    points: &[[f32; 3]],
    depth: f32,
    y_centre: f32,
    hand: &PandaHand,
    margin: f32,
) -> bool {
    let root = depth - hand.finger_length + margin;
    let back = root - margin - hand.body_length - hand.approach_distance.max(0.0) - margin;
    let (hw, hh) = (
        0.5 * hand.body_width + margin,
        0.5 * hand.body_height + margin,
    );
    points
        .iter()
        .any(|q| q[0] > back && q[0] <= root && (q[1] - y_centre).abs() < hw && q[2].abs() < hh)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A gripper-frame point grid: a box `[x0, x1] x [-hw, hw]` of target points seen from the
    /// approach (its top face at x0, its side walls), and a table plane at `x = table`.
    fn scene(half_width: f32, x0: f32, table: f32) -> Vec<LocalPoint> {
        let mut pts = Vec::new();
        let mut push = |p: [f32; 3], target: bool| {
            pts.push(LocalPoint {
                p,
                target,
                index: pts.len() as u32,
            });
        };
        let step = 0.004;
        for iz in -3..=3 {
            let z = iz as f32 * step;
            let mut y = -half_width;
            while y <= half_width + 1e-6 {
                push([x0, y, z], true);
                y += step;
            }
            let mut x = x0;
            while x < table {
                push([x, -half_width, z], true);
                push([x, half_width, z], true);
                x += step;
            }
            let mut y: f32 = -0.12;
            while y <= 0.12 {
                if y.abs() > half_width + 1e-3 {
                    push([table, y, z], false);
                }
                y += step;
            }
        }
        pts
    }

    const PARAMS: ClosingParams = ClosingParams {
        clearance: 0.005,
        min_clearance: 0.005,
        empty_threshold: 10,
        collision_margin: 0.003,
    };

    #[test]
    fn a_box_is_closed_on_at_its_width_with_parallel_normals() {
        let pts = scene(0.02, 0.0, 0.05);
        let c = close_jaws(&pts, 0.03, &PandaHand::default(), &PARAMS).expect("closes");
        assert!((c.y_max - c.y_min - 0.04).abs() < 1e-5);
        assert!((c.width - 0.05).abs() < 1e-5);
        assert!(c.required_friction < 0.05, "{}", c.required_friction);
    }

    #[test]
    fn a_finger_that_would_hit_the_table_is_rejected() {
        // The table is 5 cm below the box top: fingertips at 4 cm clear it, at 6 cm they don't.
        let pts = scene(0.02, 0.0, 0.05);
        let hand = PandaHand::default();
        assert!(close_jaws(&pts, 0.04, &hand, &PARAMS).is_ok());
        // (The table between the fingers widens what they would squeeze past the opening.)
        let deep = close_jaws(&pts, 0.06, &hand, &PARAMS).unwrap_err();
        assert!(
            matches!(deep, Rejection::Collision | Rejection::TooWide),
            "{deep:?}"
        );
        // Within the collision margin of the table also counts.
        assert_eq!(
            close_jaws(&pts, 0.048, &hand, &PARAMS).unwrap_err(),
            Rejection::Collision
        );
    }

    #[test]
    fn too_wide_empty_and_off_target_are_told_apart() {
        let hand = PandaHand::default();
        // 7.5 cm wide box + 2 x 5 mm clearance > 8 cm.
        assert_eq!(
            close_jaws(&scene(0.0375, 0.0, 0.05), 0.03, &hand, &PARAMS).unwrap_err(),
            Rejection::TooWide
        );
        // Nothing between the fingers.
        assert_eq!(
            close_jaws(&[], 0.03, &hand, &PARAMS).unwrap_err(),
            Rejection::Empty
        );
        // The same box, but not the target.
        let mut pts = scene(0.02, 0.0, 0.05);
        for p in &mut pts {
            p.target = false;
        }
        assert_eq!(
            close_jaws(&pts, 0.03, &hand, &PARAMS).unwrap_err(),
            Rejection::OffTarget
        );
    }

    #[test]
    fn a_wide_object_gets_the_opening_that_is_left() {
        let hand = PandaHand::default();
        let tight = ClosingParams {
            min_clearance: 0.0015,
            ..PARAMS
        };
        // 7.6 cm: 2 mm on each side is left of the 8 cm opening; the table is far below.
        let c = close_jaws(&scene(0.038, 0.0, 0.05), 0.03, &hand, &tight).expect("closes");
        assert!((c.width - hand.max_opening).abs() < 1e-5, "{}", c.width);
        // 7.8 cm: 1 mm on each side is under the least clearance.
        assert_eq!(
            close_jaws(&scene(0.039, 0.0, 0.05), 0.03, &hand, &tight).unwrap_err(),
            Rejection::TooWide
        );
        // A narrow object keeps the full clearance.
        let c = close_jaws(&scene(0.02, 0.0, 0.05), 0.03, &hand, &tight).expect("closes");
        assert!((c.width - 0.05).abs() < 1e-5, "{}", c.width);
    }

    #[test]
    fn a_slanted_silhouette_needs_friction() {
        // Walls slanted by 30 degrees in the y-z plane (a wedge seen along the approach):
        // the envelope's normal is 30 degrees off the closing line -> mu about tan 30.
        let mut pts = Vec::new();
        let t = 30f32.to_radians().tan();
        for ix in 0..10 {
            for iz in -4..=4 {
                let (x, z) = (ix as f32 * 0.004, iz as f32 * 0.0025);
                for y in [-0.02 - t * z, 0.02 + t * z] {
                    pts.push(LocalPoint {
                        p: [x, y, z],
                        target: true,
                        index: pts.len() as u32,
                    });
                }
            }
        }
        let c = close_jaws(&pts, 0.03, &PandaHand::default(), &PARAMS).expect("closes");
        assert!(
            (c.required_friction - t).abs() < 0.08,
            "{} vs {t}",
            c.required_friction
        );
    }

    #[test]
    fn the_pads_and_the_links_are_separate_boxes() {
        let hand = PandaHand::default();
        // A 6 cm box: at depth 3 cm the inner faces sit at y = +-3.5 cm, beyond the 4 cm half
        // opening, so the extra points below are obstacles, never contacts.
        let base = scene(0.03, 0.0, 0.05);
        assert!(close_jaws(&base, 0.03, &hand, &PARAMS).is_ok());
        let with = |p: [f32; 3]| {
            let mut v = base.clone();
            v.push(LocalPoint {
                p,
                target: false,
                index: 9999,
            });
            close_jaws(&v, 0.03, &hand, &PARAMS)
        };
        // At the pad, 14 mm outward: inside the 15.2 mm pad (graspnetAPI's 10 mm finger,
        // grown by the 3 mm margin, would miss it); 20 mm outward: clear.
        assert_eq!(
            with([0.02, 0.035 + 0.014, 0.0]).unwrap_err(),
            Rejection::Collision
        );
        assert!(with([0.02, 0.035 + 0.020, 0.0]).is_ok());
        // Above the pad and higher than it, 3 mm outward: in the gap under the link's 7 mm
        // setback (a 20 mm high full-length finger would hit it); 10 mm outward: the link.
        assert!(with([0.0, 0.035 + 0.003, 0.0125]).is_ok());
        assert_eq!(
            with([0.0, 0.035 + 0.010, 0.0125]).unwrap_err(),
            Rejection::Collision
        );
    }

    #[test]
    fn one_pass_at_several_depths_agrees_with_each_depth_alone() {
        let hand = PandaHand::default();
        let mut pts = scene(0.02, 0.0, 0.05);
        // Another object's point beside the box near its top: a collision at the deepest only.
        pts.push(LocalPoint {
            p: [0.045, 0.03, 0.0],
            target: false,
            index: 9999,
        });
        let depths = [0.002, 0.01, 0.03, 0.045, 0.06, 0.2];
        let mut out = Vec::new();
        close_jaws_at_depths(&pts, &depths, &hand, &PARAMS, &mut out);
        assert_eq!(out.len(), depths.len());
        let kinds: Vec<Result<f32, Rejection>> = out.iter().map(|r| r.map(|c| c.width)).collect();
        for (k, &d) in depths.iter().enumerate() {
            let alone = close_jaws(&pts, d, &hand, &PARAMS).map(|c| c.width);
            assert_eq!(kinds[k], alone, "depth {d}");
        }
        // Not all the same answer, so the comparison means something.
        assert!(kinds.iter().any(|r| r.is_ok()) && kinds.iter().any(|r| r.is_err()));
    }

    #[test]
    fn the_hand_body_hits_what_is_behind_the_fingers() {
        let hand = PandaHand::default();
        // A point 5 cm behind the fingertip root, 8 cm to the side: inside the 20 cm wide body.
        let p = [0.03 - hand.finger_length - 0.02, 0.08, 0.0];
        assert!(body_collides(&[p], 0.03, 0.0, &hand, 0.0));
        assert!(!body_collides(&[[p[0], 0.12, 0.0]], 0.03, 0.0, &hand, 0.0));
        assert!(
            body_collides(&[[p[0], 0.105, 0.0]], 0.03, 0.0, &hand, 0.01),
            "the margin grows the body"
        );
    }
}
