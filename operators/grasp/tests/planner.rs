//! The planner on rendered scenes: geometry it must get right.

mod common;

use common::{dot, render_scene};
use gasflow_grasp::planner::{PlanError, PlannerConfig, plan_grasps};
use gasflow_grasp::{DepthImage, Intrinsics, Mask};
use gasflow_hand::grasp::IDENTITY_POSE;
use gasflow_sim::mesh::{box_mesh, table_mesh, yaw_pose};
use gasflow_sim::trial::TargetPart;

/// All of scene object `object` (the table is 0).
fn whole(object: usize) -> TargetPart {
    TargetPart { object, part: None }
}

/// A 4 x 10 x 6 cm box on the table, seen from 0.6 m straight above.
fn box_scene() -> common::TestScene {
    render_scene(
        vec![
            table_mesh(IDENTITY_POSE),
            box_mesh("box", [0.04, 0.10, 0.06], yaw_pose(0.0, 0.0, 0.0, 0.0)),
        ],
        [0.0, 0.0, 0.6],
        [0.0, 0.0, 0.0],
        0.5,
    )
}

#[test]
fn a_box_between_the_fingers_is_grasped_at_its_width() {
    let scene = box_scene();
    let target = whole(1);
    let mask = scene.mask(target);
    let cfg = PlannerConfig::default();
    let set = plan_grasps(&scene.depth, &mask, &scene.k, &cfg).expect("the box is graspable");
    let best = &set.grasps[0].camera;
    // Closing across the 4 cm side (world x), never along the 10 cm side.
    let x_world = scene.dir_in_camera([1.0, 0.0, 0.0]);
    assert!(
        dot(best.axis(1), x_world).abs() > 0.95,
        "closing axis {:?}",
        best.axis(1)
    );
    assert!(
        (best.contact_width - 0.04).abs() < 0.006,
        "contact width {}",
        best.contact_width
    );
    assert!((best.width - (best.contact_width + 2.0 * cfg.clearance)).abs() < 1e-5);
    for g in &set.grasps {
        assert!(g.camera.width <= cfg.hand.max_opening + 1e-6);
        assert!(
            g.camera.contact_width < 0.07,
            "no grasp across the 10 cm side: {:?}",
            g.camera
        );
    }
    // And the simulated hand agrees: no collision, force closure on the box.
    let o = scene.sim.simulate(best, &target, &cfg.hand);
    assert!(o.success_at(0.2), "{o:?}");
}

#[test]
fn fingers_never_go_through_the_table() {
    // A flat box (2 cm high): fingertip depths of 3 and 4 cm would reach into the table.
    let scene = render_scene(
        vec![
            table_mesh(IDENTITY_POSE),
            box_mesh("flat box", [0.04, 0.08, 0.02], yaw_pose(0.0, 0.0, 0.0, 0.3)),
        ],
        [0.0, -0.2, 0.55],
        [0.0, 0.0, 0.0],
        0.5,
    );
    let target = whole(1);
    let cfg = PlannerConfig::default();
    let set = plan_grasps(&scene.depth, &scene.mask(target), &scene.k, &cfg).expect("graspable");
    for g in &set.grasps {
        let o = scene.sim.simulate(&g.camera, &target, &cfg.hand);
        assert!(
            o.collision.is_none(),
            "depth {}: {:?} {:?} axes {:?} {:?} {:?} box x {:?}",
            g.camera.depth,
            o.collision,
            g.camera,
            g.camera.axis(0),
            g.camera.axis(1),
            g.camera.axis(2),
            scene.dir_in_camera([0.0, 0.0, 1.0])
        );
    }
}

#[test]
fn every_contact_lies_in_the_mask() {
    let scene = gasflow_sim::synthetic_scene::generate_scene(3, &Default::default()).unwrap();
    let cfg = PlannerConfig::default();
    let mut planned = 0;
    for target in &scene.tasks {
        let mask = scene.mask(target);
        let Ok(set) = plan_grasps(&scene.depth, &mask, &scene.intrinsics, &cfg) else {
            continue;
        };
        for g in &set.grasps {
            planned += 1;
            for c in g.camera.contacts {
                assert!(
                    scene.intrinsics.projects_into(c, &mask),
                    "contact {c:?} off the mask"
                );
            }
        }
    }
    assert!(planned > 10, "only {planned} grasps");
}

