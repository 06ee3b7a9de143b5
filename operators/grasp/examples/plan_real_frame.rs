//! Plans grasps on the one real GraspNet frame (`tests/fixtures/graspnet-example`) and
//! prints the planning time.
//!
//! `cargo run -p gasflow-grasp --example plan_real_frame [-- DIR]`

use gasflow_grasp::{DepthImage, Intrinsics, Mask, PlannerConfig, plan_grasps};
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/graspnet-example")
        });
    let depth = DepthImage::read_png(&dir.join("depth.png"))?;
    let mask = Mask::read_png(&dir.join("workspace_mask.png"))?;
    let k = Intrinsics::graspnet_kinect();
    // Optional planner overrides as JSON, e.g. '{"num_samples": 64}'.
    let cfg: PlannerConfig = match std::env::args().nth(2) {
        Some(j) => serde_json::from_str(&j)?,
        None => PlannerConfig::default(),
    };
    println!("threads: {}", rayon::current_num_threads());
    {
        use gasflow_grasp::planner::{scene_cloud_for, support_band, support_plane_of};
        let cloud = scene_cloud_for(&depth, &mask, &k, &cfg);
        let plane = support_plane_of(&cloud, &cfg);
        if let Some(pl) = plane {
            let on = |t: bool| {
                cloud
                    .points
                    .iter()
                    .zip(&cloud.is_target)
                    .filter(|(q, it)| **it == t && pl.height(**q).abs() < support_band(&pl, &cfg))
                    .count()
            };
            println!(
                "support plane: normal {:.3?}, offset {:.3} m, noise {:.4} m; within its band: {} of {} target points, {} of {} others",
                pl.normal,
                pl.offset,
                pl.noise,
                on(true),
                cloud.target_count(),
                on(false),
                cloud.len() - cloud.target_count()
            );
            for tol in [0.001f32, 0.002, 0.003, 0.004, 0.006, 0.01] {
                let n = cloud
                    .points
                    .iter()
                    .filter(|q| pl.height(**q).abs() < tol)
                    .count();
                println!("  within {tol} m: {n}");
            }
        } else {
            println!("no support plane");
        }
    }
    let mut times = Vec::new();
    let mut cpu = Vec::new();
    for run in 0..5 {
        let c0 = cpu_seconds();
        let set = plan_grasps(&depth, &mask, &k, &cfg)?;
        times.push(set.timings.total);
        if let (Some(a), Some(b)) = (c0, cpu_seconds()) {
            cpu.push(b - a);
        }
        if run == 0 {
            println!(
                "cloud {} points ({} target), {} grasps; {}",
                set.cloud_points,
                set.target_points,
                set.grasps.len(),
                set.counts
            );
            for g in set.grasps.iter().take(5) {
                let c = &g.camera;
                println!(
                    "  quality {:.3} mu {:.1} width {:.3} depth {:.2} t {:?}",
                    c.quality, c.friction, c.width, c.depth, c.translation
                );
            }
        }
        println!(
            "run {run}: total {:.3} s (cloud {:.3}, candidates {:.3}, nms {:.3})",
            set.timings.total, set.timings.cloud, set.timings.candidates, set.timings.nms
        );
    }
    times.sort_by(f64::total_cmp);
    println!(
        "median planning time: {:.3} s (wall clock)",
        times[times.len() / 2]
    );
    if !cpu.is_empty() {
        cpu.sort_by(f64::total_cmp);
        let c = cpu[cpu.len() / 2];
        println!(
            "median CPU time: {c:.3} s, i.e. {:.3} s on {} idle cores (the machine may be shared)",
            c / rayon::current_num_threads() as f64,
            rayon::current_num_threads()
        );
    }
    Ok(())
}

/// User + system CPU seconds of this process (Linux `/proc/self/stat`, 100 ticks a second).
fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
