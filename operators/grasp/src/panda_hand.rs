//! The Franka Panda hand as boxes in the GraspNet gripper frame, and its collision test against
//! points.
//!
//! Gripper frame (REFERENCE.md §2): x = approach, y = closing, z = height; origin at the grasp
//! point, fingertips at `x = depth`. The fingers' inner faces sit at `y = -width/2` and
//! `y = +width/2` (of the opening `width`). Behind the fingers sits the hand body, and behind
//! the body the corridor the hand travels through on its approach.

use serde::{Deserialize, Serialize};

/// Franka Panda hand dimensions, metres. Defaults: the Panda's 0.08 m maximum opening and
/// 0.1034 m TCP (REFERENCE.md §4); GraspNet's finger width 0.01 and height 0.02 (graspnetAPI's
/// collision model); the finger length is the Panda's (hand bottom to fingertip, about
/// 0.054 m, so that the pad centre lands on the 0.1034 m TCP); the pad is 18.5 mm long; the
/// hand body is approximated by a 0.204 x 0.063 x 0.0584 m box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PandaHand {
    /// Largest opening between the fingers' inner faces (0.08).
    pub max_opening: f32,
    /// Finger extent along the approach, from the hand body to the fingertip (0.054).
    pub finger_length: f32,
    /// Finger extent along the closing axis (0.01, graspnetAPI's finger width).
    pub finger_thickness: f32,
    /// Finger extent along the height axis (0.02, graspnetAPI's height).
    pub finger_height: f32,
    /// Finger pad extent along the approach, ending at the fingertip (0.0185).
    pub pad_length: f32,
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
            finger_thickness: 0.01,
            finger_height: 0.02,
            pad_length: 0.0185,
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
    /// The hand's boxes for an opening `width` and approach `depth`: left finger (-y), right
    /// finger (+y), body, approach corridor. With `with_corridor` false the corridor is left
    /// out (the executor checks the final pose only).
    pub fn boxes(&self, width: f32, depth: f32, with_corridor: bool) -> Vec<HandBox> {
        let hw = 0.5 * width;
        let hz = 0.5 * self.finger_height;
        let root = depth - self.finger_length;
        let body_back = root - self.body_length;
        let hb = [0.5 * self.body_width, 0.5 * self.body_height];
        let mut out = vec![
            HandBox {
                name: "left finger",
                min: [root, -hw - self.finger_thickness, -hz],
                max: [depth, -hw, hz],
            },
            HandBox {
                name: "right finger",
                min: [root, hw, -hz],
                max: [depth, hw + self.finger_thickness, hz],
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
