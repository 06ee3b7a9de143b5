//! Why mug handles get no grasp: for each mug handle of the synthetic bench's scenes, its
//! visible pixels (in the scene, and with the other objects removed: occlusion by clutter vs.
//! by the mug's own body), which way it points (0 degrees = at the camera, 180 = away), and the
//! top-1 outcome under planner variants that each relax one suspect (unseen-space test,
//! approach cone, collision margin, sampling).
//! `cargo run --release --example handle_failures -- [SCENES] [JSON]`
//! (JSON: planner overrides applied to every variant, e.g. the configuration under test).
use gasflow::bench::grasp::evaluation::{EvalOptions, evaluate_scene};
use gasflow_grasp::PlannerConfig;
use gasflow_sim::mesh::MUG_HANDLE;
use gasflow_sim::synthetic_scene::{SceneParams, generate_scene, render};
use gasflow_sim::trial::SimScene;

fn main() -> anyhow::Result<()> {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let base: serde_json::Value = match std::env::args().nth(2) {
        Some(j) => serde_json::from_str(&j)?,
        None => serde_json::json!({}),
    };
    let variant = |extra: serde_json::Value| -> anyhow::Result<PlannerConfig> {
        let mut v = base.clone();
        for (k, x) in extra.as_object().expect("object") {
            v[k] = x.clone();
        }
        Ok(serde_json::from_value(v)?)
    };
    let variants: Vec<(&str, PlannerConfig)> = vec![
        ("given", variant(serde_json::json!({}))?),
        (
            "no unseen-space test",
            variant(serde_json::json!({"occlusion_margin": 10.0}))?,
        ),
        (
            "unseen margin 2 cm",
            variant(serde_json::json!({"occlusion_margin": 0.02}))?,
        ),
        (
            "cone 60",
            variant(serde_json::json!({"approach_cone_deg": 60.0}))?,
        ),
        (
            "margin 1 mm",
            variant(serde_json::json!({"collision_margin": 0.001}))?,
        ),
        (
            "4x samples",
            variant(serde_json::json!({"num_samples": 512, "sample_spacing": 0.005}))?,
        ),
    ];
    let params = SceneParams::default();
    let opts = EvalOptions::default();
    print!("scene visible alone  facing ");
    for (name, _) in &variants {
        print!("| {name:<22}");
    }
    println!();
    let mut fails = vec![0usize; variants.len()];
    for sid in 0..n {
        let scene = generate_scene(sid, &params)?;
        let Some(target) = scene.tasks.iter().find(|t| t.part == Some(MUG_HANDLE)) else {
            continue;
        };
        let visible = scene.mask(target).area();
        // The mug alone on the table: what its own body hides.
        let alone_objects = vec![
            scene.objects[0].clone(),
            scene.objects[target.object].clone(),
        ];
        let alone = SimScene::new(&alone_objects)?;
        let (_, labels) = render(
            &alone,
            &scene.intrinsics,
            params.width,
            params.height,
            0.0,
            0,
        );
        let alone_px = labels.iter().filter(|&&l| l == 2 * 16 + MUG_HANDLE).count();
        // Handle direction in the camera frame: handle centroid minus the mug's axis point.
        let mug = &scene.objects[target.object];
        let (mut c, mut k) = ([0.0f64; 3], 0.0);
        for (f, &p) in mug.faces.iter().zip(&mug.face_parts) {
            if p == MUG_HANDLE {
                for &i in f {
                    let v = mug.vertices[i as usize];
                    for a in 0..3 {
                        c[a] += v[a] as f64;
                    }
                    k += 1.0;
                }
            }
        }
        let local = [c[0] / k, c[1] / k, 0.0];
        let m = &mug.pose;
        let dir: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| m[i][j] * local[j]).sum());
        let centre = [m[0][3], m[1][3], m[2][3]];
        // Angle between the handle's direction and the direction to the camera, both
        // projected on the table plane (its normal is the pose's z column).
        let up = [m[0][2], m[1][2], m[2][2]];
        let flat = |v: [f64; 3]| {
            let d: f64 = (0..3).map(|i| v[i] * up[i]).sum();
            let w: [f64; 3] = std::array::from_fn(|i| v[i] - d * up[i]);
            let n = (w.iter().map(|x| x * x).sum::<f64>()).sqrt().max(1e-9);
            w.map(|x| x / n)
        };
        let to_cam = flat(centre.map(|x| -x));
        let h = flat(dir);
        let facing = (0..3)
            .map(|i| to_cam[i] * h[i])
            .sum::<f64>()
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        print!("{sid:>5} {visible:>7} {alone_px:>5} {facing:>6.0} ");
        let mut why = None;
        for (vi, (_, cfg)) in variants.iter().enumerate() {
            let r = evaluate_scene(sid, &scene, cfg, &opts)
                .into_iter()
                .find(|t| t.task.ends_with("handle"))
                .expect("a handle task");
            let cell = match (&r.error, r.top1_success) {
                (Some(e), _) => {
                    fails[vi] += 1;
                    if vi == 0 {
                        why = Some(e.clone());
                    }
                    "no grasp".to_string()
                }
                (None, true) => format!("ok ({})", r.grasps),
                (None, false) => format!(
                    "fail {}",
                    r.top1_failure
                        .unwrap_or_default()
                        .chars()
                        .take(17)
                        .collect::<String>()
                ),
            };
            print!("| {cell:<22}");
        }
        println!();
        if let Some(w) = why {
            println!("      {w}");
        }
    }
    print!("no grasp:                   ");
    for f in fails {
        print!("| {f:<22}");
    }
    println!();
    Ok(())
}
