//! One GraspNet scene: `scenes/scene_XXXX/` with `object_id_list.txt` and per camera the
//! label images, `meta/NNNN.mat` and `annotations/NNNN.xml`, plus the dataset-wide grasp and
//! collision labels it refers to.

use std::path::{Path, PathBuf};

use super::annotation::{ObjectAnnotation, read_annotations};
use super::camera::SceneCamera;
use super::grasp_label::{Grasp, decode_object_grasps};
use super::mat::{MatArray, MatClass, read_mat, write_mat};
use crate::DatasetError;

/// A label image: row-major, one byte a pixel, 0 background, object id + 1.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// Reads `label/NNNN.png` (8-bit grey; 16-bit grey is accepted when every value fits a byte).
pub fn read_label_png(path: &Path) -> Result<LabelImage, DatasetError> {
    let mut reader = image::ImageReader::open(path).map_err(|e| DatasetError::io(path, e))?;
    reader.set_format(image::ImageFormat::Png);
    let img = reader
        .decode()
        .map_err(|e| DatasetError::invalid(path, format!("not a readable PNG: {e}")))?;
    match img {
        image::DynamicImage::ImageLuma8(i) => Ok(LabelImage {
            width: i.width(),
            height: i.height(),
            data: i.into_raw(),
        }),
        image::DynamicImage::ImageLuma16(i) => {
            let (w, h) = (i.width(), i.height());
            let data = i
                .into_raw()
                .into_iter()
                .map(|v| {
                    u8::try_from(v).map_err(|_| {
                        DatasetError::invalid(path, format!("label value {v} exceeds 255"))
                    })
                })
                .collect::<Result<_, _>>()?;
            Ok(LabelImage {
                width: w,
                height: h,
                data,
            })
        }
        other => Err(DatasetError::invalid(
            path,
            format!(
                "expected a single-channel label image, found {:?}",
                other.color()
            ),
        )),
    }
}

/// The contents of `meta/NNNN.mat`.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameMeta {
    /// Per object, its pose in the camera frame, 4x4 row-major (from `poses`, 3x4xN).
    pub poses: Vec<[f64; 16]>,
    /// Per object, the 1-based class index (object id + 1).
    pub cls_indexes: Vec<u32>,
    /// 3x3 row-major.
    pub intrinsic_matrix: [f64; 9],
    /// Depth units per metre (1000 for millimetres).
    pub factor_depth: f64,
}

/// Reads `meta/NNNN.mat`: `poses` (3x4xN), `cls_indexes` (1xN or Nx1), `intrinsic_matrix`
/// (3x3), `factor_depth`.
pub fn read_meta(path: &Path) -> Result<FrameMeta, DatasetError> {
    let mat = read_mat(path)?;
    let bad = |w: String| DatasetError::invalid(path, w);
    let get = |name: &str| {
        mat.get(name)
            .ok_or_else(|| bad(format!("has no variable `{name}`")))
    };
    let cls = get("cls_indexes")?;
    let cls_indexes: Vec<u32> = cls
        .data
        .iter()
        .map(|&v| {
            if v >= 1.0 && v.fract() == 0.0 && v < 1e6 {
                Ok(v as u32)
            } else {
                Err(bad(format!("cls_indexes holds {v}, expected 1-based ids")))
            }
        })
        .collect::<Result<_, _>>()?;
    let n = cls_indexes.len();
    let poses_var = get("poses")?;
    let dims_ok = match poses_var.dims.as_slice() {
        [3, 4] => n == 1,
        [3, 4, k] => *k == n,
        _ => false,
    };
    if !dims_ok {
        return Err(bad(format!(
            "`poses` has dimensions {:?}, expected [3, 4, {n}] for {n} objects",
            poses_var.dims
        )));
    }
    let poses = (0..n)
        .map(|k| {
            let mut m = [0.0; 16];
            for r in 0..3 {
                for c in 0..4 {
                    m[r * 4 + c] = poses_var.data[r + 3 * c + 12 * k];
                }
            }
            m[15] = 1.0;
            m
        })
        .collect();
    let k = get("intrinsic_matrix")?;
    if k.dims != [3, 3] {
        return Err(bad(format!(
            "`intrinsic_matrix` has dimensions {:?}, expected [3, 3]",
            k.dims
        )));
    }
    let mut intrinsic_matrix = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            intrinsic_matrix[r * 3 + c] = k.data[r + 3 * c];
        }
    }
    let f = get("factor_depth")?;
    let factor_depth = match f.data.as_slice() {
        [v] if *v > 0.0 => *v,
        other => {
            return Err(bad(format!(
                "`factor_depth` is {other:?}, expected one positive number"
            )));
        }
    };
    Ok(FrameMeta {
        poses,
        cls_indexes,
        intrinsic_matrix,
        factor_depth,
    })
}

