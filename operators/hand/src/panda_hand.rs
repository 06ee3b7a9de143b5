//! The Franka Panda hand as boxes in the GraspNet gripper frame, and its collision test against
//! points.
//!
//! Gripper frame (REFERENCE.md §2): x = approach, y = closing, z = height; origin at the grasp
//! point, fingertips at `x = depth`. The fingers' inner faces sit at `y = -width/2` and
//! `y = +width/2` (of the opening `width`). Behind the fingers sits the hand body, and behind
//! the body the corridor the hand travels through on its approach.

use serde::{Deserialize, Serialize};

/// Franka Panda hand dimensions, metres.
///
/// Sources: the 0.08 m maximum opening and the 0.1034 m TCP (REFERENCE.md §4, Franka's hand
/// data); each finger is two boxes after franka_description's fine finger collision model
/// (`common/franka_hand.xacro`, in the finger frame whose origin is the finger joint, 0.0584 m
/// below `panda_hand`, y pointing out of the opening):
/// - the **pad** (the "rubber tip"): 17.5 x 15.2 x 18.5 mm (REFERENCE.md §4), centred 7.58 mm
///   out and 45.25 mm down from the joint, so its inner face is the finger's inner face and it
///   spans 36.0..54.5 mm below the joint; its centre is the 0.1034 m TCP (58.4 + 45.25 mm);
/// - the **link** above it (the "diagonal finger", 17.5 x 7 x 23.5 mm turned 30 degrees, and
///   the "screw mount", 22 x 15 x 20 mm centred 18.5 mm out): as one box from the hand body to
///   the pad, 7.0 mm (the diagonal finger's innermost edge) to 26.0 mm (the screw mount's outer
///   face) out from the pad's inner face, 22 mm high. The 3.8 mm "carriage sledge" right under
///   the hand body is left out (it sits within 4.1 mm of the body's underside).
///
/// The finger length (hand body to fingertip) is 0.054 m (54.5 mm in the xacro); the hand body
/// is approximated by a 0.204 x 0.063 x 0.0584 m box; `finger_height` is GraspNet's grasp
/// height (0.02, graspnetAPI), written into the 17 floats.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PandaHand {
    /// Largest opening between the fingers' inner faces (0.08).
    pub max_opening: f32,
    /// Finger extent along the approach, from the hand body to the fingertip (0.054).
    pub finger_length: f32,
    /// GraspNet's grasp height, the `height` of the 17 floats (0.02).
    pub finger_height: f32,
    /// Pad extent along the approach, ending at the fingertip (0.0185).
    pub pad_length: f32,
    /// Pad extent along the closing axis, outward from the finger's inner face (0.0152).
    pub pad_thickness: f32,
    /// Pad extent along the height axis (0.0175).
    pub pad_height: f32,
    /// The link's inner face lies this far outward of the pad's inner face (0.007).
    pub link_setback: f32,
    /// Link extent along the closing axis, from its inner face (0.019).
    pub link_thickness: f32,
    /// Link extent along the height axis (0.022).
    pub link_height: f32,
    /// Hand body extent along the approach (0.0584).
    pub body_length: f32,
    /// Hand body extent along the closing axis (0.204).
    pub body_width: f32,
    /// Hand body extent along the height axis (0.063).
    pub body_height: f32,
    /// Free corridor behind the body that the hand approaches through (0.05, graspnetAPI's
    /// approach distance).
    pub approach_distance: f32,
    /// Distance from the `panda_hand` frame to the TCP along the approach (0.1034).
    pub tcp_offset: f32,
}

impl Default for PandaHand {
    fn default() -> Self {
        PandaHand {
            max_opening: 0.08,
            finger_length: 0.054,
            finger_height: 0.02,
            pad_length: 0.0185,
            pad_thickness: 0.0152,
            pad_height: 0.0175,
            link_setback: 0.007,
            link_thickness: 0.019,
            link_height: 0.022,
            body_length: 0.0584,
            body_width: 0.204,
            body_height: 0.063,
            approach_distance: 0.05,
            tcp_offset: 0.1034,
        }
    }
}

