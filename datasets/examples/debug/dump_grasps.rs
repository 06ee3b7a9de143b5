//! Writes the 17-float grasps of one frame of scene 0 (graspnetAPI `loadGrasp` order) as .npy,
//! for comparing against graspnetAPI: `dump_grasps ROOT FRAME THRESH OUT.npy`.
use gasflow_datasets::graspnet::GraspNetRoot;
use gasflow_datasets::graspnet::npy::write_f64_array;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let scene = GraspNetRoot::new(&a[1]).open_scene(0, "kinect")?;
    let mut v = Vec::new();
    let mut n = 0u64;
    scene.for_each_grasp(a[2].parse()?, a[3].parse()?, |g| {
        v.extend(g.0.iter().map(|&x| x as f64));
        n += 1;
    })?;
    write_f64_array(std::path::Path::new(&a[4]), &[n, 17], &v)?;
    Ok(())
}