/// How far an object's pose in `meta/NNNN.mat` may lie from its annotation: both come from
/// one pose, the .mat in float32 and the XML as text.
pub const META_POSITION_TOLERANCE_M: f64 = 0.002;
pub const META_ROTATION_TOLERANCE_RAD: f64 = 0.01;

/// The frame's `meta/NNNN.mat` and `annotations/NNNN.xml` describe the same objects (the same
/// ids, `cls_indexes` being 1-based) at the same poses, within [`META_POSITION_TOLERANCE_M`]
/// and [`META_ROTATION_TOLERANCE_RAD`]. A corrupt or mismatched file of either kind is refused
/// here, naming both, before a grasp label or a mesh is posed by it.
pub fn check_meta_agrees(
    meta: &FrameMeta,
    annotations: &[ObjectAnnotation],
    meta_path: &Path,
    annotation_path: &Path,
) -> Result<(), DatasetError> {
    let mut in_meta: Vec<u32> = meta.cls_indexes.iter().map(|c| c - 1).collect();
    let mut annotated: Vec<u32> = annotations.iter().map(|a| a.obj_id).collect();
    in_meta.sort_unstable();
    annotated.sort_unstable();
    if in_meta != annotated {
        return Err(DatasetError::invalid(
            meta_path,
            format!(
                "lists objects {in_meta:?} (cls_indexes - 1), but {} lists {annotated:?}: one of the two files is corrupt or from another frame",
                annotation_path.display()
            ),
        ));
    }
    for a in annotations {
        let k = meta
            .cls_indexes
            .iter()
            .position(|&c| c - 1 == a.obj_id)
            .expect("the same ids");
        let (m, p) = (&meta.poses[k], a.pose());
        let moved = (0..3)
            .map(|r| (m[r * 4 + 3] - p[r * 4 + 3]).powi(2))
            .sum::<f64>()
            .sqrt();
        // The angle of R_meta^T R_annotation: trace = 1 + 2 cos(angle).
        let trace: f64 = (0..3)
            .flat_map(|r| (0..3).map(move |c| (r, c)))
            .map(|(r, c)| m[r * 4 + c] * p[r * 4 + c])
            .sum();
        let turned = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
        if !(moved <= META_POSITION_TOLERANCE_M && turned <= META_ROTATION_TOLERANCE_RAD) {
            return Err(DatasetError::invalid(
                meta_path,
                format!(
                    "object {}'s pose is {:.1} mm and {:.2} degrees from its pose in {}: one of the two files is corrupt or from another frame",
                    a.obj_id,
                    moved * 1000.0,
                    turned.to_degrees(),
                    annotation_path.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Writes `meta/NNNN.mat` with GraspNet's classes: poses single, cls_indexes int64,
/// intrinsic_matrix and factor_depth double.
pub fn write_meta(path: &Path, meta: &FrameMeta) -> Result<(), DatasetError> {
    let n = meta.poses.len();
    let mut poses = vec![0.0; 12 * n];
    for (k, p) in meta.poses.iter().enumerate() {
        for r in 0..3 {
            for c in 0..4 {
                poses[r + 3 * c + 12 * k] = p[r * 4 + c];
            }
        }
    }
    let mut kcm = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            kcm[r + 3 * c] = meta.intrinsic_matrix[r * 3 + c];
        }
    }
    write_mat(
        path,
        &[
            MatArray {
                name: "poses".into(),
                class: MatClass::Single,
                dims: vec![3, 4, n],
                data: poses,
            },
            MatArray {
                name: "cls_indexes".into(),
                class: MatClass::Int64,
                dims: vec![1, n],
                data: meta.cls_indexes.iter().map(|&v| v as f64).collect(),
            },
            MatArray {
                name: "intrinsic_matrix".into(),
                class: MatClass::Double,
                dims: vec![3, 3],
                data: kcm.to_vec(),
            },
            MatArray {
                name: "factor_depth".into(),
                class: MatClass::Double,
                dims: vec![1, 1],
                data: vec![meta.factor_depth],
            },
        ],
    )
}

/// Reads `object_id_list.txt`: one 0-based object id a line.
pub fn read_object_id_list(path: &Path) -> Result<Vec<u32>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            l.trim().parse::<u32>().map_err(|_| {
                DatasetError::invalid(
                    path,
                    format!("line {}: `{}` is not an object id", i + 1, l.trim()),
                )
            })
        })
        .collect()
}

/// A GraspNet dataset root: `scenes/`, `models/`, `grasp_label/`, `collision_label/`.
#[derive(Clone, Debug)]
pub struct GraspNetRoot {
    pub root: PathBuf,
}

impl GraspNetRoot {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }
    pub fn scene_dir(&self, scene: u32) -> PathBuf {
        self.root.join("scenes").join(format!("scene_{scene:04}"))
    }
    pub fn model_path(&self, obj_id: u32) -> PathBuf {
        self.root
            .join("models")
            .join(format!("{obj_id:03}"))
            .join("nontextured.ply")
    }
    pub fn grasp_label_path(&self, obj_id: u32) -> PathBuf {
        self.root
            .join("grasp_label")
            .join(format!("{obj_id:03}_labels.npz"))
    }
    pub fn collision_label_path(&self, scene: u32) -> PathBuf {
        self.root
            .join("collision_label")
            .join(format!("scene_{scene:04}"))
            .join("collision_labels.npz")
    }
    /// The scene numbers under `scenes/`, ascending.
    pub fn scenes(&self) -> Result<Vec<u32>, DatasetError> {
        let dir = self.root.join("scenes");
        let mut out = Vec::new();
        for e in std::fs::read_dir(&dir).map_err(|e| DatasetError::io(&dir, e))? {
            let e = e.map_err(|e| DatasetError::io(&dir, e))?;
            if let Some(n) = e
                .file_name()
                .to_str()
                .and_then(|s| s.strip_prefix("scene_"))
                .and_then(|s| s.parse().ok())
            {
                out.push(n);
            }
        }
        out.sort_unstable();
        Ok(out)
    }
    pub fn open_scene(&self, scene: u32, camera: &str) -> Result<Scene, DatasetError> {
        let dir = self.scene_dir(scene);
        let object_ids = read_object_id_list(&dir.join("object_id_list.txt"))?;
        let camera = SceneCamera::open(&dir, camera)?;
        Ok(Scene {
            root: self.clone(),
            scene,
            object_ids,
            camera,
        })
    }
}