#[test]
fn base_frame_grasps_follow_the_hand_eye_transform() {
    let scene = box_scene();
    let mask = scene.mask(whole(1));
    // The camera 0.5 m above a base frame, looking down (base z up).
    let cfg = PlannerConfig {
        base_from_camera: [
            [1.0, 0.0, 0.0, 0.4],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.5],
            [0.0, 0.0, 0.0, 1.0],
        ],
        ..Default::default()
    };
    let set = plan_grasps(&scene.depth, &mask, &scene.k, &cfg).unwrap();
    let g = &set.grasps[0];
    let (c, b) = (&g.camera, &g.base);
    assert!((b.translation[0] - (c.translation[0] + 0.4)).abs() < 1e-5);
    assert!((b.translation[1] + c.translation[1]).abs() < 1e-5);
    assert!((b.translation[2] - (0.5 - c.translation[2])).abs() < 1e-5);
    // Approaching from above: the base-frame approach points down.
    assert!(b.axis(0)[2] < -0.9, "{:?}", b.axis(0));
    // Panda convention: R_hand = [-g_z, g_y, g_x]; TCP at the pad centre, hand 0.1034 m behind.
    let p = &g.panda_base;
    for i in 0..3 {
        assert!((p.tcp[i][0] + b.rotation[i][2] as f64).abs() < 1e-5);
        assert!((p.tcp[i][1] - b.rotation[i][1] as f64).abs() < 1e-5);
        assert!((p.tcp[i][2] - b.rotation[i][0] as f64).abs() < 1e-5);
        let back = p.tcp[i][3] - p.hand[i][3];
        assert!((back - 0.1034 * b.rotation[i][0] as f64).abs() < 1e-5);
    }
    let tcp_depth = cfg.hand.tcp_depth(b.depth) as f64;
    assert!(
        (p.tcp[2][3] - (b.translation[2] as f64 + tcp_depth * b.rotation[2][0] as f64)).abs()
            < 1e-5
    );
    let a = c.to_graspnet_array();
    assert_eq!(a.len(), 17);
    assert_eq!((a[1], a[2], a[3]), (c.width, 0.02, c.depth));
    assert_eq!(
        (a[4], a[5], a[12], a[13], a[16]),
        (
            c.rotation[0][0],
            c.rotation[0][1],
            c.rotation[2][2],
            c.translation[0],
            -1.0
        )
    );
}

#[test]
fn bad_input_is_a_reason_not_a_panic() {
    let scene = box_scene();
    let k = scene.k;
    let cfg = PlannerConfig::default();
    let mask = scene.mask(whole(1));
    let empty = Mask {
        data: vec![0; mask.data.len()],
        ..mask.clone()
    };
    assert_eq!(
        plan_grasps(&scene.depth, &empty, &k, &cfg).unwrap_err(),
        PlanError::EmptyMask
    );

    let small = Mask {
        width: 10,
        height: 10,
        data: vec![255; 100],
    };
    let e = plan_grasps(&scene.depth, &small, &k, &cfg).unwrap_err();
    assert!(matches!(e, PlanError::SizeMismatch { .. }));
    assert!(e.to_string().contains("10x10"), "{e}");

    let zeros = DepthImage {
        data: vec![0; scene.depth.data.len()],
        ..scene.depth.clone()
    };
    assert!(matches!(
        plan_grasps(&zeros, &mask, &k, &cfg),
        Err(PlanError::NoDepth { .. })
    ));

    let short = DepthImage {
        data: vec![600; 5],
        ..scene.depth.clone()
    };
    assert!(matches!(
        plan_grasps(&short, &mask, &k, &cfg),
        Err(PlanError::BadBuffer { what: "depth", .. })
    ));

    let nan = Intrinsics { fx: f32::NAN, ..k };
    assert!(matches!(
        plan_grasps(&scene.depth, &mask, &nan, &cfg),
        Err(PlanError::BadIntrinsics(_))
    ));

    // Only the bare table in the mask: nothing to grasp there.
    let table = scene.mask(whole(0));
    let e = plan_grasps(&scene.depth, &table, &k, &cfg).unwrap_err();
    assert!(matches!(e, PlanError::NoValidCandidate(_)), "{e}");
    assert!(e.to_string().starts_with("no valid grasp:"), "{e}");

    // Masked pixels without depth.
    let mut holes = scene.depth.clone();
    for (d, m) in holes.data.iter_mut().zip(&mask.data) {
        if *m != 0 {
            *d = 0;
        }
    }
    assert!(matches!(
        plan_grasps(&holes, &mask, &k, &cfg),
        Err(PlanError::NoDepthInMask { .. })
    ));

    let mut bad = cfg.clone();
    bad.base_from_camera[3] = [0.0, 0.0, 1.0, 1.0];
    assert!(matches!(
        plan_grasps(&scene.depth, &mask, &k, &bad),
        Err(PlanError::BadConfig(_))
    ));
    // The metric settings and the penalties are bounded.
    for bad in [
        PlannerConfig {
            cloud_spacing: 0.01,
            ..cfg.clone()
        },
        PlannerConfig {
            occlusion_hole: -0.001,
            ..cfg.clone()
        },
        PlannerConfig {
            mask_tolerance: f32::NAN,
            ..cfg.clone()
        },
        PlannerConfig {
            swept_penalty: -1.0,
            ..cfg.clone()
        },
    ] {
        let r = plan_grasps(&scene.depth, &mask, &k, &bad);
        assert!(matches!(r, Err(PlanError::BadConfig(_))), "{r:?}");
    }
}

