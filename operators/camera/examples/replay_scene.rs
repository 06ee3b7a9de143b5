//! A small dataflow of the two camera operators over a real Zenoh session on loopback:
//! `camera/graspnet` replays a GraspNet-format scene that `gasflow-datasets` generates here (a
//! drill, a mug and a box, 3 frames at 640 x 360, in a temporary directory), `camera/part-mask`
//! turns each frame into the true mask of the drill's grip, and a sink node prints every frame
//! and every mask with its area.
//!
//! `cargo run -p gasflow-camera --example replay_scene`
//!
//! The same two nodes in a dataflow file:
//! `{ id: camera, operator: camera/graspnet, params: { scene: SCENE } }` and
//! `{ id: grip, operator: camera/part-mask, inputs: { frame: camera/frame }, params: { scene: SCENE, kind: drill } }`.

use std::collections::BTreeMap;

use anyhow::Context;
use gasflow_camera::{graspnet_operator, part_mask_operator};
use gasflow_datasets::Silent;
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::{SynthConfig, generate};
use gasflow_node::{NodeWiring, OperatorSpec, declare_node, loopback_config};
use gasflow_schemas::{Frame, Mask, MessageKind};
use tokio::task::JoinHandle;

const DATAFLOW: &str = "replay";

/// Builds `spec`'s operator from YAML params and runs it on its node; closes the node's outputs
/// when it returns (as `gasflow run` does).
fn start(
    spec: &OperatorSpec,
    params: &str,
    node: gasflow_node::Node,
) -> anyhow::Result<JoinHandle<anyhow::Result<()>>> {
    let yaml = marked_yaml::parse_yaml(0, params).context("params")?;
    let operator = (spec.build)(&yaml).map_err(|e| anyhow::anyhow!("{}: {}", spec.name, e))?;
    let outputs = node.outputs_handle();
    Ok(tokio::spawn(async move {
        let result = operator.run(node).await;
        outputs.close_all().await?;
        result
    }))
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let t0 = std::time::Instant::now();
    let synth = SynthConfig {
        scenes: 1,
        width: 640,
        height: 360,
        frames: 3,
        models: 3,
        kinds: vec![
            ObjectKind::Drill,
            ObjectKind::Mug,
            ObjectKind::BoxDistractor,
        ],
        objects_min: 3,
        objects_max: 3,
        seed: 5,
        camera_distance: (0.5, 0.55),
        // Grasp labels are for GAS; replaying frames does not need them.
        grasp_labels: false,
        ..SynthConfig::default()
    };
    generate(&synth, dir.path(), &Silent)?;
    let scene = dir.path().join("scenes").join("scene_0000");
    println!(
        "generated scene_0000 (drill, mug, box; {} frames at {}x{}) in {:.1} s",
        synth.frames,
        synth.width,
        synth.height,
        t0.elapsed().as_secs_f64()
    );

    let session = zenoh::open(loopback_config())
        .await
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    let wire = |id: &str, inputs: &[(&str, &str, &str)], outputs: &[(&str, MessageKind)]| {
        NodeWiring::new(DATAFLOW, id, inputs, outputs)
    };
    let declare = async |w: NodeWiring| {
        declare_node(&session, &w)
            .await
            .map_err(|e| anyhow::anyhow!("declaring node `{}`: {e}", w.id))
    };
    // Consumers first, so that nothing the camera sends is missed.
    let (mut sink, _t1) = declare(wire(
        "sink",
        &[("frames", "camera", "frame"), ("masks", "grip", "mask")],
        &[],
    ))
    .await?;
    let (grip, _t2) = declare(wire(
        "grip",
        &[("frame", "camera", "frame")],
        &[("mask", MessageKind::Mask)],
    ))
    .await?;
    let (camera, _t3) = declare(wire("camera", &[], &[("frame", MessageKind::Frame)])).await?;

    let scene_param = format!("scene: {:?}\n", scene.display().to_string());
    let grip_task = start(
        &part_mask_operator::SPEC,
        &format!("{scene_param}kind: drill\n"),
        grip,
    )?;
    let camera_task = start(&graspnet_operator::SPEC, &scene_param, camera)?;

    // Frames and masks arrive on two ports, each in order; a frame is printed with its mask.
    let mut lines: BTreeMap<u32, [Option<String>; 2]> = BTreeMap::new();
    let (mut frames, mut masks) = (0, 0);
    while let Some(input) = sink.recv().await? {
        let (index, slot, line) = if input.port == "frames" {
            let f: Frame = input.decode()?;
            // 0 is a missing reading (random dropouts and grazing angles, as on a Kinect).
            let mut valid: Vec<u16> = f.depth.iter().copied().filter(|&d| d > 0).collect();
            valid.sort_unstable();
            frames += 1;
            let line = format!(
                "frame {} of {}: {}x{} RGB-D, median depth {} mm ({} pixels without a reading), \
                 fx {:.1} px, camera {:.2} m above the table",
                f.index,
                f.scene,
                f.width,
                f.height,
                valid.get(valid.len() / 2).unwrap_or(&0),
                f.depth.len() - valid.len(),
                f.intrinsics[0],
                f.extrinsics[11]
            );
            (f.index, 0, line)
        } else {
            let m: Mask = input.decode()?;
            let area = m.mask.iter().filter(|&&v| v == 255).count();
            masks += 1;
            let line = format!(
                "  its {} mask: {area} pixels, {:.2} % of the image",
                m.task.as_deref().unwrap_or("-"),
                100.0 * area as f64 / (m.width * m.height) as f64
            );
            (m.frame_index, 1, line)
        };
        let entry = lines.entry(index).or_default();
        entry[slot] = Some(line);
        if let [Some(frame), Some(mask)] = entry {
            println!("{frame}\n{mask}");
        }
    }
    camera_task.await??;
    grip_task.await??;
    println!("both streams ended: {frames} frames and {masks} masks");
    anyhow::ensure!(
        frames == synth.frames && masks == synth.frames,
        "expected {} of each",
        synth.frames
    );
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the Zenoh session: {e}"))?;
    Ok(())
}
