//! Small scenes built for the tests: a table and a few objects under a camera, rendered.
#![allow(dead_code)]

use gasflow_hand::frame::{DepthImage, Intrinsics, Mask};
use gasflow_sim::mesh::MeshObject;
use gasflow_sim::synthetic_scene::{compose, invert, look_at, render};
use gasflow_sim::trial::{SimScene, TargetPart};
use nalgebra::Vector3;

pub struct TestScene {
    pub sim: SimScene,
    pub depth: DepthImage,
    pub labels: Vec<u32>,
    pub k: Intrinsics,
    /// World (table) frame in the camera frame.
    pub camera_from_world: gasflow_grasp::Pose4,
}

impl TestScene {
    pub fn mask(&self, target: TargetPart) -> Mask {
        let data = self
            .labels
            .iter()
            .map(|&l| {
                let on = l != 0
                    && (l / 16 - 1) as usize == target.object
                    && target.part.is_none_or(|p| p == l % 16);
                if on { 255 } else { 0 }
            })
            .collect();
        Mask {
            width: self.depth.width,
            height: self.depth.height,
            data,
        }
    }

    /// A world-frame direction in the camera frame.
    pub fn dir_in_camera(&self, d: [f64; 3]) -> [f32; 3] {
        let r = &self.camera_from_world;
        std::array::from_fn(|i| (r[i][0] * d[0] + r[i][1] * d[1] + r[i][2] * d[2]) as f32)
    }
}

/// Objects (world frame, table first) under a camera at `eye` looking at `target`, rendered at
/// 640 x 360 with the Kinect's intrinsics scaled by a half (as the synthetic bench scenes).
pub fn render_scene(
    objects: Vec<MeshObject>,
    eye: [f64; 3],
    target: [f64; 3],
    noise_mm: f32,
) -> TestScene {
    let world_from_camera = look_at(Vector3::from(eye), Vector3::from(target));
    let camera_from_world = invert(&world_from_camera);
    let placed: Vec<MeshObject> = objects
        .into_iter()
        .map(|mut o| {
            o.pose = compose(&camera_from_world, &o.pose);
            o
        })
        .collect();
    let sim = SimScene::new(&placed).expect("meshes are valid");
    let (w, h) = (640, 360);
    let k = Intrinsics {
        fx: 631.5486 / 2.0,
        fy: 631.2075 / 2.0,
        cx: 320.0,
        cy: 180.0,
    };
    let (depth, labels) = render(&sim, &k, w, h, noise_mm, 7);
    TestScene {
        sim,
        depth,
        labels,
        k,
        camera_from_world,
    }
}

pub fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