/// An axis-aligned box in the gripper frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandBox {
    pub name: &'static str,
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl HandBox {
    #[inline]
    pub fn contains(&self, p: [f32; 3]) -> bool {
        p[0] > self.min[0]
            && p[0] < self.max[0]
            && p[1] > self.min[1]
            && p[1] < self.max[1]
            && p[2] > self.min[2]
            && p[2] < self.max[2]
    }
    pub fn centre(&self) -> [f32; 3] {
        [
            0.5 * (self.min[0] + self.max[0]),
            0.5 * (self.min[1] + self.max[1]),
            0.5 * (self.min[2] + self.max[2]),
        ]
    }
    pub fn half_extents(&self) -> [f32; 3] {
        [
            0.5 * (self.max[0] - self.min[0]),
            0.5 * (self.max[1] - self.min[1]),
            0.5 * (self.max[2] - self.min[2]),
        ]
    }
}

impl PandaHand {
    /// The hand's boxes for an opening `width` and approach `depth`: left pad and link (-y),
    /// right pad and link (+y), body, approach corridor. With `with_corridor` false the
    /// corridor is left out (the executor checks the final pose only).
    pub fn boxes(&self, width: f32, depth: f32, with_corridor: bool) -> Vec<HandBox> {
        let hw = 0.5 * width;
        let root = depth - self.finger_length;
        let pad_top = depth - self.pad_length;
        let (pz, lz) = (0.5 * self.pad_height, 0.5 * self.link_height);
        let body_back = root - self.body_length;
        let hb = [0.5 * self.body_width, 0.5 * self.body_height];
        let (l_in, l_out) = (
            hw + self.link_setback,
            hw + self.link_setback + self.link_thickness,
        );
        let mut out = vec![
            HandBox {
                name: "left pad",
                min: [pad_top, -hw - self.pad_thickness, -pz],
                max: [depth, -hw, pz],
            },
            HandBox {
                name: "right pad",
                min: [pad_top, hw, -pz],
                max: [depth, hw + self.pad_thickness, pz],
            },
            HandBox {
                name: "left finger",
                min: [root, -l_out, -lz],
                max: [pad_top, -l_in, lz],
            },
            HandBox {
                name: "right finger",
                min: [root, l_in, -lz],
                max: [pad_top, l_out, lz],
            },
            HandBox {
                name: "hand body",
                min: [body_back, -hb[0], -hb[1]],
                max: [root, hb[0], hb[1]],
            },
        ];
        if with_corridor && self.approach_distance > 0.0 {
            out.push(HandBox {
                name: "approach corridor",
                min: [body_back - self.approach_distance, -hb[0], -hb[1]],
                max: [body_back, hb[0], hb[1]],
            });
        }
        out
    }

    /// How far the fingers reach outward of their inner faces (the pad or the link).
    pub fn finger_reach(&self) -> f32 {
        self.pad_thickness
            .max(self.link_setback + self.link_thickness)
    }

    /// Half the height of the tallest finger box (pad or link).
    pub fn finger_half_height(&self) -> f32 {
        0.5 * self.pad_height.max(self.link_height)
    }

    /// The first box that contains a gripper-frame point, if any.
    pub fn colliding_box(
        &self,
        width: f32,
        depth: f32,
        points: &[[f32; 3]],
    ) -> Option<&'static str> {
        let boxes = self.boxes(width, depth, true);
        points
            .iter()
            .find_map(|&p| boxes.iter().find(|b| b.contains(p)).map(|b| b.name))
    }

    /// Distance along the approach from the grasp point to the TCP: the pad centre.
    pub fn tcp_depth(&self, depth: f32) -> f32 {
        depth - 0.5 * self.pad_length
    }
}
