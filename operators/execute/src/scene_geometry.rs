//! The ground truth of a generated scene, as `execute/sim` needs it: each frame's objects
//! (`models/NNN/nontextured.ply` with its `parts.json` triangle labels) placed by the frame's
//! annotations (`kinect/annotations/NNNN.xml`, poses in that frame's camera frame, metres),
//! plus the 1 x 1 x 0.05 m table, as a [`SimScene`] in the camera frame, the grasps' frame.
//! Meshes are read once per model.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use gasflow_datasets::DatasetError;
use gasflow_datasets::graspnet::{GraspNetRoot, Scene, read_ply};
use gasflow_datasets::synth::objects::ObjectKind;
use gasflow_datasets::synth::read_parts;
use gasflow_hand::grasp::Pose4;
use gasflow_sim::mesh::{MeshObject, table_mesh};
use gasflow_sim::trial::{SimError, SimScene};

use gasflow_hand::grasp::pose4;

/// Reading a scene's ground truth failed.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    #[error("{}: not a scene directory named scene_NNNN", .0.display())]
    BadSceneDir(PathBuf),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{}: {} triangles but {} part labels in {}", .mesh.display(), .triangles, .labels, .parts.display())]
    PartCount {
        mesh: PathBuf,
        parts: PathBuf,
        triangles: usize,
        labels: usize,
    },
    #[error("frame {frame}: {source}")]
    Sim {
        frame: u32,
        #[source]
        source: SimError,
    },
}

/// One model of the pool: its mesh in the model frame and its part labels.
#[derive(Debug)]
pub struct Model {
    pub id: u32,
    pub kind: ObjectKind,
    /// Part names, index = label.
    pub parts: Vec<String>,
    pub vertices: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// One part label per triangle.
    pub triangle_parts: Vec<u32>,
}

/// One frame's ground truth in its camera frame.
pub struct FrameGeometry {
    pub frame: u32,
    pub scene: SimScene,
    /// Per object of `scene` (in order): its model, `None` for the table (always last).
    pub models: Vec<Option<Arc<Model>>>,
}

impl FrameGeometry {
    /// Object indices of `scene` whose model is of `kind`.
    pub fn objects_of_kind(&self, kind: ObjectKind) -> Vec<usize> {
        self.models
            .iter()
            .enumerate()
            .filter(|(_, m)| m.as_ref().is_some_and(|m| m.kind == kind))
            .map(|(i, _)| i)
            .collect()
    }

    /// "drill 003 (grip)" or "table", for a person to read.
    pub fn describe(&self, object: usize, part: u32) -> String {
        match self.models.get(object) {
            Some(Some(m)) => {
                let part = m
                    .parts
                    .get(part as usize)
                    .map_or_else(|| format!("part {part}"), Clone::clone);
                format!("{} {:03} ({part})", m.kind.name(), m.id)
            }
            Some(None) => "the table".into(),
            None => format!("object {object}"),
        }
    }
}

/// A generated scene opened for simulation, with its models cached.
pub struct SceneGeometry {
    pub scene: Scene,
    /// The scene's directory name, e.g. `scene_0000` (what `camera/graspnet` puts in messages).
    pub name: String,
    /// Add the table (needs `cam0_wrt_table.npy`, which the generator writes).
    pub with_table: bool,
    models: HashMap<u32, Arc<Model>>,
}

impl SceneGeometry {
    /// Opens `scene_dir` (`<root>/scenes/scene_NNNN`) for camera `camera` (`kinect`).
    pub fn open(
        scene_dir: &Path,
        camera: &str,
        with_table: bool,
    ) -> Result<SceneGeometry, GeometryError> {
        let bad = || GeometryError::BadSceneDir(scene_dir.to_path_buf());
        let name = scene_dir
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(bad)?
            .to_string();
        let number: u32 = name
            .strip_prefix("scene_")
            .and_then(|n| n.parse().ok())
            .ok_or_else(bad)?;
        let root = scene_dir.parent().and_then(Path::parent).ok_or_else(bad)?;
        let scene = GraspNetRoot::new(root).open_scene(number, camera)?;
        Ok(SceneGeometry {
            scene,
            name,
            with_table,
            models: HashMap::new(),
        })
    }

    /// Model `id`, read on first use.
    pub fn model(&mut self, id: u32) -> Result<Arc<Model>, GeometryError> {
        if let Some(m) = self.models.get(&id) {
            return Ok(m.clone());
        }
        let mesh_path = self.scene.root.model_path(id);
        let mesh = read_ply(&mesh_path)?;
        let parts_path = mesh_path.with_file_name("parts.json");
        let parts = read_parts(&parts_path)?;
        if parts.triangle_parts.len() != mesh.triangles.len() {
            return Err(GeometryError::PartCount {
                mesh: mesh_path,
                parts: parts_path,
                triangles: mesh.triangles.len(),
                labels: parts.triangle_parts.len(),
            });
        }
        let model = Arc::new(Model {
            id,
            kind: parts.kind,
            parts: parts.parts,
            vertices: mesh.vertices,
            triangles: mesh.triangles,
            triangle_parts: parts.triangle_parts.iter().map(|&p| p as u32).collect(),
        });
        self.models.insert(id, model.clone());
        Ok(model)
    }

    /// How many models have been read so far.
    pub fn cached_models(&self) -> usize {
        self.models.len()
    }

    /// The ground truth of `frame` in its camera frame.
    pub fn frame(&mut self, frame: u32) -> Result<FrameGeometry, GeometryError> {
        let annotations = self.scene.read_annotations(frame)?;
        let mut objects = Vec::new();
        let mut models = Vec::new();
        for a in &annotations {
            let model = self.model(a.obj_id)?;
            objects.push(MeshObject {
                name: format!("{} {:03}", model.kind.name(), model.id),
                vertices: model.vertices.clone(),
                faces: model.triangles.clone(),
                face_parts: model.triangle_parts.clone(),
                pose: pose4(&a.pose()),
            });
            models.push(Some(model));
        }
        if self.with_table && self.scene.camera.cam0_wrt_table.is_some() {
            let table_from_camera = pose4(&self.scene.camera.pose(frame)?);
            objects.push(table_mesh(rigid_inverse(&table_from_camera)));
            models.push(None);
        }
        let scene =
            SimScene::new(&objects).map_err(|source| GeometryError::Sim { frame, source })?;
        Ok(FrameGeometry {
            frame,
            scene,
            models,
        })
    }
}

/// The inverse of a rigid transform: `[R^T, -R^T t]`.
pub fn rigid_inverse(p: &Pose4) -> Pose4 {
    let mut out = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = p[j][i];
        }
        out[i][3] = -(0..3).map(|k| p[k][i] * p[k][3]).sum::<f64>();
    }
    out[3][3] = 1.0;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn rigid_inverse_undoes_the_transform() {
        let (c, s) = (0.6f64, 0.8f64);
        let p: Pose4 = [
            [c, -s, 0.0, 0.1],
            [s, c, 0.0, -0.2],
            [0.0, 0.0, 1.0, 0.3],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let q = rigid_inverse(&p);
        for i in 0..4 {
            for j in 0..4 {
                let v: f64 = (0..4).map(|k| q[i][k] * p[k][j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_directory_not_named_like_a_scene_is_an_error() {
        let e = SceneGeometry::open(Path::new("somewhere/else"), "kinect", true)
            .err()
            .unwrap();
        assert!(e.to_string().contains("scene_NNNN"), "{e}");
    }
}