/// One camera of one scene, with its object list.
#[derive(Clone, Debug)]
pub struct Scene {
    pub root: GraspNetRoot,
    pub scene: u32,
    /// Lines of `object_id_list.txt`: index i is `arr_i` of the collision labels.
    pub object_ids: Vec<u32>,
    pub camera: SceneCamera,
}

impl Scene {
    /// The line of `object_id_list.txt` that holds `obj_id`, an error naming `source` (the
    /// file that mentioned the object) when it is not listed.
    pub fn object_index(&self, obj_id: u32, source: &Path) -> Result<usize, DatasetError> {
        self.object_ids
            .iter()
            .position(|&o| o == obj_id)
            .ok_or_else(|| {
                DatasetError::invalid(
                    source,
                    format!(
                        "object {obj_id} is not in object_id_list.txt ({:?})",
                        self.object_ids
                    ),
                )
            })
    }

    pub fn label_path(&self, frame: u32) -> PathBuf {
        self.camera
            .dir
            .join("label")
            .join(format!("{frame:04}.png"))
    }
    pub fn meta_path(&self, frame: u32) -> PathBuf {
        self.camera.meta_path(frame)
    }
    pub fn annotation_path(&self, frame: u32) -> PathBuf {
        self.camera
            .dir
            .join("annotations")
            .join(format!("{frame:04}.xml"))
    }
    pub fn read_label(&self, frame: u32) -> Result<LabelImage, DatasetError> {
        read_label_png(&self.label_path(frame))
    }
    pub fn read_meta(&self, frame: u32) -> Result<FrameMeta, DatasetError> {
        read_meta(&self.meta_path(frame))
    }
    /// The frame's annotations, checked against its `meta/NNNN.mat`: both must list the same
    /// objects at the same poses ([`check_meta_agrees`]), or the frame is refused.
    pub fn read_annotations(&self, frame: u32) -> Result<Vec<ObjectAnnotation>, DatasetError> {
        let path = self.annotation_path(frame);
        let annotations = read_annotations(&path)?;
        let meta_path = self.meta_path(frame);
        check_meta_agrees(&read_meta(&meta_path)?, &annotations, &meta_path, &path)?;
        Ok(annotations)
    }

    /// Streams the 6-DOF grasps of one frame in its camera frame, as graspnetAPI's
    /// `loadGrasp(format='6d')`: poses from the annotation file, labels of each object,
    /// the scene's collision labels, `0 < mu <= fric_coef_thresh`.
    pub fn for_each_grasp(
        &self,
        frame: u32,
        fric_coef_thresh: f32,
        mut emit: impl FnMut(Grasp),
    ) -> Result<(), DatasetError> {
        let ann_path = self.annotation_path(frame);
        let anns = self.read_annotations(frame)?;
        let coll = self.root.collision_label_path(self.scene);
        let coll = coll.is_file().then_some(coll);
        for a in &anns {
            let index = self.object_index(a.obj_id, &ann_path)?;
            decode_object_grasps(
                &self.root.grasp_label_path(a.obj_id),
                coll.as_deref().map(|p| (p, index)),
                &a.pose(),
                a.obj_id,
                fric_coef_thresh,
                &mut emit,
            )?;
        }
        Ok(())
    }
}
