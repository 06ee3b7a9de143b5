//! The GraspNet-1Billion on-disk layout (`REFERENCE.md` §2).

pub mod annotation;
pub mod camera;
pub mod grasp_label;
pub mod mat;
pub mod npy;
pub mod ply;
pub mod scene;
pub mod scene_dirs;

pub use annotation::{ObjectAnnotation, read_annotations, write_annotations};
pub use camera::{Camera, DepthImage, RgbImage, SceneCamera, read_depth_png, read_rgb_png};
pub use grasp_label::{Grasp, GraspLabels, decode_object_grasps, for_each_label_point};
pub use mat::{MatArray, MatClass, MatError, MatFile, read_mat, write_mat};
pub use ply::{Mesh, read_ply, write_ply};
pub use scene::{
    FrameMeta, GraspNetRoot, LabelImage, Scene, read_label_png, read_meta, read_object_id_list,
    write_meta,
};
pub use scene_dirs::{SceneDirs, scene_name};
