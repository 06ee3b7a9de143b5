//! Prints the top grasps of one synthetic task next to their simulated outcome (debug aid).
//! `cargo run --example debug_task -- SCENE TASK`
fn main() -> anyhow::Result<()> {
    let a: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|s| s.parse().ok())
        .collect();
    let (sid, ti) = (
        a.first().copied().unwrap_or(0),
        a.get(1).copied().unwrap_or(0) as usize,
    );
    let scene = gasflow_sim::synthetic_scene::generate_scene(sid, &Default::default())?;
    let cfg = gasflow_grasp::PlannerConfig::default();
    let target = scene.tasks[ti];
    let mask = scene.mask(&target);
    if let Some(out) = std::env::args().nth(3) {
        // A picture: depth as grey, the mask in red.
        let mut img = image::RgbImage::new(mask.width, mask.height);
        for (i, px) in img.pixels_mut().enumerate() {
            let g = (255.0 - (scene.depth.data[i] as f32 - 400.0).clamp(0.0, 600.0) * 0.4) as u8;
            *px = if mask.data[i] != 0 {
                image::Rgb([255, g / 2, g / 2])
            } else {
                image::Rgb([g, g, g])
            };
        }
        img.save(&out)?;
    }
    println!("mask area {} px", mask.area());
    let set = gasflow_grasp::plan_grasps(&scene.depth, &mask, &scene.intrinsics, &cfg)?;
    println!(
        "{} : {} grasps, {}",
        scene.task_name(&target),
        set.grasps.len(),
        set.counts
    );
    for g in set.grasps.iter().take(8) {
        let c = &g.camera;
        let o = scene.sim.simulate(c, &target, &cfg.hand);
        println!(
            "q {:.3} est mu {:.2} w {:.3} cw {:.3} d {:.2} ax {:.2?} y {:.2?}",
            c.quality,
            c.required_friction,
            c.width,
            c.contact_width,
            c.depth,
            c.axis(0),
            c.axis(1)
        );
        println!("   planned contacts {:.3?}", c.contacts);
        if o.collision.is_some() {
            let cloud = gasflow_grasp::planner::scene_cloud_for(
                &scene.depth,
                &mask,
                &scene.intrinsics,
                &gasflow_grasp::PlannerConfig::default(),
            );
            let local: Vec<[f32; 3]> = cloud
                .points
                .iter()
                .map(|p| {
                    let d = [
                        p[0] - c.translation[0],
                        p[1] - c.translation[1],
                        p[2] - c.translation[2],
                    ];
                    std::array::from_fn(|j| (0..3).map(|i| c.rotation[i][j] * d[i]).sum())
                })
                .collect();
            for b in cfg.hand.boxes(c.width, c.depth, true) {
                let n = local.iter().filter(|q| b.contains(**q)).count();
                println!(
                    "   box {} {:?}..{:?}: {} cloud points",
                    b.name, b.min, b.max, n
                );
            }
        }
        match &o.contacts {
            Some([l, r]) => println!(
                "   sim: coll {:?} mu {:.2} on_target {} L {:.3?} obj {} part {} n {:.2?} | R {:.3?} obj {} part {} n {:.2?}",
                o.collision,
                o.required_friction,
                o.on_target,
                l.point,
                l.object,
                l.part,
                l.normal,
                r.point,
                r.object,
                r.part,
                r.normal
            ),
            None => println!("   sim: coll {:?} no contacts", o.collision),
        }
    }
    Ok(())
}
