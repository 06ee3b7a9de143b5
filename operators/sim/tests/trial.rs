//! The simulated executor on known geometry.

use gasflow_hand::PandaHand;
use gasflow_hand::grasp::graspnet_rotation;
use gasflow_hand::grasp::{Grasp, IDENTITY_POSE};
use gasflow_sim::mesh::{MUG_BODY, MUG_HANDLE, box_mesh, mug_mesh, table_mesh, yaw_pose};
use gasflow_sim::trial::{SimScene, TargetPart};

/// A top-down grasp (approach -z, closing along `closing_angle` about z) at `t`.
fn top_down(t: [f32; 3], closing_angle: f32, width: f32, depth: f32) -> Grasp {
    // Approach (0, 0, -1): GraspNet's base y is (0, 1, 0) turned by the angle about x.
    let rotation = graspnet_rotation([0.0, 0.0, -1.0], closing_angle);
    Grasp {
        score: 0.0,
        friction: 0.0,
        required_friction: 0.0,
        quality: 0.0,
        width,
        contact_width: 0.0,
        height: 0.02,
        depth,
        rotation,
        translation: t,
        contacts: [t, t],
        object_id: -1,
    }
}

fn scene() -> SimScene {
    SimScene::new(&[
        table_mesh(IDENTITY_POSE),
        box_mesh("box", [0.04, 0.10, 0.06], yaw_pose(0.0, 0.0, 0.0, 0.0)),
        mug_mesh("mug", 0.04, 0.095, yaw_pose(0.25, 0.0, 0.0, 0.0)),
    ])
    .unwrap()
}

#[test]
fn a_box_grasped_across_its_faces_succeeds() {
    let s = scene();
    let hand = PandaHand::default();
    let target = TargetPart {
        object: 1,
        part: None,
    };
    // Closing along world x (the 4 cm side): base y of approach -z is (0, -1, 0)... find the
    // angle whose closing axis is +-x.
    let g = (0..12)
        .map(|k| {
            top_down(
                [0.0, 0.0, 0.06],
                k as f32 * std::f32::consts::PI / 12.0,
                0.05,
                0.03,
            )
        })
        .find(|g| g.axis(1)[0].abs() > 0.99)
        .unwrap();
    let o = s.simulate(&g, &target, &hand);
    assert!(o.collision.is_none(), "{o:?}");
    assert!(o.on_target && o.success_at(0.2), "{o:?}");
    let [l, r] = o.contacts.unwrap();
    assert!(((l.point[0] - r.point[0]).abs() - 0.04).abs() < 1e-4);
    // The wrong target: the jaws are on the box, not the mug.
    assert!(
        !s.simulate(
            &g,
            &TargetPart {
                object: 2,
                part: None
            },
            &hand
        )
        .success_at(1.2)
    );
}

#[test]
fn collisions_are_found() {
    let s = scene();
    let hand = PandaHand::default();
    let target = TargetPart {
        object: 1,
        part: None,
    };
    let across_x = |w: f32, d: f32, z: f32| {
        (0..12)
            .map(|k| top_down([0.0, 0.0, z], k as f32 * std::f32::consts::PI / 12.0, w, d))
            .find(|g| g.axis(1)[0].abs() > 0.99)
            .unwrap()
    };
    // Opening narrower than the box: the fingers land on it.
    let o = s.simulate(&across_x(0.03, 0.03, 0.06), &target, &hand);
    assert!(
        o.collision
            .as_deref()
            .is_some_and(|c| c.contains("pad / box")),
        "{o:?}"
    );
    // Fingertips 7 cm below the box top: through the table.
    let o = s.simulate(&across_x(0.05, 0.07, 0.06), &target, &hand);
    assert!(
        o.collision.as_deref().is_some_and(|c| c.contains("table")),
        "{o:?}"
    );
    // Closing across the 10 cm side with the 8 cm opening: a finger sits in the box.
    let along_y = (0..12)
        .map(|k| {
            top_down(
                [0.0, 0.0, 0.06],
                k as f32 * std::f32::consts::PI / 12.0,
                0.08,
                0.03,
            )
        })
        .find(|g| g.axis(1)[1].abs() > 0.99)
        .unwrap();
    assert!(s.simulate(&along_y, &target, &hand).collision.is_some());
}

