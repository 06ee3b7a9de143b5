//! One target of a GraspNet-format scene: the plan, its top grasps next to their simulated
//! outcome, and (with `--jaws`) why the candidates square to the support plane were rejected
//! (debug aid).
//! `cargo run --example debug_scene_target -- SCENE_DIR FRAME OBJECT [CONFIG.json] [--jaws]`
use gasflow::bench::grasp::scenes::{default_targets, read_frame, truth_mask};
use gasflow_execute::scene_geometry::SceneGeometry;
use gasflow_grasp::jaw_contacts::{ClosingParams, LocalPoint, close_jaws};
use gasflow_grasp::normals::pca_normal_among;
use gasflow_grasp::planner::{sample_grasp_points, scene_cloud_for};
use gasflow_grasp::voxel_grid::VoxelGrid;
use gasflow_grasp::{PlannerConfig, plan_grasps};
use gasflow_hand::grasp::approach_basis;
use gasflow_hand::vec3::dot;
use gasflow_sim::trial::TargetPart;
use std::collections::BTreeMap;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let jaws = args.iter().any(|a| a == "--jaws");
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    anyhow::ensure!(
        pos.len() >= 3,
        "usage: SCENE_DIR FRAME OBJECT [CONFIG.json] [--jaws]"
    );
    let frame: u32 = pos[1].parse()?;
    let object: u32 = pos[2].parse()?;
    let cfg: PlannerConfig =
        gasflow::bench::grasp::read_json(&pos.get(3).map(std::path::PathBuf::from))?;
    let mut g = SceneGeometry::open(std::path::Path::new(pos[0]), "kinect", true)?;
    let inputs = read_frame(&mut g, frame)?;
    let t = default_targets(&inputs.geometry, None)
        .into_iter()
        .find(|t| t.object_id == object)
        .ok_or_else(|| anyhow::anyhow!("object {object} is not a target of this frame"))?;
    let mask = truth_mask(&inputs.label, &inputs.parts, &t);
    println!("{}: mask {} px", t.name, mask.area());
    let target = TargetPart {
        object: t.annotation_index,
        part: t.part,
    };
    match plan_grasps(&inputs.depth, &mask, &inputs.intrinsics, &cfg) {
        Ok(set) => {
            println!("{} grasps, {}", set.grasps.len(), set.counts);
            for pg in set.grasps.iter().take(
                std::env::var("TOP")
                    .ok()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(10),
            ) {
                let c = &pg.camera;
                let o = inputs.geometry.scene.simulate(c, &target, &cfg.hand);
                println!(
                    "q {:.3} est mu {:.2} w {:.3} cw {:.3} d {:.4} ax {:.2?} y {:.2?} | sim coll {:?} mu {:.2} on_target {}",
                    c.quality,
                    c.required_friction,
                    c.width,
                    c.contact_width,
                    c.depth,
                    c.axis(0),
                    c.axis(1),
                    o.collision,
                    o.required_friction,
                    o.on_target
                );
                if let Some(hit) = &o.collision {
                    locate_collision(&inputs, c, &cfg.hand, hit);
                }
                if let Some([l, r]) = &o.contacts {
                    println!(
                        "   sim contacts L {:.4?} n {:.2?} | R {:.4?} n {:.2?}; planned {:.4?}",
                        l.point, l.normal, r.point, r.normal, c.contacts
                    );
                }
            }
        }
        Err(e) => println!("{e}"),
    }
    if !jaws {
        return Ok(());
    }
    // Why the jaws fail square to the support plane.
    let k = &inputs.intrinsics;
    let cloud = scene_cloud_for(&inputs.depth, &mask, k, &cfg);
    let grid = VoxelGrid::new(&cloud.points, 0.02);
    let params = ClosingParams {
        clearance: cfg.clearance,
        min_clearance: cfg.min_clearance,
        empty_threshold: cfg.empty_threshold,
        collision_margin: cfg.collision_margin,
    };
    // The true table plane (top face z = 0 of the table frame) in the camera frame.
    let tfc = gasflow_hand::grasp::pose4(&g.scene.camera.pose(frame)?);
    let cft = gasflow_execute::scene_geometry::rigid_inverse(&tfc);
    let tn = [cft[0][2] as f32, cft[1][2] as f32, cft[2][2] as f32];
    let tp = [cft[0][3] as f32, cft[1][3] as f32, cft[2][3] as f32];
    let support = gasflow_grasp::planner::support_plane_of(&cloud, &cfg);
    println!("support plane {support:?}, true table normal {tn:?}");
    let mut tally: BTreeMap<String, usize> = BTreeMap::new();
    let mut shown = 0;
    for si in sample_grasp_points(&cloud, &cfg) {
        let p = cloud.points[si];
        let Some(n) = pca_normal_among(&cloud.points, &grid, si, cfg.normal_radius, 6, |j| {
            cloud.is_target[j as usize]
        }) else {
            continue;
        };
        let Some(plane) = &support else {
            println!("no support plane");
            break;
        };
        let a = [-plane.normal[0], -plane.normal[1], -plane.normal[2]];
        let d_s = plane.height(p) - cfg.support_gap;
        if si % 3 == 0 {
            let h = dot([p[0] - tp[0], p[1] - tp[1], p[2] - tp[2]], tn);
            println!(
                "sample {si}: pca normal {n:.3?}, angle to the table normal {:.1} deg, height above the table {:.4} m",
                dot(n, tn).clamp(-1.0, 1.0).acos().to_degrees(),
                h,
            );
        }
        let (ay0, az0) = approach_basis(a);
        let mut pts = Vec::new();
        grid.for_each_within(&cloud.points, p, 0.12, |j| {
            let q = cloud.points[j as usize];
            if !cloud.is_target[j as usize] && plane.height(q).abs() < cfg.support_gap {
                return;
            }
            let r = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
            pts.push((
                [dot(r, a), dot(r, ay0), dot(r, az0)],
                cloud.is_target[j as usize],
                j,
            ));
        });
        for ka in 0..cfg.num_angles {
            let ang = ka as f32 * std::f32::consts::PI / cfg.num_angles as f32;
            let (s, c) = ang.sin_cos();
            let local: Vec<LocalPoint> = pts
                .iter()
                .map(|&(q, t, j)| LocalPoint {
                    p: [q[0], c * q[1] + s * q[2], -s * q[1] + c * q[2]],
                    target: t,
                    index: j,
                })
                .filter(|lp| lp.p[2].abs() < 0.0125)
                .collect();
            for d in [d_s] {
                let r = close_jaws(&local, d, &cfg.hand, &params);
                let key = format!(
                    "{:?}",
                    r.as_ref()
                        .map(|c| format!("ok, envelope mu {:.1}", c.required_friction.min(9.9)))
                        .map_err(|e| *e)
                );
                *tally.entry(key).or_default() += 1;
                if matches!(r, Err(gasflow_grasp::jaw_contacts::Rejection::Collision)) && shown < 12
                {
                    shown += 1;
                    // The jaws' extremes as close_jaws finds them, then the points in the pads.
                    let ins: Vec<&LocalPoint> = local
                        .iter()
                        .filter(|lp| {
                            lp.p[2].abs() < 0.5 * cfg.hand.pad_height
                                && lp.p[0] > d - cfg.hand.finger_length
                                && lp.p[0] <= d
                                && lp.p[1].abs() < 0.04
                        })
                        .collect();
                    let lo = ins.iter().map(|l| l.p[1]).fold(f32::INFINITY, f32::min);
                    let hi = ins.iter().map(|l| l.p[1]).fold(f32::NEG_INFINITY, f32::max);
                    let m = cfg.collision_margin;
                    println!("sample {si} angle {ka} d {d:.4}: collision, y {lo:.4}..{hi:.4}");
                    for lp in &local {
                        let q = lp.p;
                        if q[1] > lo && q[1] < hi {
                            continue;
                        }
                        let out = if q[1] <= lo {
                            lo - cfg.clearance - q[1]
                        } else {
                            q[1] - hi - cfg.clearance
                        };
                        if q[0] > d - cfg.hand.finger_length - m
                            && q[0] <= d + m
                            && out > -m
                            && out < cfg.hand.pad_thickness + m
                            && q[2].abs() < 0.5 * cfg.hand.pad_height + m
                        {
                            let w = cloud.points[lp.index as usize];
                            println!(
                                "   in pad: local {:.4?} out {out:.4} target {} height {:.4}",
                                q,
                                lp.target,
                                plane.height(w)
                            );
                        }
                    }
                }
            }
        }
    }
    for (k, v) in tally {
        println!("{k}: {v}");
    }
    Ok(())
}

