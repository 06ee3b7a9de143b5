//! A cache of generated grasp labels shared by dataset roots and runs. Labelling a model takes
//! seconds to minutes, and a model with the same mesh, label settings and seed gets the same
//! labels wherever it is generated, so each is computed once per machine (or per shared cache
//! directory of a job array).

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::copy_atomic;
use super::grasps::LabelConfig;
use crate::DatasetError;
use crate::graspnet::Mesh;

/// Changes whenever the labeller's output changes for the same inputs.
const LABELLER_VERSION: &str = "gasflow-grasp-labels/1";

/// A directory of `<key>.npz` label files.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelCache {
    dir: PathBuf,
}

impl LabelCache {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// `$GASFLOW_LABEL_CACHE`, else `$XDG_CACHE_HOME/gasflow/grasp-labels`, else
    /// `$HOME/.cache/gasflow/grasp-labels`; `None` when none of them is set.
    pub fn default_dir() -> Option<PathBuf> {
        let var = |k: &str| {
            std::env::var_os(k)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        };
        var("GASFLOW_LABEL_CACHE")
            .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("gasflow/grasp-labels")))
            .or_else(|| var("HOME").map(|d| d.join(".cache/gasflow/grasp-labels")))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The key of a model's labels: a SHA-256 over the labeller's version, the mesh, the
    /// label settings and the labelling seed.
    pub fn key(mesh: &Mesh, labels: &LabelConfig, seed: u64) -> String {
        let mut h = Sha256::new();
        h.update(LABELLER_VERSION.as_bytes());
        for v in &mesh.vertices {
            for x in v {
                h.update(x.to_le_bytes());
            }
        }
        for t in &mesh.triangles {
            for i in t {
                h.update(i.to_le_bytes());
            }
        }
        h.update(serde_json::to_vec(labels).expect("serialisable"));
        h.update(seed.to_le_bytes());
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    fn path(&self, key: &str) -> PathBuf {
        self.dir.join(format!("{key}.npz"))
    }

    /// Copies the labels of `key` to `dest` when the cache has them.
    pub fn fetch(&self, key: &str, dest: &Path) -> Result<bool, DatasetError> {
        let src = self.path(key);
        if !src.is_file() {
            return Ok(false);
        }
        copy_atomic(&src, dest)?;
        Ok(true)
    }

    /// Keeps a copy of the label file `src` under `key`.
    pub fn store(&self, key: &str, src: &Path) -> Result<(), DatasetError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| DatasetError::io(&self.dir, e))?;
        copy_atomic(src, &self.path(key))
    }
}