#[test]
fn the_mug_handle_is_its_own_part() {
    let s = scene();
    let hand = PandaHand::default();
    // A ray onto the handle's outermost point and one onto the body.
    let handle = s
        .cast_ray([0.40, 0.0, 0.049], [-1.0, 0.0, 0.0], 1.0)
        .unwrap();
    assert_eq!((handle.object, handle.part), (2, MUG_HANDLE));
    let body = s.cast_ray([0.25, 0.0, 0.3], [0.0, 0.0, -1.0], 1.0).unwrap();
    assert_eq!((body.object, body.part), (2, MUG_BODY));
    assert!((body.point[2] - 0.095).abs() < 1e-4);
    // Pinching the handle's outer bar across its thickness (closing along world y), from +x.
    let x_bar = handle.point[0] - 0.008;
    let g = (0..12)
        .map(|k| {
            let r = graspnet_rotation([-1.0, 0.0, 0.0], k as f32 * std::f32::consts::PI / 12.0);
            let mut g = top_down([x_bar + 0.01, 0.0, 0.049], 0.0, 0.03, 0.015);
            g.rotation = r;
            g
        })
        .find(|g| g.axis(1)[1].abs() > 0.99)
        .unwrap();
    let o = s.simulate(
        &g,
        &TargetPart {
            object: 2,
            part: Some(MUG_HANDLE),
        },
        &hand,
    );
    assert!(o.collision.is_none() && o.on_target, "{o:?}");
    assert!(o.success_at(0.4), "{o:?}");
    assert!(
        !s.simulate(
            &g,
            &TargetPart {
                object: 2,
                part: Some(MUG_BODY)
            },
            &hand
        )
        .on_target
    );
}

#[test]
fn the_pads_collide_as_their_own_boxes_and_carry_the_contacts() {
    let hand = PandaHand::default();
    let target = TargetPart {
        object: 1,
        part: None,
    };
    // Across the 4 cm side at opening 5 cm: the pads' inner faces at x = +-2.5 cm, fingertips
    // 3 cm below the box top (z 0.03), pads from z 0.03 to 0.0485, links above.
    let across_x = |s: &SimScene| {
        let g = (0..12)
            .map(|k| {
                top_down(
                    [0.0, 0.0, 0.06],
                    k as f32 * std::f32::consts::PI / 12.0,
                    0.05,
                    0.03,
                )
            })
            .find(|g| g.axis(1)[0].abs() > 0.99)
            .unwrap();
        s.simulate(&g, &target, &hand)
    };
    let with_wall = |x: f32| {
        SimScene::new(&[
            table_mesh(IDENTITY_POSE),
            box_mesh("box", [0.04, 0.10, 0.06], yaw_pose(0.0, 0.0, 0.0, 0.0)),
            // 4.5 cm high: beside the pads, below the links.
            box_mesh("wall", [0.004, 0.10, 0.045], yaw_pose(x, 0.0, 0.0, 0.0)),
        ])
        .unwrap()
    };
    // A wall 12..16 mm outward of the +x pad's inner face: inside the 15.2 mm pad (a 10 mm
    // finger, graspnetAPI's, would clear it).
    let o = across_x(&with_wall(0.025 + 0.014));
    assert!(
        o.collision
            .as_deref()
            .is_some_and(|c| c.contains("pad / wall")),
        "{o:?}"
    );
    // 16..20 mm outward: clear of the pad, below the link: the grasp holds.
    let o = across_x(&with_wall(0.025 + 0.018));
    assert!(o.collision.is_none() && o.success_at(0.2), "{o:?}");
    // The contacts lie on the pads: the box spans the whole finger (z 0.03..0.06), the
    // patches only the pads' 18.5 mm (z 0.03..0.0485).
    let s = scene();
    let g = (0..12)
        .map(|k| {
            top_down(
                [0.0, 0.0, 0.06],
                k as f32 * std::f32::consts::PI / 12.0,
                0.05,
                0.03,
            )
        })
        .find(|g| g.axis(1)[0].abs() > 0.99)
        .unwrap();
    let patches = s.jaw_patches(&g, &hand).unwrap();
    for h in patches.iter().flatten() {
        assert!(
            h.point[2] >= 0.03 - 1e-4 && h.point[2] <= 0.0485 + 1e-4,
            "{:?}",
            h.point
        );
    }
    assert!(patches.iter().all(|p| !p.is_empty()));
}