/// Where the colliding box meets the scene: for points of the box, whether the camera saw them
/// free (in front of the observed surface), within 1 cm behind it, or deeper; and what the
/// camera ray to them hits first.
fn locate_collision(
    inputs: &gasflow::bench::grasp::scenes::FrameInputs,
    g: &gasflow_grasp::Grasp,
    hand: &gasflow_grasp::PandaHand,
    hit: &str,
) {
    let name = hit.split(" / ").next().unwrap_or("");
    let Some(b) = hand
        .boxes(g.width, g.depth, true)
        .into_iter()
        .find(|b| b.name == name)
    else {
        return;
    };
    let k = &inputs.intrinsics;
    let (w, h) = (inputs.depth.width as i64, inputs.depth.height as i64);
    // The observed depth (metres) at a camera-frame point's pixel; None outside the image.
    let observed = |p: [f32; 3]| {
        let u = (k.fx * p[0] / p[2] + k.cx).round() as i64;
        let v = (k.fy * p[1] / p[2] + k.cy).round() as i64;
        (u >= 0 && v >= 0 && u < w && v < h)
            .then(|| inputs.depth.data[(v * w + u) as usize] as f32 / 1000.0)
    };
    let r = &g.rotation;
    let to_cam = |q: [f32; 3]| -> [f32; 3] {
        std::array::from_fn(|a| g.translation[a] + r[a][0] * q[0] + r[a][1] * q[1] + r[a][2] * q[2])
    };
    let mut tally: BTreeMap<String, usize> = BTreeMap::new();
    let n = 6;
    for i in 0..n {
        for j in 0..n {
            for l in 0..n {
                let f = |t: usize, lo: f32, hi: f32| lo + (hi - lo) * (t as f32 + 0.5) / n as f32;
                let q = [
                    f(i, b.min[0], b.max[0]),
                    f(j, b.min[1], b.max[1]),
                    f(l, b.min[2], b.max[2]),
                ];
                let p = to_cam(q);
                let seen = match observed(p) {
                    None => "outside the image",
                    Some(z) if z == 0.0 => "no depth",
                    Some(z) if p[2] < z => "seen free",
                    Some(z) if p[2] < z + 0.01 => "< 1 cm behind",
                    Some(_) => ">= 1 cm behind",
                };
                let len = dot(p, p).sqrt();
                let dir = [p[0] / len, p[1] / len, p[2] / len];
                let first = match inputs.geometry.scene.cast_ray([0.0; 3], dir, 3.0) {
                    Some(hit) if hit.distance < len => format!(
                        "behind {} part {}",
                        inputs.geometry.scene.name(hit.object),
                        hit.part
                    ),
                    Some(_) => "in front of the first hit".into(),
                    None => "no hit".into(),
                };
                *tally.entry(format!("{seen}, {first}")).or_default() += 1;
            }
        }
    }
    println!("   {name} sample points: {tally:?}");
    // Where the scene surface crosses the box: rays along the closing axis through it.
    let yaxis = [r[0][1], r[1][1], r[2][1]];
    let span = b.max[1] - b.min[1];
    let mut crossings = Vec::new();
    for i in 0..=8 {
        for l in 0..=8 {
            let x = b.min[0] + (b.max[0] - b.min[0]) * i as f32 / 8.0;
            let z = b.min[2] + (b.max[2] - b.min[2]) * l as f32 / 8.0;
            if let Some(hit) = inputs
                .geometry
                .scene
                .cast_ray(to_cam([x, b.min[1], z]), yaxis, span)
            {
                let yl = b.min[1] + hit.distance;
                let cam = to_cam([x, yl, z]);
                let obs = observed(cam).map_or(f32::NAN, |z| z - cam[2]);
                crossings.push(format!(
                    "x {x:.4} y {yl:.4} z {z:.4} part {} obs-z {obs:+.4}",
                    hit.part
                ));
            }
        }
    }
    println!(
        "   box x {:.4}..{:.4} y {:.4}..{:.4} z {:.4}..{:.4}; {} of 81 rays cross it",
        b.min[0],
        b.max[0],
        b.min[1],
        b.max[1],
        b.min[2],
        b.max[2],
        crossings.len()
    );
    for c in crossings.iter().step_by((crossings.len() / 8).max(1)) {
        println!("     {c}");
    }

    // Which face of the box meets the scene: the collision with that face pulled in by 2 mm.
    let mut tries = Vec::new();
    let shrunk = |f: &dyn Fn(&mut gasflow_grasp::PandaHand, &mut gasflow_grasp::Grasp)| {
        let (mut h2, mut g2) = (hand.clone(), g.clone());
        f(&mut h2, &mut g2);
        inputs.geometry.scene.hand_collision(&g2, &h2).is_none()
    };
    let faces: [(
        &str,
        &dyn Fn(&mut gasflow_grasp::PandaHand, &mut gasflow_grasp::Grasp),
    ); 5] = [
        ("inner (wider)", &|_, g| g.width += 0.004),
        ("outer", &|h, _| h.pad_thickness -= 0.002),
        ("tip", &|h, g| {
            g.depth -= 0.002;
            h.pad_length -= 0.002;
            h.finger_length -= 0.002;
        }),
        ("top", &|h, _| h.pad_length -= 0.002),
        ("sides (height)", &|h, _| h.pad_height -= 0.004),
    ];
    for (face, f) in faces {
        if shrunk(f) {
            tries.push(face);
        }
    }
    println!("   freed by moving in 2 mm: {:?}", tries);
}
