//! The grasp as every crate sees it: one grasp in GraspNet's convention, written as graspnetAPI's
//! 17 floats and read back; malformed arrays refused with the reason; the Franka Panda's hand
//! and TCP poses for the grasp; and two-contact force closure at a few friction coefficients.
//!
//! `cargo run -p gasflow-hand --example grasp_and_hand`

use gasflow_hand::friction::{in_force_closure, ladder_mu, required_friction};
use gasflow_hand::grasp::{graspnet_rotation, position_quaternion};
use gasflow_hand::{Grasp, PandaHand};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Camera frame (OpenCV: x right, y down, z forward), metres. The approach points away from
    // the camera, into the scene; the jaws close 30 degrees off the image's x axis.
    let rotation = graspnet_rotation([0.0, 0.0, 1.0], 30f32.to_radians());
    let translation = [0.02, -0.01, 0.55];
    let grasp = Grasp {
        score: 0.9,
        friction: 0.2,
        required_friction: 0.15,
        quality: 0.9,
        width: 0.05,
        contact_width: 0.03,
        height: 0.02,
        depth: 0.02,
        rotation,
        translation,
        contacts: [translation; 2],
        object_id: 3,
    };
    println!(
        "A grasp of object {}: opening {} m, fingers {} m high, fingertips {} m beyond the grasp point {:?} m",
        grasp.object_id, grasp.width, grasp.height, grasp.depth, grasp.translation
    );
    println!(
        "  gripper axes (columns of R): approach {:.3?}, closing {:.3?}, height {:.3?}",
        grasp.axis(0),
        grasp.axis(1),
        grasp.axis(2)
    );
    let [left, right] = grasp.fingertips();
    println!("  fingertips at {left:.3?} and {right:.3?} m");

    let array = grasp.to_graspnet_array();
    println!("\nAs graspnetAPI's 17 floats (the GraspSet message carries these):");
    println!("  score, width, height, depth: {:?}", &array[..4]);
    println!("  R, row-major:                {:.3?}", &array[4..13]);
    println!("  translation (m):             {:?}", &array[13..16]);
    println!("  object id:                   {}", array[16]);

    let back = Grasp::from_graspnet_array(&array)?;
    let carried = back.score == grasp.score
        && back.width == grasp.width
        && back.height == grasp.height
        && back.depth == grasp.depth
        && back.rotation == grasp.rotation
        && back.translation == grasp.translation
        && back.object_id == grasp.object_id;
    println!(
        "read back: every field the array carries is equal: {carried}; friction derived as \
         1.1 - score = {:.1} (the array has no contacts: both at the grasp point)",
        back.friction
    );
    assert!(carried, "the 17 floats did not round-trip");
    assert_eq!(back.to_graspnet_array(), array);

    println!("\nMalformed arrays are refused (bytes from the network are untrusted):");
    let mut not_finite = array;
    not_finite[14] = f32::NAN;
    let mut stretched = array;
    for v in &mut stretched[4..7] {
        *v *= 1.5;
    }
    let mut negative = array;
    negative[1] = -0.01;
    for (what, bad) in [
        ("a NaN in the translation", not_finite),
        ("R's first row stretched by 1.5", stretched),
        ("a negative opening", negative),
    ] {
        let error = Grasp::from_graspnet_array(&bad).expect_err("refused");
        println!("  {what:<32} -> {error}");
    }

    let hand = PandaHand::default();
    let pose = grasp.panda_pose(&hand);
    let (tcp, quaternion) = position_quaternion(&pose.tcp);
    let flange = [pose.hand[0][3], pose.hand[1][3], pose.hand[2][3]];
    let apart: f64 = (0..3)
        .map(|i| (tcp[i] - flange[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    println!(
        "\nThe Panda for this grasp (camera frame): TCP, between the pads, at {tcp:.4?} m, \
         quaternion (x y z w) {quaternion:.3?};"
    );
    println!(
        "  the panda_hand frame {apart:.4} m behind it, at {flange:.4?} m; command an opening of \
         {} m (at most {} m)",
        pose.width, hand.max_opening
    );

    // Two contacts 4 cm apart across the jaws; the right-hand normal tilts by `tilt` degrees.
    println!("\nForce closure of two contacts (Nguyen): the friction needed is tan of the larger");
    println!("angle between a contact normal and the line between the contacts.");
    let (c1, c2) = ([0.0, -0.02, 0.0], [0.0, 0.02, 0.0]);
    let n1 = [0.0, 1.0, 0.0];
    for tilt in [0f32, 20.0, 35.0, 60.0] {
        let t = tilt.to_radians();
        let n2 = [t.sin(), -t.cos(), 0.0];
        let needed = required_friction(c1, n1, c2, n2);
        let holds: Vec<String> = [0.2f32, 0.4, 0.6, 1.0]
            .iter()
            .map(|&mu| {
                let ok = in_force_closure(c1, n1, c2, n2, mu);
                format!("mu {mu:.1}: {}", if ok { "holds" } else { "slips" })
            })
            .collect();
        let rung = ladder_mu(needed).map_or("none".to_string(), |mu| format!("{mu}"));
        println!(
            "  normal tilted {tilt:>2} degrees: needs mu {needed:.3}, GraspNet ladder rung {rung}; {}",
            holds.join(", ")
        );
    }
    Ok(())
}