#[test]
fn config_rejects_unknown_fields_and_fills_defaults() {
    let cfg: PlannerConfig =
        serde_json::from_str(r#"{"top_k": 5, "hand": {"max_opening": 0.07}}"#).unwrap();
    assert_eq!(cfg.top_k, 5);
    assert_eq!(cfg.hand.max_opening, 0.07);
    assert_eq!(cfg.hand.tcp_offset, 0.1034);
    assert_eq!(cfg.depths, vec![0.005, 0.01, 0.02, 0.03, 0.04]);
    let e = serde_json::from_str::<PlannerConfig>(r#"{"top_kk": 5}"#).unwrap_err();
    assert!(e.to_string().contains("top_kk"), "{e}");
}

#[test]
fn a_mask_short_of_the_outline_needs_the_tolerance() {
    let scene = box_scene();
    let mask = scene.mask(whole(1)).grown(-3);
    // The jaws touch the box's outline, which the shrunk mask no longer covers.
    let strict = plan_grasps(&scene.depth, &mask, &scene.k, &PlannerConfig::default());
    assert!(
        matches!(strict, Err(PlanError::NoValidCandidate(_))),
        "{strict:?}"
    );
    // 8 mm at the mask's median depth: that many pixels, rounded.
    let cfg = PlannerConfig {
        mask_tolerance: 0.008,
        ..Default::default()
    };
    let mut zs: Vec<u16> = (0..mask.data.len())
        .filter(|&i| mask.data[i] != 0 && scene.depth.data[i] > 0)
        .map(|i| scene.depth.data[i])
        .collect();
    zs.sort_unstable();
    let z = zs[zs.len() / 2] as f32 * 0.001;
    let px = (0.008 * scene.k.fx.min(scene.k.fy) / z).round() as i32;
    assert!((3..=6).contains(&px), "{px} px");
    let set =
        plan_grasps(&scene.depth, &mask, &scene.k, &cfg).expect("grasps within the tolerance");
    let area = mask.grown(px);
    for g in &set.grasps {
        for c in g.camera.contacts {
            assert!(
                scene.k.projects_into(c, &area),
                "contact {c:?} beyond the tolerance"
            );
        }
    }
}

/// A 2.4 x 12 cm strip, 5 mm high (a fork's grip), flat on the table, seen from 45 degrees.
fn flat_strip_scene() -> common::TestScene {
    render_scene(
        vec![
            table_mesh(IDENTITY_POSE),
            box_mesh("strip", [0.024, 0.12, 0.005], yaw_pose(0.0, 0.0, 0.0, 0.4)),
        ],
        [0.0, -0.45, 0.45],
        [0.0, 0.0, 0.0],
        0.5,
    )
}

#[test]
fn a_part_lying_flat_is_pinched_from_straight_above_the_table() {
    let scene = flat_strip_scene();
    let target = whole(1);
    let mask = scene.mask(target);
    let cfg = PlannerConfig::default();
    let set = plan_grasps(&scene.depth, &mask, &scene.k, &cfg).expect("the strip is graspable");
    let best = &set.grasps[0].camera;
    // Square to the table (world -z), the fingertips between the table and the strip's top.
    let down = scene.dir_in_camera([0.0, 0.0, -1.0]);
    assert!(
        dot(best.axis(0), down) > 0.99,
        "approach {:?}",
        best.axis(0)
    );
    assert!(
        best.depth > 0.0 && best.depth < 0.005,
        "depth {}",
        best.depth
    );
    let o = scene.sim.simulate(best, &target, &cfg.hand);
    assert!(o.success_at(0.6), "{o:?}");
    for g in &set.grasps {
        let o = scene.sim.simulate(&g.camera, &target, &cfg.hand);
        assert!(o.collision.is_none(), "{:?} {:?}", o.collision, g.camera);
    }
    // Without the support plane every jaw across it reaches the table.
    let without = PlannerConfig {
        support_approach: false,
        ..PlannerConfig::default()
    };
    assert!(matches!(
        plan_grasps(&scene.depth, &mask, &scene.k, &without),
        Err(PlanError::NoValidCandidate(_))
    ));
    // A mask tolerance widens where the jaws may touch, not the target: the table beside the
    // strip stays the support, and the best grasp still holds (a tolerance that grew the
    // target took the table into it and left no grasp).
    let tolerant = PlannerConfig {
        mask_tolerance: 0.004,
        ..PlannerConfig::default()
    };
    let set = plan_grasps(&scene.depth, &mask, &scene.k, &tolerant)
        .expect("the strip is graspable within a tolerance");
    let o = scene
        .sim
        .simulate(&set.grasps[0].camera, &target, &cfg.hand);
    assert!(o.success_at(0.6), "{o:?}");
}

/// A UV sphere of `radius` resting on the table at the world origin (faces counter-clockwise
/// from outside).
fn ball(radius: f32) -> gasflow_sim::mesh::MeshObject {
    let (n_lat, n_lon) = (24u32, 48u32);
    let mut vertices = vec![[0.0, 0.0, 2.0 * radius]];
    for i in 1..n_lat {
        let th = std::f32::consts::PI * i as f32 / n_lat as f32;
        for j in 0..n_lon {
            let ph = 2.0 * std::f32::consts::PI * j as f32 / n_lon as f32;
            vertices.push([
                radius * th.sin() * ph.cos(),
                radius * th.sin() * ph.sin(),
                radius + radius * th.cos(),
            ]);
        }
    }
    vertices.push([0.0, 0.0, 0.0]);
    let bottom = vertices.len() as u32 - 1;
    let ring = |i: u32, j: u32| 1 + (i - 1) * n_lon + j % n_lon;
    let mut faces = Vec::new();
    for j in 0..n_lon {
        faces.push([0, ring(1, j), ring(1, j + 1)]);
        faces.push([bottom, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)]);
    }
    for i in 1..n_lat - 1 {
        for j in 0..n_lon {
            faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    gasflow_sim::mesh::MeshObject {
        name: "ball".into(),
        face_parts: vec![0; faces.len()],
        vertices,
        faces,
        pose: IDENTITY_POSE,
    }
}

#[test]
fn a_ball_wider_than_the_opening_needs_less_friction_with_soft_pads_and_tight_fingers() {
    // 8.8 cm across: with 5 mm clearance only chords 2.6 cm or more off its centre fit the
    // 8 cm opening, their end normals about 37 degrees off the closing line (mu 0.75); pairs
    // within the pads' 2 mm patches are nearer antipodal (the simulator judges on such
    // patches too). The observed points hold few such pairs: the gain is small, but there.
    let scene = render_scene(
        vec![table_mesh(IDENTITY_POSE), ball(0.044)],
        [0.0, -0.35, 0.55],
        [0.0, 0.0, 0.0],
        0.5,
    );
    let target = whole(1);
    let mask = scene.mask(target);
    let best_mu = |cfg: &PlannerConfig| {
        plan_grasps(&scene.depth, &mask, &scene.k, cfg)
            .expect("graspable")
            .grasps[0]
            .camera
            .required_friction
    };
    let full_clearance = PlannerConfig {
        min_clearance: 0.005,
        ..PlannerConfig::default()
    };
    let patch = best_mu(&full_clearance);
    let line = best_mu(&PlannerConfig {
        contact_patch: 0.0,
        ..full_clearance.clone()
    });
    assert!(patch < line - 0.01, "patch {patch}, line {line}");
    // With the fingers 1.5 mm off the ball where 5 mm do not fit, chords up to 7.7 cm fit:
    // about 28 degrees off the closing line, within mu 0.6.
    let tight = best_mu(&PlannerConfig::default());
    assert!(
        tight <= 0.6 && tight < patch - 0.1,
        "tight {tight}, patch {patch}"
    );
}

#[test]
fn fingers_within_the_margin_behind_a_surface_rank_by_how_far() {
    use gasflow_grasp::candidate_search::hand_hidden;
    use gasflow_grasp::free_space::FreeSpace;
    // A wall at 0.5 m filling the view; the hand approaches along the camera ray.
    let depth = DepthImage {
        width: 200,
        height: 200,
        data: vec![500; 200 * 200],
    };
    let k = Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 100.0,
        cy: 100.0,
    };
    let fs = FreeSpace::new(&depth, &k, 0.01, 0.003, 3);
    let hand = gasflow_grasp::PandaHand::default();
    // Columns: approach = camera z, closing = camera x, height = camera y.
    let rotation = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
    let d = 0.02;
    let hidden = |tip_z: f32| hand_hidden(&fs, &rotation, [0.0, 0.0, tip_z - d], 0.04, d, &hand);
    // Fingertips in front of the wall: nothing hidden.
    assert_eq!(hidden(0.495), Some(0.0));
    // 5 mm behind: half the 1 cm margin.
    let h = hidden(0.505).expect("within the margin");
    assert!((h - 0.5).abs() < 0.02, "hidden {h}");
    // 2 cm behind: refused.
    assert_eq!(hidden(0.52), None);
}

#[test]
fn a_flat_parts_straight_edges_are_seen_square() {
    // The strip's points carry the top face's normal; only the envelope across its edges says
    // they are square. Pairs of patch points across them must find that, wherever along the
    // pads the two extremes lie.
    let scene = flat_strip_scene();
    let target = whole(1);
    let mask = scene.mask(target);
    let cfg = PlannerConfig::default();
    let set = plan_grasps(&scene.depth, &mask, &scene.k, &cfg).expect("the strip is graspable");
    let mus: Vec<(f32, f32)> = set
        .grasps
        .iter()
        .take(3)
        .map(|g| {
            let o = scene.sim.simulate(&g.camera, &target, &cfg.hand);
            (g.camera.required_friction, o.required_friction)
        })
        .collect();
    // The simulator finds 0.03-0.04 for all three; contact normals alone said up to 0.25.
    assert!(
        mus.len() == 3 && mus.iter().all(|&(est, sim)| est < 0.1 && sim < 0.1),
        "(estimated, simulated) mu of the top 3: {mus:?}"
    );
}

#[test]
fn a_flat_part_is_pinched_square_to_the_table_from_any_side() {
    // The fingertips stop exactly `support_gap` above the table; rounding must not put them
    // into it, whichever way the strip lies and the camera looks.
    let cfg = PlannerConfig::default();
    let cameras = [(0.45, 0.45), (0.42, 0.5), (0.32, 0.38)];
    let mut failures = Vec::new();
    for (k, yaw) in [0.1f32, 0.5, 0.9, 1.3, 1.7, 2.1, 2.5, 2.9]
        .iter()
        .enumerate()
    {
        let (back, up) = cameras[k % 3];
        let scene = render_scene(
            vec![
                table_mesh(IDENTITY_POSE),
                box_mesh("strip", [0.016, 0.11, 0.005], yaw_pose(0.0, 0.0, 0.0, *yaw)),
            ],
            [0.0, -back, up],
            [0.0, 0.0, 0.0],
            0.5,
        );
        let target = whole(1);
        let mask = scene.mask(target);
        let ok = plan_grasps(&scene.depth, &mask, &scene.k, &cfg)
            .ok()
            .is_some_and(|set| {
                scene
                    .sim
                    .simulate(&set.grasps[0].camera, &target, &cfg.hand)
                    .success_at(0.6)
            });
        if !ok {
            failures.push(*yaw);
        }
    }
    assert!(failures.is_empty(), "no top-1 success at yaw {failures:?}");
}

#[test]
fn pads_on_the_contacts_rank_above_contacts_the_sweep_carries_down() {
    // `swept_penalty`: a contact above the pad counts against the grasp.
    let scene = box_scene();
    let target = whole(1);
    let mask = scene.mask(target);
    let hand = gasflow_grasp::PandaHand::default();
    // How many of the top grasp's contacts lie above its pads (along the approach).
    let swept = |cfg: &PlannerConfig| {
        let set = plan_grasps(&scene.depth, &mask, &scene.k, cfg).expect("graspable");
        let g = &set.grasps[0].camera;
        let a = g.axis(0);
        let tips = g.fingertips();
        g.contacts
            .iter()
            .zip(tips)
            .filter(|(c, tip)| {
                let r = [c[0] - tip[0], c[1] - tip[1], c[2] - tip[2]];
                dot(r, a) < -hand.pad_length
            })
            .count()
    };
    let without = swept(&PlannerConfig {
        swept_penalty: 0.0,
        ..PlannerConfig::default()
    });
    let with = swept(&PlannerConfig::default());
    // The box's walls go straight down, so both rank near equal on friction; the sweep is an
    // assumption, the pads on the observed contacts are not.
    assert!(
        without > 0,
        "without the penalty the top grasp reaches below both contacts"
    );
    assert_eq!(with, 0, "the top grasp's pads lie on its contacts");
}

/// A flat surface at 0.5 m seen at `scale` x 640 x 360 (half-Kinect intrinsics times `scale`)
/// with a round hole of `hole_m` metres across at its centre.
fn holed_plane(scale: f32, hole_m: f32) -> (DepthImage, Intrinsics) {
    let k = Intrinsics {
        fx: 315.8 * scale,
        fy: 315.6 * scale,
        cx: 320.0 * scale,
        cy: 180.0 * scale,
    };
    let (w, h) = ((640.0 * scale) as u32, (360.0 * scale) as u32);
    let r_px = 0.5 * hole_m * k.fx / 0.5;
    let data = (0..w * h)
        .map(|i| {
            let (u, v) = ((i % w) as f32 - k.cx, (i / w) as f32 - k.cy);
            if (u * u + v * v).sqrt() <= r_px {
                0
            } else {
                500
            }
        })
        .collect();
    (
        DepthImage {
            width: w,
            height: h,
            data,
        },
        k,
    )
}

#[test]
fn a_depth_hole_is_filled_as_far_in_metres_at_any_resolution() {
    // An 8 mm hole: its centre is 4 mm from a reading, within the 6 mm `occlusion_hole`. In
    // pixels that is 2.5 at 640 x 360 and 5 at 1280 x 720: a fixed 3-pixel reach (the setting
    // this replaced) left the larger image's hole open.
    let cfg = PlannerConfig::default();
    for scale in [1.0f32, 2.0] {
        let (depth, k) = holed_plane(scale, 0.008);
        let frame = gasflow_grasp::PreparedFrame::new(&depth, &k, &cfg).expect("a valid frame");
        // 5 cm behind the hole's centre: hidden by the surface around it.
        assert!(
            frame.free_space().occluded([0.0, 0.0, 0.55]),
            "at {scale} x 640 x 360 the hole reads as free space"
        );
        assert!(!frame.free_space().occluded([0.0, 0.0, 0.45]));
    }
    // A 2 cm hole stays open at both: 1 cm from any reading, past the reach.
    for scale in [1.0f32, 2.0] {
        let (depth, k) = holed_plane(scale, 0.02);
        let frame = gasflow_grasp::PreparedFrame::new(&depth, &k, &cfg).expect("a valid frame");
        assert!(!frame.free_space().occluded([0.0, 0.0, 0.55]));
    }
}

#[test]
fn a_scene_at_twice_the_resolution_is_grasped_as_well() {
    use gasflow_sim::synthetic_scene::{SceneParams, generate_scene};
    let cfg = PlannerConfig::default();
    let large = SceneParams {
        width: 1280,
        height: 720,
        ..SceneParams::default()
    };
    for seed in [1u64, 2] {
        let a = generate_scene(seed, &SceneParams::default()).expect("scene");
        let b = generate_scene(seed, &large).expect("scene");
        for (ta, tb) in a.tasks.iter().zip(&b.tasks) {
            let (ma, mb) = (a.mask(ta), b.mask(tb));
            let (pa, pb) = (
                plan_grasps(&a.depth, &ma, &a.intrinsics, &cfg).expect("plans at 640 x 360"),
                plan_grasps(&b.depth, &mb, &b.intrinsics, &cfg).expect("plans at 1280 x 720"),
            );
            // The best grasp holds at both.
            let (ga, gb) = (&pa.grasps[0].camera, &pb.grasps[0].camera);
            for (scene, t, g) in [(&a, ta, ga), (&b, tb, gb)] {
                let o = scene.sim.simulate(g, t, &cfg.hand);
                assert!(
                    o.success_at(0.6),
                    "scene {seed} {}: {o:?}",
                    scene.task_name(t)
                );
            }
        }
    }
}
